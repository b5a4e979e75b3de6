//! Load and crash campaigns, run on demand (they take minutes):
//!
//! ```sh
//! cargo test --release --test endurance -- --ignored --nocapture --test-threads 1
//! ```
//!
//! They print the figures quoted in `docs/performance.md`.

mod common;

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::serve::{config_file, serve};
use common::service::{client, config, get, offline, robot, Running};
use rand::{Rng, SeedableRng};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::TrajectoryMsg;
use rehab_ilc::robot::{run_cycle, run_robot};

fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

const KNEES: [KneeType; 3] = [KneeType::Varus, KneeType::Normal, KneeType::Valgus];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "load campaign: minutes; run on demand"]
async fn load_200_stations_for_two_minutes() {
    let stations = 200;
    let seconds: u64 = std::env::var("LOAD_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(120);
    let dir = tempfile::tempdir().unwrap();
    let ids: Vec<String> = (0..stations).map(|i| format!("st-{i:03}")).collect();
    let refs: Vec<&str> = ids.iter().map(|s| s.as_str()).collect();
    let run = Running::start(|port| config(dir.path(), port, &refs)).await;
    // the virtual robots share one client session (one controller host)
    let s = Arc::new(
        zenoh::open(client(run.zenoh_port).to_zenoh().unwrap())
            .await
            .unwrap(),
    );
    let stop = Instant::now() + Duration::from_secs(seconds);
    let mut tasks = Vec::new();
    for (i, id) in ids.iter().enumerate() {
        let (s, id) = (s.clone(), id.clone());
        tasks.push(tokio::spawn(async move {
            let mut p = LegPressPatient::new(
                KNEES[i % 3],
                0.1,
                SimulationOptions {
                    seed: i as u64,
                    ..SimulationOptions::default()
                },
            );
            let mut t: TrajectoryMsg = serde_json::from_str(
                &get(&s, &format!("rehab/{id}/trajectory"), None)
                    .await
                    .unwrap(),
            )
            .unwrap();
            let (mut acked, mut latencies) = (0u64, Vec::new());
            while Instant::now() < stop {
                let msg = run_cycle(&mut p, &t);
                let started = Instant::now();
                let reply = get(
                    &s,
                    &format!("rehab/{id}/cycle"),
                    Some(serde_json::to_string(&msg).unwrap()),
                )
                .await;
                latencies.push(started.elapsed().as_secs_f64() * 1e3);
                match reply {
                    Ok(next) => {
                        t = serde_json::from_str(&next).unwrap();
                        acked += 1;
                    }
                    Err(e) => panic!("{id}: {e:?}"),
                }
            }
            (id, acked, latencies)
        }));
    }
    let mut memory = vec![(0u64, rss_mib())];
    let started = Instant::now();
    while Instant::now() < stop {
        tokio::time::sleep(Duration::from_secs(10)).await;
        memory.push((started.elapsed().as_secs(), rss_mib()));
    }
    let mut acked: HashMap<String, u64> = HashMap::new();
    let mut all = Vec::new();
    for t in tasks {
        let (id, n, lat) = t.await.unwrap();
        acked.insert(id, n);
        all.extend(lat);
    }
    let elapsed = started.elapsed().as_secs_f64();
    run.stop().await;
    all.sort_by(f64::total_cmp);
    let total: u64 = acked.values().sum();

    // zero lost or duplicated: every acknowledged cycle is stored once, numbered 1..=n
    let conn = common::service_db(dir.path());
    let mut stmt = conn
        .prepare(
            "SELECT s.station, COUNT(*), COUNT(DISTINCT c.cycle), MIN(c.cycle), MAX(c.cycle)
             FROM cycles c JOIN sessions s ON s.id = c.session GROUP BY s.station",
        )
        .unwrap();
    let rows: Vec<(String, i64, i64, i64, i64)> = stmt
        .query_map([], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
        })
        .unwrap()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(rows.len(), stations);
    for (id, n, distinct, lo, hi) in &rows {
        let a = acked[id] as i64;
        assert_eq!((*n, *distinct, *lo, *hi), (a, a, 1, a), "{id}");
    }
    println!(
        "load: {stations} stations, {elapsed:.0} s: {total} cycles ({:.0} cycles/s), latency p50 {:.1} ms p99 {:.1} ms max {:.1} ms, lost 0, duplicated 0",
        total as f64 / elapsed,
        percentile(&all, 0.5),
        percentile(&all, 0.99),
        all.last().unwrap()
    );
    println!(
        "load: resident memory of the process (service + robots) [s, MiB]: {}",
        memory
            .iter()
            .map(|(t, m)| format!("{t}:{m:.0}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    // flat: the last third of the run grows by less than 10 %
    let third = memory.len() * 2 / 3;
    let (mid, end) = (memory[third].1, memory.last().unwrap().1);
    assert!(
        end < mid * 1.10,
        "memory grew from {mid:.0} to {end:.0} MiB"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "crash campaign: minutes; run on demand"]
async fn twenty_sigkills_lose_nothing_and_learning_continues_identically() {
    let kills = 20;
    let cycles = 150;
    let stations = ["varus", "normal", "valgus", "normal-2"];
    let dir = tempfile::tempdir().unwrap();
    let mut service = serve(&["--no-dashboard"], |port| {
        config_file(dir.path(), port, &stations)
    });
    let port = service.port;
    let started = Instant::now();
    let mut robots = Vec::new();
    for (i, id) in stations.iter().enumerate() {
        let mut opts = robot(id, KNEES[i % 3], cycles, i as u64, port);
        opts.speedup = 140.0; // 50 ms per cycle
        opts.patience = Duration::from_secs(60);
        robots.push(tokio::spawn(async move { run_robot(&opts).await }));
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2026);
    for _ in 0..kills {
        tokio::time::sleep(Duration::from_millis(rng.random_range(150..900))).await;
        service.kill(); // SIGKILL
        tokio::time::sleep(Duration::from_millis(rng.random_range(0..300))).await;
        tokio::task::block_in_place(|| service.restart());
    }
    let mut reports = Vec::new();
    for r in robots {
        reports.push(
            r.await
                .unwrap()
                .expect("robot finished across the restarts"),
        );
    }
    let elapsed = started.elapsed().as_secs_f64();
    service.kill();

    let conn = common::service_db(dir.path());
    let integrity: String = conn
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(integrity, "ok");
    let mut retries = 0;
    for (i, (id, report)) in stations.iter().zip(&reports).enumerate() {
        assert_eq!(report.accepted, cycles, "{id}");
        retries += report.retries;
        let (n, distinct, hi): (i64, i64, i64) = conn
            .query_row(
                "SELECT COUNT(*), COUNT(DISTINCT c.cycle), MAX(c.cycle) FROM cycles c
                 JOIN sessions s ON s.id = c.session WHERE s.station = ?1",
                [id],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .unwrap();
        assert_eq!(
            (n, distinct, hi),
            (cycles as i64, cycles as i64, cycles as i64),
            "{id}"
        );
        // learning continued exactly as in an uninterrupted run
        let reference = offline(id, &format!("P-{i:03}"), KNEES[i % 3], cycles, i as u64);
        assert_eq!(report.trajectories, reference, "{id}");
    }
    println!(
        "crash: {kills} SIGKILLs in {elapsed:.0} s over {} stations x {cycles} cycles: 0 acknowledged cycles lost, 0 duplicated, integrity_check ok, trajectories identical to uninterrupted runs, {retries} robot retries",
        stations.len()
    );
}
