//! What only SQLite needs: the claim as one atomic `UPDATE … RETURNING`.
//!
//! SQLite has one writer at a time and a write statement takes the write lock before it
//! reads, so the sub-select and the update see the same rows and two workers never get the
//! same attempt.

/// Claims the oldest runnable queued job. `$1` owner, `$2` lease expiry, `$3` now.
pub const CLAIM: &str = "UPDATE jobs SET state = 'running', attempts = attempts + 1, \
     lease_owner = $1, lease_expires_at = $2, started_at = COALESCE(started_at, $3), \
     updated_at = $3, stage = 'claimed', progress = 0, error_code = NULL, error_detail = NULL \
     WHERE id = (SELECT id FROM jobs WHERE state = 'queued' AND run_after <= $3 \
                 ORDER BY run_after, created_at, id LIMIT 1) \
     RETURNING *";
