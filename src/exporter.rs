//! `GET /metrics` for Prometheus, on a listener of its own (`[metrics] listen`, loopback by
//! default; not behind the dashboard's login, and naming no patient): the host's meters
//! ([`crate::telemetry`]) with the gauges of what holds now, set from the stations' views,
//! the database's answer (within 2 s) and the Zenoh session at each scrape. A thin adapter
//! over the host, like the dashboard.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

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

/// How long a scrape waits for the database's answer before it reports the database down
/// (Prometheus's default scrape timeout is 10 s).
const DATABASE_PATIENCE: Duration = Duration::from_secs(2);

/// What a scrape reads.
#[derive(Clone)]
pub struct Exporter {
    host: StationHost,
    zenoh_up: SessionProbe,
    /// A database probe is running (a hung database gets one stuck probe, not one per
    /// scrape).
    probing: Arc<AtomicBool>,
}

impl Exporter {
    /// The meters of `host`, with `zenoh_up` telling whether the session is open.
    pub fn new(host: StationHost, zenoh_up: SessionProbe) -> Self {
        Self {
            host,
            zenoh_up,
            probing: Arc::default(),
        }
    }

    /// Whether the database answers a read within [`DATABASE_PATIENCE`]; `false` while an
    /// earlier probe still waits for it.
    async fn database_up(&self) -> bool {
        if self.probing.swap(true, Ordering::AcqRel) {
            return false;
        }
        let (host, probing) = (self.host.clone(), Arc::clone(&self.probing));
        let probe = tokio::task::spawn_blocking(move || {
            let up = host.database_answers();
            probing.store(false, Ordering::Release);
            up
        });
        matches!(
            tokio::time::timeout(DATABASE_PATIENCE, probe).await,
            Ok(Ok(true))
        )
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

    /// What holds now, given the database's answer. A station counts as hosted while this
    /// instance answers for it (`StationHost::station`: not while its lease may have lapsed).
    fn now(&self, database_up: bool) -> InstanceNow {
        let hosted: Vec<(String, crate::host::StationHandle)> = self
            .host
            .ids()
            .into_iter()
            .filter_map(|id| self.host.station(&id).map(|h| (id, h)))
            .collect();
        let stations = hosted
            .iter()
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
                    station: id.clone(),
                    state: state.to_string(),
                    alarms_active,
                    robot_online: status.robot_online,
                }
            })
            .collect();
        InstanceNow {
            database_up,
            zenoh_up: (self.zenoh_up)(),
            hosted: self
                .host
                .ids()
                .into_iter()
                .map(|id| {
                    let here = hosted.iter().any(|(h, _)| *h == id);
                    (id, here)
                })
                .collect(),
            stations,
        }
    }
}

/// `GET /metrics`: the OpenMetrics text.
async fn metrics(State(e): State<Exporter>) -> impl IntoResponse {
    let database_up = e.database_up().await;
    let text = e.host.telemetry().scrape(&e.now(database_up));
    ([(CONTENT_TYPE, crate::telemetry::CONTENT_TYPE)], text)
}
