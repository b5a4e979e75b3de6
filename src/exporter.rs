//! `GET /metrics` for Prometheus, on a listener of its own (`[metrics] listen`, loopback by
//! default; not behind the dashboard's login, and naming no patient): the host's meters
//! ([`crate::telemetry`]) with the gauges of what holds now, set from the stations' views,
//! the database's answer and the Zenoh session at each scrape. A thin adapter over the host,
//! like the dashboard.

use std::sync::Arc;

use axum::extract::State;
use axum::http::header::CONTENT_TYPE;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::Router;

use crate::host::StationHost;
use crate::protocol::{wire_name, LearningState};
use crate::telemetry::{InstanceNow, StationNow};

/// Whether the Zenoh session is open (given by the composition root, which holds it).
pub type SessionProbe = Arc<dyn Fn() -> bool + Send + Sync>;

/// What a scrape reads.
#[derive(Clone)]
pub struct Exporter {
    host: StationHost,
    zenoh_up: SessionProbe,
}

impl Exporter {
    /// The meters of `host`, with `zenoh_up` telling whether the session is open.
    pub fn new(host: StationHost, zenoh_up: SessionProbe) -> Self {
        Self { host, zenoh_up }
    }

    /// The router serving `GET /metrics`.
    pub fn router(self) -> Router {
        Router::new()
            .route("/metrics", get(metrics))
            .with_state(self)
    }

    /// Serves [`Exporter::router`] on `listener` until the process ends.
    pub async fn serve(self, listener: tokio::net::TcpListener) -> std::io::Result<()> {
        axum::serve(listener, self.router()).await
    }

    /// What holds now (blocks on the database's answer; call it off the async threads).
    fn now(&self) -> InstanceNow {
        let hosted = self.host.watch_hosted().borrow().clone();
        let stations = self
            .host
            .stations()
            .into_iter()
            .map(|(id, h)| {
                let status = h.view().status;
                let state = match status.state {
                    LearningState::Learning => "learning",
                    LearningState::Converged => "converged",
                    LearningState::Paused => "paused",
                    LearningState::Halted => "halted",
                    LearningState::Idle => "idle",
                };
                let mut alarms_active: Vec<(String, usize)> = Vec::new();
                for a in status.alarms.iter().filter(|a| a.active) {
                    let p = wire_name(&a.priority);
                    match alarms_active.iter_mut().find(|(q, _)| *q == p) {
                        Some((_, n)) => *n += 1,
                        None => alarms_active.push((p, 1)),
                    }
                }
                StationNow {
                    station: id,
                    state: state.to_string(),
                    alarms_active,
                }
            })
            .collect();
        InstanceNow {
            database_up: self.host.database_answers(),
            zenoh_up: (self.zenoh_up)(),
            hosted: self
                .host
                .ids()
                .into_iter()
                .map(|id| {
                    let here = hosted.contains(&id);
                    (id, here)
                })
                .collect(),
            stations,
        }
    }
}

/// `GET /metrics`: the OpenMetrics text.
async fn metrics(State(e): State<Exporter>) -> impl IntoResponse {
    let text = tokio::task::spawn_blocking(move || {
        let now = e.now();
        e.host.telemetry().scrape(&now)
    })
    .await
    .unwrap_or_default();
    ([(CONTENT_TYPE, crate::telemetry::CONTENT_TYPE)], text)
}
