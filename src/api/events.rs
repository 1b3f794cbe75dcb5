//! `GET /v1/jobs/{id}/events`: server-sent events of a job's state and progress.
//!
//! Each event is named `job` and carries the job as JSON (the body of `GET /v1/jobs/{id}`);
//! the first is sent at once, then one each time the state, stage, progress or attempt
//! changes, and the stream ends after the event with a final state. Changes arrive at once
//! through the bus: from this process directly, from other nodes through the PostgreSQL
//! relay ([`crate::jobs::relay`]); the database is also read every poll interval, which
//! covers SQLite setups with a separate worker process and any lost notification.

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::Stream;

use super::auth::Tenant;
use super::jobs::load;
use super::views::JobView;
use super::{ApiError, AppState};
use crate::jobs::JobState;

struct Cursor {
    state: AppState,
    tenant: String,
    id: String,
    changes: tokio::sync::broadcast::Receiver<String>,
    last: Option<(String, Option<String>, i64, i64)>,
    done: bool,
}

/// `GET /v1/jobs/{id}/events`.
pub async fn stream(
    State(state): State<AppState>,
    Tenant(tenant): Tenant,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let row = load(&state, &tenant, &id).await?;
    let cursor = Cursor {
        changes: state.bus.subscribe(),
        state,
        tenant,
        id: row.id,
        last: None,
        done: false,
    };
    let events = futures::stream::unfold(cursor, next_event);
    Ok(Sse::new(events).keep_alive(KeepAlive::new().interval(Duration::from_secs(15))))
}

async fn next_event(mut c: Cursor) -> Option<(Result<Event, Infallible>, Cursor)> {
    if c.done {
        return None;
    }
    loop {
        let row = match c.state.store.get_job(&c.tenant, &c.id).await {
            Ok(Some(row)) => row,
            Ok(None) => return None, // deleted
            Err(e) => {
                tracing::warn!(error = %format!("{e:#}"), job.id = %c.id, "event stream could not read the job");
                return None;
            }
        };
        // Progress is compared in thousandths, so float noise does not make events.
        let key =
            (row.state.clone(), row.stage.clone(), (row.progress * 1000.0) as i64, row.attempts);
        if c.last.as_ref() != Some(&key) {
            c.last = Some(key);
            c.done = JobState::parse(&row.state).is_some_and(JobState::is_terminal);
            let view = JobView::of(&row);
            let event = Event::default()
                .event("job")
                .json_data(&view)
                .unwrap_or_else(|_| Event::default().event("job"));
            return Some((Ok(event), c));
        }
        let poll = c.state.queue.poll_interval;
        tokio::select! {
            () = c.state.shutdown.cancelled() => return None,
            () = tokio::time::sleep(poll) => {}
            changed = wait_for(&mut c.changes, &c.id) => {
                if !changed {
                    tokio::time::sleep(poll).await;
                }
            }
        }
    }
}

/// Waits for a change of job `id` on the bus; false when the bus lagged or closed.
async fn wait_for(rx: &mut tokio::sync::broadcast::Receiver<String>, id: &str) -> bool {
    loop {
        match rx.recv().await {
            Ok(changed) if changed == id => return true,
            Ok(_) => {}
            Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => return true,
            Err(tokio::sync::broadcast::error::RecvError::Closed) => return false,
        }
    }
}
