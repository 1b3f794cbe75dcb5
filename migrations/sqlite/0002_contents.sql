-- One row per stored content blob (`content/<sha256>`), used as a lock.
--
-- Submissions and asset uploads lock a content's row before they reference it; a delete
-- locks it before it checks for references and removes the blob. The two are therefore
-- serialised per content, so a job submitted while another job with the same input is
-- deleted never ends up pointing at a removed blob (see `Store::insert_job` and
-- `Store::release_content`).
CREATE TABLE contents (
    sha256 TEXT PRIMARY KEY NOT NULL
);
INSERT INTO contents (sha256)
    SELECT sha256 FROM job_inputs UNION SELECT sha256 FROM assets;
