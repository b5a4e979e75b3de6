//! The dashboard's HTTP API as a browser-like client: log in, then GET JSON with the cookie.

use reqwest::StatusCode;
use serde_json::Value;

/// A client that does not follow redirects (the log-in answers 303).
pub fn http() -> reqwest::Client {
    reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap()
}

/// A logged-in browser-like client: its cookie and CSRF token.
pub struct Login {
    /// `name=value` of the session cookie.
    pub cookie: String,
    /// The login's CSRF token (header `x-csrf-token`).
    pub csrf: String,
    /// The whole `set-cookie` header of the log-in.
    pub set_cookie: String,
}

impl AsRef<str> for Login {
    /// The session cookie.
    fn as_ref(&self) -> &str {
        &self.cookie
    }
}

/// Logs in through the form; the status when refused.
pub async fn log_in(base: &str, name: &str, password: &str) -> Result<Login, StatusCode> {
    let r = http()
        .post(format!("{base}/login"))
        .form(&[("name", name), ("password", password)])
        .send()
        .await
        .unwrap();
    if r.status() != StatusCode::SEE_OTHER {
        return Err(r.status());
    }
    let set_cookie = r.headers()["set-cookie"].to_str().unwrap().to_string();
    let cookie = set_cookie.split(';').next().unwrap().to_string();
    let me = get_json(base, &cookie, "/api/me").await;
    Ok(Login {
        cookie,
        csrf: me["csrf"].as_str().unwrap().to_string(),
        set_cookie,
    })
}

/// `GET base + path` with the session cookie (a [`Login`] or the cookie itself); asserts 200
/// and returns the JSON.
pub async fn get_json(base: &str, cookie: &(impl AsRef<str> + ?Sized), path: &str) -> Value {
    let r = http()
        .get(format!("{base}{path}"))
        .header("cookie", cookie.as_ref())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK, "{path}");
    r.json().await.unwrap()
}

/// `method base + path` with `body` as JSON, the login's cookie and CSRF header (when given);
/// the status and the JSON answer (`null` if none).
pub async fn send(
    method: reqwest::Method,
    base: &str,
    login: Option<&Login>,
    path: &str,
    body: &str,
) -> (StatusCode, Value) {
    let mut req = http()
        .request(method, format!("{base}{path}"))
        .header("content-type", "application/json")
        .body(body.to_string());
    if let Some(l) = login {
        req = req
            .header("cookie", &l.cookie)
            .header("x-csrf-token", &l.csrf);
    }
    let r = req.send().await.unwrap();
    let status = r.status();
    (status, r.json().await.unwrap_or(Value::Null))
}

/// `GET base + path` with the session cookie; asserts 200 and returns the page's HTML.
#[allow(dead_code)]
pub async fn get_page(base: &str, cookie: &(impl AsRef<str> + ?Sized), path: &str) -> String {
    let r = http()
        .get(format!("{base}{path}"))
        .header("cookie", cookie.as_ref())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK, "{path}");
    r.text().await.unwrap()
}
