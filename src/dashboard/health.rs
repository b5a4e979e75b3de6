//! `/healthz` and `/readyz`, for a load balancer in front of the dashboards or a supervisor:
//! not behind the login, and saying nothing about patients.
//!
//! - `/healthz`: the process runs and answers HTTP (200 `{"status": "ok"}`).
//! - `/readyz`: the instance can serve stations: its database answers a read, its Zenoh
//!   session is open, and it hosts at least one station (200, or 503 with the same body
//!   naming what is missing). An HA standby that holds no lease is alive but not ready.

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use super::Dashboard;

/// Whether the Zenoh session is open (given by the composition root, which holds it).
pub type ZenohProbe = std::sync::Arc<dyn Fn() -> bool + Send + Sync>;

/// What `/readyz` reports.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Readiness {
    /// All of the below.
    pub ready: bool,
    /// The database answered a read.
    pub database: bool,
    /// The Zenoh session is open (`null`: this dashboard has no session to watch).
    pub zenoh: Option<bool>,
    /// Stations this instance hosts now.
    pub stations_hosted: usize,
}

impl Readiness {
    /// Ready when the database answers, the session (if any) is open and a station is
    /// hosted.
    pub fn decide(database: bool, zenoh: Option<bool>, stations_hosted: usize) -> Self {
        Self {
            ready: database && zenoh.unwrap_or(true) && stations_hosted > 0,
            database,
            zenoh,
            stations_hosted,
        }
    }
}

/// `GET /healthz`.
pub async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({ "status": "ok" }))
}

/// `GET /readyz`.
pub async fn readyz(State(d): State<Dashboard>) -> Response {
    let host = d.stations.clone();
    let database = tokio::task::spawn_blocking(move || host.database_answers())
        .await
        .unwrap_or(false);
    let zenoh = d.zenoh_up.as_ref().map(|up| up());
    let hosted = d.stations.watch_hosted().borrow().len();
    let readiness = Readiness::decide(database, zenoh, hosted);
    let status = if readiness.ready {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (status, Json(readiness)).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_needs_the_database_the_session_and_a_station() {
        assert!(Readiness::decide(true, Some(true), 3).ready);
        assert!(Readiness::decide(true, None, 1).ready);
        assert!(!Readiness::decide(false, Some(true), 3).ready);
        assert!(!Readiness::decide(true, Some(false), 3).ready);
        assert!(
            !Readiness::decide(true, Some(true), 0).ready,
            "a standby is not ready"
        );
    }
}
