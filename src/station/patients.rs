//! The rules of registering a patient and changing a prescription, over any
//! [`PatientStore`]: the dashboard and `rehab-ilc patient` both go through them.

use super::control::{refused, ControlError};
use super::{canonical_pseudonym, Prescription, PseudonymRule};
use crate::storage::{AuditAction, AuditEntry, PatientRecord, PatientStore};

fn checked(rx: &Prescription) -> Result<String, ControlError> {
    rx.check()
        .map_err(|(f, m)| refused(&format!("prescription.{f}"), m))?;
    serde_json::to_string(rx).map_err(|e| ControlError::Internal(e.to_string()))
}

/// Registers `pseudonym` (in its canonical form, [`canonical_pseudonym`]) with `rx` on behalf
/// of `by` (audited as `prescription`). Refused
/// (`pseudonym`) for a name that is no pseudonym or one registered already, and
/// (`prescription.<field>`) for a value out of range; nothing changes then.
pub fn register_patient(
    store: &mut dyn PatientStore,
    pseudonym: &str,
    rx: &Prescription,
    by: &str,
    rule: &PseudonymRule,
) -> Result<(), ControlError> {
    // the rule matches any case; a refusal names what was typed
    rule.check(pseudonym).map_err(|m| refused("pseudonym", m))?;
    let pseudonym = &canonical_pseudonym(pseudonym);
    let text = checked(rx)?;
    if store.patient(pseudonym)?.is_some() {
        return Err(refused(
            "pseudonym",
            format!("patient {pseudonym} is registered already"),
        ));
    }
    let audit = AuditEntry::new(
        by,
        "",
        AuditAction::Prescription,
        String::new(),
        format!("patient {pseudonym} registered, prescription {text}"),
    );
    let record = PatientRecord {
        pseudonym: pseudonym.into(),
        created_at: 0.0,
        prescription: text,
    };
    Ok(store.put_patient(&record, &audit)?)
}

/// The prescription that trains what `spec` runs: the paper's range of motion, the station's
/// cycle duration, law and moment alarm, the default sets and rest.
pub fn prescription_of(spec: &super::StationSpec) -> Prescription {
    Prescription {
        duration_s: (spec.samples.saturating_sub(1)) as f64 * spec.ts,
        moment_alarm: spec.moment_alarm,
        law: spec.law.kind,
        ..Prescription::default()
    }
}

/// Registers the patient a station's configuration names (`[[station]] patient`), with the
/// prescription of its station ([`prescription_of`]), on behalf of `by`, unless it is
/// registered already; `Ok(true)` if it was registered now.
pub fn register_configured(
    store: &mut dyn PatientStore,
    spec: &super::StationSpec,
    by: &str,
) -> Result<bool, ControlError> {
    let Some(pseudonym) = spec.patient.as_deref().map(canonical_pseudonym) else {
        return Ok(false);
    };
    let pseudonym = pseudonym.as_str();
    if store.patient(pseudonym)?.is_some() {
        return Ok(false);
    }
    // the configuration file's patient was checked with it (the base form: it may predate
    // the clinic's pattern)
    let any = PseudonymRule::new(".*", "the base form").map_err(|m| refused("pseudonym", m))?;
    register_patient(store, pseudonym, &prescription_of(spec), by, &any)?;
    Ok(true)
}

/// Replaces the prescription of `pseudonym` with `rx` on behalf of `by` (audited); it
/// applies from the patient's next session. `Ok(false)` when no such patient is registered.
pub fn change_prescription(
    store: &mut dyn PatientStore,
    pseudonym: &str,
    rx: &Prescription,
    by: &str,
) -> Result<bool, ControlError> {
    let pseudonym = &canonical_pseudonym(pseudonym);
    let text = checked(rx)?;
    let Some(old) = store.patient(pseudonym)? else {
        return Ok(false);
    };
    let audit = AuditEntry::new(
        by,
        "",
        AuditAction::Prescription,
        format!("patient {pseudonym}: {}", old.prescription),
        format!("patient {pseudonym}: {text}"),
    );
    let record = PatientRecord {
        prescription: text,
        ..old
    };
    store.put_patient(&record, &audit)?;
    Ok(true)
}
