//! One task per station: cycles of a station are handled strictly in order, the solve runs on
//! the blocking pool, and stations never wait for each other.

use tokio::sync::{mpsc, oneshot, watch};

use crate::protocol::{CycleMsg, ErrorCode, ErrorMsg, LearningState, StatusMsg, TrajectoryMsg};
use crate::station::Station;
use crate::storage::{SharedStore, SqliteStore};

/// What readers see of a station without waiting for its queue.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Trajectory to run next.
    pub trajectory: TrajectoryMsg,
    /// Status.
    pub status: StatusMsg,
}

enum Command {
    Submit(CycleMsg, oneshot::Sender<Result<TrajectoryMsg, ErrorMsg>>),
    RobotOnline(bool),
    SetState(LearningState, String, oneshot::Sender<Result<(), String>>),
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
        let (view_tx, view) = watch::channel(View {
            trajectory: station.trajectory(),
            status: station.status(),
        });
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
                    Command::SetState(state, by, reply) => {
                        let r = station
                            .set_state(state, &by, &mut store)
                            .map_err(|e| e.to_string());
                        publish(&view_tx, &station);
                        let _ = reply.send(r);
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

    /// Pauses, resumes or halts the station.
    pub async fn set_state(&self, state: LearningState, by: &str) -> Result<(), String> {
        let (tx, rx) = oneshot::channel();
        self.tx
            .send(Command::SetState(state, by.to_string(), tx))
            .await
            .map_err(|_| "station task stopped".to_string())?;
        rx.await.map_err(|_| "station task stopped".to_string())?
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

fn publish(tx: &watch::Sender<View>, station: &Station) {
    let _ = tx.send(View {
        trajectory: station.trajectory(),
        status: station.status(),
    });
}
