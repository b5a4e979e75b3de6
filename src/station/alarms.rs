//! A station's alarms and their life (IEC 60601-1-8 style), and the measured-data alarms
//! that halt it.
//!
//! An alarm is raised when its condition is detected; the condition *ends* by itself (a
//! cycle without it, the robot back) and is never ended by a person; a person
//! *acknowledges* it (attributable, audited). An alarm is shown while its condition is
//! present, and a latched one (every high alarm, and the one-off events) after that until it
//! is acknowledged: `resume` and `reset` neither end nor acknowledge anything but what their
//! own rules say. Every step is an [`AlarmEvent`] in the store's append-only log; the shown
//! alarms are the fold of that log ([`Alarms::from_log`]), so they survive a restart.
//! Changes are planned (events), stored, then applied, as everything else in the station.

use std::time::{SystemTime, UNIX_EPOCH};

use super::config::SafetySpec;
use crate::protocol::{AlarmCode, AlarmMsg, AlarmPriority, CycleMsg};
use crate::storage::{AlarmChange, AlarmEvent};

/// An alarm to raise: its condition was detected about `cycle`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct NewAlarm {
    pub(super) priority: AlarmPriority,
    pub(super) code: AlarmCode,
    pub(super) message: String,
    pub(super) cycle: u64,
}

/// An alarm about `cycle`.
pub(super) fn alarm(
    priority: AlarmPriority,
    code: AlarmCode,
    message: String,
    cycle: u64,
) -> NewAlarm {
    NewAlarm {
        priority,
        code,
        message,
        cycle,
    }
}

/// How the condition of an alarm ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Ending {
    /// A condition of one cycle's measurement or step: ends with the next committed cycle
    /// that does not raise it again, or with a new session.
    NextCycle,
    /// The robot's absence: ends when its liveliness token is back.
    RobotBack,
    /// A second robot: ends when only one robot is left for the station.
    SecondRobotGone,
    /// A one-off event (the configuration dropped the overrides, a trajectory was clamped):
    /// over once raised, so it is latched to be seen.
    AtOnce,
    /// Storing failed: ends with the next cycle stored.
    StorageBack,
}

/// How the condition of `code` ends.
pub(super) fn ending(code: AlarmCode) -> Ending {
    match code {
        AlarmCode::RobotOffline => Ending::RobotBack,
        AlarmCode::StorageFailed => Ending::StorageBack,
        AlarmCode::StationBusy => Ending::SecondRobotGone,
        AlarmCode::OverridesDropped
        | AlarmCode::TrajectoryReissued
        | AlarmCode::CalibrationUnusable => Ending::AtOnce,
        AlarmCode::InputDeviation
        | AlarmCode::MomentAboveThreshold
        | AlarmCode::ThetaOutOfRange
        | AlarmCode::ImplausibleJump
        | AlarmCode::ImplausibleMeasurement
        | AlarmCode::LawFailed
        | AlarmCode::LawPanicked
        | AlarmCode::LawDeadline
        | AlarmCode::UnsafeTrajectory
        | AlarmCode::NoSafeTrajectory
        | AlarmCode::LearningBackedOff
        | AlarmCode::RepeatedAborts => Ending::NextCycle,
    }
}

/// Whether an alarm stays shown after its condition ended until acknowledged.
pub(super) fn latched(priority: AlarmPriority, code: AlarmCode) -> bool {
    priority == AlarmPriority::High || ending(code) == Ending::AtOnce
}

/// Unix time now [s].
pub(super) fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Why an acknowledgement was refused.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum AckRefusal {
    /// No alarm with this number is shown.
    NotShown(u64),
    /// It was acknowledged already (by whom).
    Already(u64, String),
}

/// The alarms a station shows, and the number the next one gets.
#[derive(Debug, Clone)]
pub(super) struct Alarms {
    station: String,
    shown: Vec<AlarmMsg>,
    next: u64,
}

impl Alarms {
    /// The alarms of `station` as its log leaves them.
    pub(super) fn from_log(station: &str, log: &[AlarmEvent]) -> Self {
        let mut a = Self {
            station: station.to_string(),
            shown: Vec::new(),
            next: 1,
        };
        a.apply(log);
        a
    }

    fn event(&self, alarm: u64, at: f64, change: AlarmChange) -> AlarmEvent {
        AlarmEvent {
            station: self.station.clone(),
            alarm,
            at,
            change,
        }
    }

    /// The events that raise `new`: each one ends a present alarm of the same code first
    /// (a new occurrence replaces the condition; a latched one stays shown until
    /// acknowledged).
    pub(super) fn raise(&self, new: &[NewAlarm], at: f64) -> Vec<AlarmEvent> {
        let mut events = Vec::new();
        let mut ended: Vec<u64> = Vec::new();
        for (k, n) in new.iter().enumerate() {
            let replaced: Vec<u64> = self
                .shown
                .iter()
                .filter(|a| a.active && a.code == n.code && !ended.contains(&a.id))
                .map(|a| a.id)
                .collect();
            for old in replaced {
                ended.push(old);
                events.push(self.event(old, at, AlarmChange::Ended { cycle: n.cycle }));
            }
            let id = self.next + k as u64;
            events.push(self.event(
                id,
                at,
                AlarmChange::Raised {
                    priority: n.priority,
                    code: n.code,
                    message: n.message.clone(),
                    cycle: n.cycle,
                    latched: latched(n.priority, n.code),
                },
            ));
            if ending(n.code) == Ending::AtOnce {
                events.push(self.event(id, at, AlarmChange::Ended { cycle: n.cycle }));
            }
        }
        events
    }

    /// The events that end every present alarm whose condition ends by `how` (found at
    /// `cycle`), except those of the codes in `keep`.
    pub(super) fn end(
        &self,
        how: Ending,
        keep: &[AlarmCode],
        cycle: u64,
        at: f64,
    ) -> Vec<AlarmEvent> {
        self.shown
            .iter()
            .filter(|a| a.active && ending(a.code) == how && !keep.contains(&a.code))
            .map(|a| self.event(a.id, at, AlarmChange::Ended { cycle }))
            .collect()
    }

    /// The event of `by` acknowledging alarm `id`.
    pub(super) fn acknowledge(&self, id: u64, by: &str, at: f64) -> Result<AlarmEvent, AckRefusal> {
        let a = self
            .shown
            .iter()
            .find(|a| a.id == id)
            .ok_or(AckRefusal::NotShown(id))?;
        if let Some(who) = &a.acknowledged_by {
            return Err(AckRefusal::Already(id, who.clone()));
        }
        Ok(self.event(id, at, AlarmChange::Acknowledged { by: by.to_string() }))
    }

    /// Applies stored events; an alarm no longer to be shown is dropped.
    pub(super) fn apply(&mut self, events: &[AlarmEvent]) {
        for e in events {
            // past every number seen, not only raised ones: an acknowledgement may be stored
            // before the raise it answers (a raise shown while storing failed)
            self.next = self.next.max(e.alarm + 1);
            match &e.change {
                AlarmChange::Raised {
                    priority,
                    code,
                    message,
                    cycle,
                    latched,
                } => {
                    self.next = self.next.max(e.alarm + 1);
                    self.shown.push(AlarmMsg {
                        id: e.alarm,
                        priority: *priority,
                        code: *code,
                        message: message.clone(),
                        cycle: *cycle,
                        raised_at: e.at,
                        active: true,
                        latched: *latched,
                        acknowledged_by: None,
                    });
                }
                AlarmChange::Ended { .. } => {
                    if let Some(a) = self.shown.iter_mut().find(|a| a.id == e.alarm) {
                        a.active = false;
                    }
                }
                AlarmChange::Acknowledged { by } => {
                    if let Some(a) = self.shown.iter_mut().find(|a| a.id == e.alarm) {
                        a.acknowledged_by = Some(by.clone());
                    }
                }
            }
            self.shown
                .retain(|a| a.active || (a.latched && a.acknowledged_by.is_none()));
        }
    }

    /// The shown alarms, highest priority first, oldest first within a priority.
    pub(super) fn shown(&self) -> Vec<AlarmMsg> {
        let mut alarms = self.shown.clone();
        alarms.sort_by_key(|a| (a.priority, a.id));
        alarms
    }

    /// The alarm signal: the highest priority among the shown, unacknowledged alarms.
    pub(super) fn signal(&self) -> Option<AlarmPriority> {
        self.shown
            .iter()
            .filter(|a| a.acknowledged_by.is_none())
            .map(|a| a.priority)
            .min()
    }

    /// Whether an alarm of `code` is shown and nobody has acknowledged it.
    pub(super) fn unacknowledged(&self, code: AlarmCode) -> bool {
        self.shown
            .iter()
            .any(|a| a.code == code && a.acknowledged_by.is_none())
    }

    /// Whether an alarm of `code` is present.
    pub(super) fn present(&self, code: AlarmCode) -> bool {
        self.shown.iter().any(|a| a.active && a.code == code)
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const CODES: [AlarmCode; 5] = [
        AlarmCode::MomentAboveThreshold,
        AlarmCode::InputDeviation,
        AlarmCode::RobotOffline,
        AlarmCode::OverridesDropped,
        AlarmCode::LawFailed,
    ];

    /// One step a station can take: raise (code, high?), a cycle's ends, the robot's return,
    /// or an acknowledgement of the k-th shown alarm.
    #[derive(Debug, Clone)]
    enum Op {
        Raise(usize, bool),
        Cycle,
        RobotBack,
        Ack(usize),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            (0..CODES.len(), any::<bool>()).prop_map(|(c, h)| Op::Raise(c, h)),
            Just(Op::Cycle),
            Just(Op::RobotBack),
            (0..4usize).prop_map(Op::Ack),
        ]
    }

    proptest! {
        /// For any sequence of steps: a shown alarm is present, or latched and not
        /// acknowledged; every raised alarm that is neither is gone; a high alarm is never
        /// gone unacknowledged; the signal is the highest unacknowledged priority; and the
        /// fold of the whole log equals the alarms built step by step (a restart shows the
        /// same).
        #[test]
        fn the_shown_alarms_follow_the_lifecycle(ops in prop::collection::vec(op(), 1..40)) {
            let mut a = Alarms::from_log("s", &[]);
            let mut log: Vec<AlarmEvent> = Vec::new();
            let mut acked: Vec<u64> = Vec::new();
            for (cycle, o) in ops.iter().enumerate() {
                let cycle = cycle as u64;
                let events = match o {
                    Op::Raise(c, high) => {
                        let p = if *high { AlarmPriority::High } else { AlarmPriority::Medium };
                        a.raise(&[alarm(p, CODES[*c], "x".into(), cycle)], 1.0)
                    }
                    Op::Cycle => a.end(Ending::NextCycle, &[], cycle, 1.0),
                    Op::RobotBack => a.end(Ending::RobotBack, &[], cycle, 1.0),
                    Op::Ack(k) => match a.shown().get(*k) {
                        Some(x) => {
                            let e = a.acknowledge(x.id, "alice", 1.0).ok();
                            if e.is_some() {
                                acked.push(x.id);
                            }
                            e.into_iter().collect()
                        }
                        None => Vec::new(),
                    },
                };
                a.apply(&events);
                log.extend(events);
            }
            for x in a.shown() {
                prop_assert!(x.active || (x.latched && x.acknowledged_by.is_none()), "{x:?}");
                prop_assert_eq!(x.acknowledged_by.is_some(), acked.contains(&x.id));
            }
            for e in &log {
                if let AlarmChange::Raised { priority: AlarmPriority::High, .. } = e.change {
                    let gone = !a.shown().iter().any(|x| x.id == e.alarm);
                    prop_assert!(!gone || acked.contains(&e.alarm), "high alarm {} vanished", e.alarm);
                }
            }
            let signal = a.shown().iter().filter(|x| x.acknowledged_by.is_none()).map(|x| x.priority).min();
            prop_assert_eq!(a.signal(), signal);
            let restarted = Alarms::from_log("s", &log);
            prop_assert_eq!(restarted.shown(), a.shown());
            prop_assert_eq!(restarted.next, a.next);
        }
    }
}
