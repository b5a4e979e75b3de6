//! The station service over real Zenoh sessions on TCP loopback.

mod common;

use std::path::Path;
use std::time::Duration;

use common::service::{config, get, offline, restart, robot, session, start, until_unbound};

use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::{AlarmCode, CycleMsg, ErrorCode, ErrorMsg, StatusMsg, TrajectoryMsg};
use rehab_ilc::robot::run_robot;

async fn status(s: &zenoh::Session, station: &str) -> StatusMsg {
    serde_json::from_str(
        &get(s, &format!("rehab/{station}/status"), None)
            .await
            .unwrap(),
    )
    .unwrap()
}

/// Whether `station`'s status over Zenoh satisfies `ok` within 10 s (a liveliness token's
/// appearance or removal reaches the station some time after it is declared).
async fn status_within(s: &zenoh::Session, station: &str, ok: impl Fn(&StatusMsg) -> bool) -> bool {
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while std::time::Instant::now() < deadline {
        if ok(&status(s, station).await) {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    false
}

fn cycles_in_db(dir: &Path) -> i64 {
    common::service_db(dir)
        .query_row("SELECT COUNT(*) FROM cycles", [], |r| r.get(0))
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_over_the_network_equals_the_offline_run() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &["normal"])).await;
    let report = run_robot(&robot("normal", KneeType::Normal, 6, 42, port))
        .await
        .unwrap();
    assert_eq!(report.accepted, 6);
    let expected = offline("normal", "P-000", KneeType::Normal, 6, 42);
    assert_eq!(
        report.trajectories, expected,
        "network and offline trajectories differ"
    );
    // learning happened: the moment fell from the first cycle
    let s = session(port).await;
    let st = status(&s, "normal").await;
    assert_eq!(st.cycle, 7);
    assert!(st.last.unwrap().max_abs_m < 1.0);
    assert_eq!(cycles_in_db(dir.path()), 6);
    // every submission carried the force plate's reading, one value per sample
    let payloads: Vec<String> = {
        let db = common::service_db(dir.path());
        let mut q = db
            .prepare("SELECT payload FROM cycles ORDER BY cycle")
            .unwrap();
        let rows = q
            .query_map([], |r| r.get(0))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        rows
    };
    for p in &payloads {
        let c: CycleMsg = serde_json::from_str(p).unwrap();
        let force = c.force.expect("the virtual robot sends the plate force");
        assert_eq!(force.len(), c.m.len());
        assert!(
            force.iter().all(|f| (500.0..1500.0).contains(f)),
            "{force:?}"
        );
    }
    s.close().await.unwrap();
    service.close().await;
}

fn cycle_msg(t: &TrajectoryMsg) -> CycleMsg {
    let n = t.alpha.len();
    CycleMsg {
        cycle: t.cycle,
        alpha: t.alpha.clone(),
        y: t.y.clone(),
        m: vec![5.0; n],
        theta: vec![-50.0; n],
        aborted: false,
        force: None,
    }
}

fn code(r: Result<String, ErrorMsg>) -> (ErrorCode, Option<u64>) {
    let e = r.expect_err("expected a refusal");
    (e.code, e.expected_cycle)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_submissions_get_typed_errors_and_leave_other_stations_alone() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &["alpha-1", "beta-2"])).await;
    // station beta-2 learns with a virtual robot while alpha-1 is bombarded
    let beta_opts = robot("beta-2", KneeType::Valgus, 8, 7, port);
    let beta = tokio::spawn(async move { run_robot(&beta_opts).await });
    let s = session(port).await;
    let key = "rehab/alpha-1/cycle";
    let t1: TrajectoryMsg =
        serde_json::from_str(&get(&s, "rehab/alpha-1/trajectory", None).await.unwrap()).unwrap();
    assert_eq!((t1.cycle, t1.alpha.len(), t1.halt), (1, 71, false));
    let before = status(&s, "alpha-1").await;

    assert_eq!(
        code(get(&s, key, Some("{not json".into())).await).0,
        ErrorCode::Malformed
    );
    let mut short = cycle_msg(&t1);
    short.m.pop();
    assert_eq!(
        code(get(&s, key, Some(serde_json::to_string(&short).unwrap())).await).0,
        ErrorCode::BadLength
    );
    let short_force = CycleMsg {
        force: Some(vec![1000.0; t1.alpha.len() - 1]),
        ..cycle_msg(&t1)
    };
    assert_eq!(
        code(get(&s, key, Some(serde_json::to_string(&short_force).unwrap())).await).0,
        ErrorCode::BadLength
    );
    let mut ahead = cycle_msg(&t1);
    ahead.cycle = 5;
    assert_eq!(
        code(get(&s, key, Some(serde_json::to_string(&ahead).unwrap())).await),
        (ErrorCode::WrongCycle, Some(1))
    );
    assert_eq!(
        code(
            get(
                &s,
                "rehab/nobody/cycle",
                Some(serde_json::to_string(&cycle_msg(&t1)).unwrap())
            )
            .await
        )
        .0,
        ErrorCode::UnknownStation
    );
    // every refusal changed nothing
    assert_eq!(status(&s, "alpha-1").await, before);
    assert_eq!(
        get(&s, "rehab/alpha-1/trajectory", None).await.unwrap(),
        serde_json::to_string(&t1).unwrap()
    );

    // accept cycle 1; a retry of the same payload gets the same trajectory, a different one is refused
    let good = serde_json::to_string(&cycle_msg(&t1)).unwrap();
    let t2 = get(&s, key, Some(good.clone())).await.unwrap();
    assert_eq!(get(&s, key, Some(good)).await.unwrap(), t2);
    let mut other = cycle_msg(&t1);
    other.m[0] = 4.0;
    assert_eq!(
        code(get(&s, key, Some(serde_json::to_string(&other).unwrap())).await),
        (ErrorCode::Duplicate, Some(2))
    );
    // a stale cycle number
    let mut stale = cycle_msg(&t1);
    stale.cycle = 0;
    assert_eq!(
        code(get(&s, key, Some(serde_json::to_string(&stale).unwrap())).await),
        (ErrorCode::WrongCycle, Some(2))
    );
    assert_eq!(status(&s, "alpha-1").await.cycle, 2);

    let report = beta.await.unwrap().unwrap();
    assert_eq!(
        report.trajectories,
        offline("beta-2", "P-001", KneeType::Valgus, 8, 7)
    );
    // one accepted cycle of alpha-1, eight of beta-2; the retry was not stored twice
    assert_eq!(cycles_in_db(dir.path()), 9);
    s.close().await.unwrap();
    service.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_presence_follows_its_liveliness_token() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &["s1"])).await;
    let s = session(port).await;
    assert!(!status(&s, "s1").await.robot_online);
    let robot = session(port).await;
    let token = robot
        .liveliness()
        .declare_token(format!("rehab/s1/robot/{}", robot.zid()))
        .await
        .unwrap();
    assert!(
        status_within(&s, "s1", |st| st.robot_online).await,
        "robot never appeared"
    );
    // the service's own token is visible too
    let replies = s.liveliness().get("rehab/service/*").await.unwrap();
    let found = replies.recv_async().await.unwrap();
    assert_eq!(
        found.result().unwrap().key_expr().as_str(),
        "rehab/service/main"
    );
    token.undeclare().await.unwrap();
    assert!(
        status_within(&s, "s1", |st| !st.robot_online).await,
        "robot never disappeared"
    );
    robot.close().await.unwrap();
    s.close().await.unwrap();
    service.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deviating_applied_input_is_recorded_but_not_learned_and_halt_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &["dev"])).await;
    let s = session(port).await;
    let key = "rehab/dev/cycle";
    let t1: TrajectoryMsg =
        serde_json::from_str(&get(&s, "rehab/dev/trajectory", None).await.unwrap()).unwrap();
    let mut msg = cycle_msg(&t1);
    msg.alpha[30] += 0.2; // the robot did not follow the trajectory
    let t2: TrajectoryMsg = serde_json::from_str(
        &get(&s, key, Some(serde_json::to_string(&msg).unwrap()))
            .await
            .unwrap(),
    )
    .unwrap();
    assert_eq!(t2.cycle, 2);
    assert_eq!(
        (&t2.alpha, &t2.y),
        (&t1.alpha, &t1.y),
        "nothing learned: the trajectory repeats"
    );
    let st = status(&s, "dev").await;
    assert!(!st.last.as_ref().unwrap().learned);
    assert!(st
        .alarms
        .iter()
        .any(|a| a.code == AlarmCode::InputDeviation));
    assert_eq!(cycles_in_db(dir.path()), 1, "the flagged cycle is recorded");

    // halt: the trajectory says halt at the hold pose, submissions are refused
    service
        .station("dev")
        .unwrap()
        .control(rehab_ilc::station::Control::Halt, "test")
        .await
        .unwrap();
    let h: TrajectoryMsg =
        serde_json::from_str(&get(&s, "rehab/dev/trajectory", None).await.unwrap()).unwrap();
    assert!(h.halt);
    assert!(h.alpha.iter().all(|&a| a == t2.alpha[0]) && h.y.iter().all(|&y| y == t2.y[0]));
    let next = cycle_msg(&t2);
    assert_eq!(
        code(get(&s, key, Some(serde_json::to_string(&next).unwrap())).await),
        (ErrorCode::Halted, Some(2))
    );
    assert_eq!(cycles_in_db(dir.path()), 1);
    s.close().await.unwrap();
    service.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tightened_limits_after_a_restart_reissue_the_pending_trajectory_within_them() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &["tight"])).await;
    run_robot(&robot("tight", KneeType::Varus, 2, 1, port))
        .await
        .unwrap();
    // closed before the robot's token is seen gone, the service would keep it bound (stored)
    // across the restart, and refuse the next robot `station_busy` until a therapist releases it
    until_unbound(&service, "tight").await;
    let before = service.station("tight").unwrap().view().trajectory;
    let peak = before.alpha.iter().fold(0.0_f64, |m, a| m.max(a.abs()));
    assert!(
        peak > 0.5,
        "the varus knee needs alpha beyond 0.5 deg, got {peak}"
    );
    service.close().await;

    let mut tighter = config(dir.path(), port, &["tight"]);
    tighter.stations[0].limits = Some(rehab_ilc::problem::LimitsSpec {
        alpha: [-0.5, 0.5],
        y: [0.655, 0.8],
        alpha_rate: 0.3,
        y_rate: 0.02,
    });
    let service = restart(&tighter).await;
    let view = service.station("tight").unwrap().view();
    assert_eq!(
        view.trajectory.cycle, before.cycle,
        "same cycle after the restart"
    );
    assert!(view.trajectory.alpha.iter().all(|a| a.abs() <= 0.5 + 1e-12));
    assert!(view
        .status
        .alarms
        .iter()
        .any(|a| a.code == AlarmCode::TrajectoryReissued));
    // and the robot keeps going within the new limits
    let report = run_robot(&robot("tight", KneeType::Varus, 2, 1, port))
        .await
        .unwrap();
    for t in &report.trajectories {
        assert!(
            t.alpha.iter().all(|a| a.abs() <= 0.5 + 1e-9),
            "cycle {}",
            t.cycle
        );
    }
    service.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_start_on_a_taken_port_is_retried_on_a_fresh_one() {
    let dir = tempfile::tempdir().unwrap();
    // someone else listens on the port the first attempt gets
    let taken = common::ports::port();
    let _squatter = std::net::TcpListener::bind(("127.0.0.1", taken)).unwrap();
    let mut attempts = Vec::new();
    let (service, port) = start(|port| {
        attempts.push(port);
        let port = if attempts.len() == 1 { taken } else { port };
        config(dir.path(), port, &["s1"])
    })
    .await;
    assert_eq!(
        attempts.len(),
        2,
        "one refused start, then one on a fresh port"
    );
    assert_ne!(port, taken);
    let s = session(port).await;
    assert_eq!(status(&s, "s1").await.cycle, 1, "the service answers there");
    s.close().await.unwrap();
    service.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_implausible_or_non_finite_measurement_over_zenoh_halts_the_station_with_an_alarm() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) =
        start(|port| config(dir.path(), port, &["nan-1", "wild-2", "force-3"])).await;
    let s = session(port).await;
    // a JSON null stands for a value that is not finite; 250 Nm is beyond any knee; a null in
    // the plate force is no milder
    let t1: TrajectoryMsg =
        serde_json::from_str(&get(&s, "rehab/nan-1/trajectory", None).await.unwrap()).unwrap();
    let nan = serde_json::to_string(&cycle_msg(&t1))
        .unwrap()
        .replacen("5.0", "null", 1);
    let mut wild = cycle_msg(&t1);
    wild.m[10] = 250.0;
    let wild = serde_json::to_string(&wild).unwrap();
    let t3: TrajectoryMsg =
        serde_json::from_str(&get(&s, "rehab/force-3/trajectory", None).await.unwrap()).unwrap();
    let mut force = vec![1000.0; t3.alpha.len()];
    force[20] = f64::NAN;
    let force = serde_json::to_string(&CycleMsg {
        force: Some(force),
        ..cycle_msg(&t3)
    })
    .unwrap();
    assert!(force.contains("1000.0,null,1000.0"), "{force}");
    for (station, payload) in [("nan-1", nan), ("wild-2", wild), ("force-3", force)] {
        let reply: TrajectoryMsg = serde_json::from_str(
            &get(&s, &format!("rehab/{station}/cycle"), Some(payload))
                .await
                .expect("a hazard is answered with the halt trajectory, not a refusal"),
        )
        .unwrap();
        assert!(reply.halt, "{station}");
        let st = status(&s, station).await;
        assert_eq!(
            st.state,
            rehab_ilc::protocol::LearningState::Halted,
            "{station}"
        );
        assert_eq!(st.alarms[0].code, AlarmCode::ImplausibleMeasurement);
        assert_eq!(
            st.alarms[0].priority,
            rehab_ilc::protocol::AlarmPriority::High
        );
        let fetched: TrajectoryMsg = serde_json::from_str(
            &get(&s, &format!("rehab/{station}/trajectory"), None)
                .await
                .unwrap(),
        )
        .unwrap();
        assert!(fetched.halt, "{station}: the robot must not move on");
    }
    // both recorded as evidence, neither learned
    let learned: Vec<(String, i64)> = {
        let db = common::service_db(dir.path());
        let mut q = db
            .prepare(
                "SELECT s.station, c.learned FROM cycles c JOIN sessions s ON s.id = c.session
                 ORDER BY s.station",
            )
            .unwrap();
        let rows = q
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        rows
    };
    assert_eq!(
        learned,
        vec![
            ("force-3".into(), 0),
            ("nan-1".into(), 0),
            ("wild-2".into(), 0)
        ]
    );
    s.close().await.unwrap();
    service.close().await;
}

/// All replies to one query, until the querier's timeout ends it (none merged: Zenoh's
/// default consolidation would show two replies on one key as one).
async fn replies(s: &zenoh::Session, key: &str, payload: Option<String>) -> Vec<String> {
    let mut g = s
        .get(key)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(2));
    if let Some(p) = payload {
        g = g.payload(p);
    }
    let replies = g.await.unwrap();
    let mut all = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        all.push(match reply.result() {
            Ok(sample) => String::from_utf8(sample.payload().to_bytes().into_owned()).unwrap(),
            Err(e) => String::from_utf8(e.payload().to_bytes().into_owned()).unwrap(),
        });
    }
    all
}

/// Zenoh hands a query to every matching queryable of the service's session: the station's
/// own and the catch-all one. Only one of them answers, so a cycle is taken once, not twice.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_query_is_answered_once() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &["s1"])).await;
    let s = session(port).await;
    let t: TrajectoryMsg =
        serde_json::from_str(&get(&s, "rehab/s1/trajectory", None).await.unwrap()).unwrap();
    assert_eq!(replies(&s, "rehab/s1/trajectory", None).await.len(), 1);
    assert_eq!(replies(&s, "rehab/s1/status", None).await.len(), 1);
    let cycle = serde_json::to_string(&cycle_msg(&t)).unwrap();
    let answers = replies(&s, "rehab/s1/cycle", Some(cycle)).await;
    assert_eq!(answers.len(), 1, "{answers:?}");
    let next: TrajectoryMsg = serde_json::from_str(&answers[0]).unwrap();
    assert_eq!(next.cycle, t.cycle + 1);
    let unknown = replies(&s, "rehab/nowhere/trajectory", None).await;
    assert_eq!(unknown.len(), 1, "{unknown:?}");
    let e: ErrorMsg = serde_json::from_str(&unknown[0]).unwrap();
    assert_eq!(e.code, ErrorCode::UnknownStation);
    s.close().await.unwrap();
    service.close().await;
}

/// A cycle too large to decode on Zenoh's own thread (2801 samples, about 90 kB) is decoded
/// on the blocking pool and answered like any other.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_large_cycle_is_answered_like_a_small_one() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| {
        let mut c = config(dir.path(), port, &["fine"]);
        c.stations[0].samples = 2801;
        c.stations[0].ts = 0.0025;
        c
    })
    .await;
    let s = session(port).await;
    let t: TrajectoryMsg =
        serde_json::from_str(&get(&s, "rehab/fine/trajectory", None).await.unwrap()).unwrap();
    assert_eq!(t.alpha.len(), 2801);
    let cycle = serde_json::to_string(&cycle_msg(&t)).unwrap();
    assert!(cycle.len() > 64 << 10, "{} bytes", cycle.len());
    let answers = replies(&s, "rehab/fine/cycle", Some(cycle)).await;
    assert_eq!(answers.len(), 1, "{answers:?}");
    let next: TrajectoryMsg = serde_json::from_str(&answers[0]).unwrap();
    assert_eq!(next.cycle, t.cycle + 1);
    s.close().await.unwrap();
    service.close().await;
}
