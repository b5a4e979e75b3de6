//! A new patient's calibration through the real service (issue #25): a therapist starts a
//! session over HTTP, the station's first trajectory over Zenoh is the calibration cycle, a
//! restart of the service while it is pending sends it again, a virtual robot (a Zenoh peer
//! on TCP loopback) runs it at a light push and then the loaded cycles, every cycle with its
//! measured plate force; the fit is shown in the station's status and kept with the
//! patient's session.

mod common;

use common::dashboard::{get_json, log_in, send};
use common::service::{add_account, config, robot, session, trajectory, Running};
use rehab_ilc::accounts::Role;
use rehab_ilc::app::DATABASE;
use rehab_ilc::plant::KneeType;
use rehab_ilc::robot::run_robot;
use rehab_ilc::storage::Store;
use reqwest::{Method, StatusCode};

const PASSWORD: &str = "correct horse battery";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_patient_calibrates_over_zenoh_across_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "anna", Role::Therapist, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1"]);
        c.stations[0].patient = None;
        c
    })
    .await;
    let anna = log_in(&run.base, "anna", PASSWORD).await.unwrap();
    let (s, v) = send(
        Method::POST,
        &run.base,
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "P-501"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let (s, v) = send(
        Method::POST,
        &run.base,
        Some(&anna),
        "/api/stations/s1/session",
        r#"{"patient": "P-501"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["warm_start"]["calibration"], true, "{v}");
    assert_eq!(v["status"]["calibrating"], true);

    // the pending calibration over Zenoh, and again after a restart of the service
    let z = session(run.zenoh_port).await;
    let pending = trajectory(&z, "s1").await;
    z.close().await.unwrap();
    assert!(pending.calibration && !pending.halt && pending.cycle == 1);
    assert!(pending.alpha.iter().all(|a| a.abs() <= 0.5 + 1e-12));
    let cfg = run.config.clone();
    run.stop().await;
    let run = Running::restart(&cfg).await;
    let z = session(run.zenoh_port).await;
    assert_eq!(
        trajectory(&z, "s1").await,
        pending,
        "sent again after the restart"
    );
    z.close().await.unwrap();

    // a robot runs it at a light push, then four loaded cycles
    let report = run_robot(&robot("s1", KneeType::Valgus, 5, 7, run.zenoh_port))
        .await
        .unwrap();
    assert_eq!(report.accepted, 5);
    let t = &report.trajectories;
    assert!(t[0].calibration);
    assert!(t[1..].iter().all(|t| !t.calibration && !t.halt), "{t:?}");
    let anna = log_in(&run.base, "anna", PASSWORD).await.unwrap();
    let st = get_json(&run.base, &anna, "/api/stations/s1").await;
    assert_eq!(st["status"]["calibrating"], false);
    let fit = &st["status"]["calibration"];
    let gain = fit["gain_per_newton"].as_f64().expect("a fit") * 1000.0;
    assert!((-20.0..-4.0).contains(&gain), "{fit}");
    assert!(fit["r_squared"].as_f64().unwrap() >= 0.8);
    assert_eq!(
        st["status"]["progress"]["repetition"], 5,
        "four repetitions ran: the calibration is none"
    );
    let p = get_json(&run.base, &anna, "/api/patients/P-501").await;
    let session = &p["sessions"][0];
    assert_eq!(session["calibration_cycles"], 1, "{session}");
    assert_eq!(&session["calibration"]["fit"], fit);
    let first = session["first_max_abs_m_nm"].as_f64().unwrap();
    assert!(first < 3.0, "first loaded cycle max |M| {first} Nm");
    let light = session["calibration_max_abs_m_nm"].as_f64().unwrap();
    eprintln!("calibration gain {gain:.2} Nm/deg at 1000 N, calibration max |M| {light:.2} Nm, first loaded {first:.2} Nm");
    run.stop().await;

    // every cycle was stored with the plate force the robot measured; the calibration's at
    // a light push
    let mut store = common::station::store(&dir.path().join(DATABASE));
    let stored = store.active_session("s1").unwrap().unwrap();
    let mean = |c: &rehab_ilc::storage::AcceptedCycle| {
        let f = c.msg.force.as_ref().expect("the measured force");
        f.iter().sum::<f64>() / f.len() as f64
    };
    assert_eq!(stored.cycles.len(), 5);
    let light_force = mean(&stored.cycles[0]);
    for c in &stored.cycles[1..] {
        assert!(mean(c) > 1.5 * light_force, "{} vs {light_force}", mean(c));
    }
}
