-- When each job started and finished, for the API's job views (`created_at` already exists).
--
-- `started_at` is when the job's latest run began: a claim counts an attempt, so the first
-- trigger stamps it whenever `attempts` grows (a retry or a takeover of an expired lease
-- restarts the clock) and clears `finished_at`. `finished_at` is when the job reached `done`
-- or `failed`. Triggers keep every writer of the table (the queue, the store's primitives,
-- older binaries on the same file) consistent without a second copy of the rule.
--
-- Rows from before this migration: a finished job's last update is its finish, so
-- `finished_at` takes `updated_at`; when older runs started is not known (null).
ALTER TABLE jobs ADD COLUMN started_at TEXT;
ALTER TABLE jobs ADD COLUMN finished_at TEXT;

UPDATE jobs SET finished_at = updated_at WHERE state IN ('done', 'failed');

CREATE TRIGGER jobs_run_started AFTER UPDATE OF attempts ON jobs
WHEN NEW.attempts > OLD.attempts
BEGIN
    UPDATE jobs SET started_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now'), finished_at = NULL
    WHERE id = NEW.id;
END;

CREATE TRIGGER jobs_run_finished AFTER UPDATE OF state ON jobs
WHEN NEW.state IN ('done', 'failed') AND OLD.state NOT IN ('done', 'failed')
BEGIN
    UPDATE jobs SET finished_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now') WHERE id = NEW.id;
END;
