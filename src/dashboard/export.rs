//! Downloads: a session's cycles as CSV and JSON, a station's audit trail as CSV.

use std::fmt::Write;

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde_json::{json, Value};

use super::api::{audit_of, handle};
use super::auth::{blocking, ApiError, Caller};
use super::Dashboard;
use crate::host::{ExportError, SessionExport};
use crate::station::canonical_pseudonym;
use crate::storage::{AcceptedCycle, PatientStore, SessionSummary};

fn download(body: String, mime: &'static str, name: String) -> Response {
    (
        [
            (header::CONTENT_TYPE, mime.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}\""),
            ),
        ],
        body,
    )
        .into_response()
}

async fn session(state: &Dashboard, id: &str) -> Result<SessionExport, ApiError> {
    handle(state, id)?.export().await.map_err(|e| match e {
        ExportError::Store(e) => ApiError::Storage(e.to_string()),
        ExportError::NoSession => ApiError::NotFound(e.to_string()),
        ExportError::Stopped => ApiError::Internal(e.to_string()),
    })
}

/// CSV text: one row per sample, the cycle's figures repeated on each of its rows.
pub fn session_csv_text(station: &str, s: &SessionExport, ts: f64) -> String {
    let mut out = String::from(
        "station,session,patient,cycle,sample,t_s,alpha_deg,y_m,m_nm,theta_deg,learned,flag,rmse_m_nm,rmse_theta_deg,max_abs_m_nm,status,lambda\n",
    );
    let (station, patient) = (csv_text(station), csv_text(&s.patient));
    for c in &s.cycles {
        let m = &c.metrics;
        let flag = csv_text(c.flag.as_deref().unwrap_or(""));
        let lambda = m.lambda.map(|l| l.to_string()).unwrap_or_default();
        for k in 0..c.msg.alpha.len() {
            let _ = writeln!(
                out,
                "{station},{},{patient},{},{k},{:.3},{},{},{},{},{},{flag},{},{},{},{},{lambda}",
                s.session,
                c.msg.cycle,
                k as f64 * ts,
                c.msg.alpha[k],
                c.msg.y.get(k).copied().unwrap_or(f64::NAN),
                c.msg.m.get(k).copied().unwrap_or(f64::NAN),
                c.msg.theta.get(k).copied().unwrap_or(f64::NAN),
                c.learned,
                m.rmse_m,
                m.rmse_theta,
                m.max_abs_m,
                m.status,
            );
        }
    }
    out
}

/// `GET /api/stations/{id}/export.csv`.
pub async fn session_csv(
    State(state): State<Dashboard>,
    _: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let s = session(&state, &id).await?;
    let ts = handle(&state, &id)?.view().snapshot.ts;
    let name = format!("{id}-session-{}.csv", s.session);
    Ok(download(session_csv_text(&id, &s, ts), "text/csv", name))
}

/// One accepted cycle as exported (JSON).
fn cycle_json(c: &AcceptedCycle) -> Value {
    json!({
        "cycle": c.msg.cycle, "aborted": c.msg.aborted, "learned": c.learned, "flag": c.flag,
        "alpha": c.msg.alpha, "y": c.msg.y, "m": c.msg.m, "theta": c.msg.theta,
        "metrics": c.metrics,
    })
}

/// `GET /api/stations/{id}/export.json`.
pub async fn session_json(
    State(state): State<Dashboard>,
    _: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let s = session(&state, &id).await?;
    let cycles: Vec<_> = s.cycles.iter().map(cycle_json).collect();
    let body = json!({
        "station": id, "session": s.session, "patient": s.patient,
        "units": {"alpha": "deg", "y": "m", "m": "Nm", "theta": "deg"},
        "cycles": cycles,
    });
    let name = format!("{id}-session-{}.json", s.session);
    Ok(download(body.to_string(), "application/json", name))
}

/// Every session of patient `pseudonym` with all its cycles, and the sample time of each.
async fn patient_sessions(
    state: &Dashboard,
    pseudonym: String,
) -> Result<Vec<(SessionSummary, SessionExport, f64)>, ApiError> {
    let pseudonym = canonical_pseudonym(&pseudonym);
    let mut store = state.store.clone();
    let p = pseudonym.clone();
    let sessions = blocking(move || {
        if store.patient(&p)?.is_none() {
            return Err(ApiError::NotFound(format!("no patient {p:?}")));
        }
        let mut out = Vec::new();
        for s in store.patient_sessions(&p)? {
            let cycles = store.cycles_of(s.id)?;
            out.push((s, cycles));
        }
        Ok(out)
    })
    .await?;
    Ok(sessions
        .into_iter()
        .map(|(s, cycles)| {
            let ts = state
                .stations
                .station(&s.station)
                .map_or(0.1, |h| h.view().snapshot.ts);
            let export = SessionExport {
                session: s.id,
                patient: pseudonym.clone(),
                cycles,
            };
            (s, export, ts)
        })
        .collect())
}

/// `GET /api/patients/{pseudonym}/export.csv`: every sample of every session of the patient,
/// one row per sample (the columns of the session export, units in the header).
pub async fn patient_csv(
    State(state): State<Dashboard>,
    _: Caller,
    Path(pseudonym): Path<String>,
) -> Result<Response, ApiError> {
    let empty = SessionExport {
        session: 0,
        patient: pseudonym.clone(),
        cycles: Vec::new(),
    };
    let mut out = session_csv_text("", &empty, 0.1);
    for (s, export, ts) in &patient_sessions(&state, pseudonym.clone()).await? {
        // the header once
        for line in session_csv_text(&s.station, export, *ts).lines().skip(1) {
            out.push_str(line);
            out.push('\n');
        }
    }
    Ok(download(out, "text/csv", format!("{pseudonym}.csv")))
}

/// `GET /api/patients/{pseudonym}/export.json`: the patient's sessions with their cycles,
/// units named.
pub async fn patient_json(
    State(state): State<Dashboard>,
    _: Caller,
    Path(pseudonym): Path<String>,
) -> Result<Response, ApiError> {
    let sessions: Vec<Value> = patient_sessions(&state, pseudonym.clone())
        .await?
        .iter()
        .map(|(s, export, ts)| {
            json!({
                "session": s.id, "station": s.station, "started_at": s.started_at,
                "ended_at": s.ended_at, "carried_from": s.carried_from, "ts_s": ts,
                "prescription": s.prescription.as_deref().and_then(|t| serde_json::from_str::<Value>(t).ok()),
                "cycles": export.cycles.iter().map(cycle_json).collect::<Vec<_>>(),
            })
        })
        .collect();
    let body = json!({
        "patient": pseudonym,
        "units": {"alpha": "deg", "y": "m", "m": "Nm", "theta": "deg", "t": "s"},
        "sessions": sessions,
    });
    Ok(download(
        body.to_string(),
        "application/json",
        format!("{pseudonym}.json"),
    ))
}

/// A CSV text cell: quoted (RFC 4180), and neutralised where a spreadsheet would run it as a
/// formula (OWASP, "CSV injection"): a cell starting with `= + - @`, a tab or a carriage
/// return gets a leading apostrophe. Numbers are written as numbers, never through here.
fn csv_text(s: &str) -> String {
    let guard = if s.starts_with(['=', '+', '-', '@', '\t', '\r']) {
        "'"
    } else {
        ""
    };
    format!("\"{guard}{}\"", s.replace('"', "\"\""))
}

/// `GET /api/stations/{id}/audit.csv`.
pub async fn station_audit_csv(
    State(state): State<Dashboard>,
    _: Caller,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    handle(&state, &id)?;
    let mut out = String::from("at_unix_s,user,station,action,old,new\n");
    for a in audit_of(&state, Some(id.clone())).await? {
        let _ = writeln!(
            out,
            "{:.3},{},{},{},{},{}",
            a.at,
            csv_text(&a.user),
            csv_text(&a.station),
            csv_text(&a.action.as_str()),
            csv_text(&a.old),
            csv_text(&a.new)
        );
    }
    Ok(download(out, "text/csv", format!("{id}-audit.csv")))
}
