//! The JSON API and the live event streams.

use std::convert::Infallible;
use std::time::Duration;

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::Json;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use tokio_stream::wrappers::WatchStream;
use tokio_stream::{Stream, StreamExt, StreamMap};

use super::auth::{blocking, may_act, may_admin, ApiError, Caller};
use super::{forward, Dashboard};
use crate::accounts::{self, AccountError, Role};
use crate::host::{StationHandle, View};
use crate::protocol::decode_strict;
use crate::station::{Control, ControlError};
use crate::storage::{AccountStore, AuditEntry, Store};

pub(super) fn handle(state: &Dashboard, id: &str) -> Result<StationHandle, ApiError> {
    state
        .stations
        .station(id)
        .ok_or_else(|| ApiError::NotFound(format!("no station {id:?} is hosted here")))
}

/// Decodes a JSON request body strictly ([`decode_strict`]: one value, no trailing data, no
/// unknown fields); a refusal is `400 malformed` naming the offending path or field.
pub(super) fn parse<T: DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    decode_strict(body).map_err(|e| ApiError::Malformed(e.to_string()))
}

/// A station's refusal or fault as the API's error: `refused` (422) naming the field,
/// `storage` or `internal` (500).
pub(super) fn control_error(e: ControlError) -> ApiError {
    match e {
        ControlError::Refused { field, message } => ApiError::Refused { field, message },
        ControlError::Store(e) => ApiError::Storage(e.to_string()),
        ControlError::Internal(e) => ApiError::Internal(e),
    }
}

/// `GET /api/me`: who is logged in, the role, and the CSRF token for the page's requests.
pub async fn me(Caller(login): Caller) -> Json<Value> {
    Json(json!({ "user": login.user, "role": login.role, "csrf": login.csrf }))
}

/// `GET /api/stations`: every station's status (of every instance sharing the database).
pub async fn stations(
    State(state): State<Dashboard>,
    _: Caller,
    headers: HeaderMap,
) -> Json<Value> {
    let local = state
        .station_ids()
        .iter()
        .filter_map(|id| state.stations.station(id))
        .map(|h| json!(h.view().status))
        .collect();
    Json(json!(
        everywhere(&state, &headers, "/api/stations", local, |v| v["station"]
            .as_str())
        .await
    ))
}

/// `local` and, unless the request was forwarded, the lists the other owners answer for
/// `path`, in station order.
async fn everywhere(
    state: &Dashboard,
    headers: &HeaderMap,
    path: &str,
    local: Vec<Value>,
    key: fn(&Value) -> Option<&str>,
) -> Vec<Value> {
    let remote = match forward::merging(state, headers) {
        Some(peers) => forward::remote_lists(peers, headers, path).await,
        None => Vec::new(),
    };
    forward::merged(local, remote, key)
}

/// The hosted stations' events `local` and, unless the request was forwarded, the other
/// owners' events of `path`; the stream ends when the owners change (the browser
/// reconnects and gets every station's current state first).
async fn events_everywhere(
    state: &Dashboard,
    headers: &HeaderMap,
    path: &str,
    local: forward::Events,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let mut all = StreamMap::new();
    all.insert(String::new(), local);
    if let Some(peers) = forward::merging(state, headers) {
        for (i, remote) in forward::remote_events(peers, headers, path)
            .await
            .into_iter()
            .enumerate()
        {
            all.insert(format!("{i}"), remote);
        }
    }
    let state = state.clone();
    let end = async move { forward::layout_changed(&state).await };
    sse(futures_util::StreamExt::take_until(
        all.map(|(_, e)| e),
        end,
    ))
}

fn detail(view: &View) -> Value {
    json!({ "status": view.status, "trajectory": view.trajectory, "snapshot": *view.snapshot })
}

/// `GET /api/stations/{id}`: status, next trajectory, limits, reference, latest cycles and
/// figures.
pub async fn station(
    State(state): State<Dashboard>,
    _: Caller,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    Ok(Json(detail(&handle(&state, &id)?.view())))
}

fn sse<S>(stream: S) -> Sse<impl Stream<Item = Result<Event, Infallible>>>
where
    S: Stream<Item = Event> + Send + 'static,
{
    Sse::new(stream.map(Ok)).keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
}

/// `GET /api/events`: server-sent `status` events, one per station change (every station's
/// current status first).
pub async fn overview_events(
    State(state): State<Dashboard>,
    _: Caller,
    headers: HeaderMap,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let map = per_station(&state, |h| WatchStream::new(h.watch()));
    let local = Box::pin(map.filter_map(|(_, view)| {
        Event::default()
            .event("status")
            .json_data(&view.status)
            .ok()
    }));
    events_everywhere(&state, &headers, "/api/events", local).await
}

/// Every hosted station's stream `of(handle)`, merged and keyed by station id.
fn per_station<S: Stream + Unpin>(
    state: &Dashboard,
    of: impl Fn(&StationHandle) -> S,
) -> StreamMap<String, S> {
    let mut map = StreamMap::new();
    for id in state.station_ids() {
        if let Some(h) = state.stations.station(&id) {
            let s = of(&h);
            map.insert(id, s);
        }
    }
    map
}

/// A station's card on the overview: its status, the M trace of the running cycle as its
/// robot publishes it (`live`, when it belongs to the pending cycle) and of the last finished
/// cycle, with the sample time, the samples per cycle and the moment alarm.
fn card(h: &StationHandle) -> Value {
    let view = h.view();
    let last = view.snapshot.recent.last();
    let live = h.live_trace();
    let running = (live.cycle == view.trajectory.cycle && !view.trajectory.halt && !live.m.is_empty())
        .then(|| json!({ "cycle": live.cycle, "m": live.m.iter().map(|v| v.is_finite().then_some(*v)).collect::<Vec<_>>() }));
    json!({
        "status": view.status,
        "ts": view.snapshot.ts,
        "samples": view.trajectory.alpha.len(),
        "moment_alarm": view.snapshot.moment_alarm,
        "live": running,
        "m": last.map(|c| c.m.clone()),
        "m_cycle": last.map(|c| c.cycle),
        "m_aborted": last.is_some_and(|c| c.aborted),
    })
}

fn card_station(card: &Value) -> Option<&str> {
    card["status"]["station"].as_str()
}

/// `GET /api/overview`: every station's card (see [`overview_events`]).
pub async fn overview(
    State(state): State<Dashboard>,
    _: Caller,
    headers: HeaderMap,
) -> Json<Value> {
    let local = state
        .station_ids()
        .iter()
        .filter_map(|id| state.stations.station(id))
        .map(|h| card(&h))
        .collect();
    Json(json!(
        everywhere(&state, &headers, "/api/overview", local, card_station).await
    ))
}

/// `GET /api/overview/events`: server-sent `card` events (status and the last cycle's M
/// trace), one per station change, every station's current card first.
pub async fn overview_cards(
    State(state): State<Dashboard>,
    _: Caller,
    headers: HeaderMap,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let map = per_station(&state, |h| {
        // a change of the station or of its live trace
        let changes = WatchStream::new(h.watch())
            .map(|_| ())
            .merge(WatchStream::new(h.watch_live()).map(|_| ()));
        let h = h.clone();
        let cards: std::pin::Pin<Box<dyn Stream<Item = Value> + Send>> =
            Box::pin(changes.map(move |()| card(&h)));
        cards
    });
    let local =
        Box::pin(map.filter_map(|(_, card)| Event::default().event("card").json_data(card).ok()));
    events_everywhere(&state, &headers, "/api/overview/events", local).await
}

/// `GET /api/stations/{id}/events`: server-sent `station` events with the whole detail of
/// [`station`], on every change (the current one first).
pub async fn station_events(
    State(state): State<Dashboard>,
    _: Caller,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let rx = handle(&state, &id)?.watch();
    Ok(sse(WatchStream::new(rx).filter_map(|view| {
        Event::default()
            .event("station")
            .json_data(detail(&view))
            .ok()
    })))
}

/// `POST /api/stations/{id}/control` (therapist or admin, CSRF header): a [`Control`] as
/// JSON, e.g. `{"action": "limits", "alpha": [-1, 1]}`. Answers `{"changed": bool, "status"}`;
/// 422 with the offending field when refused (nothing changed).
pub async fn control(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let h = handle(&state, &id)?;
    may_act(&login, &headers)?;
    let command: Control = parse(&body)?;
    if matches!(command, Control::Robot { .. }) && login.role != Role::Admin {
        return Err(ApiError::Forbidden(
            "only admins name the robot a station serves".into(),
        ));
    }
    let changed = h
        .control(command, &login.user)
        .await
        .map_err(control_error)?;
    let view = h.view();
    Ok(Json(
        json!({ "changed": changed, "status": view.status, "snapshot": *view.snapshot }),
    ))
}

pub(super) async fn audit_of(
    state: &Dashboard,
    station: Option<String>,
) -> Result<Vec<AuditEntry>, ApiError> {
    let mut store = state.store.clone();
    blocking(move || Ok(store.audit_trail(station.as_deref())?)).await
}

/// `GET /api/stations/{id}/audit`: the station's audit trail, oldest first.
pub async fn station_audit(
    State(state): State<Dashboard>,
    _: Caller,
    Path(id): Path<String>,
) -> Result<Json<Vec<AuditEntry>>, ApiError> {
    handle(&state, &id)?;
    Ok(Json(audit_of(&state, Some(id)).await?))
}

/// `GET /api/audit` (admin): the whole audit trail, accounts included.
pub async fn all_audit(
    State(state): State<Dashboard>,
    Caller(login): Caller,
) -> Result<Json<Vec<AuditEntry>>, ApiError> {
    if login.role != Role::Admin {
        return Err(ApiError::Forbidden(
            "only admins read the whole trail".into(),
        ));
    }
    Ok(Json(audit_of(&state, None).await?))
}

/// The state of the hash chains (`chain`: one; `None`: all), verified now.
async fn chains_of(
    state: &Dashboard,
    chain: Option<String>,
) -> Result<Vec<crate::storage::chain::ChainReport>, ApiError> {
    let mut store = state.store.clone();
    blocking(move || {
        let (rows, heads) = store.chain_rows(chain.as_deref())?;
        Ok(crate::storage::chain::verify(rows, &heads))
    })
    .await
}

/// `GET /api/stations/{id}/chain`: the station's tamper-evident record (its audit entries and
/// cycles, `storage::chain`) verified now: entries, head, and the first entry found altered,
/// deleted or inserted (`broken`, `null` when intact).
pub async fn station_chain(
    State(state): State<Dashboard>,
    _: Caller,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    handle(&state, &id)?;
    let report = chains_of(&state, Some(id.clone())).await?.pop();
    Ok(Json(json!(report.unwrap_or(
        crate::storage::chain::ChainReport {
            chain: id,
            entries: 0,
            head_seq: 0,
            head: String::new(),
            broken: None,
        }
    ))))
}

/// `GET /api/chains` (admin): every chain (each station's, and `""`: accounts and patients)
/// verified now.
pub async fn all_chains(
    State(state): State<Dashboard>,
    Caller(login): Caller,
) -> Result<Json<Value>, ApiError> {
    if login.role != Role::Admin {
        return Err(ApiError::Forbidden(
            "only admins read the whole record".into(),
        ));
    }
    Ok(Json(json!(chains_of(&state, None).await?)))
}

#[derive(Serialize)]
struct UserView {
    name: String,
    role: Role,
}

/// `GET /api/users` (admin): accounts and roles (never hashes).
pub async fn users(
    State(state): State<Dashboard>,
    Caller(login): Caller,
) -> Result<Json<Value>, ApiError> {
    if login.role != Role::Admin {
        return Err(ApiError::Forbidden("only admins manage accounts".into()));
    }
    let mut store = state.store.clone();
    let users = blocking(move || Ok(store.users()?)).await?;
    let users: Vec<UserView> = users
        .into_iter()
        .map(|u| UserView {
            name: u.name,
            role: u.role,
        })
        .collect();
    Ok(Json(json!(users)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewUser {
    name: String,
    role: Role,
    password: String,
}

fn account_error(e: AccountError) -> ApiError {
    match e {
        AccountError::BadName(_) => ApiError::Refused {
            field: "name".into(),
            message: e.to_string(),
        },
        AccountError::WeakPassword | AccountError::LongPassword => ApiError::Refused {
            field: "password".into(),
            message: e.to_string(),
        },
        AccountError::LastAdmin(_) => ApiError::Refused {
            field: "role".into(),
            message: e.to_string(),
        },
        other => ApiError::Storage(other.to_string()),
    }
}

/// `POST /api/users` (admin, CSRF header): `{"name", "role", "password"}` creates or
/// replaces an account; a password outside [`accounts::MIN_PASSWORD`] to
/// [`accounts::MAX_PASSWORD`] characters is refused (422, field `password`).
pub async fn add_user(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    headers: HeaderMap,
    body: Bytes,
) -> Result<StatusCode, ApiError> {
    may_admin(&login, &headers)?;
    let u: NewUser = parse(&body)?;
    let mut store = state.store.clone();
    blocking(move || {
        accounts::add_user(&mut store, &u.name, u.role, &u.password, &login.user)
            .map_err(account_error)
    })
    .await?;
    Ok(StatusCode::CREATED)
}

/// `DELETE /api/users/{name}` (admin, CSRF header). Admins cannot delete themselves.
pub async fn delete_user(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    Path(name): Path<String>,
    headers: HeaderMap,
) -> Result<StatusCode, ApiError> {
    may_admin(&login, &headers)?;
    if name == login.user {
        return Err(ApiError::Refused {
            field: "name".into(),
            message: "an admin cannot delete their own account".into(),
        });
    }
    let mut store = state.store.clone();
    let found = blocking(move || {
        accounts::delete_user(&mut store, &name, &login.user).map_err(account_error)
    })
    .await?;
    if found {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::NotFound("no such account".into()))
    }
}
