-- Job queue: retries with backoff and fractional progress for the daemon's workers.
-- `not_before` holds a failed job back until its backoff has passed; `max_attempts` bounds
-- retries; `progress` is 0..1 for the API.
ALTER TABLE jobs ADD COLUMN not_before TEXT;
ALTER TABLE jobs ADD COLUMN max_attempts INTEGER NOT NULL DEFAULT 3;
ALTER TABLE jobs ADD COLUMN progress REAL NOT NULL DEFAULT 0;
