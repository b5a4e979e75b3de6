//! Several `rehab-ilc serve` instances on one PostgreSQL database behind a `zenohd` router
//! (issue #13), all real: a throw-away PostgreSQL server (`common::postgres`), the router
//! binary, the service as child processes, and robots as Zenoh clients of the router.
//!
//! - Failover: two instances, four stations, robots running; the owner of a station is
//!   killed with SIGKILL 20 times (and restarted): no acknowledged cycle lost or duplicated,
//!   every station's trajectories identical to an uninterrupted run, failover time per kill
//!   printed (last answer before the kill -> first answer after it, at the robot).
//! - Fencing: an owner stopped with SIGSTOP past its lease loses its stations to the other
//!   instance; continued with SIGCONT it commits nothing for them and stops answering.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::postgres::PgCluster;
use common::retry::{ask, client, Refusals};
use common::serve::{serve, Served};
use common::zenohd::Router;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{ErrorCode, TrajectoryMsg};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::storage::PgSettings;

const STATIONS: [&str; 4] = ["s1", "s2", "s3", "s4"];
/// The robots' cycle period (a 7 s cycle compressed 35x).
const PERIOD: Duration = Duration::from_millis(200);

/// The configuration of instance `name` (`data_dir` unused on PostgreSQL).
/// The key the test's instances share (`[storage] instance_key_file`).
const INSTANCE_KEY: &str = "4f1c0b7e2a9d8c6b5a4f3e2d1c0b9a8f7e6d5c4b3a29181706f5e4d3c2b1a090";

fn instance_config(dir: &Path, name: &str, router: &str, db: &PgSettings, port: u16) -> PathBuf {
    let password = dir.join("pg-password");
    std::fs::write(&password, db.password.as_deref().unwrap_or_default()).unwrap();
    let key = dir.join("instance.key");
    std::fs::write(&key, format!("{INSTANCE_KEY}\n")).unwrap();
    let mut text = format!(
        "instance = {name:?}\ndata_dir = {:?}\n\
         [storage]\npostgres = {:?}\npassword_file = {password:?}\ninstance_key_file = {key:?}\n\
         [zenoh]\nmode = \"client\"\nlisten = []\nconnect = [{router:?}]\n\
         [dashboard]\nlisten = \"127.0.0.1:{port}\"\n",
        dir.join(name),
        db.conninfo,
    );
    for (i, id) in STATIONS.iter().enumerate() {
        text.push_str(&format!(
            "[[station]]\nid = \"{id}\"\npatient = \"P-{i:03}\"\n\
             [station.safety]\nlaw_deadline_ms = 20000\n"
        ));
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn start_instance(dir: &Path, name: &str, router: &Router, db: &PgSettings) -> Served {
    let (dir, name, router, db) = (
        dir.to_path_buf(),
        name.to_string(),
        router.endpoint(),
        db.clone(),
    );
    serve(&[], move |port| {
        instance_config(&dir, &name, &router, &db, port)
    })
}

/// The owner of each station's lease (unexpired ones).
fn owners(db: &PgSettings) -> BTreeMap<String, String> {
    let mut c = db.connect().unwrap();
    c.query(
        "SELECT station, owner FROM leases
         WHERE owner IS NOT NULL AND expires_at > EXTRACT(EPOCH FROM clock_timestamp())",
        &[],
    )
    .unwrap()
    .iter()
    .map(|r| (r.get(0), r.get(1)))
    .collect()
}

/// The stored cycle numbers of a station, in order.
fn stored_cycles(db: &PgSettings, station: &str) -> Vec<i64> {
    let mut c = db.connect().unwrap();
    c.query(
        "SELECT c.cycle FROM cycles c JOIN sessions s ON s.id = c.session
         WHERE s.station = $1 ORDER BY c.cycle",
        &[&station],
    )
    .unwrap()
    .iter()
    .map(|r| r.get(0))
    .collect()
}

/// Waits until `done` holds (polling), or panics after `within` saying `what`.
fn wait_until(within: Duration, what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + within;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Every answer a robot got: when, and the trajectory.
type Answers = Arc<Mutex<Vec<(Instant, TrajectoryMsg)>>>;

/// A robot on `station` until `stop`: runs each trajectory on its simulated patient (seed
/// `seed`) and records every answer.
async fn robot(
    station: &str,
    seed: u64,
    router: String,
    stop: Arc<AtomicBool>,
    log: Answers,
    refusals: Refusals,
) {
    let session = zenoh::open(client(&router)).await.unwrap();
    let _token = session
        .liveliness()
        .declare_token(format!("rehab/{station}/robot/{}", session.zid()))
        .await
        .unwrap();
    let mut trajectory = ask(
        &session,
        &format!("rehab/{station}/trajectory"),
        None,
        Some(&refusals),
    )
    .await
    .unwrap();
    log.lock()
        .unwrap()
        .push((Instant::now(), trajectory.clone()));
    let mut patient = patient(trajectory.ts, seed);
    let key = format!("rehab/{station}/cycle");
    while !stop.load(Ordering::SeqCst) {
        assert!(!trajectory.halt, "{station} halted: {trajectory:?}");
        let cycle = run_cycle(&mut patient, &trajectory);
        tokio::time::sleep(PERIOD).await;
        let payload = serde_json::to_string(&cycle).unwrap();
        trajectory = ask(&session, &key, Some(payload), Some(&refusals))
            .await
            .unwrap_or_else(|e| panic!("{station}: cycle {} refused: {e:?}", cycle.cycle));
        log.lock()
            .unwrap()
            .push((Instant::now(), trajectory.clone()));
    }
    let _ = session.close().await;
}

fn patient(ts: f64, seed: u64) -> LegPressPatient {
    LegPressPatient::new(
        KneeType::Normal,
        ts,
        SimulationOptions {
            seed,
            ..SimulationOptions::default()
        },
    )
}

/// The trajectories an uninterrupted station gives the same patient for `cycles` cycles.
fn uninterrupted(station: &str, patient_id: &str, seed: u64, cycles: usize) -> Vec<TrajectoryMsg> {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = common::station::spec(station, patient_id);
    spec.safety.law_deadline_ms = 20_000;
    let (mut st, mut store) = common::station::open(spec, &dir.path().join("ref.sqlite"));
    let mut p = patient(st.trajectory().ts, seed);
    let mut out = vec![st.trajectory()];
    for _ in 0..cycles {
        let c = run_cycle(&mut p, &st.trajectory());
        out.push(st.submit(&c, &mut store).unwrap());
    }
    out
}

struct Robots {
    runtime: tokio::runtime::Runtime,
    stop: Arc<AtomicBool>,
    logs: Vec<Answers>,
    refusals: Refusals,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Robots {
    fn start(router: &Router) -> Self {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let mut logs = Vec::new();
        let mut tasks = Vec::new();
        let refusals = Refusals::default();
        for (i, id) in STATIONS.iter().enumerate() {
            let log = Answers::default();
            logs.push(log.clone());
            tasks.push(runtime.spawn(robot(
                id,
                100 + i as u64,
                router.endpoint(),
                stop.clone(),
                log,
                refusals.clone(),
            )));
        }
        Self {
            runtime,
            stop,
            logs,
            refusals,
            tasks,
        }
    }

    fn answers(&self, i: usize) -> Vec<(Instant, TrajectoryMsg)> {
        self.logs[i].lock().unwrap().clone()
    }

    /// The last answer of station `i` before `t`, and the first after it.
    fn around(&self, i: usize, t: Instant) -> (Option<Instant>, Option<Instant>) {
        let a = self.answers(i);
        (
            a.iter().rev().map(|x| x.0).find(|x| *x <= t),
            a.iter().map(|x| x.0).find(|x| *x > t),
        )
    }

    fn stop(self) -> Vec<Vec<TrajectoryMsg>> {
        self.stop.store(true, Ordering::SeqCst);
        for t in self.tasks {
            self.runtime.block_on(t).expect("robot ran to the end");
        }
        self.logs
            .iter()
            .map(|l| l.lock().unwrap().iter().map(|x| x.1.clone()).collect())
            .collect()
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Checks what every robot was acknowledged against the database and an uninterrupted run.
fn check_nothing_lost(db: &PgSettings, answers: &[Vec<TrajectoryMsg>]) {
    for (i, id) in STATIONS.iter().enumerate() {
        let got = &answers[i];
        let acknowledged = got.len() - 1;
        let stored = stored_cycles(db, id);
        let expected: Vec<i64> = (1..=acknowledged as i64).collect();
        assert_eq!(stored, expected, "{id}: stored cycles = acknowledged ones");
        let reference = uninterrupted(id, &format!("P-{i:03}"), 100 + i as u64, acknowledged);
        let first = got.iter().zip(&reference).position(|(a, b)| a != b);
        if let Some(k) = first {
            let mut c = db.connect().unwrap();
            for r in c
                .query(
                    "SELECT c.cycle, c.learned, c.flag, c.instance, c.epoch, c.metrics FROM cycles c
                     JOIN sessions s ON s.id = c.session WHERE s.station = $1
                     AND c.cycle BETWEEN $2 AND $3 ORDER BY c.cycle",
                    &[id, &(k as i64 - 3), &(k as i64 + 1)],
                )
                .unwrap()
            {
                let (cy, l, f, i, e, m): (i64, bool, Option<String>, Option<String>, Option<i64>, String) =
                    (r.get(0), r.get(1), r.get(2), r.get(3), r.get(4), r.get(5));
                eprintln!("{id} cycle {cy}: learned {l} flag {f:?} by {i:?}/{e:?} {}", &m[..m.len().min(300)]);
            }
            for r in c
                .query(
                    "SELECT alarm, change, payload FROM alarm_log WHERE station = $1",
                    &[id],
                )
                .unwrap()
            {
                let (a, ch, p): (i64, String, String) = (r.get(0), r.get(1), r.get(2));
                eprintln!("{id} alarm {a} {ch} {p}");
            }
        }
        assert!(
            first.is_none(),
            "{id}: the trajectories differ from an uninterrupted run from cycle {first:?} on"
        );
    }
}

#[test]
fn killing_owners_loses_and_duplicates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cluster = PgCluster::start();
    let db = cluster.create_db("ha_failover");
    let router = Router::start();
    let mut instances = [
        start_instance(dir.path(), "a", &router, &db),
        start_instance(dir.path(), "b", &router, &db),
    ];
    let names = ["a", "b"];
    wait_until(Duration::from_secs(20), "all stations owned", || {
        owners(&db).len() == STATIONS.len()
    });
    let robots = Robots::start(&router);
    wait_until(Duration::from_secs(30), "robots running", || {
        (0..STATIONS.len()).all(|i| robots.answers(i).len() >= 3)
    });
    let mut failovers = Vec::new();
    let mut spreads = Vec::new();
    for kill in 0..20 {
        // both instances share the stations before each kill
        let mut o = BTreeMap::new();
        wait_until(Duration::from_secs(30), "stations spread over both", || {
            o = owners(&db);
            o.len() == STATIONS.len() && names.iter().all(|n| o.values().any(|v| v == n))
        });
        spreads.push(names.map(|n| o.values().filter(|v| *v == n).count()));
        let station = STATIONS[kill % STATIONS.len()];
        let victim = names.iter().position(|n| *n == o[station]).unwrap();
        let affected: Vec<usize> = (0..STATIONS.len())
            .filter(|i| o[STATIONS[*i]] == names[victim])
            .collect();
        std::thread::sleep(Duration::from_millis(150 + (37 * kill as u64) % 200));
        let killed_at = Instant::now();
        instances[victim].kill();
        wait_until(
            Duration::from_secs(30),
            "the stations answering again",
            || {
                affected
                    .iter()
                    .all(|&i| robots.around(i, killed_at).1.is_some())
            },
        );
        let worst = affected
            .iter()
            .map(|&i| {
                let (last, first) = robots.around(i, killed_at);
                (first.unwrap() - last.unwrap()).as_secs_f64()
            })
            .fold(0.0_f64, f64::max);
        eprintln!(
            "kill {:2}: instance {} ({} stations), failover {worst:.3} s",
            kill + 1,
            names[victim],
            affected.len()
        );
        failovers.push(worst);
        instances[victim].restart();
    }
    let answers = robots.stop();
    let mut sorted = failovers.clone();
    sorted.sort_by(f64::total_cmp);
    eprintln!(
        "failover over {} kills: p50 {:.3} s, p95 {:.3} s, max {:.3} s \
         (lease 1500 ms, renewal 250 ms; robot cycle period {} ms)",
        sorted.len(),
        percentile(&sorted, 0.5),
        percentile(&sorted, 0.95),
        sorted[sorted.len() - 1],
        PERIOD.as_millis()
    );
    eprintln!("stations per instance (a, b) before each kill: {spreads:?}");
    eprintln!(
        "cycles acknowledged: {:?}",
        answers.iter().map(|a| a.len() - 1).collect::<Vec<_>>()
    );
    // every kill was followed by a takeover (the goal of p95 <= 3 s is reported above)
    assert!(sorted[sorted.len() - 1] < 15.0);
    check_nothing_lost(&db, &answers);
}

#[test]
fn a_paused_owner_is_fenced_and_stops_answering() {
    let dir = tempfile::Builder::new()
        .prefix("ha-fencing-")
        .tempdir()
        .unwrap();
    eprintln!("logs in {}", dir.path().display());
    let cluster = PgCluster::start();
    let db = cluster.create_db("ha_fencing");
    let router = Router::start();
    let a = start_instance(dir.path(), "a", &router, &db);
    wait_until(Duration::from_secs(20), "a owns every station", || {
        owners(&db).len() == STATIONS.len()
    });
    let robots = Robots::start(&router);
    wait_until(Duration::from_secs(30), "robots running", || {
        (0..STATIONS.len()).all(|i| robots.answers(i).len() >= 3)
    });
    let _b = start_instance(dir.path(), "b", &router, &db);
    wait_until(Duration::from_secs(30), "b owns some stations", || {
        owners(&db).values().any(|o| o == "b")
    });
    let held_by_a: Vec<String> = owners(&db)
        .into_iter()
        .filter(|(_, o)| o == "a")
        .map(|(s, _)| s)
        .collect();
    assert!(!held_by_a.is_empty(), "the stations spread over both");
    a.signal("STOP");
    let stopped_at = Instant::now();
    // past a's lease (2 s), b takes a's stations and accepts their cycles
    wait_until(Duration::from_secs(30), "b owns every station", || {
        let o = owners(&db);
        o.len() == STATIONS.len() && o.values().all(|o| o == "b")
    });
    let taken: BTreeMap<String, usize> = held_by_a
        .iter()
        .map(|s| (s.clone(), stored_cycles(&db, s).len()))
        .collect();
    wait_until(
        Duration::from_secs(30),
        "b accepting a's stations' cycles",
        || {
            held_by_a
                .iter()
                .all(|s| stored_cycles(&db, s).len() >= taken[s] + 3)
        },
    );
    eprintln!(
        "a stopped; b took over {held_by_a:?} within {:.3} s",
        stopped_at.elapsed().as_secs_f64()
    );
    // a continues: whatever it still had queued under the leases it lost must not reach the
    // database (later, back among the live instances, it may be handed its stations again,
    // under a new epoch)
    let epochs: BTreeMap<String, i64> = {
        let mut c = db.connect().unwrap();
        held_by_a
            .iter()
            .map(|s| {
                let e: i64 = c
                    .query_one(
                        "SELECT max(c.epoch) FROM cycles c JOIN sessions s ON s.id = c.session
                         WHERE s.station = $1 AND c.instance = 'a'",
                        &[s],
                    )
                    .unwrap()
                    .get(0);
                (s.clone(), e)
            })
            .collect()
    };
    let under_lost_lease = || -> i64 {
        let mut c = db.connect().unwrap();
        epochs
            .iter()
            .map(|(s, e)| -> i64 {
                c.query_one(
                    "SELECT count(*) FROM cycles c JOIN sessions s ON s.id = c.session
                     WHERE s.station = $1 AND c.instance = 'a' AND c.epoch = $2",
                    &[s, e],
                )
                .unwrap()
                .get(0)
            })
            .sum()
    };
    let committed_by_a = under_lost_lease();
    a.signal("CONT");
    std::thread::sleep(Duration::from_secs(4));
    let answers = robots.stop();
    assert_eq!(
        under_lost_lease(),
        committed_by_a,
        "a committed nothing under the leases it lost"
    );
    // nothing answers stale: with the robots stopped, every query for a's former stations
    // gets the pending trajectory of the database (a stale owner would answer an older cycle)
    let pending: Vec<u64> = held_by_a
        .iter()
        .map(|s| stored_cycles(&db, s).last().copied().unwrap_or(0) as u64 + 1)
        .collect();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let session = zenoh::open(client(&router.endpoint())).await.unwrap();
        for (s, &pending) in held_by_a.iter().zip(&pending) {
            for _ in 0..20 {
                // this session is not the station's robot: the answer may be `station_busy`,
                // which names the pending cycle too
                let cycle = match ask(&session, &format!("rehab/{s}/trajectory"), None, None).await
                {
                    Ok(t) => Some(t.cycle),
                    Err(e) => e.expected_cycle,
                };
                assert_eq!(cycle, Some(pending), "{s}: answered by its current owner");
            }
        }
        let _ = session.close().await;
    });
    check_nothing_lost(&db, &answers);
}

#[test]
fn a_database_down_at_start_is_one_clear_line_and_exit_1() {
    let dir = tempfile::tempdir().unwrap();
    // a loopback port nobody listens on
    let port = common::ports::port();
    let config = dir.path().join("down.toml");
    std::fs::write(
        &config,
        format!(
            "instance = \"x\"\n[storage]\npostgres = \"host=127.0.0.1 port={port} user=rehab \
             dbname=rehab connect_timeout=2\"\n[zenoh]\nlisten = []\n[dashboard]\nenabled = \
             false\n[[station]]\nid = \"s1\"\n"
        ),
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["serve", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{stderr}");
    assert!(lines[0].contains("postgres: cannot connect"), "{stderr}");
}

/// Waits until `done` yields a value (polling), or panics after `within` saying `what`.
async fn eventually<T, F: std::future::Future<Output = Option<T>>>(
    within: Duration,
    what: &str,
    mut done: impl FnMut() -> F,
) -> T {
    let deadline = Instant::now() + within;
    loop {
        if let Some(v) = done().await {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The stations of a list of cards or statuses (`key` points at the id).
fn ids_of(list: &serde_json::Value, key: &str) -> Vec<String> {
    list.as_array()
        .unwrap()
        .iter()
        .map(|v| v.pointer(key).and_then(|s| s.as_str()).unwrap().to_string())
        .collect()
}

#[test]
fn either_dashboard_shows_and_controls_every_station() {
    use common::dashboard::{get_json, http, log_in, send};
    use rehab_ilc::accounts::{self, Role};
    use rehab_ilc::dashboard::instance_key::{InstanceKey, SignedParts};
    use rehab_ilc::host::ownership::preferred;
    use rehab_ilc::storage::PgStore;
    const PASSWORD: &str = "correct horse battery";

    let dir = tempfile::Builder::new()
        .prefix("ha-dashboard-")
        .tempdir()
        .unwrap();
    eprintln!("logs in {}", dir.path().display());
    let cluster = PgCluster::start();
    let db = cluster.create_db("ha_dashboard");
    let router = Router::start();
    let a = start_instance(dir.path(), "a", &router, &db);
    let b = start_instance(dir.path(), "b", &router, &db);
    // until the stations have settled where rendezvous hashing puts them (no hand-over under
    // way while the test runs)
    let settled: BTreeMap<String, String> = STATIONS
        .iter()
        .map(|s| (s.to_string(), preferred(s, ["a", "b"]).unwrap().to_string()))
        .collect();
    wait_until(
        Duration::from_secs(60),
        "stations settled on a and b",
        || owners(&db) == settled,
    );
    let mut store = PgStore::open(&db, None).unwrap();
    accounts::add_user(&mut store, "tess", Role::Therapist, PASSWORD, "test").unwrap();
    let on_b = settled
        .iter()
        .find(|(_, o)| *o == "b")
        .map(|(s, _)| s.clone())
        .expect("rendezvous hashing gives b a station of four");
    let (base_a, base_b) = (
        format!("http://127.0.0.1:{}", a.port),
        format!("http://127.0.0.1:{}", b.port),
    );
    let all: Vec<String> = STATIONS.iter().map(|s| s.to_string()).collect();
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let login = eventually(Duration::from_secs(20), "a's dashboard", || async {
            log_in(&base_a, "tess", PASSWORD).await.ok()
        })
        .await;
        // one login (in the shared database) is valid on both; both show every station
        for base in [&base_a, &base_b] {
            eventually(Duration::from_secs(20), "every station's card", || async {
                let cards = get_json(base, &login, "/api/overview").await;
                (ids_of(&cards, "/status/station") == all).then_some(())
            })
            .await;
            let statuses = get_json(base, &login, "/api/stations").await;
            assert_eq!(ids_of(&statuses, "/station"), all, "{base}");
        }
        // a control sent to a reaches b, which applies it
        let path = format!("/api/stations/{on_b}/control");
        let (status, answer) = send(
            reqwest::Method::POST,
            &base_a,
            Some(&login),
            &path,
            r#"{"action":"pause"}"#,
        )
        .await;
        assert_eq!(status, reqwest::StatusCode::OK, "{answer}");
        assert_eq!(answer["changed"], true);
        assert_eq!(answer["status"]["state"], "paused");
        let at_b = get_json(&base_b, &login, &format!("/api/stations/{on_b}")).await;
        assert_eq!(at_b["status"]["state"], "paused");
        // the CSRF rule holds across the hop: without the token, refused and not applied
        let (status, _) = send(reqwest::Method::POST, &base_a, None, &path, "{}").await;
        assert_eq!(status, reqwest::StatusCode::UNAUTHORIZED);
        let refused = http()
            .post(format!("{base_a}{path}"))
            .header("cookie", &login.cookie)
            .body(r#"{"action":"resume"}"#)
            .send()
            .await
            .unwrap();
        assert_eq!(refused.status(), reqwest::StatusCode::FORBIDDEN);
        // a client posing as an instance (it reaches b's dashboard port and has a login):
        // a claim to be forwarded without the instances' signature, with a signature of
        // another key, or with a replayed signature, is refused and not applied
        let key = dir.path().join("instance.key");
        let ours = InstanceKey::read(&key).unwrap();
        let theirs = dir.path().join("forger.key");
        std::fs::write(&theirs, "f".repeat(64)).unwrap();
        let forger = InstanceKey::read(&theirs).unwrap();
        let body = r#"{"action":"resume"}"#;
        let now = || {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_secs()
        };
        let signed = |k: &InstanceKey, method: &str, path: &str, body: &str| {
            k.sign(
                &SignedParts {
                    method,
                    path,
                    body: body.as_bytes(),
                    cookie: &login.cookie,
                    csrf: &login.csrf,
                },
                now(),
            )
        };
        let claim = |signature: Option<String>| {
            let mut r = http()
                .post(format!("{base_b}{path}"))
                .header("cookie", &login.cookie)
                .header("x-csrf-token", &login.csrf)
                .header("content-type", "application/json")
                .header("x-rehab-ilc-forwarded", "a")
                .body(body);
            if let Some(s) = signature {
                r = r.header("x-rehab-ilc-signature", s);
            }
            r.send()
        };
        for signature in [
            None,
            Some(signed(&forger, "POST", &path, body)),
            Some(signed(&ours, "POST", &path, r#"{"action":"halt"}"#)),
            Some("t=1,n=00,s=00".to_string()),
        ] {
            let r = claim(signature.clone()).await.unwrap();
            assert_eq!(r.status(), reqwest::StatusCode::FORBIDDEN, "{signature:?}");
        }
        let at_b = get_json(&base_b, &login, &format!("/api/stations/{on_b}")).await;
        assert_eq!(
            at_b["status"]["state"], "paused",
            "no forged request applied"
        );
        // the instances' own signature is good once; its replay is refused
        let good = signed(&ours, "POST", &path, body);
        let r = claim(Some(good.clone())).await.unwrap();
        assert_eq!(r.status(), reqwest::StatusCode::OK);
        let r = claim(Some(good)).await.unwrap();
        assert_eq!(r.status(), reqwest::StatusCode::FORBIDDEN, "a replay");
        let log = std::fs::read_to_string(dir.path().join("b.log")).unwrap_or_default();
        assert!(
            log.contains("claiming to be forwarded"),
            "b logs the refusals: {log}"
        );
        // a forwarded request is never forwarded again: a does not host b's station
        let station = format!("/api/stations/{on_b}");
        let hop = http()
            .get(format!("{base_a}{station}"))
            .header("cookie", &login.cookie)
            .header("x-csrf-token", &login.csrf)
            .header("x-rehab-ilc-forwarded", "b")
            .header("x-rehab-ilc-signature", signed(&ours, "GET", &station, ""))
            .send()
            .await
            .unwrap();
        assert_eq!(hop.status(), reqwest::StatusCode::SERVICE_UNAVAILABLE);
        // a's overview stream carries every station's card, b's included
        let mut events = http()
            .get(format!("{base_a}/api/overview/events"))
            .header("cookie", &login.cookie)
            .send()
            .await
            .unwrap();
        let mut seen = std::collections::BTreeSet::new();
        let mut text = String::new();
        let deadline = Instant::now() + Duration::from_secs(20);
        while seen.len() < STATIONS.len() {
            assert!(Instant::now() < deadline, "cards seen: {seen:?}");
            let chunk = tokio::time::timeout(Duration::from_secs(20), events.chunk())
                .await
                .expect("an event")
                .unwrap()
                .expect("the stream goes on");
            text.push_str(&String::from_utf8_lossy(&chunk));
            for line in text.lines().filter_map(|l| l.strip_prefix("data: ")) {
                if let Ok(card) = serde_json::from_str::<serde_json::Value>(line) {
                    if let Some(id) = card.pointer("/status/station").and_then(|s| s.as_str()) {
                        seen.insert(id.to_string());
                    }
                }
            }
        }
    });
    // applied and audited once, by the owner
    let mut c = db.connect().unwrap();
    let rows = c
        .query(
            "SELECT action FROM audit WHERE station = $1 AND actor = 'tess'",
            &[&on_b],
        )
        .unwrap();
    let actions: Vec<String> = rows.iter().map(|r| r.get(0)).collect();
    assert_eq!(actions, ["pause", "resume"], "the audit trail of {on_b}");
    drop((a, b));
}

#[test]
fn a_database_lost_mid_session_refuses_with_storage_and_recovers() {
    let dir = tempfile::Builder::new()
        .prefix("ha-db-lost-")
        .tempdir()
        .unwrap();
    eprintln!("logs in {}", dir.path().display());
    let cluster = PgCluster::start();
    let db = cluster.create_db("ha_db_lost");
    let router = Router::start();
    let mut a = start_instance(dir.path(), "a", &router, &db);
    wait_until(Duration::from_secs(20), "a owns every station", || {
        owners(&db).len() == STATIONS.len()
    });
    let robots = Robots::start(&router);
    wait_until(Duration::from_secs(30), "robots running", || {
        (0..STATIONS.len()).all(|i| robots.answers(i).len() >= 3)
    });
    cluster.stop();
    let lost = Instant::now();
    // past the lease: the instance refuses with `storage`, then stops answering
    std::thread::sleep(Duration::from_secs(5));
    let answered_while_down: Vec<usize> = (0..STATIONS.len())
        .map(|i| {
            let a = robots.answers(i);
            a.iter()
                .filter(|x| x.0 > lost + Duration::from_millis(500))
                .count()
        })
        .collect();
    cluster.restart();
    let back = Instant::now();
    wait_until(
        Duration::from_secs(60),
        "every station answering again",
        || {
            (0..STATIONS.len())
                .all(|i| robots.answers(i).iter().filter(|x| x.0 > back).count() >= 3)
        },
    );
    let recovery: Vec<f64> = (0..STATIONS.len())
        .map(|i| {
            let (_, first) = robots.around(i, back);
            first.unwrap().duration_since(back).as_secs_f64()
        })
        .collect();
    let refusals: Vec<ErrorCode> = robots
        .refusals
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, _)| *t > lost && *t < back)
        .map(|(_, c)| *c)
        .collect();
    eprintln!(
        "database down {:.1} s: {} refusals while down, first answers {recovery:.2?} s after it \
         returned",
        back.duration_since(lost).as_secs_f64(),
        refusals.len()
    );
    assert!(
        refusals.contains(&ErrorCode::Storage),
        "robots were told `storage` while the database was down: {refusals:?}"
    );
    assert_eq!(
        answered_while_down,
        vec![0; STATIONS.len()],
        "nothing is acknowledged while the database is down"
    );
    assert!(
        a.wait_exit(Duration::ZERO).is_none(),
        "the instance kept running"
    );
    let answers = robots.stop();
    check_nothing_lost(&db, &answers);
}

#[test]
fn instances_with_different_layouts_refuse_to_share_a_database() {
    let dir = tempfile::Builder::new()
        .prefix("ha-layout-")
        .tempdir()
        .unwrap();
    let cluster = PgCluster::start();
    let db = cluster.create_db("ha_layout");
    let router = Router::start();
    let _a = start_instance(dir.path(), "a", &router, &db);
    wait_until(Duration::from_secs(20), "a owns every station", || {
        owners(&db).len() == STATIONS.len()
    });
    let b = instance_config(
        dir.path(),
        "b",
        &router.endpoint(),
        &db,
        common::ports::port(),
    );
    let same = std::fs::read_to_string(&b).unwrap();
    for (what, text) in [
        (
            "another station list",
            format!("{same}[[station]]\nid = \"s5\"\npatient = \"P-005\"\n"),
        ),
        (
            "other device limits",
            same.replace(
                "[storage]",
                "[device]\nalpha = [-3.0, 3.0]\ny = [0.6, 0.85]\nalpha_rate = 0.4\n\
                 y_rate = 0.03\n[storage]",
            ),
        ),
    ] {
        std::fs::write(&b, text).unwrap();
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
            .args(["serve", "--config"])
            .arg(&b)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        let status = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break status;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                panic!("{what}: b did not refuse to start");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut stderr = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
        assert_eq!(status.code(), Some(1), "{what}: {stderr}");
        let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        assert_eq!(lines.len(), 1, "{what}: one line: {stderr}");
        assert!(
            lines[0].contains("instance \"a\" serves a different station list or device limits"),
            "{what}: {stderr}"
        );
    }
    // a was not disturbed
    assert_eq!(owners(&db).len(), STATIONS.len());
    assert!(owners(&db).values().all(|o| o == "a"));
}
