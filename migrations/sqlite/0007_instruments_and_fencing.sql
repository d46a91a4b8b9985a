-- One collection, many instruments; job results fenced by their lease.
--
-- `scans.instrument` names the instrument that measured a scan (`[device] instrument`); a
-- daemon resumes and measures only its own instrument's scans, so several daemons can share
-- one database. Older rows (and imports) have none.
-- `jobs.lease_token` grows by one at every claim: a worker's heartbeat, progress and result are
-- accepted only while the token it claimed with is still the job's, so a worker that lost its
-- lease (paused, cut off) and comes back late cannot write a second model.
-- The report files of a compare model now leave its metrics in the store's own insert (the
-- same code on SQLite and PostgreSQL), so the trigger that did it here goes.
ALTER TABLE scans ADD COLUMN instrument TEXT;
CREATE INDEX scans_instrument ON scans(instrument, id);
ALTER TABLE jobs ADD COLUMN lease_token INTEGER NOT NULL DEFAULT 0;
DROP TRIGGER models_report_files;
