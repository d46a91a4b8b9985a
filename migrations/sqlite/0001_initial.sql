-- goniod store, first schema. Timestamps are UTC ISO-8601 text written by SQLite itself.

CREATE TABLE materials (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    description TEXT,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);

-- One scan = one plan measured (or imported) for one material. `state` is the run engine's
-- state name; `done_samples` always equals the sum of n_samples over the scan's segments,
-- because both change in the same transaction.
CREATE TABLE scans (
    id                   INTEGER PRIMARY KEY,
    material_id          INTEGER NOT NULL REFERENCES materials(id),
    source               TEXT NOT NULL CHECK (source IN ('device', 'import')),
    plan_json            TEXT NOT NULL,
    state                TEXT NOT NULL,
    state_reason         TEXT,
    total_samples        INTEGER NOT NULL,
    done_samples         INTEGER NOT NULL DEFAULT 0,
    goniod_version       TEXT NOT NULL,
    git_hash             TEXT NOT NULL,
    config_hash          TEXT,
    device_json          TEXT,
    device_firmware      TEXT,
    operator             TEXT,
    calibration_json     TEXT,
    seed                 INTEGER,
    created_at           TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    started_at           TEXT,
    finished_at          TEXT,
    updated_at           TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX scans_state ON scans(state, id);

-- Every time the engine takes a scan up (first start, automatic resume, operator continue).
CREATE TABLE runs (
    id          INTEGER PRIMARY KEY,
    scan_id     INTEGER NOT NULL REFERENCES scans(id) ON DELETE CASCADE,
    reason      TEXT NOT NULL,
    device_json TEXT,
    started_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    ended_at    TEXT,
    end_state   TEXT,
    end_reason  TEXT
);
CREATE INDEX runs_scan ON runs(scan_id);

-- A committed sweep segment is the checkpoint: its row and its samples arrive together.
-- `samples` is the packed record array of store::codec (one BLOB per segment).
CREATE TABLE segments (
    scan_id        INTEGER NOT NULL REFERENCES scans(id) ON DELETE CASCADE,
    seg_index      INTEGER NOT NULL,
    block          INTEGER NOT NULL,
    pass           TEXT NOT NULL,
    incident_theta REAL NOT NULL,
    incident_phi   REAL NOT NULL,
    hemisphere     TEXT NOT NULL,
    det_theta      REAL,
    det_phi_from   REAL,
    det_phi_to     REAL,
    points         INTEGER NOT NULL,
    n_samples      INTEGER NOT NULL,
    lamp_monitor   REAL,
    run_id         INTEGER REFERENCES runs(id),
    samples        BLOB NOT NULL,
    committed_at   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    PRIMARY KEY (scan_id, seg_index)
) WITHOUT ROWID;

-- Why a run paused, suspended, stopped or died, and when it recovered.
CREATE TABLE interruptions (
    id          INTEGER PRIMARY KEY,
    scan_id     INTEGER NOT NULL REFERENCES scans(id) ON DELETE CASCADE,
    run_id      INTEGER REFERENCES runs(id),
    kind        TEXT NOT NULL,
    seg_index   INTEGER,
    message     TEXT NOT NULL,
    started_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    ended_at    TEXT
);
CREATE INDEX interruptions_scan ON interruptions(scan_id);

-- Work for the fit workers (later issues): leased, retried, with progress.
CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY,
    kind             TEXT NOT NULL,
    scan_ids_json    TEXT NOT NULL,
    options_json     TEXT NOT NULL DEFAULT '{}',
    state            TEXT NOT NULL DEFAULT 'queued',
    lease_owner      TEXT,
    lease_expires_at TEXT,
    attempts         INTEGER NOT NULL DEFAULT 0,
    last_error       TEXT,
    progress_json    TEXT,
    model_id         INTEGER REFERENCES models(id),
    created_at       TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    updated_at       TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX jobs_state ON jobs(state, id);

-- Fitted models with their provenance.
CREATE TABLE models (
    id             INTEGER PRIMARY KEY,
    kind           TEXT NOT NULL,
    scan_ids_json  TEXT NOT NULL,
    params_json    TEXT,
    summary_json   TEXT,
    xml            BLOB,
    metrics_json   TEXT,
    bytes          INTEGER,
    seconds        REAL,
    goniod_version TEXT NOT NULL,
    git_hash       TEXT NOT NULL,
    config_hash    TEXT,
    created_at     TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
