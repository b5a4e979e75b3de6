//! The clinic's workflow over HTTP: patients and their prescriptions, their sessions and
//! progress, and starting and ending a session on a station. Writing needs a therapist or an
//! admin (and the CSRF header); every write is audited.

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::Json;
use serde::Deserialize;
use serde_json::{json, Value};

use super::api::{control_error, handle, parse};
use super::auth::{blocking, may_act, ApiError, Caller};
use super::Dashboard;
use crate::law::MOMENT_CRITERION;
use crate::protocol::CycleMetrics;
use crate::station::{
    canonical_pseudonym, change_prescription, register_patient, Prescription, SessionStart,
    WarmStart,
};
use crate::storage::{PatientRecord, PatientStore, SessionSummary};

fn prescription_of(r: &PatientRecord) -> Result<Prescription, ApiError> {
    serde_json::from_str(&r.prescription).map_err(|e| ApiError::Storage(e.to_string()))
}

/// A session's progress figures: first-cycle and last-cycle max |M| [Nm] of its loaded
/// cycles, the first loaded cycle meeting the moment criterion (max |M| < 1 Nm), its aborted
/// cycles, and its calibration (the cycles, their max |M| and the last fit or why it was
/// refused: what the patient's calibration gave, kept with the patient's sessions).
fn session_view(s: &SessionSummary) -> Value {
    let all = &s.metrics;
    let (calibrations, m): (Vec<&CycleMetrics>, Vec<&CycleMetrics>) =
        all.iter().partition(|c| c.calibration.is_some());
    json!({
        "id": s.id,
        "station": s.station,
        "started_at": s.started_at,
        "ended_at": s.ended_at,
        "active": s.active,
        "carried_from": s.carried_from,
        "prescription": s.prescription.as_deref().and_then(|t| serde_json::from_str::<Value>(t).ok()),
        "cycles": all.len(),
        "calibration_cycles": calibrations.len(),
        "calibration_max_abs_m_nm": calibrations.iter().map(|c| c.max_abs_m).fold(None, |a: Option<f64>, v| Some(a.map_or(v, |a| a.max(v)))),
        "calibration": calibrations.last().and_then(|c| c.calibration.as_ref()),
        "aborted_cycles": all.iter().filter(|c| c.samples_run.is_some()).count(),
        "first_max_abs_m_nm": m.first().map(|c| c.max_abs_m),
        "last_max_abs_m_nm": m.last().map(|c| c.max_abs_m),
        "cycle_meeting_criterion": m
            .iter()
            .find(|c| c.samples_run.is_none() && c.max_abs_m < MOMENT_CRITERION)
            .map(|c| c.cycle),
        "max_abs_m_nm": m.iter().map(|c| c.max_abs_m).collect::<Vec<_>>(),
    })
}

/// `GET /api/patients`: every patient with its prescription.
pub async fn patients(State(state): State<Dashboard>, _: Caller) -> Result<Json<Value>, ApiError> {
    let mut store = state.store.clone();
    let all = blocking(move || Ok(store.patients()?)).await?;
    let mut out = Vec::new();
    for r in &all {
        out.push(json!({ "pseudonym": r.pseudonym, "created_at": r.created_at, "prescription": prescription_of(r)? }));
    }
    Ok(Json(json!(out)))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewPatient {
    pseudonym: String,
    #[serde(default)]
    prescription: Prescription,
}

/// `POST /api/patients` (therapist or admin, CSRF header): `{"pseudonym", "prescription"?}`
/// registers a patient (the prescription's absent fields take their defaults). 422 naming
/// the field for a pseudonym that is no pseudonym, one already registered, or a prescription
/// value out of range.
pub async fn add_patient(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    headers: HeaderMap,
    body: Bytes,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    may_act(&login, &headers)?;
    let p: NewPatient = parse(&body)?;
    let mut store = state.store.clone();
    let (pseudonym, rx) = (p.pseudonym.clone(), p.prescription.clone());
    let rule = state.pseudonym.clone();
    blocking(move || {
        register_patient(&mut store, &pseudonym, &rx, &login.user, &rule).map_err(control_error)
    })
    .await?;
    Ok((
        StatusCode::CREATED,
        Json(
            json!({ "pseudonym": canonical_pseudonym(&p.pseudonym), "prescription": p.prescription }),
        ),
    ))
}

/// `GET /api/patients/{pseudonym}`: the prescription, the sessions and their progress.
pub async fn patient(
    State(state): State<Dashboard>,
    _: Caller,
    Path(pseudonym): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let pseudonym = canonical_pseudonym(&pseudonym);
    let mut store = state.store.clone();
    let (record, sessions) = blocking(move || {
        let Some(r) = store.patient(&pseudonym)? else {
            return Err(ApiError::NotFound(format!("no patient {pseudonym:?}")));
        };
        let s = store.patient_sessions(&pseudonym)?;
        Ok((r, s))
    })
    .await?;
    Ok(Json(json!({
        "pseudonym": record.pseudonym,
        "created_at": record.created_at,
        "prescription": prescription_of(&record)?,
        "sessions": sessions.iter().map(session_view).collect::<Vec<_>>(),
    })))
}

/// `PUT /api/patients/{pseudonym}/prescription` (therapist or admin, CSRF header): a whole
/// prescription (absent fields take their defaults). It applies from the patient's next
/// session on; 422 naming the field when a value is out of range.
pub async fn put_prescription(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    Path(pseudonym): Path<String>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    may_act(&login, &headers)?;
    let rx: Prescription = parse(&body)?;
    let mut store = state.store.clone();
    let rx2 = rx.clone();
    let found = blocking(move || {
        change_prescription(&mut store, &pseudonym, &rx2, &login.user).map_err(control_error)
    })
    .await?;
    if !found {
        return Err(ApiError::NotFound("no such patient".into()));
    }
    Ok(Json(json!({ "prescription": rx })))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StartRequest {
    patient: String,
    /// Start with a calibration cycle; absent: exactly when the patient has no learned
    /// session.
    #[serde(default)]
    calibrate: Option<bool>,
}

/// `POST /api/stations/{id}/session` (therapist or admin, CSRF header): `{"patient",
/// "calibrate"?}` starts a session of that registered patient on this idle station, with the
/// patient's prescription and a warm start from what the patient's last session learned
/// (`station::carry_over`), or, for a patient without one (or with `"calibrate": true`), a
/// calibration cycle first (`docs/conventions.md` section 4; `"calibrate": false` skips it).
/// 422 `patient` for an unknown patient, `station` when the station is in a session.
pub async fn start_session(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    Path(id): Path<String>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let h = handle(&state, &id)?;
    may_act(&login, &headers)?;
    let req: StartRequest = parse(&body)?;
    let mut store = state.store.clone();
    let patient = canonical_pseudonym(&req.patient);
    let (record, carryover) = blocking(move || {
        let Some(r) = store.patient(&patient)? else {
            return Err(ApiError::Refused {
                field: "patient".into(),
                message: format!("no patient {patient:?} is registered"),
            });
        };
        let c = store.carryover(&patient, crate::station::KEEP_HISTORY)?;
        Ok((r, c))
    })
    .await?;
    let mut start = SessionStart::new(&req.patient, prescription_of(&record)?, carryover);
    if let Some(calibrate) = req.calibrate {
        start.calibrate = calibrate;
    }
    let warm = h
        .start_session(start, &login.user)
        .await
        .map_err(control_error)?;
    let warm_start = match warm {
        WarmStart::Nominal => json!({ "from": null }),
        WarmStart::Calibration => json!({ "from": null, "calibration": true }),
        WarmStart::Carried { from, mapped } => json!({ "from": from, "mapped": mapped }),
    };
    Ok(Json(
        json!({ "warm_start": warm_start, "status": h.view().status }),
    ))
}

/// `POST /api/stations/{id}/session/end` (therapist or admin, CSRF header): ends the active
/// session; the station is idle. `{"changed": false}` when it was idle already.
pub async fn end_session(
    State(state): State<Dashboard>,
    Caller(login): Caller,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    let h = handle(&state, &id)?;
    may_act(&login, &headers)?;
    let changed = h.end_session(&login.user).await.map_err(control_error)?;
    Ok(Json(
        json!({ "changed": changed, "status": h.view().status }),
    ))
}
