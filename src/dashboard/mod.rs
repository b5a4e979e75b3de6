//! The therapists' dashboard: axum over the same stations the Zenoh service hosts. A thin
//! adapter: every rule lives in [`crate::station`] (controls, limits, audit) and
//! [`crate::accounts`] (logins); this module maps them to HTTP, pages and server-sent events.
//!
//! Pages: `/login`, `/` (overview), `/stations/{id}`, `/admin` (accounts). JSON API under
//! `/api` (documented in `proto/README.md`). Assets are embedded in the binary.

mod api;
mod auth;
mod export;
mod forward;
pub mod health;
pub mod instance_key;
mod login;
mod pages;
mod patients;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use axum::http::{header, HeaderValue};
use axum::routing::{delete, get, post, put};
use axum::Router;
use serde::{Deserialize, Serialize};
use tokio::net::TcpListener;

use crate::accounts::LoginLimiter;
use crate::host::ownership::Directory;
use crate::host::StationHost;
use crate::storage::{AccountStore, SharedStore};

/// Dashboard settings (`[dashboard]` in the service configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DashboardSettings {
    /// Serve the dashboard (default true).
    pub enabled: bool,
    /// Address to bind (default `127.0.0.1:8080`: loopback only; put a TLS proxy in front
    /// for other hosts, see `deploy/nginx-rehab-ilc.conf`).
    pub listen: String,
    /// Mark the session cookie `Secure` (set when served over HTTPS).
    pub secure_cookie: bool,
    /// Behind a reverse proxy on loopback: take the client address for the login rate limit
    /// from the last `X-Forwarded-For` entry (default false: the TCP peer).
    pub trust_forwarded_for: bool,
    /// Where the other service instances sharing the database reach this dashboard (they
    /// forward requests for the stations this one hosts, `deploy/ha.md`), e.g.
    /// `http://10.0.0.11:8080`. Default: `http://<listen>` when `listen` names an address
    /// and port (not `0.0.0.0` or port 0).
    pub advertise: Option<String>,
    /// The form of the pseudonyms registered from the dashboard (`[dashboard.pseudonym]`
    /// `pattern`, a regular expression, and `hint`, the same in words; default one or two
    /// capital letters, a hyphen and one to eight digits, `station::PseudonymRule`).
    pub pseudonym: crate::station::PseudonymRule,
}

impl Default for DashboardSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            listen: "127.0.0.1:8080".into(),
            secure_cookie: false,
            trust_forwarded_for: false,
            advertise: None,
            pseudonym: crate::station::PseudonymRule::default(),
        }
    }
}

impl DashboardSettings {
    /// The address announced to the other instances ([`Self::advertise`]); `None` when the
    /// dashboard is off or `listen` names no reachable address.
    pub fn advertised(&self) -> Option<String> {
        if !self.enabled {
            return None;
        }
        if let Some(a) = &self.advertise {
            return Some(a.trim_end_matches('/').to_string());
        }
        match self.listen.parse::<SocketAddr>() {
            Ok(a) if a.ip().is_unspecified() || a.port() == 0 => None,
            _ => Some(format!("http://{}", self.listen)),
        }
    }
}

/// Largest request body [bytes]: every valid request is far smaller.
pub const MAX_BODY_BYTES: usize = 64 << 10;

/// Most password checks (Argon2id, about 19 MiB and tens of milliseconds each) run at once;
/// further logins wait for a place, counted already by the limiter.
pub const MAX_HASHING: usize = 4;

/// What the handlers share.
#[derive(Clone)]
pub struct Dashboard {
    stations: StationHost,
    store: SharedStore,
    limiter: Arc<Mutex<LoginLimiter>>,
    /// Password checks (Argon2, about 19 MiB each) running at once.
    hashing: Arc<tokio::sync::Semaphore>,
    secure_cookie: bool,
    trust_forwarded_for: bool,
    peers: Option<forward::Peers>,
    /// The key of the instances sharing the database: forwarded requests are signed with it.
    instance_key: Option<instance_key::InstanceKey>,
    /// The signed requests' nonces seen (replays are refused).
    nonces: instance_key::SeenNonces,
    /// The form of new pseudonyms.
    pseudonym: Arc<crate::station::PseudonymRule>,
    /// Whether the Zenoh session is open, for `/readyz`.
    zenoh_up: Option<health::ZenohProbe>,
}

impl Dashboard {
    /// A dashboard over the hosted stations and their database. The failed-login counts are
    /// restored from the database (a restart does not reset them), off the async threads.
    pub async fn new(stations: StationHost, settings: &DashboardSettings) -> Self {
        let mut store = stations.store();
        let now = crate::accounts::now();
        let since = now - crate::accounts::WINDOW.as_secs_f64();
        let failures = tokio::task::spawn_blocking(move || {
            let failures = store.login_failures(since);
            (store, failures)
        })
        .await;
        let (store, limiter) = match failures {
            Ok((store, Ok(failures))) => (
                store,
                LoginLimiter::restored(&failures, now, std::time::Instant::now()),
            ),
            Ok((store, Err(e))) => {
                tracing::warn!(error = %e, "failed logins not restored");
                (store, LoginLimiter::default())
            }
            Err(e) => {
                tracing::warn!(error = %e, "failed logins not restored");
                (stations.store(), LoginLimiter::default())
            }
        };
        Self {
            store,
            stations,
            limiter: Arc::new(Mutex::new(limiter)),
            hashing: Arc::new(tokio::sync::Semaphore::new(MAX_HASHING)),
            secure_cookie: settings.secure_cookie,
            trust_forwarded_for: settings.trust_forwarded_for,
            peers: None,
            instance_key: None,
            nonces: instance_key::SeenNonces::default(),
            pseudonym: Arc::new(settings.pseudonym.clone()),
            zenoh_up: None,
        }
    }

    /// Lets `/readyz` see whether the Zenoh session is open.
    pub fn with_zenoh_probe(mut self, up: health::ZenohProbe) -> Self {
        self.zenoh_up = Some(up);
        self
    }

    /// Shows and controls the stations other instances own too (several instances on one
    /// database): requests for them are forwarded to their owner's dashboard, which
    /// authenticates the caller from the shared database and applies and audits them. The
    /// requests are signed with `key`, the key the instances share, and this instance (named
    /// `instance`) accepts forwarded requests signed with it only.
    pub fn with_peers(
        mut self,
        directory: tokio::sync::watch::Receiver<Directory>,
        key: instance_key::InstanceKey,
        instance: &str,
    ) -> Self {
        self.peers = forward::Peers::new(directory, key.clone(), instance);
        self.instance_key = Some(key);
        self
    }

    fn station_ids(&self) -> Vec<String> {
        self.stations.ids()
    }

    /// The routes.
    pub fn router(self) -> Router {
        Router::new()
            .route("/", get(pages::overview))
            .route("/healthz", get(health::healthz))
            .route("/readyz", get(health::readyz))
            .route("/login", get(pages::login_page).post(login::login))
            .route("/stations/{id}", get(pages::station_page))
            .route("/admin", get(pages::admin_page))
            .route("/patients", get(pages::patients_page))
            .route("/glossary", get(pages::glossary_page))
            .route("/patients/{pseudonym}", get(pages::patient_page))
            .route("/assets/app.js", get(pages::app_js))
            .route("/assets/style.css", get(pages::style_css))
            .route("/api/logout", post(login::logout))
            .route("/api/me", get(api::me))
            .route("/api/stations", get(api::stations))
            .route("/api/events", get(api::overview_events))
            .route("/api/overview", get(api::overview))
            .route("/api/overview/events", get(api::overview_cards))
            .route("/api/stations/{id}", get(api::station))
            .route("/api/stations/{id}/events", get(api::station_events))
            .route("/api/stations/{id}/control", post(api::control))
            .route("/api/stations/{id}/audit", get(api::station_audit))
            .route("/api/stations/{id}/chain", get(api::station_chain))
            .route(
                "/api/stations/{id}/audit.csv",
                get(export::station_audit_csv),
            )
            .route("/api/stations/{id}/export.json", get(export::session_json))
            .route("/api/stations/{id}/export.csv", get(export::session_csv))
            .route(
                "/api/patients",
                get(patients::patients).post(patients::add_patient),
            )
            .route("/api/patients/{pseudonym}", get(patients::patient))
            .route(
                "/api/patients/{pseudonym}/export.csv",
                get(export::patient_csv),
            )
            .route(
                "/api/patients/{pseudonym}/export.json",
                get(export::patient_json),
            )
            .route(
                "/api/patients/{pseudonym}/prescription",
                put(patients::put_prescription),
            )
            .route("/api/stations/{id}/session", post(patients::start_session))
            .route(
                "/api/stations/{id}/session/end",
                post(patients::end_session),
            )
            .route("/api/audit", get(api::all_audit))
            .route("/api/chains", get(api::all_chains))
            .route("/api/users", get(api::users).post(api::add_user))
            .route("/api/users/{name}", delete(api::delete_user))
            .layer(axum::middleware::from_fn_with_state(
                self.clone(),
                forward::to_owner,
            ))
            .layer(axum::middleware::from_fn_with_state(
                self.clone(),
                forward::authenticated,
            ))
            .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY_BYTES))
            .layer(axum::middleware::map_response(security_headers))
            .with_state(self)
    }

    /// Serves on `listener` until the task is dropped.
    pub async fn serve(self, listener: TcpListener) -> std::io::Result<()> {
        axum::serve(
            listener,
            self.router()
                .into_make_service_with_connect_info::<SocketAddr>(),
        )
        .await
    }
}

/// Headers on every response: no framing, no sniffing, scripts and styles only from here,
/// nothing cached.
async fn security_headers(mut r: axum::response::Response) -> axum::response::Response {
    let h = r.headers_mut();
    for (name, value) in [
        (
            header::CONTENT_SECURITY_POLICY,
            "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'; form-action 'self'",
        ),
        (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        (header::X_FRAME_OPTIONS, "DENY"),
        // no referrer to other sites; this dashboard's own forms keep their `Origin` (which
        // `no-referrer` would hide as `null`), checked by the login
        (header::REFERRER_POLICY, "same-origin"),
        (header::CACHE_CONTROL, "no-store"),
    ] {
        h.insert(name, HeaderValue::from_static(value));
    }
    r
}

#[cfg(test)]
mod tests {
    use super::DashboardSettings;

    fn at(listen: &str) -> DashboardSettings {
        DashboardSettings {
            listen: listen.into(),
            ..DashboardSettings::default()
        }
    }

    #[test]
    fn the_advertised_address_is_one_other_instances_can_reach() {
        assert_eq!(
            at("127.0.0.1:8080").advertised().as_deref(),
            Some("http://127.0.0.1:8080")
        );
        assert_eq!(
            at("ward-1:8080").advertised().as_deref(),
            Some("http://ward-1:8080")
        );
        // an unspecified address or an ephemeral port names nothing to reach
        assert_eq!(at("0.0.0.0:8080").advertised(), None);
        assert_eq!(at("[::]:8080").advertised(), None);
        assert_eq!(at("127.0.0.1:0").advertised(), None);
        let told = DashboardSettings {
            advertise: Some("http://10.0.0.11:8080/".into()),
            ..at("0.0.0.0:8080")
        };
        assert_eq!(told.advertised().as_deref(), Some("http://10.0.0.11:8080"));
        let off = DashboardSettings {
            enabled: false,
            ..told
        };
        assert_eq!(off.advertised(), None);
    }
}
