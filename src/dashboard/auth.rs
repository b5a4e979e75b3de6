//! Who is calling: the session cookie (HttpOnly, SameSite=Strict) read back as a login, the
//! CSRF header on every state-changing request, role checks, and `ApiError`, the typed JSON
//! refusal of every API handler. Logging in and out is in `login.rs`.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::json;

use super::Dashboard;
use crate::accounts::{self, Login};
use crate::storage::StoreError;

/// Name of the session cookie.
pub const COOKIE: &str = "rehab_session";
/// Header that must carry the login's CSRF token on every state-changing request.
pub const CSRF_HEADER: &str = "x-csrf-token";

/// A refused API request, answered as `{"error": code, "message": ..., "field": ...}`.
#[derive(Debug)]
pub enum ApiError {
    /// No valid login (401).
    Unauthenticated,
    /// Logged in, but the role may not do this (403).
    Forbidden(String),
    /// The CSRF token is missing or wrong (403).
    Csrf,
    /// No such station or account (404).
    NotFound(String),
    /// The body is not valid JSON of the expected shape (400).
    Malformed(String),
    /// A value is not admissible; nothing changed (422).
    Refused {
        /// Offending field.
        field: String,
        /// Why.
        message: String,
    },
    /// Storage failed; nothing changed (500).
    Storage(String),
    /// An internal fault (a station's task stopped); nothing changed (500).
    Internal(String),
    /// The station is hosted by another service instance that cannot be reached now, or it
    /// is moving between instances (503); try again in a moment.
    Unavailable(String),
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        ApiError::Storage(e.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, code, message, field) = match self {
            ApiError::Unauthenticated => (
                StatusCode::UNAUTHORIZED,
                "unauthenticated",
                "log in first".to_string(),
                None,
            ),
            ApiError::Forbidden(m) => (StatusCode::FORBIDDEN, "forbidden", m, None),
            ApiError::Csrf => (
                StatusCode::FORBIDDEN,
                "csrf",
                format!("missing or wrong {CSRF_HEADER} header"),
                None,
            ),
            ApiError::NotFound(m) => (StatusCode::NOT_FOUND, "not_found", m, None),
            ApiError::Malformed(m) => (StatusCode::BAD_REQUEST, "malformed", m, None),
            ApiError::Refused { field, message } => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "refused",
                message,
                Some(field),
            ),
            ApiError::Storage(m) => (StatusCode::INTERNAL_SERVER_ERROR, "storage", m, None),
            ApiError::Internal(m) => (StatusCode::INTERNAL_SERVER_ERROR, "internal", m, None),
            ApiError::Unavailable(m) => (StatusCode::SERVICE_UNAVAILABLE, "unavailable", m, None),
        };
        let mut body = json!({ "error": code, "message": message });
        if let Some(f) = field {
            body["field"] = json!(f);
        }
        (status, Json(body)).into_response()
    }
}

/// Runs blocking store work (SQLite, Argon2) off the async threads.
pub async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
}

pub(super) fn cookie_token(headers: &HeaderMap) -> Option<String> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v.to_string())
}

/// The login of a request's cookie, if any.
pub async fn login_of(state: &Dashboard, headers: &HeaderMap) -> Result<Option<Login>, ApiError> {
    let Some(token) = cookie_token(headers) else {
        return Ok(None);
    };
    let mut store = state.store.clone();
    blocking(move || Ok(accounts::login_of(&mut store, &token)?)).await
}

/// A logged-in caller of the API (401 otherwise).
pub struct Caller(pub Login);

impl FromRequestParts<Dashboard> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &Dashboard) -> Result<Self, ApiError> {
        login_of(state, &parts.headers)
            .await?
            .map(Caller)
            .ok_or(ApiError::Unauthenticated)
    }
}

pub(super) fn csrf_ok(login: &Login, headers: &HeaderMap) -> bool {
    let Some(sent) = headers.get(CSRF_HEADER).and_then(|v| v.to_str().ok()) else {
        return false;
    };
    // compare without an early exit
    sent.len() == login.csrf.len()
        && sent
            .bytes()
            .zip(login.csrf.bytes())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
}

/// A therapist or admin with the right CSRF token: who may change a station.
pub fn may_act(login: &Login, headers: &HeaderMap) -> Result<(), ApiError> {
    if !login.role.can_act() {
        return Err(ApiError::Forbidden(format!(
            "{} is a {}; only therapists and admins may change a station",
            login.user,
            login.role.as_str()
        )));
    }
    if !csrf_ok(login, headers) {
        return Err(ApiError::Csrf);
    }
    Ok(())
}

/// An admin with the right CSRF token: who may manage accounts.
pub fn may_admin(login: &Login, headers: &HeaderMap) -> Result<(), ApiError> {
    if login.role != accounts::Role::Admin {
        return Err(ApiError::Forbidden("only admins manage accounts".into()));
    }
    if !csrf_ok(login, headers) {
        return Err(ApiError::Csrf);
    }
    Ok(())
}
