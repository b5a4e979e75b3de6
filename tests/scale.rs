//! Scale (issue #13), on demand: 1000 stations over two `rehab-ilc serve` instances on one
//! PostgreSQL database, next to the same 1000 stations on one instance with SQLite, all
//! behind a real `zenohd` router; virtual robots submit a cycle per station every
//! `SCALE_PERIOD_S` seconds. Prints the committed cycles per second and the
//! latency of a submission (sent -> next trajectory received, resends included).
//!
//! `SCALE_PERIOD_S=10 cargo test --test scale -- --ignored --nocapture` (several minutes; not
//! a CI test).

mod common;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::postgres::PgCluster;
use common::retry::{ask, client};
use common::serve::{serve, Served};
use common::zenohd::Router;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::storage::PgSettings;

const STATIONS: usize = 1000;
/// Each station's cycle period: `SCALE_PERIOD_S` seconds (default 10: a 7 s cycle with a
/// 3 s pause; 2 offers more than the 2-core machine commits).
fn period() -> Duration {
    let s = std::env::var("SCALE_PERIOD_S").map_or(10.0, |v| v.parse::<f64>().unwrap());
    Duration::from_secs_f64(s)
}
/// Robots' Zenoh sessions (stations share them).
const SESSIONS: usize = 10;
/// Measured after every station has answered once, for this long.
const WINDOW: Duration = Duration::from_secs(60);

fn ids() -> Vec<String> {
    (0..STATIONS).map(|i| format!("st-{i:04}")).collect()
}

/// An instance's configuration: PostgreSQL when `db` is given, else SQLite in `dir/name`.
fn config(dir: &Path, name: &str, router: &str, db: Option<&PgSettings>) -> PathBuf {
    let mut text = format!(
        "instance = {name:?}\ndata_dir = {:?}\n\
         [zenoh]\nmode = \"client\"\nlisten = []\nconnect = [{router:?}]\n\
         [dashboard]\nenabled = false\n",
        dir.join(name),
    );
    if let Some(db) = db {
        let password = dir.join("pg-password");
        std::fs::write(&password, db.password.as_deref().unwrap_or_default()).unwrap();
        let key = dir.join("instance.key");
        std::fs::write(&key, "0123456789abcdef".repeat(4)).unwrap();
        text.push_str(&format!(
            "[storage]\npostgres = {:?}\npassword_file = {password:?}\ninstance_key_file = {key:?}\n",
            db.conninfo
        ));
    }
    for (i, id) in ids().iter().enumerate() {
        text.push_str(&format!(
            "[[station]]\nid = \"{id}\"\npatient = \"P-{i:04}\"\n\
             [station.safety]\nlaw_deadline_ms = 20000\n"
        ));
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn start(dir: &Path, name: &str, router: &Router, db: Option<&PgSettings>) -> Served {
    let path = config(dir, name, &router.endpoint(), db);
    serve(&[], move |_| path.clone())
}

/// What the robots measured.
#[derive(Default)]
struct Figures {
    /// Latency of each submission answered inside the window [s].
    latencies: Vec<f64>,
    /// When every station had answered once.
    ready: Option<Instant>,
}

/// Runs every station's robot for [`WINDOW`] after every station has answered once.
fn run_robots(router: &Router, label: &str) {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let figures = Arc::new(Mutex::new(Figures::default()));
    let started = Instant::now();
    rt.block_on(async {
        let mut sessions = Vec::new();
        for _ in 0..SESSIONS {
            sessions.push(zenoh::open(client(&router.endpoint())).await.unwrap());
        }
        let answered = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let end = Arc::new(Mutex::new(None::<Instant>));
        let mut tasks = Vec::new();
        for (i, id) in ids().into_iter().enumerate() {
            let session = sessions[i % SESSIONS].clone();
            let (figures, answered, end) = (figures.clone(), answered.clone(), end.clone());
            tasks.push(tokio::spawn(async move {
                let _token = session
                    .liveliness()
                    .declare_token(format!("rehab/{id}/robot/{}", session.zid()))
                    .await
                    .unwrap();
                let mut trajectory = ask(&session, &format!("rehab/{id}/trajectory"), None, None)
                    .await
                    .unwrap();
                if answered.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1 == STATIONS {
                    let now = Instant::now();
                    figures.lock().unwrap().ready = Some(now);
                    *end.lock().unwrap() = Some(now + WINDOW);
                }
                let mut patient = LegPressPatient::new(
                    KneeType::Normal,
                    trajectory.ts,
                    SimulationOptions {
                        seed: i as u64,
                        ..SimulationOptions::default()
                    },
                );
                // spread the stations over the period
                let phase = period().mul_f64(i as f64 / STATIONS as f64);
                let mut next = tokio::time::Instant::now() + phase;
                let key = format!("rehab/{id}/cycle");
                loop {
                    let done = *end.lock().unwrap();
                    if done.is_some_and(|d| Instant::now() >= d) {
                        break;
                    }
                    let cycle = run_cycle(&mut patient, &trajectory);
                    tokio::time::sleep_until(next).await;
                    next += period();
                    let sent = Instant::now();
                    trajectory = ask(
                        &session,
                        &key,
                        Some(serde_json::to_string(&cycle).unwrap()),
                        None,
                    )
                    .await
                    .unwrap_or_else(|e| panic!("{id}: cycle {} refused: {e:?}", cycle.cycle));
                    let done = *end.lock().unwrap();
                    let mut f = figures.lock().unwrap();
                    if f.ready.is_some_and(|r| sent >= r) && done.is_some_and(|d| sent < d) {
                        f.latencies.push(sent.elapsed().as_secs_f64());
                    }
                }
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
        for s in sessions {
            let _ = s.close().await;
        }
    });
    let f = figures.lock().unwrap();
    let mut l = f.latencies.clone();
    l.sort_by(f64::total_cmp);
    let pct = |p: f64| l[((l.len() - 1) as f64 * p).round() as usize] * 1e3;
    println!(
        "{label}: {STATIONS} stations, first answers after {:.1} s; {} cycles committed in \
         {:.0} s = {:.0} cycles/s (offered {:.0}/s); latency p50 {:.1} ms, p99 {:.1} ms, \
         max {:.1} ms",
        f.ready
            .map_or(f64::NAN, |r| r.duration_since(started).as_secs_f64()),
        l.len(),
        WINDOW.as_secs_f64(),
        l.len() as f64 / WINDOW.as_secs_f64(),
        STATIONS as f64 / period().as_secs_f64(),
        pct(0.5),
        pct(0.99),
        pct(1.0),
    );
}

#[test]
#[ignore = "several minutes; run on demand"]
fn a_thousand_stations_on_postgres_over_two_instances_and_on_sqlite() {
    let dir = tempfile::Builder::new().prefix("scale-").tempdir().unwrap();
    eprintln!("logs in {}", dir.path().display());
    let router = Router::start();
    {
        let cluster = PgCluster::start();
        let db = cluster.create_db("scale");
        let a = start(dir.path(), "a", &router, Some(&db));
        let b = start(dir.path(), "b", &router, Some(&db));
        // until the stations have spread over both
        let deadline = Instant::now() + Duration::from_secs(600);
        let mut c = db.connect().unwrap();
        loop {
            let row = c
                .query_one(
                    "SELECT count(*) FILTER (WHERE owner = 'a'), count(*) FILTER (WHERE owner = 'b')
                     FROM leases WHERE expires_at > EXTRACT(EPOCH FROM clock_timestamp())",
                    &[],
                )
                .unwrap();
            let (on_a, on_b): (i64, i64) = (row.get(0), row.get(1));
            if on_a + on_b == STATIONS as i64 && on_a.min(on_b) > STATIONS as i64 / 3 {
                eprintln!("spread: a {on_a}, b {on_b}");
                break;
            }
            assert!(Instant::now() < deadline, "not spread: a {on_a}, b {on_b}");
            std::thread::sleep(Duration::from_millis(500));
        }
        run_robots(&router, "PostgreSQL, 2 instances");
        drop((a, b));
    }
    let one = start(dir.path(), "solo", &router, None);
    run_robots(&router, "SQLite, 1 instance");
    drop(one);
}
