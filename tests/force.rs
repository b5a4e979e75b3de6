//! The plate's measured normal force in the station protocol (issue #25, part 1):
//! `CycleMsg.force` [N], optional, one value per sample. A cycle with it is accepted, stored
//! with it, and its record reaches the law with it, after a restart too; a force of the wrong
//! length is a protocol mistake (`bad_length`, nothing changes); a non-finite or implausible
//! force is a hazard like an implausible M (`implausible_measurement`, halt, kept as evidence).

mod common;

use std::path::Path;
use std::sync::{Arc, Mutex};

use nalgebra::DVector;
use rehab_ilc::law::{LawError, LawName, LearningLaw, StepContext, StepOutcome};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{AlarmCode, CycleMsg, ErrorCode, LearningState, TrajectoryMsg};
use rehab_ilc::station::{Station, FORCE_RANGE};
use rehab_ilc::storage::Store;

/// The plate force of every record of each history a law was given, in order.
type Seen = Arc<Mutex<Vec<Vec<Option<DVector<f64>>>>>>;

/// A law that notes the force of every record it is given, then steps as `inner`.
struct Recording {
    inner: Box<dyn LearningLaw>,
    seen: Seen,
}

impl LearningLaw for Recording {
    fn kind(&self) -> LawName {
        self.inner.kind()
    }
    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError> {
        let forces = ctx.history.iter().map(|r| r.force.clone()).collect();
        self.seen.lock().unwrap().push(forces);
        self.inner.next_input(ctx)
    }
}

/// Puts a [`Recording`] of the station's configured law in place of its law.
fn record_law(st: &mut Station) -> Seen {
    let seen = Seen::default();
    let inner = st.config().law.build();
    st.replace_law(Box::new(Recording {
        inner,
        seen: Arc::clone(&seen),
    }));
    seen
}

fn open(db: &Path) -> (Station, impl Store) {
    common::station::open(common::station::spec("s", "P-001"), db)
}

fn patient() -> LegPressPatient {
    LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default())
}

/// The cycle the virtual robot submits for `t`: with the force plate's reading.
fn run(p: &mut LegPressPatient, t: &TrajectoryMsg) -> CycleMsg {
    let c = rehab_ilc::robot::run_cycle(p, t);
    let force = c
        .force
        .as_ref()
        .expect("the virtual robot measures the force");
    assert_eq!(force.len(), c.m.len());
    assert!(force
        .iter()
        .all(|f| (FORCE_RANGE.0..=FORCE_RANGE.1).contains(f)));
    c
}

fn stored_cycles(db: &Path) -> i64 {
    common::sql(db)
        .query_row("SELECT COUNT(*) FROM cycles", [], |r| r.get(0))
        .unwrap()
}

/// What the learner's record of `c` holds as its force: the submitted values, an aborted
/// cycle's last one held to the end of the horizon of `samples`.
fn as_recorded(c: &CycleMsg, samples: usize) -> DVector<f64> {
    let f = c.force.as_ref().unwrap();
    DVector::from_fn(samples, |k, _| {
        f.get(k).copied().unwrap_or(*f.last().unwrap())
    })
}

#[test]
fn a_cycle_with_its_plate_force_is_stored_and_learned_from_with_it_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let (restarted_db, steady_db) = (dir.path().join("a.sqlite"), dir.path().join("b.sqlite"));
    let (mut restarted, mut store_a) = open(&restarted_db);
    let (mut steady, mut store_b) = open(&steady_db);
    let n = restarted.trajectory().alpha.len();
    let (mut p1, mut p2) = (patient(), patient());
    let mut sent = Vec::new();
    for cycle in 1..=2 {
        let (mut c1, mut c2) = (
            run(&mut p1, &restarted.trajectory()),
            run(&mut p2, &steady.trajectory()),
        );
        if cycle == 2 {
            // broken off: the force is cut with the other arrays
            (c1, c2) = (c1.broken_off(40), c2.broken_off(40));
            assert_eq!(c1.force.as_ref().unwrap().len(), 40);
        }
        let t1 = restarted.submit(&c1, &mut store_a).unwrap();
        let t2 = steady.submit(&c2, &mut store_b).unwrap();
        assert_eq!(t1, t2, "cycle {cycle}");
        assert!(
            restarted.accepted().last().unwrap().learned,
            "cycle {cycle}"
        );
        if cycle == 1 {
            // a retry must be the same cycle, its force included
            assert_eq!(restarted.submit(&c1, &mut store_a).unwrap(), t1);
            let mut other = c1.clone();
            other.force.as_mut().unwrap()[10] += 1.0;
            let without = CycleMsg {
                force: None,
                ..c1.clone()
            };
            for changed in [other, without] {
                let e = restarted.submit(&changed, &mut store_a).unwrap_err();
                assert_eq!(e.code, ErrorCode::Duplicate, "{}", e.message);
            }
        }
        sent.push(c1);
    }
    // the store gives the force back as it was sent
    drop(restarted);
    drop(store_a);
    let (mut restarted, mut store_a) = open(&restarted_db);
    let kept: Vec<_> = restarted.accepted().iter().map(|c| c.msg.clone()).collect();
    assert_eq!(kept, sent, "stored as submitted, the force included");
    assert_eq!(restarted.trajectory(), steady.trajectory());

    // the law of the reopened station sees the records an uninterrupted one sees, forces in
    let (seen_a, seen_b) = (record_law(&mut restarted), record_law(&mut steady));
    let c3 = run(&mut p1, &restarted.trajectory());
    let t3a = restarted.submit(&c3, &mut store_a).unwrap();
    let t3b = steady
        .submit(&run(&mut p2, &steady.trajectory()), &mut store_b)
        .unwrap();
    assert_eq!(t3a, t3b, "a restart learns the same");
    let (a, b) = (seen_a.lock().unwrap(), seen_b.lock().unwrap());
    assert_eq!(*a, *b);
    let history = a.last().expect("the law stepped");
    sent.push(c3);
    let expected: Vec<_> = sent.iter().map(|c| Some(as_recorded(c, n))).collect();
    assert_eq!(*history, expected);
}

#[test]
fn a_cycle_without_the_plate_force_is_learned_from_without_one() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db.sqlite");
    let (mut st, mut store) = open(&db);
    let seen = record_law(&mut st);
    let mut p = patient();
    let c = CycleMsg {
        force: None,
        ..run(&mut p, &st.trajectory())
    };
    assert!(
        !serde_json::to_string(&c).unwrap().contains("force"),
        "an absent force is not sent"
    );
    let next = st.submit(&c, &mut store).unwrap();
    assert!(!next.halt);
    assert!(st.accepted()[0].learned);
    assert_eq!(seen.lock().unwrap().as_slice(), &[vec![None]]);
    drop(st);
    let (st, _store) = open(&db);
    assert_eq!(st.accepted()[0].msg.force, None);
}

#[test]
fn a_plate_force_of_the_wrong_length_is_refused_and_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db.sqlite");
    let (mut st, mut store) = open(&db);
    let mut p = patient();
    let full = run(&mut p, &st.trajectory());
    let resized = |c: &CycleMsg, len: usize| {
        let mut c = c.clone();
        c.force.as_mut().unwrap().resize(len, 1000.0);
        c
    };
    let cut = full.clone().broken_off(30);
    let before = (st.status(), st.trajectory());
    for bad in [
        resized(&full, 70),
        resized(&full, 72),
        resized(&full, 0),
        resized(&cut, 31),
        resized(&cut, 29),
    ] {
        let e = st.submit(&bad, &mut store).unwrap_err();
        assert_eq!(e.code, ErrorCode::BadLength, "{}", e.message);
        assert!(
            e.message.contains("force"),
            "names the field: {}",
            e.message
        );
        assert_eq!((st.status(), st.trajectory()), before, "{}", e.message);
        assert!(st.accepted().is_empty());
    }
    assert_eq!(stored_cycles(&db), 0, "nothing stored");
    // the same cycle with its force of the right length is accepted
    assert!(!st.submit(&full, &mut store).unwrap().halt);
    assert_eq!(stored_cycles(&db), 1);
}

#[test]
fn an_implausible_plate_force_halts_and_is_kept_as_evidence_across_a_restart() {
    // at the edges of the plausible range the force is fine; beyond them a hazard
    for (value, hazard) in [
        (FORCE_RANGE.0, false),
        (FORCE_RANGE.1, false),
        (-0.5, true),
        (FORCE_RANGE.1 + 1.0, true),
        (1e6, true),
        (f64::NAN, true),
        (f64::INFINITY, true),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("db.sqlite");
        let (mut st, mut store) = open(&db);
        let mut c = run(&mut patient(), &st.trajectory());
        c.force.as_mut().unwrap()[7] = value;
        // as the robot sends it: a non-finite value is a JSON null
        let sent: CycleMsg =
            rehab_ilc::protocol::decode_strict(serde_json::to_string(&c).unwrap().as_bytes())
                .unwrap();
        let reply = st.submit(&sent, &mut store).unwrap();
        assert_eq!(reply.halt, hazard, "{value}");
        if !hazard {
            assert!(st.accepted()[0].learned, "{value}");
            continue;
        }
        let status = st.status();
        assert_eq!(status.state, LearningState::Halted, "{value}");
        assert_eq!(status.alarms[0].code, AlarmCode::ImplausibleMeasurement);
        assert!(
            status.alarms[0].message.contains("force[7]"),
            "{value}: {}",
            status.alarms[0].message
        );
        drop(st);
        let (st, _store) = open(&db);
        assert_eq!(st.status().state, LearningState::Halted, "{value}");
        assert!(st.trajectory().halt);
        let kept = &st.accepted()[0];
        assert!(!kept.learned);
        let f = kept.msg.force.as_ref().unwrap()[7];
        // a non-finite reading travels as null and is kept as NaN
        let raw = if value.is_finite() { value } else { f64::NAN };
        assert_eq!(
            f.to_bits(),
            raw.to_bits(),
            "the raw reading is the evidence: {f} for {value}"
        );
    }
}
