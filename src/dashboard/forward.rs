//! Stations another instance owns (several instances on one database, `deploy/ha.md`): a
//! request for one of them is forwarded to its owner's dashboard, which authenticates the
//! caller from the shared database (the same session cookie and CSRF token are valid on
//! every instance) and applies and audits the request itself, once. The lists and streams of
//! the overview merge every owner's stations.
//!
//! A forwarded request carries [`FORWARDED`] (the sending instance's name) and a signature
//! with the instances' shared key (`instance_key.rs`); [`authenticated`] refuses a claim to be
//! forwarded without a valid one. An instance never forwards such a request again (an owner that has just given the station away answers `503 unavailable`), so a
//! request crosses at most one hop. A control whose owner fails mid-request is answered
//! `503 unavailable` and not resent: it may or may not have been applied, and the station's
//! audit trail tells.

use std::collections::BTreeMap;
use std::pin::Pin;
use std::time::Duration;

use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, HeaderName};
use axum::middleware::Next;
use axum::response::sse::Event;
use axum::response::{IntoResponse, Response};
use futures_util::{Stream, StreamExt};
use serde_json::Value;
use tokio::sync::watch;

use super::auth::{ApiError, CSRF_HEADER};
use super::instance_key::{InstanceKey, SignedParts, SIGNATURE};
use super::{Dashboard, MAX_BODY_BYTES};
use crate::host::ownership::Directory;

/// Header marking a request one instance forwarded to another.
pub const FORWARDED: &str = "x-rehab-ilc-forwarded";

/// How long a forwarded request (other than an event stream) may take.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(20);

/// The request headers a forwarded request keeps: who is calling, and what is sent.
const KEPT: [HeaderName; 3] = [header::COOKIE, header::CONTENT_TYPE, header::ACCEPT];

/// The other instances' stations and an HTTP client to reach their dashboards.
#[derive(Clone)]
pub(super) struct Peers {
    directory: watch::Receiver<Directory>,
    client: reqwest::Client,
    key: InstanceKey,
    instance: String,
}

impl Peers {
    pub(super) fn new(
        directory: watch::Receiver<Directory>,
        key: InstanceKey,
        instance: &str,
    ) -> Option<Self> {
        let client = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(2))
            .redirect(reqwest::redirect::Policy::none())
            .build()
            .map_err(|e| tracing::error!(error = %e, "no HTTP client: other instances' stations are not shown"))
            .ok()?;
        Some(Self {
            directory,
            client,
            key,
            instance: instance.to_string(),
        })
    }

    fn owner(&self, station: &str) -> Option<String> {
        self.directory
            .borrow()
            .owners
            .get(station)
            .cloned()
            .flatten()
    }

    /// `method base + path` with `body`, the caller's headers that are kept, and this
    /// instance's signature over them.
    fn request(
        &self,
        method: reqwest::Method,
        base: &str,
        path: &str,
        headers: &HeaderMap,
        body: axum::body::Bytes,
    ) -> reqwest::RequestBuilder {
        let text = |name: &str| header_text(headers, name);
        let signature = self.key.sign(
            &SignedParts {
                method: method.as_str(),
                path,
                body: &body,
                cookie: text(header::COOKIE.as_str()),
                csrf: text(CSRF_HEADER),
            },
            unix_now(),
        );
        let mut r = self
            .client
            .request(method, format!("{base}{path}"))
            .header(FORWARDED, &self.instance)
            .header(SIGNATURE, signature);
        for name in KEPT.iter().chain([&HeaderName::from_static(CSRF_HEADER)]) {
            if let Some(v) = headers.get(name) {
                r = r.header(name, v);
            }
        }
        r.body(body)
    }

    /// `GET base + path` on behalf of the caller of `headers`, signed.
    fn get(&self, base: &str, path: &str, headers: &HeaderMap) -> reqwest::RequestBuilder {
        self.request(
            reqwest::Method::GET,
            base,
            path,
            headers,
            Default::default(),
        )
    }
}

/// The text of header `name` (empty if absent or not text).
fn header_text<'a>(headers: &'a HeaderMap, name: &str) -> &'a str {
    headers
        .get(name)
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// Middleware, outermost: a request that claims to be forwarded by another instance
/// ([`FORWARDED`]) is served only with a valid signature of the instances' key (fresh, its
/// nonce unused, over this very request and caller); anything else is refused (403) and
/// logged. Requests that claim nothing pass unchanged.
pub(super) async fn authenticated(
    State(state): State<Dashboard>,
    axum::extract::ConnectInfo(peer): axum::extract::ConnectInfo<std::net::SocketAddr>,
    req: Request,
    next: Next,
) -> Response {
    let Some(claimed) = req.headers().get(FORWARDED).cloned() else {
        return next.run(req).await;
    };
    let (parts, body) = req.into_parts();
    let Ok(body) = axum::body::to_bytes(body, MAX_BODY_BYTES).await else {
        return ApiError::Malformed("request body too large".into()).into_response();
    };
    let text = |name: &str| header_text(&parts.headers, name);
    let path = parts.uri.path_and_query().map_or("/", |p| p.as_str());
    let checked = match (&state.instance_key, parts.headers.get(SIGNATURE)) {
        (None, _) => {
            Err("this instance has no instance key: it accepts no forwarded request".into())
        }
        (Some(_), None) => Err("no signature".to_string()),
        (Some(key), Some(signature)) => key.check(
            signature.to_str().unwrap_or_default(),
            &SignedParts {
                method: parts.method.as_str(),
                path,
                body: &body,
                cookie: text(header::COOKIE.as_str()),
                csrf: text(CSRF_HEADER),
            },
            unix_now(),
            &state.nonces,
        ),
    };
    if let Err(why) = checked {
        tracing::warn!(
            client = %peer,
            claimed = %String::from_utf8_lossy(claimed.as_bytes()),
            path,
            %why,
            "a request claiming to be forwarded by another instance was refused"
        );
        return ApiError::Forbidden(format!("not a forwarded request of an instance: {why}"))
            .into_response();
    }
    next.run(Request::from_parts(parts, Body::from(body))).await
}

/// The station a path names: `/api/stations/{id}` and everything under it.
fn station_of(path: &str) -> Option<&str> {
    let rest = path.strip_prefix("/api/stations/")?;
    let id = rest.split('/').next()?;
    (!id.is_empty()).then_some(id)
}

fn unavailable(id: &str) -> Response {
    ApiError::Unavailable(format!(
        "station {id} is moving between service instances; try again in a moment"
    ))
    .into_response()
}

/// Middleware: a request for a station another instance owns goes to that instance.
pub(super) async fn to_owner(State(state): State<Dashboard>, req: Request, next: Next) -> Response {
    let Some(peers) = &state.peers else {
        return next.run(req).await;
    };
    let Some(id) = station_of(req.uri().path()).map(str::to_string) else {
        return next.run(req).await;
    };
    if state.stations.station(&id).is_some() || !state.stations.is_configured(&id) {
        return next.run(req).await;
    }
    if req.headers().contains_key(FORWARDED) {
        return unavailable(&id);
    }
    let Some(owner) = peers.owner(&id) else {
        return unavailable(&id);
    };
    let (parts, body) = req.into_parts();
    let Ok(body) = axum::body::to_bytes(body, MAX_BODY_BYTES).await else {
        return ApiError::Malformed("request body too large".into()).into_response();
    };
    let path = parts.uri.path_and_query().map_or("/", |p| p.as_str());
    let mut request = peers.request(parts.method.clone(), &owner, path, &parts.headers, body);
    if !path.contains("/events") {
        request = request.timeout(REQUEST_TIMEOUT);
    }
    match request.send().await {
        Ok(answer) => {
            let mut response = Response::builder().status(answer.status());
            for name in [header::CONTENT_TYPE, header::CONTENT_DISPOSITION] {
                if let Some(v) = answer.headers().get(&name) {
                    response = response.header(name, v);
                }
            }
            response
                .body(Body::from_stream(answer.bytes_stream()))
                .unwrap_or_else(|e| ApiError::Internal(e.to_string()).into_response())
        }
        Err(e) => {
            tracing::warn!(station = %id, owner = %owner, error = %e, "forwarded request failed");
            ApiError::Unavailable(format!(
                "the instance hosting station {id} did not answer ({e}); a change may or may \
                 not have been applied: see the station's audit trail before trying again"
            ))
            .into_response()
        }
    }
}

/// Whether this request should include the other instances' stations (not when it was
/// itself forwarded: each instance then answers for its own).
pub(super) fn merging<'a>(state: &'a Dashboard, headers: &HeaderMap) -> Option<&'a Peers> {
    state
        .peers
        .as_ref()
        .filter(|_| !headers.contains_key(FORWARDED))
}

/// The JSON arrays the other owners answer for `path` (each for its own stations),
/// concatenated. An owner that does not answer is left out (and logged).
pub(super) async fn remote_lists(peers: &Peers, headers: &HeaderMap, path: &str) -> Vec<Value> {
    let dashboards = peers.directory.borrow().dashboards();
    let mut all = Vec::new();
    for base in dashboards {
        let answer = peers
            .get(&base, path, headers)
            .timeout(REQUEST_TIMEOUT)
            .send()
            .await
            .and_then(reqwest::Response::error_for_status);
        match answer {
            Ok(a) => match a.json::<Vec<Value>>().await {
                Ok(items) => all.extend(items),
                Err(e) => tracing::warn!(instance = %base, error = %e, "station list unreadable"),
            },
            Err(e) => tracing::warn!(instance = %base, error = %e, "station list not fetched"),
        }
    }
    all
}

/// A merged list in station order: `local` first wins over a remote entry of the same
/// station (`key` names an entry's station).
pub(super) fn merged(
    local: Vec<Value>,
    remote: Vec<Value>,
    key: fn(&Value) -> Option<&str>,
) -> Vec<Value> {
    let mut by_station = BTreeMap::new();
    for v in remote.into_iter().chain(local) {
        if let Some(k) = key(&v) {
            by_station.insert(k.to_string(), v);
        }
    }
    by_station.into_values().collect()
}

/// A boxed stream of server-sent events.
pub(super) type Events = Pin<Box<dyn Stream<Item = Event> + Send>>;

/// The other owners' event streams for `path` (each for its own stations), re-emitted.
pub(super) async fn remote_events(peers: &Peers, headers: &HeaderMap, path: &str) -> Vec<Events> {
    let dashboards = peers.directory.borrow().dashboards();
    let mut streams: Vec<Events> = Vec::new();
    for base in dashboards {
        let answer = peers
            .get(&base, path, headers)
            .send()
            .await
            .and_then(reqwest::Response::error_for_status);
        match answer {
            Ok(a) => streams.push(Box::pin(parse_events(a.bytes_stream()))),
            Err(e) => tracing::warn!(instance = %base, error = %e, "event stream not opened"),
        }
    }
    streams
}

/// The events of a `text/event-stream` body (`event:` and `data:` fields; comments and
/// keep-alives dropped).
fn parse_events<S>(body: S) -> impl Stream<Item = Event> + Send
where
    S: Stream<Item = reqwest::Result<axum::body::Bytes>> + Send + 'static,
{
    let mut pending = String::new();
    body.take_while(|r| std::future::ready(r.is_ok()))
        .filter_map(|r| std::future::ready(r.ok()))
        .flat_map(move |chunk| {
            pending.push_str(&String::from_utf8_lossy(&chunk));
            let mut out = Vec::new();
            while let Some(end) = pending.find("\n\n") {
                let block: String = pending.drain(..end + 2).collect();
                let (mut name, mut data) = (None, Vec::new());
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("event:") {
                        name = Some(v.trim_start().to_string());
                    } else if let Some(v) = line.strip_prefix("data:") {
                        data.push(v.strip_prefix(' ').unwrap_or(v).to_string());
                    }
                }
                if let (Some(name), false) = (name, data.is_empty()) {
                    out.push(Event::default().event(name).data(data.join("\n")));
                }
            }
            futures_util::stream::iter(out)
        })
}

/// Resolves when the stations hosted here or the other owners change: an overview stream
/// then ends, and the browser reconnects to one over the new owners.
pub(super) async fn layout_changed(state: &Dashboard) {
    let mut hosted = state.stations.watch_hosted();
    let directory = state.peers.as_ref().map(|p| p.directory.clone());
    hosted.mark_unchanged();
    let owners = async move {
        match directory {
            Some(mut d) => {
                d.mark_unchanged();
                let _ = d.changed().await;
            }
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = hosted.changed() => {}
        () = owners => {}
    }
}
