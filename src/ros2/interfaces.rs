//! The station's ROS 2 interfaces (`ros2/rehab_ilc_interfaces/`): their type hashes,
//! computed from the package's own `.msg` and `.srv` files, and their CDR payloads as the
//! station's protocol messages ([`crate::protocol`]). Field order is the files' order;
//! `tests/ros2.rs` checks the bytes against two independent ROS 2 serialisers.

use super::cdr::{CdrError, CdrReader, CdrWriter};
use super::idl::IdlError;
use super::type_hash::TypeSet;
use crate::protocol::{
    from_wire_name, wire_name, CycleMsg, ErrorCode, ErrorMsg, SessionHold, StatusMsg, TrajectoryMsg,
};

/// The interface package.
pub const PACKAGE: &str = "rehab_ilc_interfaces";

/// The package's files, as an integrator builds them with colcon.
pub const FILES: [(&str, &str, &str); 4] = [
    (
        "msg",
        "Trajectory",
        include_str!("../../ros2/rehab_ilc_interfaces/msg/Trajectory.msg"),
    ),
    (
        "msg",
        "StationStatus",
        include_str!("../../ros2/rehab_ilc_interfaces/msg/StationStatus.msg"),
    ),
    (
        "srv",
        "SubmitCycle",
        include_str!("../../ros2/rehab_ilc_interfaces/srv/SubmitCycle.srv"),
    ),
    (
        "srv",
        "GetTrajectory",
        include_str!("../../ros2/rehab_ilc_interfaces/srv/GetTrajectory.srv"),
    ),
];

/// A ROS type and its hash.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosType {
    /// `pkg/srv/Name` or `pkg/msg/Name`.
    pub name: String,
    /// `RIHS01_...`.
    pub hash: String,
}

/// The station's three interfaces.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Interfaces {
    /// `rehab_ilc_interfaces/srv/SubmitCycle`.
    pub submit_cycle: RosType,
    /// `rehab_ilc_interfaces/srv/GetTrajectory`.
    pub get_trajectory: RosType,
    /// `rehab_ilc_interfaces/msg/StationStatus`.
    pub status: RosType,
}

impl Interfaces {
    /// Every type of the package by full name, with the types its services refer to.
    pub fn type_set() -> Result<TypeSet, IdlError> {
        let mut set = TypeSet::default();
        for (kind, name, text) in FILES {
            if kind == "msg" {
                set.add_message(PACKAGE, name, text)?;
            } else {
                set.add_service(PACKAGE, name, text)?;
            }
        }
        Ok(set)
    }

    /// The interfaces and their hashes.
    pub fn load() -> Result<Self, IdlError> {
        let set = Self::type_set()?;
        let ros = |name: &str| {
            let name = format!("{PACKAGE}/{name}");
            let hash = set.hash(&name).map_err(|e| IdlError {
                file: name.clone(),
                line: 0,
                message: e.to_string(),
            })?;
            Ok(RosType { name, hash })
        };
        Ok(Self {
            submit_cycle: ros("srv/SubmitCycle")?,
            get_trajectory: ros("srv/GetTrajectory")?,
            status: ros("msg/StationStatus")?,
        })
    }
}

/// The fields each encoder writes, in order (checked against the package's files).
pub const ENCODED_FIELDS: [(&str, &[&str]); 5] = [
    (
        "msg/Trajectory",
        &[
            "station",
            "cycle",
            "ts",
            "alpha",
            "y",
            "halt",
            "calibration",
        ],
    ),
    (
        "srv/SubmitCycle_Request",
        &[
            "robot", "cycle", "alpha", "y", "m", "theta", "aborted", "force",
        ],
    ),
    (
        "srv/SubmitCycle_Response",
        &[
            "accepted",
            "error_code",
            "error_message",
            "expected_cycle",
            "trajectory",
        ],
    ),
    ("srv/GetTrajectory_Request", &["robot"]),
    (
        "msg/StationStatus",
        &[
            "station",
            "patient",
            "cycle",
            "law",
            "state",
            "robot_online",
            "robot",
            "alarm_signal",
            "alarms",
            "aborted_cycles",
            "calibrating",
            "hold",
            "rest_until",
            "json",
        ],
    ),
];

/// `SubmitCycle_Request`: the robot's id and the cycle.
pub fn encode_submit_request(robot: &str, cycle: &CycleMsg) -> Vec<u8> {
    let mut w = CdrWriter::with_capacity(64 + 40 * cycle.alpha.len());
    w.string(robot)
        .u64(cycle.cycle)
        .f64s(&cycle.alpha)
        .f64s(&cycle.y)
        .f64s(&cycle.m)
        .f64s(&cycle.theta)
        .bool(cycle.aborted)
        .f64s(cycle.force.as_deref().unwrap_or_default());
    w.finish()
}

/// Reads a `SubmitCycle_Request` (an empty `force` is a cycle without the plate force).
pub fn decode_submit_request(bytes: &[u8]) -> Result<(String, CycleMsg), CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let robot = r.string("robot")?;
    let cycle = r.u64("cycle")?;
    let alpha = r.f64s("alpha")?;
    let y = r.f64s("y")?;
    let m = r.f64s("m")?;
    let theta = r.f64s("theta")?;
    let aborted = r.bool("aborted")?;
    let force = r.f64s("force")?;
    r.finish()?;
    let msg = CycleMsg {
        cycle,
        alpha,
        y,
        m,
        theta,
        aborted,
        force: (!force.is_empty()).then_some(force),
    };
    Ok((robot, msg))
}

/// `GetTrajectory_Request`.
pub fn encode_trajectory_request(robot: &str) -> Vec<u8> {
    let mut w = CdrWriter::default();
    w.string(robot);
    w.finish()
}

/// Reads a `GetTrajectory_Request`: the robot's id.
pub fn decode_trajectory_request(bytes: &[u8]) -> Result<String, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let robot = r.string("robot")?;
    r.finish()?;
    Ok(robot)
}

/// The response of both services (`SubmitCycle_Response` and `GetTrajectory_Response` have
/// the same fields): the trajectory, or the refusal with an empty trajectory.
pub fn encode_reply(result: &Result<TrajectoryMsg, ErrorMsg>) -> Vec<u8> {
    let empty = TrajectoryMsg {
        station: String::new(),
        cycle: 0,
        ts: 0.0,
        alpha: Vec::new(),
        y: Vec::new(),
        halt: false,
        calibration: false,
    };
    let (t, error) = match result {
        Ok(t) => (t, None),
        Err(e) => (&empty, Some(e)),
    };
    let mut w = CdrWriter::with_capacity(96 + 16 * t.alpha.len());
    w.bool(error.is_none())
        .string(&error.map(|e| wire_name(&e.code)).unwrap_or_default())
        .string(error.map_or("", |e| e.message.as_str()))
        .u64(error.and_then(|e| e.expected_cycle).unwrap_or(0))
        .string(&t.station)
        .u64(t.cycle)
        .f64(t.ts)
        .f64s(&t.alpha)
        .f64s(&t.y)
        .bool(t.halt)
        .bool(t.calibration);
    w.finish()
}

/// Reads a response of either service (for clients: the bench, the tests).
pub fn decode_reply(bytes: &[u8]) -> Result<Result<TrajectoryMsg, ErrorMsg>, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let accepted = r.bool("accepted")?;
    let code = r.string("error_code")?;
    let message = r.string("error_message")?;
    let expected = r.u64("expected_cycle")?;
    let t = TrajectoryMsg {
        station: r.string("trajectory.station")?,
        cycle: r.u64("trajectory.cycle")?,
        ts: r.f64("trajectory.ts")?,
        alpha: r.f64s("trajectory.alpha")?,
        y: r.f64s("trajectory.y")?,
        halt: r.bool("trajectory.halt")?,
        calibration: r.bool("trajectory.calibration")?,
    };
    r.finish()?;
    if accepted {
        return Ok(Ok(t));
    }
    Ok(Err(ErrorMsg {
        code: from_wire_name(&code).unwrap_or(ErrorCode::Internal),
        message,
        expected_cycle: (expected > 0).then_some(expected),
    }))
}

/// `StationStatus` of a status.
pub fn encode_status(status: &StatusMsg) -> Vec<u8> {
    let json = serde_json::to_string(status).unwrap_or_default();
    let (hold, until) = match status.hold {
        None => ("", 0.0),
        Some(SessionHold::Rest { until }) => ("rest", until),
        Some(SessionHold::Complete) => ("complete", 0.0),
    };
    let alarms: Vec<String> = status.alarms.iter().map(|a| wire_name(&a.code)).collect();
    let mut w = CdrWriter::with_capacity(256 + json.len());
    w.string(&status.station)
        .string(status.patient.as_deref().unwrap_or_default())
        .u64(status.cycle)
        .string(&wire_name(&status.law))
        .string(&wire_name(&status.state))
        .bool(status.robot_online)
        .string(status.robot.as_deref().unwrap_or_default())
        .string(
            &status
                .alarm_signal
                .map(|p| wire_name(&p))
                .unwrap_or_default(),
        )
        .strings(&alarms)
        .u64(status.aborted_cycles)
        .bool(status.calibrating)
        .string(hold)
        .f64(until)
        .string(&json);
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_encoders_write_the_packages_fields_in_order() {
        let set = Interfaces::type_set().unwrap();
        for (name, fields) in ENCODED_FIELDS {
            let d = set.get(&format!("{PACKAGE}/{name}")).unwrap();
            let names: Vec<&str> = d.fields.iter().map(|f| f.name.as_str()).collect();
            assert_eq!(names, fields, "{name}");
        }
        // the two responses have the same fields, so one encoder serves both
        let get = set
            .get(&format!("{PACKAGE}/srv/GetTrajectory_Response"))
            .unwrap();
        let submit = set
            .get(&format!("{PACKAGE}/srv/SubmitCycle_Response"))
            .unwrap();
        assert_eq!(get.fields, submit.fields);
    }

    #[test]
    fn a_cycle_and_a_reply_read_back_exactly() {
        let cycle = CycleMsg {
            cycle: 3,
            alpha: vec![0.5, f64::NAN],
            y: vec![0.7, 0.71],
            m: vec![1.0, -2.0],
            theta: vec![-30.0, -31.0],
            aborted: true,
            force: Some(vec![100.0, 101.0]),
        };
        let (robot, back) =
            decode_submit_request(&encode_submit_request("kuka_1", &cycle)).unwrap();
        assert_eq!(robot, "kuka_1");
        assert_eq!(back.alpha[0], 0.5);
        assert!(back.alpha[1].is_nan());
        assert_eq!(
            (back.y, back.force, back.aborted),
            (cycle.y, cycle.force, true)
        );
        let refusal = ErrorMsg {
            code: ErrorCode::WrongCycle,
            message: "expected 4".into(),
            expected_cycle: Some(4),
        };
        let back = decode_reply(&encode_reply(&Err(refusal.clone()))).unwrap();
        assert_eq!(back, Err(refusal));
    }
}
