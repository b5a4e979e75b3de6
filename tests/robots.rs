//! One robot per station, over real Zenoh sessions: the first robot to announce itself is
//! served; a second controller (a spare left running, a copied configuration) is refused
//! with `station_busy` and raises a high alarm; the binding moves only when the first robot
//! is gone or a therapist releases it, and survives a restart of the service.

mod common;

use std::time::Duration;

use common::dashboard::{get_page, log_in, send};
use common::service::{add_account, config, session, Running};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{
    AlarmCode, AlarmPriority, ErrorCode, ErrorMsg, StatusMsg, TrajectoryMsg,
};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::station::Control;

/// A robot controller: a Zenoh session with its liveliness token, naming itself on queries.
struct Robot {
    session: zenoh::Session,
    token: Option<zenoh::liveliness::LivelinessToken>,
    id: String,
}

impl Robot {
    /// A robot named by its Zenoh session id (new at every start).
    async fn announce(port: u16, station: &str) -> Self {
        let session = session(port).await;
        let id = session.zid().to_string();
        Self::declare(session, station, id).await
    }

    /// A robot with a stable id, as `rehab-ilc robot --robot-id` runs.
    async fn announce_as(port: u16, station: &str, id: &str) -> Self {
        Self::declare(session(port).await, station, id.to_string()).await
    }

    async fn declare(session: zenoh::Session, station: &str, id: String) -> Self {
        let token = session
            .liveliness()
            .declare_token(format!("rehab/{station}/robot/{id}"))
            .await
            .unwrap();
        Self {
            session,
            token: Some(token),
            id,
        }
    }

    fn id(&self) -> String {
        self.id.clone()
    }

    /// Gone without undeclaring its token (killed): the session closes.
    async fn vanish(self) {
        self.session.close().await.unwrap();
    }

    /// A query naming this robot (or nobody): `Ok(payload)` or the refusal.
    async fn ask(
        &self,
        key: &str,
        payload: Option<String>,
        named: bool,
    ) -> Result<String, ErrorMsg> {
        for _ in 0..50 {
            let mut g = self.session.get(key).timeout(Duration::from_secs(5));
            if named {
                g = g.attachment(self.id());
            }
            if let Some(p) = payload.clone() {
                g = g.payload(p);
            }
            if let Ok(reply) = g.await.unwrap().recv_async().await {
                return match reply.result() {
                    Ok(s) => Ok(String::from_utf8(s.payload().to_bytes().into_owned()).unwrap()),
                    Err(e) => Err(serde_json::from_slice(&e.payload().to_bytes()).unwrap()),
                };
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        panic!("no answer on {key}");
    }

    async fn trajectory(&self) -> Result<TrajectoryMsg, ErrorMsg> {
        self.ask("rehab/s1/trajectory", None, true)
            .await
            .map(|p| serde_json::from_str(&p).unwrap())
    }

    /// Runs the trajectory `t` and submits the cycle.
    async fn submit(&self, t: &TrajectoryMsg) -> Result<TrajectoryMsg, ErrorMsg> {
        let mut p = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
        let c = run_cycle(&mut p, t);
        self.ask(
            "rehab/s1/cycle",
            Some(serde_json::to_string(&c).unwrap()),
            true,
        )
        .await
        .map(|p| serde_json::from_str(&p).unwrap())
    }

    async fn leave(mut self) {
        if let Some(t) = self.token.take() {
            t.undeclare().await.unwrap();
        }
        self.session.close().await.unwrap();
    }
}

/// The station's status once it satisfies `ok`, waiting up to 15 s: a robot that opened its
/// session while the service was down reconnects on Zenoh's back-off (gaps growing to 4 s)
/// before its token can reach the station.
async fn status_until(run: &Running, what: &str, ok: impl Fn(&StatusMsg) -> bool) -> StatusMsg {
    let deadline = std::time::Instant::now() + Duration::from_secs(15);
    while std::time::Instant::now() < deadline {
        let st = run.service.station("s1").unwrap().view().status;
        if ok(&st) {
            return st;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!(
        "{what}: {:?}",
        run.service.station("s1").unwrap().view().status
    );
}

/// The last entry of station s1's audit trail in the service's database in `dir`.
fn last_audit(dir: &std::path::Path) -> rehab_ilc::storage::AuditEntry {
    let audit = rehab_ilc::storage::Store::audit_trail(
        &mut common::station::store(&dir.join(rehab_ilc::app::DATABASE)),
        Some("s1"),
    )
    .unwrap();
    audit.last().unwrap().clone()
}

fn busy(st: &StatusMsg) -> bool {
    st.alarms
        .iter()
        .any(|a| a.code == AlarmCode::StationBusy && a.active)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_robot_is_refused_until_the_first_is_gone_or_released() {
    let dir = tempfile::tempdir().unwrap();
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let port = run.zenoh_port;
    let first = Robot::announce(port, "s1").await;
    let st = status_until(&run, "first bound", |s| s.robot_online).await;
    assert_eq!(st.robot, Some(first.id()));
    let t1 = first.trajectory().await.unwrap();
    let t2 = first.submit(&t1).await.unwrap();

    // a spare controller announces itself: high alarm, and every query of it is refused
    let spare = Robot::announce(port, "s1").await;
    let st = status_until(&run, "busy alarm", busy).await;
    let alarm = st
        .alarms
        .iter()
        .find(|a| a.code == AlarmCode::StationBusy)
        .unwrap();
    assert_eq!(alarm.priority, AlarmPriority::High);
    assert!(alarm.message.contains(&spare.id()), "{}", alarm.message);
    assert_eq!(st.robot, Some(first.id()), "the binding stays");
    let before = run.service.station("s1").unwrap().view();
    assert_eq!(
        spare.trajectory().await.unwrap_err().code,
        ErrorCode::StationBusy
    );
    assert_eq!(
        spare.submit(&t2).await.unwrap_err().code,
        ErrorCode::StationBusy
    );
    // a query that does not name its robot is refused as well
    let anonymous = spare.ask("rehab/s1/trajectory", None, false).await;
    assert_eq!(anonymous.unwrap_err().code, ErrorCode::StationBusy);
    let after = run.service.station("s1").unwrap().view();
    assert_eq!(after.trajectory, before.trajectory, "nothing changed");
    assert_eq!(after.snapshot.recent.len(), before.snapshot.recent.len());
    // the bound robot is served on
    let t3 = first.submit(&t2).await.unwrap();
    assert_eq!(t3.cycle, 3);

    // a therapist releases it: the spare is served, the first one is refused now
    let h = run.service.station("s1").unwrap();
    assert!(h.control(Control::Release, "tom").await.unwrap());
    let st = h.view().status;
    assert_eq!(st.robot, Some(spare.id()));
    assert!(busy(&st), "two robots are still there");
    assert_eq!(
        first.trajectory().await.unwrap_err().code,
        ErrorCode::StationBusy
    );
    let t = spare.trajectory().await.unwrap();
    assert_eq!(t, t3, "the spare continues the session");
    let e = last_audit(dir.path());
    assert_eq!(
        (e.user.as_str(), e.action.as_str().as_str()),
        ("tom", "release")
    );
    assert_eq!(
        (e.old.as_str(), e.new.as_str()),
        (first.id().as_str(), spare.id().as_str())
    );

    // the released robot leaves: one robot left, the alarm's condition ends (latched: shown
    // until acknowledged)
    first.leave().await;
    let st = status_until(&run, "busy ended", |s| !busy(s)).await;
    assert!(st
        .alarms
        .iter()
        .any(|a| a.code == AlarmCode::StationBusy && !a.active));
    assert!(st.robot_online);
    spare.submit(&t3).await.unwrap();

    // the binding survives a restart: a newcomer announcing itself first is not served
    let cfg = run.config.clone();
    run.stop().await;
    let newcomer = Robot::announce(port, "s1").await;
    let run = Running::restart(&cfg).await;
    let st = status_until(&run, "newcomer seen", busy).await;
    assert_eq!(st.robot, Some(spare.id()));
    assert_eq!(
        newcomer.trajectory().await.unwrap_err().code,
        ErrorCode::StationBusy
    );
    assert_eq!(spare.trajectory().await.unwrap().cycle, 4);
    // the bound robot is gone: the newcomer takes over
    spare.leave().await;
    let newcomer_id = newcomer.id();
    let st = status_until(&run, "moved", |s| {
        s.robot.as_deref() == Some(newcomer_id.as_str())
    })
    .await;
    assert!(st.robot_online && !busy(&st));
    assert_eq!(newcomer.trajectory().await.unwrap().cycle, 4);
    newcomer.leave().await;
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_only_robot_present_cannot_be_released() {
    let dir = tempfile::tempdir().unwrap();
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let only = Robot::announce(run.zenoh_port, "s1").await;
    status_until(&run, "bound", |s| s.robot_online).await;
    let h = run.service.station("s1").unwrap();
    match h.control(Control::Release, "tom").await {
        Err(rehab_ilc::station::ControlError::Refused { field, .. }) => {
            assert_eq!(field, "release")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(h.view().status.robot, Some(only.id()));
    only.leave().await;
    let st = status_until(&run, "unbound", |s| s.robot.is_none()).await;
    assert!(!st.robot_online);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_restarted_with_its_stable_id_is_served_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let port = run.zenoh_port;
    let old = Robot::announce_as(port, "s1", "arm-7").await;
    status_until(&run, "bound", |s| s.robot_online).await;
    let t2 = old.submit(&old.trajectory().await.unwrap()).await.unwrap();
    // the controller restarts: its new session announces the same id before the old one's
    // token is gone
    let new = Robot::announce_as(port, "s1", "arm-7").await;
    old.vanish().await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let st = status_until(&run, "still served", |s| s.robot_online).await;
    assert_eq!(st.robot.as_deref(), Some("arm-7"));
    assert!(
        !st.alarms.iter().any(|a| a.code == AlarmCode::RobotOffline),
        "{:?}",
        st.alarms
    );
    assert_eq!(new.submit(&t2).await.unwrap().cycle, 3);
    new.leave().await;
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_station_that_expects_a_robot_serves_it_alone_and_admins_change_it() {
    let dir = tempfile::tempdir().unwrap();
    add_account(
        dir.path(),
        "ada",
        rehab_ilc::accounts::Role::Admin,
        "correct horse battery",
    );
    add_account(
        dir.path(),
        "tom",
        rehab_ilc::accounts::Role::Therapist,
        "correct horse battery",
    );
    let run = Running::start(|port| {
        let mut cfg = config(dir.path(), port, &["s1"]);
        cfg.stations[0].robot = Some("arm-1".into());
        cfg
    })
    .await;
    let port = run.zenoh_port;
    // another robot announces itself first: never bound, refused, alarmed
    let other = Robot::announce_as(port, "s1", "arm-2").await;
    let st = status_until(&run, "busy", busy).await;
    assert_eq!(st.robot.as_deref(), Some("arm-1"));
    assert!(!st.robot_online);
    assert_eq!(
        other.trajectory().await.unwrap_err().code,
        ErrorCode::StationBusy
    );
    let expected = Robot::announce_as(port, "s1", "arm-1").await;
    status_until(&run, "expected online", |s| s.robot_online).await;
    let t2 = expected
        .submit(&expected.trajectory().await.unwrap())
        .await
        .unwrap();
    // a release does not hand the station to the other robot
    let h = run.service.station("s1").unwrap();
    assert!(h.control(Control::Release, "tom").await.is_err());

    // only an admin names another robot (audited); a therapist gets 403
    let base = run.base.clone();
    let tom = log_in(&base, "tom", "correct horse battery").await.unwrap();
    let body = r#"{"action": "robot", "robot": "arm-2"}"#;
    let path = "/api/stations/s1/control";
    let (code, _) = send(reqwest::Method::POST, &base, Some(&tom), path, body).await;
    assert_eq!(code, reqwest::StatusCode::FORBIDDEN);
    // the station page offers the form to admins only
    assert!(!get_page(&base, &tom, "/stations/s1")
        .await
        .contains(r#"id="robot-form""#));
    let bad = r#"{"action": "robot", "robot": "=HYPERLINK(1)"}"#;
    let ada = log_in(&base, "ada", "correct horse battery").await.unwrap();
    assert!(get_page(&base, &ada, "/stations/s1")
        .await
        .contains(r#"id="robot-form""#));
    let (code, _) = send(reqwest::Method::POST, &base, Some(&ada), path, bad).await;
    assert_eq!(code, reqwest::StatusCode::UNPROCESSABLE_ENTITY);
    let (code, answer) = send(reqwest::Method::POST, &base, Some(&ada), path, body).await;
    assert_eq!(code, reqwest::StatusCode::OK, "{answer}");
    assert_eq!(answer["status"]["robot"], "arm-2");
    assert_eq!(
        expected.submit(&t2).await.unwrap_err().code,
        ErrorCode::StationBusy
    );
    assert_eq!(other.submit(&t2).await.unwrap().cycle, 3);
    let e = last_audit(dir.path());
    assert_eq!(
        (e.user.as_str(), e.action.as_str().as_str()),
        ("ada", "robot")
    );
    assert_eq!(
        (e.old.as_str(), e.new.as_str()),
        ("robot arm-1", "robot arm-2")
    );

    // the admin's choice survives a restart
    let cfg = run.config.clone();
    run.stop().await;
    let run = Running::restart(&cfg).await;
    let st = status_until(&run, "restored", |s| s.robot_online).await;
    assert_eq!(st.robot.as_deref(), Some("arm-2"));
    other.leave().await;
    expected.leave().await;
    run.stop().await;
}
