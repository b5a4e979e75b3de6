//! `rehab-ilc serve`: the station service over Zenoh. A thin adapter: queries are parsed,
//! routed to the station's task ([`actor`]) and answered; all rules live in [`crate::station`].
//!
//! Key expressions (see `proto/README.md`): `<prefix>/<station>/trajectory` and
//! `<prefix>/<station>/cycle` (queryables), `<prefix>/<station>/status` (queryable and
//! published on every change), liveliness `<prefix>/<station>/robot` (robots) and
//! `<prefix>/service/<instance>` (this service).

mod actor;
mod config;

pub use actor::{SessionExport, StationHandle, View};
pub use config::{ServeConfig, ZenohSettings};

use std::collections::HashMap;
use std::sync::Arc;

use thiserror::Error;
use tokio::task::JoinHandle;
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use crate::protocol::{CycleMsg, ErrorCode, ErrorMsg, MAX_CYCLE_BYTES};
use crate::station::{Station, StationConfig};
use crate::storage::{SharedStore, SqliteStore};

/// Why the service cannot start.
#[derive(Debug, Error)]
pub enum ServiceError {
    /// Invalid configuration.
    #[error("configuration: {0}")]
    Config(String),
    /// A station could not be opened.
    #[error(transparent)]
    Station(#[from] crate::station::StationError),
    /// Storage failed.
    #[error(transparent)]
    Store(#[from] crate::storage::StoreError),
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zerr(e: impl std::fmt::Display) -> ServiceError {
    ServiceError::Zenoh(e.to_string())
}

/// File name of the database inside `data_dir`.
pub const DATABASE: &str = "rehab-ilc.sqlite";

type Stations = Arc<HashMap<String, StationHandle>>;

/// A running service.
pub struct Service {
    session: zenoh::Session,
    stations: Stations,
    store: SharedStore<SqliteStore>,
    tasks: Vec<JoinHandle<()>>,
}

impl Service {
    /// Opens every station (resuming stored sessions), then declares the queryables, the
    /// liveliness token and subscriber, and starts publishing status.
    pub async fn start(config: &ServeConfig) -> Result<Self, ServiceError> {
        let device = config.device_limits().map_err(ServiceError::Config)?;
        let db = config.data_dir.join(DATABASE);
        let store = SharedStore::new(SqliteStore::open(&db)?);
        let mut stations = HashMap::new();
        for spec in &config.stations {
            let id = spec.id.to_string();
            if stations.contains_key(&id) {
                return Err(ServiceError::Config(format!(
                    "station {id} is configured twice"
                )));
            }
            let station_config = StationConfig::new(spec.clone(), &device)
                .map_err(|e| ServiceError::Config(e.to_string()))?;
            let mut station_store = store.clone();
            let station = Station::open(station_config, &device, &mut station_store)?;
            stations.insert(id, StationHandle::spawn(station, station_store));
        }
        let stations: Stations = Arc::new(stations);
        let zcfg = config.zenoh.to_zenoh().map_err(ServiceError::Config)?;
        let session = zenoh::open(zcfg).await.map_err(zerr)?;
        let prefix = config.prefix.clone();
        let mut tasks = Vec::new();

        for (suffix, kind) in [
            ("trajectory", Kind::Trajectory),
            ("cycle", Kind::Cycle),
            ("status", Kind::Status),
        ] {
            let queryable = session
                .declare_queryable(format!("{prefix}/*/{suffix}"))
                .await
                .map_err(zerr)?;
            let stations = stations.clone();
            let prefix = prefix.clone();
            tasks.push(tokio::spawn(async move {
                while let Ok(query) = queryable.recv_async().await {
                    let stations = stations.clone();
                    let prefix = prefix.clone();
                    tokio::spawn(async move { answer(query, kind, &prefix, &stations).await });
                }
            }));
        }

        for (id, handle) in stations.iter() {
            let mut rx = handle.watch();
            let session = session.clone();
            let key = format!("{prefix}/{id}/status");
            tasks.push(tokio::spawn(async move {
                while rx.changed().await.is_ok() {
                    let status = rx.borrow_and_update().status.clone();
                    if let Ok(json) = serde_json::to_string(&status) {
                        let _ = session.put(&key, json).await;
                    }
                }
            }));
        }

        let robots = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/*/robot"))
            .history(true)
            .await
            .map_err(zerr)?;
        {
            let stations = stations.clone();
            let prefix = prefix.clone();
            tasks.push(tokio::spawn(async move {
                while let Ok(sample) = robots.recv_async().await {
                    if let Some(id) = station_of(sample.key_expr().as_str(), &prefix) {
                        if let Some(h) = stations.get(id) {
                            h.robot_online(sample.kind() == SampleKind::Put).await;
                        }
                    }
                }
            }));
        }
        let token = session
            .liveliness()
            .declare_token(format!("{prefix}/service/{}", config.instance))
            .await
            .map_err(zerr)?;
        tasks.push(tokio::spawn(async move {
            // keep the token alive as long as the service runs
            let _token = token;
            std::future::pending::<()>().await;
        }));
        Ok(Self {
            session,
            stations,
            store,
            tasks,
        })
    }

    /// A hosted station.
    pub fn station(&self, id: &str) -> Option<&StationHandle> {
        self.stations.get(id)
    }

    /// The therapists' dashboard over these stations and this database.
    pub fn dashboard(
        &self,
        settings: &crate::dashboard::DashboardSettings,
    ) -> crate::dashboard::Dashboard {
        crate::dashboard::Dashboard::new(self.stations.clone(), self.store.clone(), settings)
    }

    /// Ids of the hosted stations.
    pub fn station_ids(&self) -> Vec<String> {
        let mut ids: Vec<String> = self.stations.keys().cloned().collect();
        ids.sort();
        ids
    }

    /// Stops the tasks and closes the Zenoh session.
    pub async fn close(self) {
        for t in &self.tasks {
            t.abort();
        }
        let _ = self.session.close().await;
    }
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Trajectory,
    Cycle,
    Status,
}

/// `<prefix>/<station>/...` -> `<station>`.
fn station_of<'a>(key: &'a str, prefix: &str) -> Option<&'a str> {
    key.strip_prefix(prefix)?
        .strip_prefix('/')?
        .split('/')
        .next()
}

async fn answer(query: Query, kind: Kind, prefix: &str, stations: &Stations) {
    let key = query.key_expr().clone();
    let id = station_of(key.as_str(), prefix)
        .unwrap_or_default()
        .to_string();
    let result: Result<String, ErrorMsg> = match stations.get(&id) {
        None => Err(ErrorMsg {
            code: ErrorCode::UnknownStation,
            message: format!("no station {id:?} is hosted here"),
            expected_cycle: None,
        }),
        Some(h) => match kind {
            Kind::Trajectory => json(&h.view().trajectory),
            Kind::Status => json(&h.view().status),
            Kind::Cycle => {
                let size = query.payload().map_or(0, |p| p.len());
                let bytes = if size > MAX_CYCLE_BYTES {
                    Vec::new()
                } else {
                    query
                        .payload()
                        .map(|p| p.to_bytes().into_owned())
                        .unwrap_or_default()
                };
                match serde_json::from_slice::<CycleMsg>(&bytes) {
                    _ if size > MAX_CYCLE_BYTES => Err(ErrorMsg {
                        code: ErrorCode::TooLarge,
                        message: format!(
                            "{size} bytes exceed the limit of {MAX_CYCLE_BYTES}; nothing was parsed"
                        ),
                        expected_cycle: Some(h.view().trajectory.cycle),
                    }),
                    Err(e) => Err(ErrorMsg {
                        code: ErrorCode::Malformed,
                        message: format!("not a cycle message: {e}"),
                        expected_cycle: Some(h.view().trajectory.cycle),
                    }),
                    Ok(msg) => match h.submit(msg).await {
                        Ok(t) => json(&t),
                        Err(e) => Err(e),
                    },
                }
            }
        },
    };
    let _ = match result {
        Ok(payload) => query.reply(key, payload).await,
        Err(e) => {
            query
                .reply_err(serde_json::to_string(&e).unwrap_or_default())
                .await
        }
    };
}

fn json<T: serde::Serialize>(v: &T) -> Result<String, ErrorMsg> {
    serde_json::to_string(v).map_err(|e| ErrorMsg {
        code: ErrorCode::Storage,
        message: e.to_string(),
        expected_cycle: None,
    })
}
