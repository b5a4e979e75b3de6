//! Logging in and out: the login form (rate-limited per name and per client address) sets the
//! session cookie; logout ends the login and clears it.

use std::net::SocketAddr;
use std::time::Instant;

use axum::extract::{ConnectInfo, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Redirect, Response};
use axum::Form;
use serde::Deserialize;

use super::auth::{blocking, cookie_token, csrf_ok, ApiError, Caller, COOKIE};
use super::pages;
use super::Dashboard;
use crate::accounts::{self, AccountError, LOGIN_SECONDS, WINDOW};
use crate::storage::AccountStore;

/// The login form (any other field is refused, 422).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoginForm {
    name: String,
    password: String,
}

/// How a login attempt ended.
enum Attempt {
    /// Logged in: the cookie token.
    In(String),
    /// Wrong name or password (counts against the rate limit).
    Wrong,
    /// Refused before checking (a password longer than any account's): why.
    Refused(String),
}

/// `POST /login`: checks the password (rate-limited per name and per client address) and
/// sets the session cookie.
pub async fn login(
    State(state): State<Dashboard>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    Form(form): Form<LoginForm>,
) -> Response {
    let forwarded = headers
        .get("x-forwarded-for")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.rsplit(',').next())
        .map(|v| v.trim().to_string());
    let ip = match forwarded {
        Some(f) if state.trust_forwarded_for && peer.ip().is_loopback() => f,
        _ => peer.ip().to_string(),
    };
    let name = form.name.trim().to_string();
    let keys = |name: &str| [format!("user:{name}"), format!("ip:{ip}")];
    let checked = {
        let k = keys(&name);
        match state.limiter.lock() {
            Ok(mut l) => l.check(&[&k[0], &k[1]], Instant::now()),
            Err(_) => Ok(()),
        }
    };
    if let Err(wait) = checked {
        tracing::warn!(user = %name, client = %ip, wait_s = wait.as_secs(), "login locked");
        let mut r = pages::login_html(Some(&locked_message(wait))).into_response();
        *r.status_mut() = StatusCode::TOO_MANY_REQUESTS;
        if let Ok(v) = HeaderValue::from_str(&wait.as_secs().max(1).to_string()) {
            r.headers_mut().insert(header::RETRY_AFTER, v);
        }
        return r;
    }
    let mut store = state.store.clone();
    let (n, p) = (name.clone(), form.password);
    let result = blocking(move || match accounts::log_in(&mut store, &n, &p) {
        Ok((token, _)) => Ok(Attempt::In(token)),
        Err(AccountError::BadCredentials) => Ok(Attempt::Wrong),
        Err(e @ AccountError::LongPassword) => Ok(Attempt::Refused(e.to_string())),
        Err(e) => Err(ApiError::Storage(e.to_string())),
    })
    .await;
    match result {
        Ok(Attempt::In(token)) => {
            let secure = if state.secure_cookie { "; Secure" } else { "" };
            let cookie = format!(
                "{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}{secure}",
                LOGIN_SECONDS as u64
            );
            let mut r = Redirect::to("/").into_response();
            if let Ok(v) = HeaderValue::from_str(&cookie) {
                r.headers_mut().insert(header::SET_COOKIE, v);
            }
            r
        }
        Ok(Attempt::Wrong) => {
            let k = keys(&name);
            if let Ok(mut l) = state.limiter.lock() {
                l.fail(&[&k[0], &k[1]], Instant::now());
            }
            // stored before the reply, so that a restart does not reset the count
            let mut store = state.store.clone();
            let stored = blocking(move || {
                let at = accounts::now();
                let keys = [k[0].as_str(), k[1].as_str()];
                Ok(store.put_login_failure(&keys, at, at - WINDOW.as_secs_f64())?)
            })
            .await;
            tracing::warn!(user = %name, client = %ip, "login failed");
            if let Err(e) = stored {
                tracing::warn!(error = ?e, "failed login not stored");
            }
            let mut r = pages::login_html(Some("Wrong user name or password.")).into_response();
            *r.status_mut() = StatusCode::UNAUTHORIZED;
            r
        }
        Ok(Attempt::Refused(why)) => {
            // refused before any account was looked up or anything hashed: no failed attempt
            let mut r = pages::login_html(Some(&format!("Refused: {why}."))).into_response();
            *r.status_mut() = StatusCode::UNPROCESSABLE_ENTITY;
            r
        }
        Err(e) => e.into_response(),
    }
}

/// `POST /api/logout` (CSRF header required): ends the login and clears the cookie.
pub async fn logout(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    if !csrf_ok(&login, &headers) {
        return Err(ApiError::Csrf);
    }
    if let Some(token) = cookie_token(&headers) {
        let mut store = state.store.clone();
        blocking(move || Ok(accounts::log_out(&mut store, &token)?)).await?;
    }
    let mut r = StatusCode::NO_CONTENT.into_response();
    r.headers_mut().insert(
        header::SET_COOKIE,
        HeaderValue::from_static("rehab_session=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0"),
    );
    Ok(r)
}

/// What a locked login is told: how long to wait, in whole minutes (or seconds under one).
fn locked_message(wait: std::time::Duration) -> String {
    let s = wait.as_secs().max(1);
    let how_long = if s < 60 {
        format!("{s} s")
    } else {
        format!("{} min", s.div_ceil(60))
    };
    format!("Too many failed logins; try again in {how_long}.")
}
