//! Logging in and out: the login form (rate-limited per name and per client address) sets the
//! session cookie; logout ends the login and clears it.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use axum::extract::{ConnectInfo, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Redirect, Response};
use axum::Form;
use serde::Deserialize;

use super::auth::{blocking, cookie_token, csrf_ok, ApiError, Caller, COOKIE};
use super::pages;
use super::Dashboard;
use crate::accounts::{self, AccountError, LoginLimiter, LOGIN_SECONDS, WINDOW};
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

/// Whether a login form was sent from the dashboard's own pages (login CSRF: another site's
/// page must not log a browser into an account of the attacker's choosing). A browser names
/// the page's origin in `Origin` on every form POST: it must be this dashboard's scheme-less
/// host (`Host`, or `X-Forwarded-Host` behind a trusted proxy). `null` is what a browser
/// sends when it hides the origin (a sandboxed frame, or a page whose referrer policy is
/// `no-referrer`): then only `Sec-Fetch-Site: same-origin` lets it through. Without `Origin`
/// (no browser, or a very old one) `Sec-Fetch-Site: cross-site` is refused; a request with
/// neither (a script) is let through: it has no victim's browser.
fn same_origin(headers: &HeaderMap, trust_forwarded: bool) -> Result<(), String> {
    let text = |name: &str| headers.get(name).and_then(|v| v.to_str().ok());
    let host = trust_forwarded
        .then(|| text("x-forwarded-host"))
        .flatten()
        .or_else(|| text("host"));
    match text("origin") {
        Some("null") if text("sec-fetch-site") == Some("same-origin") => Ok(()),
        Some(origin) => {
            let authority = origin
                .strip_prefix("https://")
                .or_else(|| origin.strip_prefix("http://"));
            match (authority, host) {
                (Some(a), Some(h)) if a.eq_ignore_ascii_case(h) => Ok(()),
                _ => Err(format!(
                    "the login form came from {origin:?}, not from this dashboard"
                )),
            }
        }
        None if text("sec-fetch-site") == Some("cross-site") => {
            Err("the login form came from another site".into())
        }
        None => Ok(()),
    }
}

/// `POST /login`: checks the password (rate-limited per name and per client address) and
/// sets the session cookie. A form sent from another site is refused (403) before anything
/// else ([`same_origin`]).
pub async fn login(
    State(state): State<Dashboard>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    Form(form): Form<LoginForm>,
) -> Response {
    let trusted_proxy = state.trust_forwarded_for && peer.ip().is_loopback();
    if let Err(why) = same_origin(&headers, trusted_proxy) {
        tracing::warn!(client = %peer.ip(), %why, "cross-site login refused");
        let mut r = pages::login_html(Some(&format!("Refused: {why}."))).into_response();
        *r.status_mut() = StatusCode::FORBIDDEN;
        return r;
    }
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
    // counted before anything is hashed, under the limiter's lock (see `accounts::limiter`)
    let attempt =
        match Attempting::begin(&state.limiter, [format!("user:{name}"), format!("ip:{ip}")]) {
            Ok(a) => a,
            Err(wait) => {
                tracing::warn!(user = %name, client = %ip, wait_s = wait.as_secs(), "login locked");
                let mut r = pages::login_html(Some(&locked_message(wait))).into_response();
                *r.status_mut() = StatusCode::TOO_MANY_REQUESTS;
                if let Ok(v) = HeaderValue::from_str(&wait.as_secs().max(1).to_string()) {
                    r.headers_mut().insert(header::RETRY_AFTER, v);
                }
                return r;
            }
        };
    // each check is an Argon2 hash of about 19 MiB: a bounded number run at once. The place
    // and the attempt go with the check onto the blocking pool and end there, so a client
    // that disconnects mid-check frees neither before its hash is done (and a wrong password
    // counts, and is stored, all the same)
    let Ok(permit) = state.hashing.clone().acquire_owned().await else {
        return ApiError::Internal("login checks closed".into()).into_response();
    };
    let mut store = state.store.clone();
    let (n, p) = (name.clone(), form.password);
    let result = blocking(move || {
        let _permit = permit;
        let answer = match accounts::log_in(&mut store, &n, &p) {
            Ok((token, _)) => Attempt::In(token),
            Err(AccountError::BadCredentials) => Attempt::Wrong,
            Err(e @ AccountError::LongPassword) => Attempt::Refused(e.to_string()),
            Err(e) => return Err(ApiError::Storage(e.to_string())),
        };
        if let Attempt::Wrong = answer {
            let keys = [attempt.keys[0].as_str(), attempt.keys[1].as_str()];
            // stored before the reply, so that a restart does not reset the count
            let at = accounts::now();
            if let Err(e) = store.put_login_failure(&keys, at, at - WINDOW.as_secs_f64()) {
                tracing::warn!(error = ?e, "failed login not stored");
            }
            attempt.end(true);
        }
        Ok(answer)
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
            tracing::warn!(user = %name, client = %ip, "login failed");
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

/// A login attempt the limiter admitted: counted against its keys until it ends, as a
/// failure ([`Attempting::end`] with `true`) or not (success, refusal, error, or dropped).
struct Attempting {
    limiter: Arc<Mutex<LoginLimiter>>,
    keys: [String; 2],
    ended: bool,
}

impl Attempting {
    fn begin(limiter: &Arc<Mutex<LoginLimiter>>, keys: [String; 2]) -> Result<Self, Duration> {
        let mut l = limiter.lock().unwrap_or_else(PoisonError::into_inner);
        l.begin(&[&keys[0], &keys[1]], Instant::now())?;
        Ok(Self {
            limiter: limiter.clone(),
            keys,
            ended: false,
        })
    }

    fn end(mut self, failed: bool) {
        self.finish(failed);
    }

    fn finish(&mut self, failed: bool) {
        if std::mem::replace(&mut self.ended, true) {
            return;
        }
        let mut l = self.limiter.lock().unwrap_or_else(PoisonError::into_inner);
        l.end(&[&self.keys[0], &self.keys[1]], failed, Instant::now());
    }
}

impl Drop for Attempting {
    fn drop(&mut self) {
        self.finish(false);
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
