//! A station's thread and the answers it delivers (`host::StationHandle`): a callback
//! submission is answered in order with the station's other commands, exactly as an awaited
//! one, and a submission the station can no longer take is still answered (`internal`), so a
//! robot's query never waits for a reply that cannot come.

mod common;

use std::sync::mpsc;
use std::time::Duration;

use rehab_ilc::host::StationHandle;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{CycleMsg, ErrorCode, ErrorMsg, TrajectoryMsg};
use rehab_ilc::robot::run_cycle;

type Answer = Result<TrajectoryMsg, ErrorMsg>;

fn handle(dir: &std::path::Path) -> StationHandle {
    let (station, store) =
        common::station::open(common::station::spec("s1", "P-001"), &dir.join("db.sqlite"));
    StationHandle::spawn(station, store)
}

/// What a normal knee gives on the station's first trajectory.
fn first_cycle(h: &StationHandle) -> CycleMsg {
    let first = h.view().trajectory;
    let mut patient =
        LegPressPatient::new(KneeType::Normal, first.ts, SimulationOptions::default());
    run_cycle(&mut patient, &first)
}

/// Submits `msg` through the callback path; the answer arrives on the returned channel.
fn submit_then(h: &StationHandle, msg: CycleMsg) -> mpsc::Receiver<Answer> {
    let (tx, rx) = mpsc::channel();
    h.submit_then(msg, None, move |answer| {
        let _ = tx.send(answer);
    });
    rx
}

fn answer(rx: &mpsc::Receiver<Answer>) -> Answer {
    rx.recv_timeout(Duration::from_secs(20))
        .expect("every submission is answered")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn callback_submissions_are_answered_in_order_as_awaited_ones_are() {
    let dir = tempfile::tempdir().unwrap();
    let h = handle(dir.path());
    let cycle1 = first_cycle(&h);
    // queued back to back: the accepted cycle, its retry, a cycle from the future
    let mut future = cycle1.clone();
    future.cycle += 5;
    let answers = [
        submit_then(&h, cycle1.clone()),
        submit_then(&h, cycle1.clone()),
        submit_then(&h, future),
    ];
    let next = answer(&answers[0]).expect("a valid first cycle is accepted");
    assert_eq!(next.cycle, cycle1.cycle + 1);
    assert_eq!(
        answer(&answers[1]).expect("a resent cycle gets the same answer"),
        next
    );
    let refused = answer(&answers[2]).expect_err("a cycle out of order is refused");
    assert_eq!(refused.code, ErrorCode::WrongCycle);
    assert_eq!(refused.expected_cycle, Some(next.cycle));
    // the view the callback's answer reports is already published
    assert_eq!(h.view().trajectory, next);
    // an awaited submission of the retry sees the same
    assert_eq!(h.submit(cycle1, None).await.unwrap(), next);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_submission_to_a_stopped_station_is_answered_internal() {
    let dir = tempfile::tempdir().unwrap();
    let h = handle(dir.path());
    let cycle1 = first_cycle(&h);
    h.stop().await;
    let refused = answer(&submit_then(&h, cycle1.clone())).expect_err("the station is gone");
    assert_eq!(refused.code, ErrorCode::Internal);
    let awaited = h
        .submit(cycle1, None)
        .await
        .expect_err("the station is gone");
    assert_eq!(awaited.code, ErrorCode::Internal);
}

/// The robot's live samples may carry the plate force (display only): they reach the live
/// trace as without it, a `null` force sample (a broken sensor's) costing nothing of M.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_samples_with_the_plate_force_reach_the_trace() {
    let dir = tempfile::tempdir().unwrap();
    let h = handle(dir.path());
    let cycle = h.view().trajectory.cycle;
    for (text, m) in [
        (
            format!(
                r#"{{"cycle": {cycle}, "first": 0, "m": [0.25, 0.5], "force": [1001.5, 998.0]}}"#
            ),
            vec![0.25, 0.5],
        ),
        (
            format!(r#"{{"cycle": {cycle}, "first": 2, "m": [0.75], "force": [null]}}"#),
            vec![0.25, 0.5, 0.75],
        ),
        (
            format!(r#"{{"cycle": {cycle}, "first": 3, "m": [1.0]}}"#),
            vec![0.25, 0.5, 0.75, 1.0],
        ),
    ] {
        let msg: rehab_ilc::protocol::LiveMsg =
            rehab_ilc::protocol::decode_strict(text.as_bytes()).unwrap();
        assert!(h.live(&msg), "{text}");
        assert_eq!(h.live_trace().m, m, "{text}");
    }
    let msg: rehab_ilc::protocol::LiveMsg = rehab_ilc::protocol::decode_strict(
        br#"{"cycle": 1, "first": 0, "m": [1.0], "force": [2.0]}"#,
    )
    .unwrap();
    assert_eq!(msg.force, Some(vec![2.0]));
}
