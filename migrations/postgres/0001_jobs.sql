-- Jobs, their inputs and uploaded assets. Times are milliseconds since the Unix epoch;
-- flags are 0/1 integers, so that one row type decodes on SQLite and PostgreSQL alike.

CREATE TABLE jobs (
    id               TEXT PRIMARY KEY NOT NULL,
    tenant           TEXT NOT NULL,
    state            TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'canceled')),
    created_at       BIGINT NOT NULL,
    updated_at       BIGINT NOT NULL,
    started_at       BIGINT,
    finished_at      BIGINT,
    -- A queued job is not claimed before this time (retry back-off).
    run_after        BIGINT NOT NULL,
    attempts         BIGINT NOT NULL DEFAULT 0,
    max_attempts     BIGINT NOT NULL,
    -- The claim: which worker holds the job and until when, unless it heartbeats.
    lease_owner      TEXT,
    lease_expires_at BIGINT,
    cancel_requested BIGINT NOT NULL DEFAULT 0,
    stage            TEXT,
    progress         DOUBLE PRECISION NOT NULL DEFAULT 0,
    error_code       TEXT,
    error_detail     TEXT,
    options_json     TEXT,
    idempotency_key  TEXT,
    -- SHA-256 over the parts' names and contents' hashes, to tell a retry from a reuse.
    request_hash     TEXT NOT NULL,
    result_key       TEXT,
    result_size      BIGINT,
    result_sha256    TEXT,
    report_key       TEXT,
    report_size      BIGINT,
    report_sha256    TEXT
);

CREATE UNIQUE INDEX jobs_tenant_idempotency ON jobs (tenant, idempotency_key)
    WHERE idempotency_key IS NOT NULL;
CREATE INDEX jobs_tenant_created ON jobs (tenant, created_at DESC, id DESC);
CREATE INDEX jobs_claim ON jobs (state, run_after);
CREATE INDEX jobs_lease ON jobs (state, lease_expires_at);

CREATE TABLE job_inputs (
    job_id TEXT NOT NULL,
    role   TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    size   BIGINT NOT NULL,
    PRIMARY KEY (job_id, role)
);
CREATE INDEX job_inputs_sha256 ON job_inputs (sha256);

CREATE TABLE assets (
    tenant     TEXT NOT NULL,
    sha256     TEXT NOT NULL,
    size       BIGINT NOT NULL,
    created_at BIGINT NOT NULL,
    PRIMARY KEY (tenant, sha256)
);
CREATE INDEX assets_sha256 ON assets (sha256);
