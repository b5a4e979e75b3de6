//! HTML pages: server-rendered skeletons that the embedded script (`assets/app.js`, written
//! here, no third-party code) fills from the API and keeps live with server-sent events.

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap};
use axum::response::{Html, IntoResponse, Redirect, Response};

use super::auth::login_of;
use super::Dashboard;
use crate::accounts::Role;
use crate::law::LawName;

const APP_JS: &str = include_str!("assets/app.js");
const STYLE_CSS: &str = include_str!("assets/style.css");

/// `GET /assets/app.js`.
pub async fn app_js() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        APP_JS,
    )
}

/// `GET /assets/style.css`.
pub async fn style_css() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/css; charset=utf-8")],
        STYLE_CSS,
    )
}

/// Escapes text for HTML.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

fn page(title: &str, body_attrs: &str, user: Option<(&str, Role)>, main: &str) -> Html<String> {
    let who = match user {
        Some((name, role)) => format!(
            r#"<nav><a href="/">Stations</a><a href="/patients" id="nav-patients">Patients</a><a href="/glossary" id="nav-glossary">Glossary</a>{admin}<span class="who">{name} ({role})</span><button id="logout" type="button">Log out</button></nav>"#,
            admin = if role == Role::Admin {
                r#"<a href="/admin">Accounts</a>"#
            } else {
                ""
            },
            name = escape(name),
            role = role.as_str(),
        ),
        None => String::new(),
    };
    Html(format!(
        r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title} · rehab-ilc</title><link rel="stylesheet" href="/assets/style.css"></head>
<body {body_attrs}><header><h1>rehab-ilc</h1>{who}</header>
<main>{main}</main><script src="/assets/app.js"></script></body></html>"#,
        title = escape(title),
    ))
}

/// The login page, with an optional message.
pub fn login_html(message: Option<&str>) -> Html<String> {
    let msg = message
        .map(|m| format!(r#"<p class="error" id="login-error">{}</p>"#, escape(m)))
        .unwrap_or_default();
    page(
        "Log in",
        r#"data-page="login""#,
        None,
        &format!(
            r#"<form class="login" method="post" action="/login">
<h2>Log in</h2>{msg}
<label>User name <input name="name" id="name" autocomplete="username" required></label>
<label>Password <input name="password" id="password" type="password" autocomplete="current-password" required></label>
<button type="submit" id="login">Log in</button></form>"#
        ),
    )
}

/// `GET /login`.
pub async fn login_page() -> Html<String> {
    login_html(None)
}

/// `GET /`: every station at a glance.
pub async fn overview(State(state): State<Dashboard>, headers: HeaderMap) -> Response {
    let Ok(Some(login)) = login_of(&state, &headers).await else {
        return Redirect::to("/login").into_response();
    };
    page(
        "Stations",
        r#"data-page="overview""#,
        Some((&login.user, login.role)),
        r#"<h2>Stations</h2>
<div id="cards" class="cards"></div>
<p class="hint">Updates live. The stations that need you come first: halted with a present alarm, then unacknowledged alarms, a prescription complete, running, free. A card takes the colour of its present alarm (red high, yellow medium, cyan low); an alarm that is over but not yet acknowledged is muted and marked "past"; a halted station is red like a high alarm. The trace is the knee moment M of the running cycle as the robot sends it (over the last finished cycle, faded), the band the 1 Nm criterion. Halt holds that station's robot still from its next movement on: the repetition it is running ends first (for an immediate stop, the robot's own protective stop).</p>"#,
    )
    .into_response()
}

/// `GET /stations/{id}`: live plots, diagnostics, controls, audit trail, export.
pub async fn station_page(
    State(state): State<Dashboard>,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Response {
    let Ok(Some(login)) = login_of(&state, &headers).await else {
        return Redirect::to("/login").into_response();
    };
    if !state.stations.is_configured(&id) {
        return (axum::http::StatusCode::NOT_FOUND, "no such station").into_response();
    }
    let id = escape(&id);
    let controls = if login.role.can_act() {
        let options = law_options();
        // admins name the robot the station serves (proto/README.md, "One robot per station")
        let robot = if login.role == Role::Admin {
            r#"<form id="robot-form"><label>Robot this station serves (its id; empty: the first to announce itself) <input id="expected-robot" type="text" maxlength="64" placeholder="any robot"></label><button type="submit" id="btn-robot">Set robot</button></form>
"#
        } else {
            ""
        };
        format!(
            r#"<section id="controls"><h3>Controls</h3>
<div class="buttons"><button id="btn-end-session" type="button">End session</button><button data-action="pause" id="btn-pause">Pause</button><button data-action="go_on" id="btn-go-on" title="end the rest between sets now">Go on now</button><button data-action="add_set" id="btn-add-set">Add a set</button><button data-action="reset" id="btn-reset">Reset learning</button><button data-action="release" id="btn-release" title="serve the other robot controller present (or the next to announce itself)">Release robot</button></div>
<form id="law-form"><label>Law <select id="law">{options}</select></label><button type="submit" id="btn-law">Switch law</button></form>
{robot}<form id="limits-form"><fieldset><legend>Safety limits (device hard limits in brackets)</legend>
<label>alpha min [deg] <input id="alpha-min" type="number" step="any"></label><label>alpha max [deg] <input id="alpha-max" type="number" step="any"></label>
<label>y min [m] <input id="y-min" type="number" step="any"></label><label>y max [m] <input id="y-max" type="number" step="any"></label>
<label>alpha rate [deg/sample] <input id="alpha-rate" type="number" step="any"></label><label>y rate [m/sample] <input id="y-rate" type="number" step="any"></label>
<label>moment alarm [Nm] <input id="moment-alarm" type="number" step="any"></label>
<p id="device-limits" class="hint"></p><button type="submit" id="btn-limits">Apply limits</button></fieldset></form>
<p id="control-message" role="status"></p></section>"#
        )
    } else {
        r#"<section id="controls"><p class="hint">Viewer: controls are for therapists.</p></section>"#.into()
    };
    // the halt button stays in view: at the top of the page and while scrolling
    let halt = if login.role.can_act() {
        r#"<div id="halt-bar" class="halt-bar"><button data-action="halt" id="btn-halt" class="danger">Halt</button><button data-action="resume" id="btn-resume">Resume</button><span id="bar-state" class="bar-state"></span><span class="hint">Halt holds the robot from its next movement; the running repetition ends first</span></div>"#
    } else {
        ""
    };
    // a new patient's calibration cycle (docs/conventions.md section 4): what to tell the
    // patient while it is pending, the fit once made; therapists may repeat or skip it
    let calibration_buttons = if login.role.can_act() {
        r#"<div class="buttons"><button data-action="calibrate" id="btn-calibrate" type="button" hidden>Calibrate again</button><button data-action="skip_calibration" id="btn-skip-calibration" type="button" hidden>Skip calibration</button></div>"#
    } else {
        ""
    };
    let calibration = format!(
        r#"<section id="calibration" class="calibration" hidden><h3 id="calibration-title">Calibration</h3><p id="calibration-text"></p>{calibration_buttons}</section>"#
    );
    page(
        &format!("Station {id}"),
        &format!(r#"data-page="station" data-station="{id}""#),
        Some((&login.user, login.role)),
        &format!(
            r#"<h2>Station {id} <span id="state" class="badge"></span> <span id="robot" class="badge"></span></h2>
{halt}
<p id="summary"></p><ul id="alarms" class="alarms"></ul>
{calibration}
<div class="plots"><svg id="plot-m" class="plot"></svg><svg id="plot-theta" class="plot"></svg><svg id="plot-alpha" class="plot"></svg><svg id="plot-y" class="plot"></svg></div>
<section><h3>Limits in force</h3><table id="limits" class="grid"></table></section>
<details id="details"><summary>Technical details: convergence (RMSE per cycle) and law diagnostics (lambda, step status, solve time)</summary><div class="plots"><svg id="plot-rmse-m" class="plot"></svg><svg id="plot-rmse-theta" class="plot"></svg></div><section><h3>Law diagnostics</h3><table id="diagnostics" class="grid"></table></section></details>
{controls}
<section><h3>Audit trail</h3><p id="chain-state" class="chain">Checking the record…</p><table id="audit" class="grid"><thead><tr><th>When</th><th>Who</th><th>What happened</th><th>Action (technical)</th></tr></thead><tbody></tbody></table>
<p><a href="/api/stations/{id}/audit.csv" id="audit-csv">Audit trail (CSV)</a> · <a href="/api/stations/{id}/export.csv" id="export-csv">Session cycles (CSV)</a> · <a href="/api/stations/{id}/export.json" id="export-json">Session cycles (JSON)</a></p></section>"#
        ),
    )
    .into_response()
}

/// `GET /patients`: the patient list, and (therapists) registering a patient.
pub async fn patients_page(State(state): State<Dashboard>, headers: HeaderMap) -> Response {
    let Ok(Some(login)) = login_of(&state, &headers).await else {
        return Redirect::to("/login").into_response();
    };
    // the clinic's pseudonym rule in words (`[dashboard.pseudonym]`)
    let hint = escape(state.pseudonym.hint());
    let form = if login.role.can_act() {
        format!(
            r#"<form id="patient-form"><h3>Register a patient</h3><label>Pseudonym: {hint} (never a name or a birth date) <input id="new-pseudonym" required></label><button type="submit" id="btn-add-patient">Register</button><p class="hint">The prescription starts at the paper's cycle (20-70 deg, 7 s); edit it on the patient's page.</p></form>"#
        )
    } else {
        String::new()
    };
    page(
        "Patients",
        r#"data-page="patients""#,
        Some((&login.user, login.role)),
        &format!(
            r#"<h2>Patients</h2>
<table id="patients" class="grid"><thead><tr><th>Pseudonym</th><th>Range of motion [deg flexion]</th><th>Cycle [s]</th><th>Sets x repetitions</th><th>Law</th></tr></thead><tbody></tbody></table>
{form}<p id="patient-message" role="status"></p>"#
        ),
    )
    .into_response()
}

/// `GET /patients/{pseudonym}`: prescription (editable by therapists), sessions, progress
/// across sessions, starting a session on an idle station, export.
pub async fn patient_page(
    State(state): State<Dashboard>,
    Path(pseudonym): Path<String>,
    headers: HeaderMap,
) -> Response {
    let Ok(Some(login)) = login_of(&state, &headers).await else {
        return Redirect::to("/login").into_response();
    };
    let p = escape(&pseudonym);
    let mut store = state.store.clone();
    let lookup = crate::station::canonical_pseudonym(&pseudonym);
    let registered = super::auth::blocking(move || {
        use crate::storage::PatientStore;
        Ok(store.patient(&lookup)?.is_some())
    })
    .await;
    if let Ok(false) = registered {
        return unregistered_page(&p, &login).into_response();
    }
    let disabled = if login.role.can_act() {
        ""
    } else {
        " disabled"
    };
    let (save, start) = if login.role.can_act() {
        (
            r#"<button type="submit" id="btn-rx">Save prescription</button>"#,
            r#"<form id="start-form"><h3>Start a session</h3><label>Idle station <select id="start-station"></select></label><label><input type="checkbox" id="start-calibrate"> Calibrate first: one cycle at a light push (the default for a patient without sessions)</label><button type="submit" id="btn-start">Start session</button></form>"#,
        )
    } else {
        (
            "",
            r#"<p class="hint">Viewer: prescriptions and sessions are for therapists.</p>"#,
        )
    };
    let options = law_options();
    page(
        &format!("Patient {p}"),
        &format!(r#"data-page="patient" data-patient="{p}""#),
        Some((&login.user, login.role)),
        &format!(
            r#"<h2>Patient {p}</h2>
<form id="rx-form"><fieldset{disabled}><legend>Prescription</legend>
<label>flexion from [deg] <input id="rx-least" type="number" step="any"></label><label>flexion to [deg] <input id="rx-most" type="number" step="any"></label>
<label>cycle duration [s] <input id="rx-duration" type="number" step="any"></label><label>sets <input id="rx-sets" type="number" step="1"></label>
<label>repetitions <input id="rx-reps" type="number" step="1"></label><label>rest between sets [s] <input id="rx-rest" type="number" step="any"></label>
<label>moment alarm [Nm] <input id="rx-moment" type="number" step="any"></label><label>law <select id="rx-law">{options}</select></label></fieldset>
{save}</form>
{start}<p id="patient-message" role="status"></p>
<div class="plots"><svg id="plot-progress" class="plot"></svg><svg id="plot-sessions" class="plot"></svg></div>
<section><h3>Sessions</h3><table id="sessions" class="grid"><thead><tr><th>Session</th><th>Station</th><th>Started</th><th>Ended</th><th>Cycles</th><th>Aborted</th><th>first max |M| [Nm]</th><th>last max |M| [Nm]</th><th>cycle max |M| &lt; 1 Nm</th><th>Warm start from</th><th>Calibration</th></tr></thead><tbody></tbody></table>
<p><a href="/api/patients/{p}/export.csv" id="patient-csv">All sessions (CSV)</a> · <a href="/api/patients/{p}/export.json" id="patient-json">All sessions (JSON)</a></p></section>"#
        ),
    )
    .into_response()
}

/// The page of a pseudonym that is not registered: says so, and offers to register it (with
/// the default prescription, to be adjusted on its page) to those who may.
fn unregistered_page(p: &str, login: &crate::accounts::Login) -> Html<String> {
    let register = if login.role.can_act() {
        format!(
            r#"<p><button type="button" id="btn-register" data-patient="{p}">Register {p}</button> <span class="hint">with the default prescription (flexion 20-70 deg, 7 s cycles, 3 x 10); adjust it on the patient's page afterwards.</span></p>"#
        )
    } else {
        r#"<p class="hint">A therapist or an admin can register it.</p>"#.to_string()
    };
    page(
        &format!("Patient {p}"),
        &format!(r#"data-page="unregistered" data-patient="{p}""#),
        Some((&login.user, login.role)),
        &format!(
            r#"<h2>Patient {p}</h2>
<p id="unregistered" class="error">Patient {p} is not registered: no prescription and no sessions are stored under this pseudonym. <a href="/patients">All patients</a></p>
{register}<p id="patient-message" role="status"></p>"#
        ),
    )
}

/// The law selector's options: every law of the registry, by name and label.
fn law_options() -> String {
    LawName::ALL
        .iter()
        .map(|l| {
            format!(
                r#"<option value="{}">{}</option>"#,
                escape(l.as_str()),
                escape(l.label())
            )
        })
        .collect()
}

/// `GET /admin`: accounts (admins only).
pub async fn admin_page(State(state): State<Dashboard>, headers: HeaderMap) -> Response {
    let Ok(Some(login)) = login_of(&state, &headers).await else {
        return Redirect::to("/login").into_response();
    };
    if login.role != Role::Admin {
        return (axum::http::StatusCode::FORBIDDEN, "admins only").into_response();
    }
    page(
        "Accounts",
        r#"data-page="admin""#,
        Some((&login.user, login.role)),
        r#"<h2>Accounts</h2><table id="users" class="grid"><thead><tr><th>Name</th><th>Role</th><th></th></tr></thead><tbody></tbody></table>
<form id="user-form"><h3>Add or replace an account</h3><label>Name <input id="new-name" required></label>
<label>Role <select id="new-role"><option>viewer</option><option>therapist</option><option>admin</option></select></label>
<label>Password <input id="new-password" type="password" required></label><button type="submit">Save</button></form>
<p id="user-message" role="status"></p>
<h3>Tamper-evident record</h3><table id="chains" class="grid"><thead><tr><th>Chain</th><th>Entries</th><th>State</th><th>Head</th></tr></thead><tbody></tbody></table>
<h3>Audit trail (all)</h3><table id="all-audit" class="grid"><thead><tr><th>When</th><th>Who</th><th>Station</th><th>Action</th><th>Change (field: old -> new)</th></tr></thead><tbody></tbody></table>"#,
    )
    .into_response()
}

/// `GET /glossary`: the words of the dashboard, for a therapist (states, the controls and what
/// each keeps or discards, alarms, calibration, sets).
pub async fn glossary_page(State(state): State<Dashboard>, headers: HeaderMap) -> Response {
    let Ok(Some(login)) = login_of(&state, &headers).await else {
        return Redirect::to("/login").into_response();
    };
    page(
        "Glossary",
        r#"data-page="glossary""#,
        Some((&login.user, login.role)),
        GLOSSARY,
    )
    .into_response()
}

const GLOSSARY: &str = r#"<h2>Glossary</h2>
<dl id="glossary" class="glossary">
<dt>adapting</dt><dd>The station learns from every repetition: each one adjusts the plate's tilt and position to bring the knee moment toward 0 and the knee angle along the prescribed path (technical state <code>learning</code>).</dd>
<dt>stable</dt><dd>The movement changes by less than 0.01 deg of tilt from one repetition to the next: learning has settled; it goes on adapting if the patient changes (<code>converged</code>).</dd>
<dt>paused</dt><dd>The robot repeats the last movement; nothing is learned until Resume.</dd>
<dt>halted</dt><dd>The robot holds still. Halted by a therapist (Halt) or by the system when a reading is dangerous or implausible; only a therapist's Resume goes on.</dd>
<dt>free</dt><dd>No session: the station waits for a therapist to start one from a patient's page (<code>idle</code>).</dd>
<dt>Pause, Halt, End session</dt><dd><b>Pause</b> keeps moving the same way and stops learning. <b>Halt</b> holds the robot still from its next movement on (the repetition it is running ends first; for an immediate stop use the robot's protective stop); the session and everything learned stay. <b>End session</b> closes the session: what it learned carries over to the patient's next session, on any station.</dd>
<dt>Reset learning</dt><dd>Starts a new session of the same patient from cycle 1 and the nominal model: this session's learning is no longer used (its cycles stay in the record).</dd>
<dt>Calibration</dt><dd>A new patient's first repetition, at a light push (about 300 N): the plate tilts by at most 0.5 deg while the system measures how the knee moment answers the tilt and where the plate must be for each knee angle. The first loaded repetition starts from it. Calibrate again or Skip are on the station page.</dd>
<dt>Rest, Go on now, Add a set</dt><dd>After each set the robot holds for the prescribed rest, with a countdown; <b>Go on now</b> ends the rest early. After the last set the prescription is complete: <b>Add a set</b> or <b>End session</b>.</dd>
<dt>Alarms: present, past, acknowledged</dt><dd>A <b>present</b> alarm's condition still holds (coloured red, yellow or cyan by priority). A <b>past</b> alarm's condition is over but nobody has acknowledged it yet (muted). <b>Acknowledge</b> records that you saw it; an acknowledged past alarm disappears.</dd>
<dt>Knee moment M, criterion</dt><dd>The external knee adduction moment [Nm]; the goal is to keep it within 1 Nm of 0 (the band on the plots). The moment alarm (default 40 Nm) halts the station.</dd>
<dt>Knee angle Θ</dt><dd>The plots show Θ = −flexion: 20 deg of flexion is Θ = −20 deg; the prescription's "flexion 20 → 70 deg" is the same range.</dd>
</dl>"#;
