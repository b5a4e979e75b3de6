//! One thread per station: its submissions and controls are handled strictly in order, on
//! that thread (the store blocks; the law itself runs on a thread of its own under its
//! deadline), and stations never wait for each other. Callers on async threads await the
//! answer; an adapter may instead have it delivered to a callback ([`StationHandle::submit_then`]).

use std::sync::Arc;

use tokio::sync::{mpsc, oneshot, watch};

use crate::protocol::{CycleMsg, ErrorCode, ErrorMsg, LiveMsg, StatusMsg, TrajectoryMsg};
use crate::station::{
    admit_robot, Control, ControlError, SessionStart, Station, StationSnapshot, WarmStart,
};
use crate::storage::{AcceptedCycle, Store};
use crate::telemetry::Telemetry;

/// What readers see of a station without waiting for its queue.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Trajectory to run next.
    pub trajectory: TrajectoryMsg,
    /// Status.
    pub status: StatusMsg,
    /// Limits, reference, latest cycles and figures (shared between readers).
    pub snapshot: Arc<StationSnapshot>,
}

/// What a station's robot has published of the cycle that is running ([`LiveMsg`]): M [Nm]
/// per sample so far (NaN where a sample has not arrived). Display only.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiveTrace {
    /// The running cycle.
    pub cycle: u64,
    /// M per sample so far.
    pub m: Vec<f64>,
}

/// Every accepted cycle of a station's active session (for export).
#[derive(Debug, Clone)]
pub struct SessionExport {
    /// Session id.
    pub session: i64,
    /// Patient pseudonym.
    pub patient: String,
    /// Accepted cycles, oldest first.
    pub cycles: Vec<AcceptedCycle>,
}

/// Why a session could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Reading the store failed.
    #[error(transparent)]
    Store(#[from] crate::storage::StoreError),
    /// The station has no active session.
    #[error("no active session")]
    NoSession,
    /// The station's task stopped.
    #[error("station task stopped")]
    Stopped,
}

/// A therapist's action: runs on the station and its store, and returns how to answer; the
/// answer is sent once the station's new view is published (a caller reading the view after
/// the answer sees the action's effect).
type Action = Box<dyn FnOnce(&mut Station, &mut dyn Store) -> Answer + Send>;
type Answer = Box<dyn FnOnce() + Send>;

/// A submission's answer: the next trajectory, or why the cycle was refused.
pub type SubmitResult = Result<TrajectoryMsg, ErrorMsg>;

/// Where a submission's answer goes: to an awaiting caller, or to a callback run on the
/// station's thread once the cycle is committed and the view published (an adapter that
/// replies at once, with no task of its own waiting). One that is dropped unanswered (the
/// station stopped first) answers `internal` ("station task stopped").
struct Reply(Option<ReplyTo>);

enum ReplyTo {
    Await(oneshot::Sender<SubmitResult>),
    Call(Box<dyn FnOnce(SubmitResult) + Send>),
}

impl Reply {
    fn send(mut self, result: SubmitResult) {
        match self.0.take() {
            Some(ReplyTo::Await(tx)) => {
                let _ = tx.send(result);
            }
            Some(ReplyTo::Call(f)) => f(result),
            None => {}
        }
    }
}

impl Drop for Reply {
    fn drop(&mut self) {
        if let Some(ReplyTo::Call(f)) = self.0.take() {
            f(Err(internal("station task stopped")));
        }
    }
}

enum Command {
    Submit(CycleMsg, Option<String>, Reply),
    Robot(String, bool),
    /// A therapist's action on the station and its store, answering through its own reply
    /// channel (dropped unanswered if it panics: the caller sees the task stopped).
    Act(Action),
    Export(oneshot::Sender<Result<SessionExport, ExportError>>),
    /// Ends the task once the commands queued before it are done.
    Stop(oneshot::Sender<()>),
    /// Time changed what the station sends (the rest between sets is over): publish the view.
    Refresh,
}

/// Handle of a running station (its thread).
#[derive(Clone)]
pub struct StationHandle {
    tx: mpsc::Sender<Command>,
    view: watch::Receiver<View>,
    live: Arc<watch::Sender<LiveTrace>>,
}

fn internal(message: &str) -> ErrorMsg {
    ErrorMsg {
        code: ErrorCode::Internal,
        message: message.into(),
        expected_cycle: None,
    }
}

/// Runs `f` on the station; `None` if it panicked (the station is then lost to its thread,
/// as the laws' own panics are not: those are caught by the law's guard).
fn guarded<T>(f: impl FnOnce() -> T) -> Option<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok()
}

/// The station's thread: takes its commands in order and runs each at once (the store
/// blocks, the law waits on its own thread), publishing the view after each change. Ends
/// after `Stop`, when every handle is gone, or when a command panicked.
fn run_station<S: Store>(
    mut station: Station,
    mut store: S,
    mut rx: mpsc::Receiver<Command>,
    view_tx: &watch::Sender<View>,
    wake: mpsc::WeakSender<Command>,
    telemetry: &Telemetry,
) {
    let mut alarm_clock = AlarmClock::default();
    alarm_clock.arm(&station, &wake);
    let mut raised = RaisedAlarms::since(&view_tx.borrow().status);
    while let Some(cmd) = rx.blocking_recv() {
        match cmd {
            Command::Refresh => {
                publish(view_tx, &station);
                // still resting (the wall clock stepped back): time it again
                alarm_clock.set_for = None;
            }
            Command::Stop(done) => {
                drop((station, store));
                let _ = done.send(());
                return;
            }
            Command::Submit(msg, robot, reply) => {
                let cycle = msg.cycle;
                let before = station.accepted().last().map(|c| c.msg.cycle);
                let Some(result) = guarded(|| {
                    station
                        .admit_robot(robot.as_deref())
                        .and_then(|()| station.submit(&msg, &mut store))
                }) else {
                    reply.send(Err(internal("station task panicked")));
                    return;
                };
                let new = station.accepted().last().map(|c| c.msg.cycle) != before;
                report_submission(&station, cycle, new, &result, telemetry);
                let result = result.map_err(|r| ErrorMsg {
                    code: r.code,
                    message: r.message,
                    expected_cycle: r.expected_cycle,
                });
                publish(view_tx, &station);
                reply.send(result);
            }
            Command::Robot(robot, present) => {
                tracing::info!(station = station.id(), robot = %robot, present, "robot presence");
                let Some(stored) = guarded(|| station.robot_presence(&robot, present, &mut store))
                else {
                    return;
                };
                if let Err(e) = stored {
                    tracing::error!(station = station.id(), error = %e, "robot presence alarm not stored");
                }
                publish(view_tx, &station);
            }
            Command::Act(action) => {
                // a therapist's action; it answers through its own reply channel
                let Some(answer) = guarded(|| action(&mut station, &mut store)) else {
                    return;
                };
                publish(view_tx, &station);
                answer();
            }
            Command::Export(reply) => {
                // every cycle, from the store (memory holds only the latest)
                let Some(session) = guarded(|| store.active_session(station.id())) else {
                    return;
                };
                let _ = reply.send(match session {
                    Ok(Some(s)) => Ok(SessionExport {
                        session: s.id,
                        patient: s.patient,
                        cycles: s.cycles,
                    }),
                    Ok(None) => Err(ExportError::NoSession),
                    Err(e) => Err(ExportError::Store(e)),
                });
            }
        }
        alarm_clock.arm(&station, &wake);
        raised.count(station.id(), &view_tx.borrow().status, telemetry);
    }
}

/// Counts the alarms a station raises, whatever raised them (a cycle, a robot's presence, a
/// failed commit, a therapist's action): those shown with a number past the highest seen so
/// far (alarm numbers only grow, also across restarts).
struct RaisedAlarms {
    seen: u64,
}

impl RaisedAlarms {
    /// Counting from the alarms shown in `status` (they were counted when raised).
    fn since(status: &StatusMsg) -> Self {
        let seen = status.alarms.iter().map(|a| a.id).max().unwrap_or(0);
        Self { seen }
    }

    /// Counts the alarms of `station` raised since the last call, from the status its
    /// thread just published (not built again).
    fn count(&mut self, station: &str, status: &StatusMsg, telemetry: &Telemetry) {
        for a in status.alarms.iter().filter(|a| a.id > self.seen) {
            telemetry.alarm_raised(
                station,
                &crate::protocol::wire_name(&a.priority),
                &crate::protocol::wire_name(&a.code),
            );
        }
        if let Some(top) = status.alarms.iter().map(|a| a.id).max() {
            self.seen = self.seen.max(top);
        }
    }
}

impl StationHandle {
    /// Starts the thread owning `station`, writing through `store`. If no thread can be
    /// started, every command is answered as if the station had stopped.
    pub fn spawn<S: Store + 'static>(station: Station, store: S) -> Self {
        Self::spawn_observed(station, store, Telemetry::default())
    }

    /// [`StationHandle::spawn`], recording what the station does into `telemetry`.
    pub fn spawn_observed<S: Store + 'static>(
        station: Station,
        store: S,
        telemetry: Telemetry,
    ) -> Self {
        let (tx, rx) = mpsc::channel::<Command>(256);
        let wake = tx.downgrade();
        let (view_tx, view) = watch::channel(view_of(&station));
        let id = station.id().to_string();
        let started = std::thread::Builder::new()
            .name("station".into())
            .spawn(move || run_station(station, store, rx, &view_tx, wake, &telemetry));
        if let Err(e) = started {
            tracing::error!(station = %id, error = %e, "station thread not started");
        }
        Self {
            tx,
            view,
            live: Arc::new(watch::channel(LiveTrace::default()).0),
        }
    }

    /// Submits a finished cycle run by `robot` (as it names itself); resolves once it is
    /// committed, or refused (`station_busy` if the station serves another robot).
    pub async fn submit(
        &self,
        msg: CycleMsg,
        robot: Option<String>,
    ) -> Result<TrajectoryMsg, ErrorMsg> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Command::Submit(msg, robot, Reply(Some(ReplyTo::Await(tx)))))
            .await
            .map_err(|_| internal("station task stopped"))?;
        rx.await.map_err(|_| internal("station task stopped"))?
    }

    /// Submits a finished cycle as [`StationHandle::submit`] does, without waiting: `done`
    /// runs on the station's thread with the answer once the cycle is committed (or refused),
    /// in order with the station's other commands. For adapters that answer from a callback
    /// (never blocks: if the station's queue is full, the submission is handed to a task of
    /// the current tokio runtime that waits for room, or refused `internal` outside one).
    pub fn submit_then(
        &self,
        msg: CycleMsg,
        robot: Option<String>,
        done: impl FnOnce(SubmitResult) + Send + 'static,
    ) {
        let cmd = Command::Submit(msg, robot, Reply(Some(ReplyTo::Call(Box::new(done)))));
        match self.tx.try_send(cmd) {
            Ok(()) => {}
            // dropping the command answers its reply: the station has stopped
            Err(mpsc::error::TrySendError::Closed(_)) => {}
            Err(mpsc::error::TrySendError::Full(cmd)) => {
                let tx = self.tx.clone();
                if let Ok(rt) = tokio::runtime::Handle::try_current() {
                    rt.spawn(async move {
                        let _ = tx.send(cmd).await;
                    });
                }
            }
        }
    }

    /// Ends the station's task once the commands queued before are done; later commands
    /// are answered `internal` ("station task stopped").
    pub async fn stop(&self) {
        let (tx, rx) = oneshot::channel();
        if self.tx.send(Command::Stop(tx)).await.is_ok() {
            let _ = rx.await;
        }
    }

    /// Records that `robot`'s liveliness token appeared or vanished.
    pub async fn robot_presence(&self, robot: &str, present: bool) {
        let _ = self
            .tx
            .send(Command::Robot(robot.to_string(), present))
            .await;
    }

    /// The trajectory to run next, for `robot` (as it names itself): `station_busy` if the
    /// station serves another robot.
    pub fn trajectory_for(&self, robot: Option<&str>) -> Result<TrajectoryMsg, ErrorMsg> {
        let view = self.view.borrow();
        admit_robot(view.status.robot.as_deref(), robot).map_err(|r| ErrorMsg {
            code: r.code,
            message: r.message,
            expected_cycle: Some(view.trajectory.cycle),
        })?;
        Ok(view.trajectory.clone())
    }

    /// Runs `f` on the station and its store in the station's task, in order with its
    /// submissions; resolves with its answer once it is stored.
    async fn act<T: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Station, &mut dyn Store) -> Result<T, ControlError> + Send + 'static,
    ) -> Result<T, ControlError> {
        let stopped = || ControlError::Internal("station task stopped".into());
        let (tx, rx) = oneshot::channel();
        let action: Action = Box::new(move |st, sto| {
            let result = f(st, sto);
            Box::new(move || {
                let _ = tx.send(result);
            })
        });
        self.tx
            .send(Command::Act(action))
            .await
            .map_err(|_| stopped())?;
        rx.await.map_err(|_| stopped())?
    }

    /// Applies a therapist's command on behalf of `user` (see [`Station::control`]); resolves
    /// once it is stored. `Ok(false)`: it changed nothing.
    pub async fn control(&self, command: Control, user: &str) -> Result<bool, ControlError> {
        let user = user.to_string();
        self.act(move |st, sto| {
            let r = st.control(&command, &user, sto);
            let action = command.action().as_str();
            match &r {
                Ok(changed) => tracing::info!(station = st.id(), user = %user, action = %action, changed, "control"),
                Err(e) => tracing::warn!(station = st.id(), user = %user, action = %action, error = %e, "control refused"),
            }
            r
        })
        .await
    }

    /// Starts a session on this idle station on behalf of `user` (see
    /// [`Station::start_session`]); resolves once it is stored.
    pub async fn start_session(
        &self,
        start: SessionStart,
        user: &str,
    ) -> Result<WarmStart, ControlError> {
        let user = user.to_string();
        self.act(move |st, sto| {
            let r = st.start_session(&start, &user, sto);
            tracing::info!(station = st.id(), user = %user, patient = %start.patient, ok = r.is_ok(), "session start");
            r
        })
        .await
    }

    /// Ends the active session on behalf of `user`; `Ok(false)` when the station was idle.
    pub async fn end_session(&self, user: &str) -> Result<bool, ControlError> {
        let user = user.to_string();
        self.act(move |st, sto| {
            let r = st.end_session(&user, sto);
            tracing::info!(station = st.id(), user = %user, ok = r.is_ok(), "session end");
            r
        })
        .await
    }

    /// Every accepted cycle of the active session, in order.
    pub async fn export(&self) -> Result<SessionExport, ExportError> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Command::Export(tx))
            .await
            .map_err(|_| ExportError::Stopped)?;
        rx.await.map_err(|_| ExportError::Stopped)?
    }

    /// Takes the samples `msg` of the running cycle into the live trace, if they belong to it
    /// (its number is the pending cycle, the station is learning or paused, the samples are
    /// finite and within the cycle); `false` (ignored) otherwise. Changes nothing else.
    pub fn live(&self, msg: &LiveMsg) -> bool {
        let view = self.view();
        let samples = view.trajectory.alpha.len();
        let running = !view.trajectory.halt && msg.cycle == view.trajectory.cycle;
        let fits = msg
            .first
            .checked_add(msg.m.len())
            .is_some_and(|end| end <= samples);
        if !(running && fits && msg.m.iter().all(|v| v.is_finite())) {
            return false;
        }
        self.live.send_modify(|t| {
            if t.cycle != msg.cycle {
                *t = LiveTrace {
                    cycle: msg.cycle,
                    m: Vec::new(),
                };
            }
            let end = msg.first + msg.m.len();
            if t.m.len() < end {
                t.m.resize(end, f64::NAN);
            }
            t.m[msg.first..end].copy_from_slice(&msg.m);
        });
        true
    }

    /// The live trace of the running cycle (empty, or of an earlier cycle, when none).
    pub fn live_trace(&self) -> LiveTrace {
        self.live.borrow().clone()
    }

    /// A receiver that sees every change of the live trace.
    pub fn watch_live(&self) -> watch::Receiver<LiveTrace> {
        self.live.subscribe()
    }

    /// The current view.
    pub fn view(&self) -> View {
        self.view.borrow().clone()
    }

    /// A receiver that wakes on every change.
    pub fn watch(&self) -> watch::Receiver<View> {
        self.view.clone()
    }
}

/// Logs a submission's outcome and counts it: refusals as warnings, the alarms a newly
/// accepted cycle raised as warnings (high priority as errors), accepted cycles at debug
/// level; a retry of the last accepted cycle logs and counts nothing again. A new cycle
/// that halted the station with a high alarm of its own counts as a halt, by that alarm's
/// code (the alarms themselves are counted by [`RaisedAlarms`]).
fn report_submission(
    station: &Station,
    cycle: u64,
    new: bool,
    result: &Result<TrajectoryMsg, crate::station::Refusal>,
    telemetry: &Telemetry,
) {
    match result {
        Err(r) => {
            let code = crate::protocol::wire_name(&r.code);
            telemetry.refused(station.id(), &code);
            tracing::warn!(
                station = station.id(),
                cycle,
                code = %code,
                message = %r.message,
                "cycle refused"
            );
        }
        Ok(next) => {
            let Some(last) = station
                .accepted()
                .last()
                .filter(|c| new && c.msg.cycle == cycle)
            else {
                return;
            };
            telemetry.cycle_accepted(
                station.id(),
                last.metrics.learned.then_some(last.metrics.solve_seconds),
            );
            tracing::debug!(
                station = station.id(),
                cycle,
                max_abs_m = last.metrics.max_abs_m,
                status = %last.metrics.status,
                halt = next.halt,
                "cycle accepted"
            );
            let status = station.status();
            let mut halted_by = None;
            for a in status
                .alarms
                .iter()
                .filter(|a| a.active && a.cycle == cycle)
            {
                if a.priority == crate::protocol::AlarmPriority::High {
                    halted_by.get_or_insert(a.code);
                    tracing::error!(station = station.id(), cycle, code = %a.code, message = %a.message, "alarm");
                } else {
                    tracing::warn!(station = station.id(), cycle, code = %a.code, message = %a.message, "alarm");
                }
            }
            if let (Some(code), crate::protocol::LearningState::Halted) = (halted_by, status.state)
            {
                telemetry.halt(station.id(), &crate::protocol::wire_name(&code));
            }
        }
    }
}

/// Wakes a station's thread when the rest between sets it holds for is over, so that its view
/// (what the adapters answer from) is published again: one timer per rest.
#[derive(Default)]
struct AlarmClock {
    /// The end of the rest a timer is set for [Unix s].
    set_for: Option<f64>,
}

impl AlarmClock {
    /// Sets a timer for the station's rest, if it holds for one not timed yet (called after
    /// every command: the command that began the rest published it; the timer publishes its
    /// end).
    fn arm(&mut self, station: &Station, wake: &mpsc::WeakSender<Command>) {
        let Some(crate::protocol::SessionHold::Rest { until }) = station.session_hold() else {
            return;
        };
        if self.set_for == Some(until) {
            return;
        }
        let wake = wake.clone();
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        let wait = std::time::Duration::from_secs_f64((until - now).max(0.0) + 0.02);
        let timer = std::thread::Builder::new()
            .name("station-rest".into())
            .spawn(move || {
                std::thread::sleep(wait);
                if let Some(tx) = wake.upgrade() {
                    let _ = tx.blocking_send(Command::Refresh);
                }
            });
        // timed only if the timer runs (else the next command tries again)
        if timer.is_ok() {
            self.set_for = Some(until);
        }
    }
}

fn view_of(station: &Station) -> View {
    View {
        trajectory: station.trajectory(),
        status: station.status(),
        snapshot: Arc::new(station.snapshot()),
    }
}

fn publish(tx: &watch::Sender<View>, station: &Station) {
    let _ = tx.send(view_of(station));
}
