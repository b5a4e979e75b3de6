//! One robot per station: which robot controller a station serves.
//!
//! A robot announces itself with its liveliness token (`<prefix>/<station>/robot/<robot>`)
//! and names itself on every query (`proto/README.md`, "One robot per station"). The first
//! robot to announce itself is *bound*; while it is bound, a query of any other robot (or of
//! one that does not name itself) is refused with `station_busy`, and a second robot present
//! raises the high alarm `station_busy`. The binding moves only when the bound robot is gone
//! (to the robot present longest, if any) or when a therapist releases it. The binding is
//! stored, so that a restart (when the robots' tokens come back in any order) keeps serving
//! the same robot: a robot's id is stable across its restarts (`proto/README.md`, "Robot
//! ids"), so a ward that restarts, service and robots together, comes back by itself.
//!
//! A station may *expect* a robot (`[[station]] robot`, or an admin's override): then it is
//! bound to that robot alone, present or not, and no other robot is ever bound or served.

use super::validate::Refusal;
use crate::protocol::ErrorCode;

/// The robot a station serves, and the robots present.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct RobotBinding {
    /// The robot served (`None`: nobody has announced itself; anybody is served).
    pub(super) bound: Option<String>,
    /// The robots whose tokens are present, in the order they came.
    pub(super) present: Vec<String>,
    /// The robot the station expects, if it names one: always the one bound.
    pub(super) expected: Option<String>,
}

/// Longest robot id [characters].
pub const MAX_ROBOT_ID: usize = 64;

/// Checks a robot id: 1 to [`MAX_ROBOT_ID`] characters of `[A-Za-z0-9._@-]` (a single chunk
/// of a Zenoh key expression, no wildcard, readable in a log and a spreadsheet cell).
pub fn check_robot_id(id: &str) -> Result<(), String> {
    let ok = !id.is_empty()
        && id.len() <= MAX_ROBOT_ID
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"._@-".contains(&b))
        && !id.starts_with(['-', '@', '.']);
    if ok {
        Ok(())
    } else {
        Err(format!(
            "a robot id is 1-{MAX_ROBOT_ID} characters of [A-Za-z0-9._@-], starting with a \
             letter or digit; got {:?}",
            id.chars().take(MAX_ROBOT_ID + 1).collect::<String>()
        ))
    }
}

impl RobotBinding {
    /// A binding restored from the store (or the expected robot, if the station names one);
    /// nobody is present yet.
    pub(super) fn restored(bound: Option<String>, expected: Option<String>) -> Self {
        Self {
            bound: expected.clone().or(bound),
            present: Vec::new(),
            expected,
        }
    }

    /// The binding once the station expects `expected` (`None`: the first robot to announce
    /// itself): bound to it; with none expected, the robot bound stays bound if present,
    /// else the robot present longest is.
    pub(super) fn expecting(&self, expected: Option<String>) -> Self {
        let mut next = self.clone();
        next.bound = match &expected {
            Some(e) => Some(e.clone()),
            None if self.online() => self.bound.clone(),
            None => self.present.first().cloned(),
        };
        next.expected = expected;
        next
    }

    /// Whether the bound robot is present.
    pub(super) fn online(&self) -> bool {
        self.bound
            .as_ref()
            .is_some_and(|b| self.present.contains(b))
    }

    /// The binding after `robot`'s token appeared (`true`) or vanished (`false`).
    pub(super) fn after(&self, robot: &str, present: bool) -> Self {
        let mut next = self.clone();
        next.present.retain(|r| r != robot);
        if present {
            next.present.push(robot.to_string());
        }
        // a station that expects a robot stays bound to it, whoever comes and goes
        if next.expected.is_none() {
            if present && next.bound.is_none() {
                next.bound = Some(robot.to_string());
            } else if !present && next.bound.as_deref() == Some(robot) {
                next.bound = next.present.first().cloned();
            }
        }
        next
    }

    /// The binding after a therapist released the bound robot: the robot present longest
    /// other than it, or nobody. A station that expects a robot stays bound to it.
    pub(super) fn released(&self) -> Self {
        let mut next = self.clone();
        if self.expected.is_some() {
            return next;
        }
        next.bound = self
            .present
            .iter()
            .find(|r| Some(r.as_str()) != self.bound.as_deref())
            .cloned();
        next
    }

    /// Whether a robot other than the bound one is present.
    pub(super) fn contested(&self) -> bool {
        self.present
            .iter()
            .any(|r| Some(r.as_str()) != self.bound.as_deref())
    }
}

/// Whether a station bound to `bound` serves a query of `robot`; `station_busy` if not.
pub fn admit_robot(bound: Option<&str>, robot: Option<&str>) -> Result<(), Refusal> {
    match bound {
        Some(b) if robot != Some(b) => Err(Refusal {
            code: ErrorCode::StationBusy,
            message: match robot {
                Some(r) => format!(
                    "the station is bound to robot {b:?}, not {r:?}; a therapist can release it"
                ),
                None => format!(
                    "the station is bound to robot {b:?}; a query must name its robot \
                     (attachment)"
                ),
            },
            expected_cycle: None,
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_robot_is_bound_until_it_is_gone_or_released() {
        let b = RobotBinding::default().after("a", true).after("b", true);
        assert_eq!(b.bound.as_deref(), Some("a"));
        assert!(b.online() && b.contested());
        assert!(admit_robot(b.bound.as_deref(), Some("a")).is_ok());
        for other in [Some("b"), None] {
            assert_eq!(
                admit_robot(b.bound.as_deref(), other).unwrap_err().code,
                ErrorCode::StationBusy
            );
        }
        // b comes and goes: nothing moves
        assert_eq!(b.after("b", false).bound.as_deref(), Some("a"));
        // a is gone: b is served
        let gone = b.after("a", false);
        assert_eq!(gone.bound.as_deref(), Some("b"));
        assert!(!gone.contested());
        // a therapist releases a: b is served, a is the one refused now
        let released = b.released();
        assert_eq!(released.bound.as_deref(), Some("b"));
        assert!(released.contested());
        // alone and gone: nobody is bound, anybody is served
        let empty = RobotBinding::default().after("a", true).after("a", false);
        assert_eq!(empty.bound, None);
        assert!(admit_robot(None, None).is_ok());
        // restored: the stored robot is served even before it is back
        let r = RobotBinding::restored(Some("a".into()), None).after("b", true);
        assert_eq!(r.bound.as_deref(), Some("a"));
        assert!(!r.online() && r.contested());
    }

    #[test]
    fn a_station_that_expects_a_robot_binds_it_alone() {
        // restored with another robot stored: the expected one is bound
        let b = RobotBinding::restored(Some("old".into()), Some("arm-1".into()));
        assert_eq!(b.bound.as_deref(), Some("arm-1"));
        // another robot comes first and the expected one is gone: never bound
        let b = b.after("intruder", true);
        assert_eq!(b.bound.as_deref(), Some("arm-1"));
        assert!(b.contested() && !b.online());
        let b = b.after("arm-1", true).after("arm-1", false);
        assert_eq!(
            b.bound.as_deref(),
            Some("arm-1"),
            "not moved when it is gone"
        );
        assert_eq!(b.released(), b, "a release does not move it");
        // no longer expected: the robot present longest is bound
        let any = b.expecting(None);
        assert_eq!(any.bound.as_deref(), Some("intruder"));
        assert_eq!(
            any.expecting(Some("arm-1".into())).bound.as_deref(),
            Some("arm-1")
        );
    }

    #[test]
    fn robot_ids_are_bounded_single_key_chunks() {
        for ok in [
            "station-1@ward-3",
            "robot-station-1",
            "a",
            &"x".repeat(MAX_ROBOT_ID),
        ] {
            assert!(check_robot_id(ok).is_ok(), "{ok}");
        }
        for bad in [
            "",
            "a/b",
            "a*",
            "=HYPERLINK(1)",
            "-A1",
            "@x",
            " a",
            &"x".repeat(65),
        ] {
            assert!(check_robot_id(bad).is_err(), "{bad}");
        }
    }
}
