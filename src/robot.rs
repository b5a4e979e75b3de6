//! The virtual robot controller: a separate Zenoh peer that runs a simulated patient against
//! the service over the protocol. It is the reference integration for robot vendors: every
//! step a real controller takes is here, in order (see `proto/README.md`).

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::plant::{KneeType, LegPressPatient, SimulationOptions};
use crate::protocol::{
    CycleMsg, ErrorCode, ErrorMsg, LiveMsg, SessionHold, StatusMsg, TrajectoryMsg,
};
use crate::service::ZenohSettings;
use crate::signal::{deinterleave, interleave};

/// How the virtual robot runs.
#[derive(Debug, Clone)]
pub struct RobotOptions {
    /// Station id.
    pub station: String,
    /// The robot's id: its liveliness token's last chunk and the attachment of every query.
    /// Stable across the robot's restarts, so that the station it is bound to serves it again
    /// (`proto/README.md`, "Robot ids"); [`default_robot_id`] by default.
    pub robot_id: String,
    /// While the station serves another robot (`station_busy`), keep asking with a back-off
    /// (one log line per wait) instead of giving up.
    pub wait_while_busy: bool,
    /// Simulated patient.
    pub knee: KneeType,
    /// Cycles to run (accepted submissions) before exiting.
    pub cycles: u64,
    /// Time compression: a 7 s cycle takes `7 / speedup` seconds (0: do not wait at all).
    pub speedup: f64,
    /// Seed of the patient's noise and trial-to-trial variation.
    pub seed: u64,
    /// Key-expression prefix.
    pub prefix: String,
    /// Zenoh session (connect to the service or the clinic's router).
    pub zenoh: ZenohSettings,
    /// How long to keep retrying while the service does not answer.
    pub patience: Duration,
    /// Called with every trajectory as it is received (the first from `trajectory`, then
    /// the answer to each accepted cycle): what the service has acknowledged so far.
    pub on_trajectory: Option<TrajectoryObserver>,
}

/// A callback for every trajectory a robot receives ([`RobotOptions::on_trajectory`]).
#[derive(Clone)]
pub struct TrajectoryObserver(pub std::sync::Arc<dyn Fn(&TrajectoryMsg) + Send + Sync>);

impl std::fmt::Debug for TrajectoryObserver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TrajectoryObserver")
    }
}

/// What a robot run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotReport {
    /// Every trajectory received, in order (the first from `trajectory`, then one per cycle).
    pub trajectories: Vec<TrajectoryMsg>,
    /// Cycles submitted and accepted.
    pub accepted: u64,
    /// Submissions sent again because no answer came.
    pub retries: u64,
    /// The run ended because every prescribed repetition ran (`StatusMsg.hold`: complete).
    pub prescription_complete: bool,
}

/// Why a robot run ended early.
#[derive(Debug, Error)]
pub enum RobotError {
    /// The service refused a request.
    #[error("refused: {} ({})", .0.message, serde_json::to_string(&.0.code).unwrap_or_default())]
    Refused(ErrorMsg),
    /// No answer within the patience.
    #[error("no answer from the service for {0:?}")]
    Unreachable(Duration),
    /// The station stayed halted.
    #[error("station halted")]
    Halted,
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// An answer that is not a trajectory.
    #[error("bad answer: {0}")]
    BadAnswer(String),
    /// The options cannot be used (a robot id outside the pattern, say).
    #[error("options: {0}")]
    Options(String),
}

/// Samples per live message of the running cycle (0.5 s at 0.1 s).
const LIVE_CHUNK: usize = 5;

/// Per-request timeout before a retry.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);

enum Answer {
    Trajectory(TrajectoryMsg),
    Refused(ErrorMsg),
    Silent,
}

async fn request(
    session: &zenoh::Session,
    robot: &str,
    key: &str,
    payload: Option<String>,
) -> Result<Answer, RobotError> {
    // the robot names itself (its id, as in its liveliness token) on every query
    let mut get = session.get(key).attachment(robot).timeout(REQUEST_TIMEOUT);
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let replies = get.await.map_err(|e| RobotError::Zenoh(e.to_string()))?;
    let Ok(reply) = replies.recv_async().await else {
        return Ok(Answer::Silent);
    };
    match reply.result() {
        Ok(sample) => {
            let bytes = sample.payload().to_bytes();
            serde_json::from_slice::<TrajectoryMsg>(&bytes)
                .map(Answer::Trajectory)
                .map_err(|e| RobotError::BadAnswer(e.to_string()))
        }
        Err(err) => {
            let bytes = err.payload().to_bytes();
            serde_json::from_slice::<ErrorMsg>(&bytes)
                .map(Answer::Refused)
                .map_err(|e| RobotError::BadAnswer(e.to_string()))
        }
    }
}

/// Wall-clock time [Unix s], as the station's `StatusMsg.hold` uses.
fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What the station's status says holds the robot (`StatusMsg.hold`), if it answers.
async fn session_hold(session: &zenoh::Session, base: &str) -> Option<SessionHold> {
    let replies = session
        .get(format!("{base}/status"))
        .timeout(REQUEST_TIMEOUT)
        .await
        .ok()?;
    let reply = replies.recv_async().await.ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice::<StatusMsg>(&sample.payload().to_bytes())
        .ok()?
        .hold
}

/// Tells the options' observer about a trajectory received.
fn observe(opts: &RobotOptions, t: &TrajectoryMsg) {
    if let Some(o) = &opts.on_trajectory {
        (o.0)(t);
    }
}

/// Fetches the trajectory to run (`key`: the station's `trajectory`) patiently, and tells
/// the observer.
async fn fetch_trajectory(
    session: &zenoh::Session,
    opts: &RobotOptions,
    key: &str,
    retries: &mut u64,
) -> Result<TrajectoryMsg, RobotError> {
    let t = request_patiently(session, &opts.robot_id, key, None, opts.patience, retries).await?;
    observe(opts, &t);
    Ok(t)
}

/// Asks until an answer comes or the patience runs out; counts the retries.
async fn request_patiently(
    session: &zenoh::Session,
    robot: &str,
    key: &str,
    payload: Option<String>,
    patience: Duration,
    retries: &mut u64,
) -> Result<TrajectoryMsg, RobotError> {
    let start = Instant::now();
    loop {
        match request(session, robot, key, payload.clone()).await? {
            Answer::Trajectory(t) => return Ok(t),
            // a fault of the service, not of the cycle (`proto/README.md`): send it again
            Answer::Refused(e) if matches!(e.code, ErrorCode::Storage | ErrorCode::Internal) => {
                if start.elapsed() > patience {
                    return Err(RobotError::Refused(e));
                }
                *retries += 1;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Answer::Refused(e) => return Err(RobotError::Refused(e)),
            Answer::Silent => {
                if start.elapsed() > patience {
                    return Err(RobotError::Unreachable(patience));
                }
                *retries += 1;
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Runs the robot: declare presence, fetch the trajectory, then per cycle run it on the
/// simulated patient and submit what was applied and measured; the reply is the next one.
pub async fn run_robot(opts: &RobotOptions) -> Result<RobotReport, RobotError> {
    crate::station::check_robot_id(&opts.robot_id)
        .map_err(|e| RobotError::Options(format!("robot id: {e}")))?;
    let cfg = opts.zenoh.to_zenoh().map_err(RobotError::Zenoh)?;
    let session = zenoh::open(cfg)
        .await
        .map_err(|e| RobotError::Zenoh(e.to_string()))?;
    // presence for the whole run, also while waiting for a busy station: a token that came
    // and went at every try would raise the station's alarm again each time
    let key = format!("{}/{}/robot/{}", opts.prefix, opts.station, opts.robot_id);
    let _token = match session.liveliness().declare_token(key).await {
        Ok(t) => t,
        Err(e) => {
            let _ = session.close().await;
            return Err(RobotError::Zenoh(e.to_string()));
        }
    };
    let mut wait = BUSY_WAIT_FIRST;
    let mut waiting = false;
    let result = loop {
        match drive(&session, opts).await {
            Err(RobotError::Refused(e))
                if opts.wait_while_busy && e.code == ErrorCode::StationBusy =>
            {
                if !waiting {
                    tracing::warn!(
                        station = %opts.station,
                        robot = %opts.robot_id,
                        "the station serves another robot ({}); asking again with a back-off \
                         up to {} s until it is free or a therapist releases it",
                        e.message,
                        BUSY_WAIT_MAX.as_secs()
                    );
                    waiting = true;
                }
                tokio::time::sleep(wait).await;
                wait = (wait * 2).min(BUSY_WAIT_MAX);
            }
            other => break other,
        }
    };
    let _ = session.close().await;
    result
}

/// The first wait of a robot the station refused as busy; doubled up to [`BUSY_WAIT_MAX`].
const BUSY_WAIT_FIRST: Duration = Duration::from_millis(500);
/// The longest wait between two tries of a busy station.
const BUSY_WAIT_MAX: Duration = Duration::from_secs(10);

/// A robot's default id: `<station>@<host name>`, stable across the robot's restarts on one
/// host (characters outside [`crate::station::check_robot_id`]'s set become `-`, the whole
/// cut to [`crate::station::MAX_ROBOT_ID`]).
pub fn default_robot_id(station: &str) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into());
    let id: String = format!("{station}@{host}")
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._@-".contains(c) {
                c
            } else {
                '-'
            }
        })
        .take(crate::station::MAX_ROBOT_ID)
        .collect();
    id
}

/// Runs one cycle of `trajectory` on a simulated patient, the robot applying the trajectory
/// exactly: the finished cycle as the robot submits it, with the force plate's reading of the
/// plate's normal force ([`LegPressPatient::measured_force`]). A calibration cycle is run at
/// the patient's light push ([`LegPressPatient::run_light`]), as the therapist asks.
pub fn run_cycle(patient: &mut LegPressPatient, trajectory: &TrajectoryMsg) -> CycleMsg {
    let input = interleave(&[trajectory.alpha.clone(), trajectory.y.clone()]);
    let output = if trajectory.calibration {
        patient.run_light(&input)
    } else {
        patient.run(&input)
    };
    let mut y = deinterleave(&output, 2).into_iter();
    CycleMsg {
        cycle: trajectory.cycle,
        alpha: trajectory.alpha.clone(),
        y: trajectory.y.clone(),
        m: y.next().unwrap_or_default(),
        theta: y.next().unwrap_or_default(),
        aborted: false,
        force: Some(patient.measured_force().to_vec()),
    }
}

async fn drive(session: &zenoh::Session, opts: &RobotOptions) -> Result<RobotReport, RobotError> {
    let base = format!("{}/{}", opts.prefix, opts.station);
    let mut retries = 0;
    let trajectory_key = format!("{base}/trajectory");
    let mut trajectory = fetch_trajectory(session, opts, &trajectory_key, &mut retries).await?;
    let mut patient = LegPressPatient::new(
        opts.knee,
        trajectory.ts,
        SimulationOptions {
            seed: opts.seed,
            ..SimulationOptions::default()
        },
    );
    let mut report = RobotReport {
        trajectories: vec![trajectory.clone()],
        accepted: 0,
        retries: 0,
        prescription_complete: false,
    };
    let mut halted_since: Option<Instant> = None;
    while report.accepted < opts.cycles {
        if trajectory.halt {
            // a hold the prescription asks for: the rest between sets is waited out, a
            // complete prescription ends the run; a halt by a person or a hazard is waited
            // for with patience
            match session_hold(session, &base).await {
                Some(SessionHold::Complete) => {
                    report.prescription_complete = true;
                    break;
                }
                // a rest resets the patience while it lasts, not after its end
                Some(SessionHold::Rest { until }) if unix_now() < until => halted_since = None,
                Some(SessionHold::Rest { .. }) => {}
                None => {}
            }
            let since = *halted_since.get_or_insert_with(Instant::now);
            if since.elapsed() > opts.patience {
                return Err(RobotError::Halted);
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
            trajectory = fetch_trajectory(session, opts, &trajectory_key, &mut retries).await?;
            continue;
        }
        halted_since = None;
        let msg = run_cycle(&mut patient, &trajectory);
        if opts.speedup > 0.0 {
            // the cycle runs: its samples go out live as they come (display only), in chunks
            let cycle_s = (trajectory.alpha.len().saturating_sub(1)) as f64 * trajectory.ts;
            let chunks = msg.m.len().div_ceil(LIVE_CHUNK).max(1);
            let pause = Duration::from_secs_f64(cycle_s / opts.speedup / chunks as f64);
            for (i, m) in msg.m.chunks(LIVE_CHUNK).enumerate() {
                tokio::time::sleep(pause).await;
                let first = i * LIVE_CHUNK;
                let live = LiveMsg {
                    cycle: msg.cycle,
                    first,
                    m: m.to_vec(),
                    force: msg
                        .force
                        .as_ref()
                        .and_then(|f| f.get(first..first + m.len()))
                        .map(<[f64]>::to_vec),
                };
                if let Ok(text) = serde_json::to_string(&live) {
                    // a lost live sample is no fault: the submission is the record
                    let _ = session.put(format!("{base}/live"), text).await;
                }
            }
        }
        let payload =
            serde_json::to_string(&msg).map_err(|e| RobotError::BadAnswer(e.to_string()))?;
        match request_patiently(
            session,
            &opts.robot_id,
            &format!("{base}/cycle"),
            Some(payload),
            opts.patience,
            &mut retries,
        )
        .await
        {
            Ok(next) => {
                trajectory = next;
                observe(opts, &trajectory);
                report.accepted += 1;
                report.trajectories.push(trajectory.clone());
            }
            // halted or reset by a therapist while this cycle ran: the cycle is not
            // acknowledged; fetch what the station wants now (the hold pose, or cycle 1)
            Err(RobotError::Refused(e))
                if matches!(e.code, ErrorCode::Halted | ErrorCode::WrongCycle) =>
            {
                trajectory = fetch_trajectory(session, opts, &trajectory_key, &mut retries).await?;
            }
            Err(e) => return Err(e),
        }
    }
    report.retries = retries;
    Ok(report)
}
