//! One task per station: cycles of a station are handled strictly in order, the solve runs on
//! the blocking pool, and stations never wait for each other.

use std::sync::Arc;

use tokio::sync::{mpsc, oneshot, watch};

use crate::protocol::{CycleMsg, ErrorCode, ErrorMsg, StatusMsg, TrajectoryMsg};
use crate::station::{Control, ControlError, Station, StationSnapshot};
use crate::storage::{AcceptedCycle, SharedStore, SqliteStore, Store};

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

type ControlReply = oneshot::Sender<Result<bool, ControlError>>;

enum Command {
    Submit(CycleMsg, oneshot::Sender<Result<TrajectoryMsg, ErrorMsg>>),
    RobotOnline(bool),
    Control(Control, String, ControlReply),
    Export(oneshot::Sender<SessionExport>),
}

/// Handle of a running station task.
#[derive(Clone)]
pub struct StationHandle {
    tx: mpsc::Sender<Command>,
    view: watch::Receiver<View>,
}

fn internal(message: String) -> ErrorMsg {
    ErrorMsg {
        code: ErrorCode::Storage,
        message,
        expected_cycle: None,
    }
}

impl StationHandle {
    /// Starts the task owning `station`, writing through the shared store.
    pub fn spawn(station: Station, store: SharedStore<SqliteStore>) -> Self {
        let (tx, mut rx) = mpsc::channel::<Command>(256);
        let (view_tx, view) = watch::channel(view_of(&station));
        tokio::spawn(async move {
            let mut slot = Some((station, store));
            while let Some(cmd) = rx.recv().await {
                let Some((mut station, mut store)) = slot.take() else {
                    break;
                };
                match cmd {
                    Command::Submit(msg, reply) => {
                        let joined = tokio::task::spawn_blocking(move || {
                            let r = station.submit(&msg, &mut store);
                            (station, store, r)
                        })
                        .await;
                        let Ok((st, sto, result)) = joined else {
                            let _ = reply.send(Err(internal("station task panicked".into())));
                            break;
                        };
                        station = st;
                        store = sto;
                        let result = result.map_err(|r| ErrorMsg {
                            code: r.code,
                            message: r.message,
                            expected_cycle: r.expected_cycle,
                        });
                        publish(&view_tx, &station);
                        let _ = reply.send(result);
                    }
                    Command::RobotOnline(online) => {
                        station.set_robot_online(online);
                        publish(&view_tx, &station);
                    }
                    Command::Control(command, user, reply) => {
                        let r = station.control(&command, &user, &mut store);
                        publish(&view_tx, &station);
                        let _ = reply.send(r);
                    }
                    Command::Export(reply) => {
                        // every cycle, from the store (memory holds only the latest)
                        let id = station.id().to_string();
                        let joined = tokio::task::spawn_blocking(move || {
                            let r = store.active_session(&id);
                            (store, r)
                        })
                        .await;
                        let Ok((sto, session)) = joined else { break };
                        store = sto;
                        if let Ok(Some(s)) = session {
                            let _ = reply.send(SessionExport {
                                session: s.id,
                                patient: station.config().spec.patient.clone(),
                                cycles: s.cycles,
                            });
                        }
                    }
                }
                slot = Some((station, store));
            }
        });
        Self { tx, view }
    }

    /// Submits a finished cycle; resolves once it is committed (or refused).
    pub async fn submit(&self, msg: CycleMsg) -> Result<TrajectoryMsg, ErrorMsg> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Command::Submit(msg, tx))
            .await
            .map_err(|_| internal("station task stopped".into()))?;
        rx.await
            .map_err(|_| internal("station task stopped".into()))?
    }

    /// Records robot presence.
    pub async fn robot_online(&self, online: bool) {
        let _ = self.tx.send(Command::RobotOnline(online)).await;
    }

    /// Applies a therapist's command on behalf of `user` (see [`Station::control`]); resolves
    /// once it is stored. `Ok(false)`: it changed nothing.
    pub async fn control(&self, command: Control, user: &str) -> Result<bool, ControlError> {
        let stopped =
            || ControlError::Store(crate::storage::StoreError("station task stopped".into()));
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Command::Control(command, user.to_string(), tx))
            .await
            .map_err(|_| stopped())?;
        rx.await.map_err(|_| stopped())?
    }

    /// Every accepted cycle of the active session, in order.
    pub async fn export(&self) -> Option<SessionExport> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(Command::Export(tx)).await.ok()?;
        rx.await.ok()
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
