-- Which scans each model was fitted from, as rows: the catalogue's filters (a material's or an
-- instrument's models) join on it instead of parsing `models.scan_ids_json`, which stays as
-- the model's own record of its inputs. Existing models are filled in from that column.
-- `scan_id` is not a foreign key: a model outlives a scan deleted later, and says so.
CREATE TABLE model_scans (
    model_id INTEGER NOT NULL REFERENCES models(id) ON DELETE CASCADE,
    scan_id  INTEGER NOT NULL,
    PRIMARY KEY (model_id, scan_id)
) WITHOUT ROWID;
CREATE INDEX model_scans_scan ON model_scans(scan_id);

INSERT OR IGNORE INTO model_scans (model_id, scan_id)
SELECT m.id, j.value FROM models m, json_each(m.scan_ids_json) j
WHERE json_valid(m.scan_ids_json) AND json_type(m.scan_ids_json) = 'array'
    AND j.type = 'integer';
