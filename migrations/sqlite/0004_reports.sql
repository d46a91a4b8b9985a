-- Report files of `compare` jobs (issue 8): the candidate tables and charts that
-- GET /api/jobs/{id}/report/{file} serves.
--
-- A compare job's model row carries its files in metrics_json under "report_files"
-- ({"candidates.json": "...", "error_vs_time.svg": "<svg ..."}); the trigger below moves them
-- into this table in the same transaction as the insert, so the model row (and every
-- GET /api/models listing) stays small, and the worker and store need no compare-specific
-- code path.
CREATE TABLE report_files (
    model_id     INTEGER NOT NULL REFERENCES models(id) ON DELETE CASCADE,
    name         TEXT NOT NULL,
    content_type TEXT NOT NULL,
    body         BLOB NOT NULL,
    PRIMARY KEY (model_id, name)
) WITHOUT ROWID;

CREATE TRIGGER models_report_files AFTER INSERT ON models
WHEN NEW.metrics_json IS NOT NULL
    AND json_valid(NEW.metrics_json)
    AND json_type(NEW.metrics_json, '$.report_files') = 'object'
BEGIN
    INSERT INTO report_files (model_id, name, content_type, body)
    SELECT NEW.id, key,
        CASE
            WHEN key LIKE '%.svg' THEN 'image/svg+xml'
            WHEN key LIKE '%.json' THEN 'application/json'
            WHEN key LIKE '%.csv' THEN 'text/csv; charset=utf-8'
            WHEN key LIKE '%.md' THEN 'text/markdown; charset=utf-8'
            ELSE 'text/plain; charset=utf-8'
        END,
        CAST(value AS BLOB)
    FROM json_each(NEW.metrics_json, '$.report_files');
    UPDATE models SET metrics_json = json_remove(NEW.metrics_json, '$.report_files')
    WHERE id = NEW.id;
END;
