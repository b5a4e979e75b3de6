//! The alarms a station keeps active, and the measured-data alarms that halt it.

use super::config::SafetySpec;
use crate::protocol::{AlarmCode, AlarmMsg, AlarmPriority, CycleMsg};

/// An alarm about `cycle`.
pub(super) fn alarm(
    priority: AlarmPriority,
    code: AlarmCode,
    message: String,
    cycle: u64,
) -> AlarmMsg {
    AlarmMsg {
        priority,
        code,
        message,
        cycle,
    }
}

/// The active alarms of a station: at most one per code (the latest).
#[derive(Debug, Clone, Default)]
pub(super) struct ActiveAlarms(Vec<AlarmMsg>);

impl ActiveAlarms {
    /// Raises `a`, replacing an active alarm of the same code.
    pub(super) fn raise(&mut self, a: AlarmMsg) {
        self.clear(a.code);
        self.0.push(a);
    }

    /// Ends the alarm of `code`, if active.
    pub(super) fn clear(&mut self, code: AlarmCode) {
        self.0.retain(|a| a.code != code);
    }

    /// Ends every alarm.
    pub(super) fn clear_all(&mut self) {
        self.0.clear();
    }

    /// The active alarms, highest priority first (in the order raised within a priority).
    pub(super) fn by_priority(&self) -> Vec<AlarmMsg> {
        let mut alarms = self.0.clone();
        alarms.sort_by_key(|a| a.priority);
        alarms
    }
}

/// A measurement that must stop the station: |M| above the alarm threshold `moment_alarm`
/// [Nm], Theta outside its allowed range, or a sample-to-sample jump no leg produces.
pub(super) fn measured_alarm(
    msg: &CycleMsg,
    safety: &SafetySpec,
    moment_alarm: f64,
) -> Option<(AlarmCode, String)> {
    let max_m = msg.m.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
    if max_m > moment_alarm {
        return Some((
            AlarmCode::MomentAboveThreshold,
            format!("max |M| {max_m:.2} Nm exceeds the alarm threshold {moment_alarm:.2} Nm"),
        ));
    }
    let [lo, hi] = safety.theta_range;
    if let Some((k, v)) = msg
        .theta
        .iter()
        .enumerate()
        .find(|(_, v)| **v < lo || **v > hi)
    {
        return Some((
            AlarmCode::ThetaOutOfRange,
            format!("Theta[{k}] = {v:.2} deg outside the allowed [{lo}, {hi}] deg"),
        ));
    }
    for (name, values, limit, unit) in [
        ("M", &msg.m, safety.max_jump_m, "Nm"),
        ("Theta", &msg.theta, safety.max_jump_theta, "deg"),
    ] {
        if let Some((k, w)) = values
            .windows(2)
            .enumerate()
            .find(|(_, w)| (w[1] - w[0]).abs() > limit)
        {
            return Some((
                AlarmCode::ImplausibleJump,
                format!(
                    "{name} jumps {:.2} {unit} from sample {k} to {} (at most {limit} {unit})",
                    w[1] - w[0],
                    k + 1
                ),
            ));
        }
    }
    None
}
