//! One robot per station: which robot controller a station serves.
//!
//! A robot announces itself with its liveliness token (`<prefix>/<station>/robot/<robot>`)
//! and names itself on every query (`proto/README.md`, "One robot per station"). The first
//! robot to announce itself is *bound*; while it is bound, a query of any other robot (or of
//! one that does not name itself) is refused with `station_busy`, and a second robot present
//! raises the high alarm `station_busy`. The binding moves only when the bound robot is gone
//! (to the robot present longest, if any) or when a therapist releases it. The binding is
//! stored, so that a restart (when the robots' tokens come back in any order) keeps serving
//! the same robot.

use super::validate::Refusal;
use crate::protocol::ErrorCode;

/// The robot a station serves, and the robots present.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct RobotBinding {
    /// The robot served (`None`: nobody has announced itself; anybody is served).
    pub(super) bound: Option<String>,
    /// The robots whose tokens are present, in the order they came.
    pub(super) present: Vec<String>,
}

impl RobotBinding {
    /// A binding restored from the store; nobody is present yet.
    pub(super) fn restored(bound: Option<String>) -> Self {
        Self {
            bound,
            present: Vec::new(),
        }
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
            if next.bound.is_none() {
                next.bound = Some(robot.to_string());
            }
        } else if next.bound.as_deref() == Some(robot) {
            next.bound = next.present.first().cloned();
        }
        next
    }

    /// The binding after a therapist released the bound robot: the robot present longest
    /// other than it, or nobody.
    pub(super) fn released(&self) -> Self {
        let mut next = self.clone();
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
        let r = RobotBinding::restored(Some("a".into())).after("b", true);
        assert_eq!(r.bound.as_deref(), Some("a"));
        assert!(!r.online() && r.contested());
    }
}
