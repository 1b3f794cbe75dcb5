//! Cross-node signals over PostgreSQL `LISTEN`/`NOTIFY`: the [`Bus`]'s wake-ups, "job
//! changed" and cancellations reach every API and worker node sharing the database, so an
//! idle worker node claims a job the moment an API node accepts it, a cancel asked on an
//! API node stops the running attempt on its worker at the next stage, and event streams
//! on an API node follow progress made on a worker node without waiting for a poll.
//!
//! Notifications are a latency optimisation, never the source of truth: a lost one (the
//! listener reconnecting, a node starting) only means the receiver learns the same from the
//! database at its next poll, as it does on SQLite. Payloads are `<node>|wake`,
//! `<node>|changed|<job id>` and `<node>|cancel|<job id>`; a node ignores its own.

use std::sync::{Arc, Weak};
use std::time::Duration;

use sqlx::PgPool;
use sqlx::postgres::PgListener;
use tokio::sync::mpsc::UnboundedReceiver;
use tokio_util::sync::CancellationToken;

use super::{Bus, Signal};

/// The notification channel every node listens on.
pub const CHANNEL: &str = "rigtransfer_jobs";

/// The payload of `signal` sent by `node`.
#[must_use]
pub fn encode(node: &str, signal: &Signal) -> String {
    match signal {
        Signal::Wake => format!("{node}|wake"),
        Signal::Changed(id) => format!("{node}|changed|{id}"),
        Signal::Cancel(id) => format!("{node}|cancel|{id}"),
    }
}

/// The sender and signal of a payload, or `None` for one this build does not know.
#[must_use]
pub fn decode(payload: &str) -> Option<(&str, Signal)> {
    let mut fields = payload.splitn(3, '|');
    let node = fields.next()?;
    let signal = match (fields.next()?, fields.next()) {
        ("wake", None) => Signal::Wake,
        ("changed", Some(id)) => Signal::Changed(id.to_owned()),
        ("cancel", Some(id)) => Signal::Cancel(id.to_owned()),
        _ => return None,
    };
    Some((node, signal))
}

/// Starts relaying `bus`'s signals through the database: listens first (so no other
/// node's signal sent after this returns is missed), then attaches the bus and spawns the
/// relay task, which runs until `shutdown` or until the bus is dropped. When the listener cannot connect, it logs
/// why and leaves the bus local: the database polls still work.
pub async fn start(pool: PgPool, bus: &Arc<Bus>, shutdown: CancellationToken) {
    let listener = match listen(&pool).await {
        Ok(listener) => listener,
        Err(e) => {
            tracing::warn!(error = %format!("{e:#}"), "could not listen for job notifications; other nodes' signals arrive by polling only");
            return;
        }
    };
    let node = uuid::Uuid::new_v4().simple().to_string();
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    bus.relay_to(tx);
    tracing::info!(channel = CHANNEL, node = %node, "relaying job signals through PostgreSQL");
    tokio::spawn(relay(pool, listener, Arc::downgrade(bus), node, rx, shutdown));
}

/// Forwards `outgoing` signals as notifications and applies other nodes' notifications to
/// `bus`, until `shutdown`. Failures are logged: the database polls cover what is lost.
async fn relay(
    pool: PgPool,
    mut listener: PgListener,
    bus: Weak<Bus>,
    node: String,
    mut outgoing: UnboundedReceiver<Signal>,
    shutdown: CancellationToken,
) {
    loop {
        tokio::select! {
            () = shutdown.cancelled() => break,
            received = listener.recv() => match received {
                Ok(note) => {
                    let Some(bus) = bus.upgrade() else { break };
                    if let Some((from, signal)) = decode(note.payload())
                        && from != node
                    {
                        bus.apply(&signal);
                    }
                }
                // The listener reconnects on the next recv; notifications in between are
                // lost, which the polls cover.
                Err(e) => {
                    tracing::warn!(error = %e, "job notification listener failed; reconnecting");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            },
            signal = outgoing.recv() => {
                let Some(signal) = signal else { break };
                let sent = sqlx::query("SELECT pg_notify($1, $2)")
                    .bind(CHANNEL)
                    .bind(encode(&node, &signal))
                    .execute(&pool)
                    .await;
                if let Err(e) = sent {
                    tracing::warn!(error = %e, "could not send a job notification");
                }
            }
        }
    }
}

async fn listen(pool: &PgPool) -> anyhow::Result<PgListener> {
    let mut listener = PgListener::connect_with(pool).await?;
    listener.listen(CHANNEL).await?;
    Ok(listener)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_round_trip_and_unknown_ones_are_ignored() {
        for signal in
            [Signal::Wake, Signal::Changed("job_1".into()), Signal::Cancel("job_2".into())]
        {
            let text = encode("node-a", &signal);
            assert_eq!(decode(&text), Some(("node-a", signal)));
        }
        for bad in ["", "node", "node|frobnicate", "node|wake|extra", "node|changed"] {
            assert_eq!(decode(bad), None, "{bad}");
        }
    }
}
