//! A commit that fails leaves the station as it was: the same submission, retried once the
//! database works again, gives the trajectory an undisturbed station gives.

mod common;

use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{AlarmCode, CycleMsg, ErrorCode, LearningState, TrajectoryMsg};
use rehab_ilc::station::Station;
use rehab_ilc::storage::chain::{ChainHead, ChainRow};
use rehab_ilc::storage::{
    AcceptedCycle, AlarmEvent, AuditEntry, Effect, NewSession, Store, StoreError, StoredSession,
};

/// The real store with a switch that makes commits fail (a full disk, say).
struct Flaky<S> {
    inner: S,
    fail: bool,
}

impl<S: Store> Store for Flaky<S> {
    fn config(&mut self, s: &str) -> Result<Option<String>, StoreError> {
        self.inner.config(s)
    }
    fn record_config(&mut self, s: &str, c: &str, by: &str) -> Result<(), StoreError> {
        self.inner.record_config(s, c, by)
    }
    fn state(&mut self, s: &str) -> Result<Option<LearningState>, StoreError> {
        self.inner.state(s)
    }
    fn overrides(&mut self, s: &str) -> Result<Option<String>, StoreError> {
        self.inner.overrides(s)
    }
    fn record_action(
        &mut self,
        a: &AuditEntry,
        e: &[Effect<'_>],
    ) -> Result<Option<i64>, StoreError> {
        self.inner.record_action(a, e)
    }
    fn audit_trail(&mut self, s: Option<&str>) -> Result<Vec<AuditEntry>, StoreError> {
        self.inner.audit_trail(s)
    }
    fn chain_rows(
        &mut self,
        c: Option<&str>,
    ) -> Result<(Vec<ChainRow>, Vec<ChainHead>), StoreError> {
        self.inner.chain_rows(c)
    }
    fn record_system(&mut self, station: &str, effects: &[Effect<'_>]) -> Result<(), StoreError> {
        self.inner.record_system(station, effects)
    }
    fn robot_binding(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.inner.robot_binding(station)
    }
    fn alarm_log(&mut self, station: &str) -> Result<Vec<AlarmEvent>, StoreError> {
        self.inner.alarm_log(station)
    }
    fn active_session(&mut self, s: &str) -> Result<Option<StoredSession>, StoreError> {
        self.inner.active_session(s)
    }
    fn has_sessions(&mut self, s: &str) -> Result<bool, StoreError> {
        self.inner.has_sessions(s)
    }
    fn start_session(&mut self, s: &str, start: &NewSession<'_>) -> Result<i64, StoreError> {
        self.inner.start_session(s, start)
    }
    fn reissue(&mut self, session: i64, t: &TrajectoryMsg) -> Result<(), StoreError> {
        self.inner.reissue(session, t)
    }
    fn commit_cycle(
        &mut self,
        session: i64,
        c: &AcceptedCycle,
        next: &TrajectoryMsg,
        alarms: &[AlarmEvent],
        action: Option<(&AuditEntry, &[Effect<'_>])>,
    ) -> Result<(), StoreError> {
        if self.fail {
            return Err(StoreError("disk full".into()));
        }
        self.inner.commit_cycle(session, c, next, alarms, action)
    }
}

fn station(dir: &std::path::Path, name: &str) -> (Station, Flaky<impl Store>) {
    let mut store = Flaky {
        inner: common::station::store(&dir.join(name)),
        fail: false,
    };
    let st = common::station::open_on(common::station::spec("s", "P-001"), &mut store);
    (st, store)
}

fn run(p: &mut LegPressPatient, t: &TrajectoryMsg) -> CycleMsg {
    rehab_ilc::robot::run_cycle(p, t)
}

#[test]
fn a_failed_commit_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (mut flaky, mut store) = station(dir.path(), "a.sqlite");
    let (mut steady, mut store2) = station(dir.path(), "b.sqlite");
    let mut p1 = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default());
    let mut p2 = p1.clone();
    let (mut t1, mut t2) = (flaky.trajectory(), steady.trajectory());
    for cycle in 1..=4 {
        let (m1, m2) = (run(&mut p1, &t1), run(&mut p2, &t2));
        if cycle == 2 {
            store.fail = true;
            let before = flaky.status();
            let err = flaky.submit(&m1, &mut store).unwrap_err();
            assert_eq!(err.code, ErrorCode::Storage);
            // nothing changed but the ward's alarm, shown at once
            let mut after = flaky.status();
            let shown: Vec<AlarmCode> = after.alarms.iter().map(|a| a.code).collect();
            assert_eq!(shown, [AlarmCode::StorageFailed]);
            (after.alarms, after.alarm_signal) = (Vec::new(), None);
            assert_eq!(after, before);
            assert_eq!(flaky.trajectory(), t1);
            store.fail = false;
        }
        t1 = flaky.submit(&m1, &mut store).unwrap();
        if cycle == 2 {
            // storing works again: the alarm ends, and its raise and end are on the record
            assert!(flaky.status().alarms.is_empty(), "{:?}", flaky.status());
            let log = store.alarm_log("s").unwrap();
            assert_eq!(log.len(), 2, "{log:?}");
        }
        t2 = steady.submit(&m2, &mut store2).unwrap();
        assert_eq!(t1, t2, "cycle {cycle}");
    }
    assert_eq!(flaky.accepted().len(), 4);
}

#[test]
fn a_long_session_stays_small_in_memory_and_reopens_identically() {
    let dir = tempfile::tempdir().unwrap();
    let (mut long, mut store) = station(dir.path(), "long.sqlite");
    let (mut reopened, mut store2) = station(dir.path(), "reopened.sqlite");
    let mut p1 = LegPressPatient::new(KneeType::Varus, 0.1, SimulationOptions::default());
    let mut p2 = p1.clone();
    let (mut t1, mut t2) = (long.trajectory(), reopened.trajectory());
    for cycle in 1..=150 {
        let (m1, m2) = (run(&mut p1, &t1), run(&mut p2, &t2));
        t1 = long.submit(&m1, &mut store).unwrap();
        t2 = reopened.submit(&m2, &mut store2).unwrap();
        assert_eq!(t1, t2, "cycle {cycle}");
        if cycle % 50 == 0 {
            // a restart rebuilds the trimmed in-memory state from the store
            drop(reopened);
            (reopened, store2) = station(dir.path(), "reopened.sqlite");
            assert_eq!(reopened.trajectory(), t2);
        }
    }
    assert!(long.accepted().len() <= 2 * rehab_ilc::station::KEEP_CYCLES);
    assert_eq!(
        long.snapshot().metrics.len(),
        150.min(rehab_ilc::station::METRICS_HISTORY)
    );
    assert_eq!(
        store.active_session("s").unwrap().unwrap().cycles.len(),
        150
    );
}
