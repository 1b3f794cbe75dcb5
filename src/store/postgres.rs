//! What only PostgreSQL needs: the claim with `FOR UPDATE SKIP LOCKED`.
//!
//! Concurrent workers each lock a different queued row: a row another transaction holds is
//! skipped rather than waited for, so claims neither block each other nor hand out the
//! same attempt twice.

/// Claims the oldest runnable queued job. `$1` owner, `$2` lease expiry, `$3` now.
pub const CLAIM: &str = "UPDATE jobs SET state = 'running', attempts = attempts + 1, \
     lease_owner = $1, lease_expires_at = $2, started_at = COALESCE(started_at, $3), \
     updated_at = $3, stage = 'claimed', progress = 0, error_code = NULL, error_detail = NULL \
     WHERE id = (SELECT id FROM jobs WHERE state = 'queued' AND run_after <= $3 \
                 ORDER BY run_after, created_at, id LIMIT 1 FOR UPDATE SKIP LOCKED) \
     RETURNING *";
