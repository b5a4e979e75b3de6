//! Submit-to-reply latency of the station service over TCP loopback, and sustained throughput
//! (`cargo bench --bench service`). NOILC, N + 1 = 71, every cycle committed to SQLite
//! (WAL, synchronous = FULL) before the reply. Prints median and p99 per station count, and
//! the same for a bare Zenoh query with the same payloads and for a bare commit of the same
//! rows (the two floors under the round trip). The one-station case runs a second time over
//! ROS 2 (`[ros2]`: the CDR service calls of `docs/ros2.md`, queried as rmw_zenoh queries) and
//! prints the ratio of the two medians.

use std::net::TcpListener;
use std::time::{Duration, Instant};

use rehab_ilc::app::{App, ServeConfig};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::problem::{LawName, LawSpec};
use rehab_ilc::protocol::TrajectoryMsg;
use rehab_ilc::robot::run_cycle;
use rehab_ilc::ros2::attachment::Attachment;
use rehab_ilc::ros2::interfaces::{
    decode_reply, encode_submit_request, encode_trajectory_request, Interfaces,
};
use rehab_ilc::ros2::names::data_key;
use rehab_ilc::service::ros2::StationNames;
use rehab_ilc::service::{Ros2Settings, ZenohSettings};
use rehab_ilc::station::{Station, StationConfig, StationId, StationSpec};
use rehab_ilc::storage::{SharedStore, SqliteStore, Store};

async fn ask(s: &zenoh::Session, key: &str, payload: Option<String>) -> TrajectoryMsg {
    loop {
        let mut g = s.get(key).timeout(Duration::from_secs(10));
        if let Some(p) = payload.clone() {
            g = g.payload(p);
        }
        let replies = g.await.unwrap();
        if let Ok(r) = replies.recv_async().await {
            let sample = r.result().expect("refused");
            return serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// A ROS 2 service call as rmw_zenoh makes it (target ALL_COMPLETE, consolidation NONE, the
/// 33-byte attachment); the response's trajectory.
async fn ros_call(s: &zenoh::Session, key: &str, payload: Vec<u8>, sequence: i64) -> TrajectoryMsg {
    use zenoh::query::{ConsolidationMode, QueryTarget};
    let attachment = Attachment {
        sequence,
        timestamp_ns: 0,
        gid: [7; 16],
    };
    loop {
        let replies = s
            .get(key)
            .payload(payload.clone())
            .attachment(attachment.to_bytes())
            .target(QueryTarget::AllComplete)
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_secs(10))
            .await
            .unwrap();
        if let Ok(r) = replies.recv_async().await {
            let bytes = r.result().expect("an error reply").payload().to_bytes();
            return decode_reply(&bytes).unwrap().expect("refused");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// One station's ROS 2 robot (station `id`, namespace `/rehab`, domain 0) for `cycles`
/// cycles: the latency of each `submit_cycle` call [s].
async fn ros2_station_loop(s: zenoh::Session, id: String, cycles: usize) -> Vec<f64> {
    let i = Interfaces::load().unwrap();
    let names = StationNames::new("/rehab", &id).unwrap();
    let get = data_key(
        0,
        &names.get_trajectory,
        &i.get_trajectory.name,
        &i.get_trajectory.hash,
    );
    let submit = data_key(
        0,
        &names.submit_cycle,
        &i.submit_cycle.name,
        &i.submit_cycle.hash,
    );
    let mut t = ros_call(&s, &get, encode_trajectory_request("bench"), 1).await;
    let mut patient = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
    let mut lat = Vec::with_capacity(cycles);
    for k in 0..cycles {
        let msg = run_cycle(&mut patient, &t);
        let start = Instant::now();
        let payload = encode_submit_request("bench", &msg);
        t = ros_call(&s, &submit, payload, k as i64 + 2).await;
        lat.push(start.elapsed().as_secs_f64());
    }
    lat
}

/// How the robots talk to the stations.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Via {
    /// The plain keys (JSON).
    Plain,
    /// ROS 2 services (CDR).
    Ros2,
}

/// One station's robot for `cycles` cycles: the latency of each submission [s], and the
/// last cycle and trajectory sent and received (JSON).
async fn station_loop(
    s: zenoh::Session,
    id: String,
    cycles: usize,
) -> (Vec<f64>, Option<(String, String)>) {
    let mut t = ask(&s, &format!("rehab/{id}/trajectory"), None).await;
    let mut patient = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
    let mut lat = Vec::with_capacity(cycles);
    let mut last = None;
    let key = format!("rehab/{id}/cycle");
    for _ in 0..cycles {
        let msg = run_cycle(&mut patient, &t);
        let payload = serde_json::to_string(&msg).unwrap();
        let start = Instant::now();
        t = ask(&s, &key, Some(payload.clone())).await;
        lat.push(start.elapsed().as_secs_f64());
        last = Some(payload);
    }
    // the last exchange's payloads, for the bare-Zenoh baseline (encoded once, not per cycle)
    (lat, last.map(|p| (p, serde_json::to_string(&t).unwrap())))
}

fn loopback_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The floor under the station round trip: a bare Zenoh query over the same loopback TCP
/// with the same payloads (`cycle` out, `trajectory` back) to a queryable that answers at
/// once, nothing computed or stored.
async fn bare_zenoh(queries: usize, cycle: String, trajectory: String) {
    let port = loopback_port();
    let server = zenoh::open(
        ZenohSettings {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohSettings::default()
        }
        .to_zenoh()
        .unwrap(),
    )
    .await
    .unwrap();
    let queryable = server
        .declare_queryable("bare/cycle")
        .complete(true)
        .await
        .unwrap();
    let answering = tokio::spawn(async move {
        while let Ok(q) = queryable.recv_async().await {
            let _ = q.reply(q.key_expr().clone(), trajectory.clone()).await;
        }
    });
    let client = zenoh::open(
        ZenohSettings {
            listen: Vec::new(),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohSettings::default()
        }
        .to_zenoh()
        .unwrap(),
    )
    .await
    .unwrap();
    let mut lat = Vec::with_capacity(queries);
    for i in 0..queries + 20 {
        let start = Instant::now();
        let replies = loop {
            let replies = client
                .get("bare/cycle")
                .payload(cycle.clone())
                .timeout(Duration::from_secs(10))
                .await
                .unwrap();
            if let Ok(r) = replies.recv_async().await {
                break r;
            }
        };
        assert!(replies.result().is_ok());
        // the first 20 warm the connection up
        if i >= 20 {
            lat.push(start.elapsed().as_secs_f64());
        }
    }
    print_floor(
        "bare Zenoh query (same payloads, nothing computed)",
        "queries",
        lat,
    );
    client.close().await.unwrap();
    answering.abort();
    server.close().await.unwrap();
}

/// The other floor under the station round trip: committing the same rows (one robot's
/// cycle and the trajectory after it) through the store the stations use, one cycle per
/// commit, nothing else done (SQLite, WAL, `synchronous = FULL`).
fn bare_commit(commits: usize) {
    let dir = tempfile::tempdir().unwrap();
    let mut store = SharedStore::new(SqliteStore::open(&dir.path().join("bare.db")).unwrap());
    let device = InputLimits::paper();
    let mut spec = StationSpec::new(StationId::parse("s0").unwrap(), "P-001");
    spec.law = LawSpec::paper(LawName::Noilc);
    let mut station = Station::open(
        StationConfig::new(spec, &device).unwrap(),
        &device,
        &mut store,
    )
    .unwrap();
    // one real cycle, stored by the station, is the template
    let t = station.trajectory();
    let mut patient = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
    station
        .submit(&run_cycle(&mut patient, &t), &mut store)
        .unwrap();
    let session = store.active_session("s0").unwrap().unwrap();
    let (mut cycle, mut next) = (session.cycles[0].clone(), session.trajectory);
    let mut lat = Vec::with_capacity(commits);
    for i in 0..commits + 20 {
        cycle.msg.cycle += 1;
        next.cycle += 1;
        let start = Instant::now();
        store
            .commit_cycle(session.id, &cycle, &next, &[], None)
            .unwrap();
        // the first 20 warm the database up
        if i >= 20 {
            lat.push(start.elapsed().as_secs_f64());
        }
    }
    print_floor(
        "bare commit of the same rows (SQLite, synchronous = FULL)",
        "commits",
        lat,
    );
}

/// Prints a floor's latencies [s]: `<what>: <n> <unit>, latency median .. ms, p99 .. ms`.
fn print_floor(what: &str, unit: &str, mut lat: Vec<f64>) {
    lat.sort_by(f64::total_cmp);
    println!(
        "{what}: {} {unit}, latency median {:.3} ms, p99 {:.3} ms",
        lat.len(),
        percentile(&lat, 0.5) * 1e3,
        percentile(&lat, 0.99) * 1e3,
    );
}

/// CPU time this process has used so far [s] (user + system, from `/proc/self/stat`; Linux),
/// to tell a run bound by the 2 cores from one bound by waiting (the commit's fsync).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // the fields after the command name (which is in parentheses and may hold spaces)
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map(|(_, rest)| rest.split_whitespace().collect())
        .unwrap_or_default();
    // utime and stime are fields 14 and 15 of the whole line, in clock ticks (100 per second)
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

/// `stations` robots for `cycles` cycles each, `via` the plain keys or ROS 2; returns the
/// median latency [s] and the last cycle and trajectory (JSON) of one of them (plain only).
async fn run(stations: usize, cycles: usize, via: Via) -> (f64, Option<(String, String)>) {
    let dir = tempfile::tempdir().unwrap();
    let port = loopback_port();
    let mut cfg = ServeConfig {
        data_dir: dir.path().to_path_buf(),
        zenoh: ZenohSettings {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohSettings::default()
        },
        stations: Vec::new(),
        ros2: (via == Via::Ros2).then(Ros2Settings::default),
        ..ServeConfig::default()
    };
    for i in 0..stations {
        let mut spec = StationSpec::new(StationId::parse(&format!("s{i}")).unwrap(), "P-001");
        spec.law = LawSpec::paper(LawName::Noilc);
        cfg.stations.push(spec);
    }
    let service = App::start(&cfg).await.unwrap();
    let client = ZenohSettings {
        listen: Vec::new(),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    };
    let session = zenoh::open(client.to_zenoh().unwrap()).await.unwrap();
    // warm up the connection
    ask(&session, "rehab/s0/trajectory", None).await;
    let start = Instant::now();
    let cpu_start = cpu_seconds();
    let tasks: Vec<_> = (0..stations)
        .map(|i| {
            let (s, id) = (session.clone(), format!("s{i}"));
            tokio::spawn(async move {
                match via {
                    Via::Plain => station_loop(s, id, cycles).await,
                    Via::Ros2 => (ros2_station_loop(s, id, cycles).await, None),
                }
            })
        })
        .collect();
    let mut all = Vec::new();
    let mut payloads = None;
    for t in tasks {
        let (lat, last) = t.await.unwrap();
        all.extend(lat);
        payloads = payloads.or(last);
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu_start;
    all.sort_by(f64::total_cmp);
    let label = if via == Via::Ros2 { " (ROS 2)" } else { "" };
    println!(
        "stations {stations:>3}{label}: {} cycles, latency median {:.2} ms, p99 {:.2} ms, throughput {:.0} cycles/s, \
         CPU {:.2} of the machine's cores busy ({:.2} ms of CPU per cycle, robots included)",
        all.len(),
        percentile(&all, 0.5) * 1e3,
        percentile(&all, 0.99) * 1e3,
        all.len() as f64 / wall,
        cpu / wall,
        cpu / all.len() as f64 * 1e3,
    );
    session.close().await.unwrap();
    service.close().await;
    (percentile(&all, 0.5), payloads)
}

fn main() {
    // `cargo test --benches` runs this with --bench absent: keep that quick
    let quick = !std::env::args().any(|a| a == "--bench");
    // `cargo bench --bench service -- 100` runs only the 100-station case, `-- 1` the one-station
    // case and its two baselines; no number runs them all
    let only: Vec<usize> = std::env::args().filter_map(|a| a.parse().ok()).collect();
    let wanted = |n: usize| only.is_empty() || only.contains(&n);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        if quick {
            let (_, last) = run(2, 3, Via::Plain).await;
            let (cycle, trajectory) = last.expect("at least one cycle");
            run(1, 3, Via::Ros2).await;
            bare_zenoh(5, cycle, trajectory).await;
            bare_commit(5);
            return;
        }
        if wanted(1) {
            let (plain, last) = run(1, 1000, Via::Plain).await;
            let (ros2, _) = run(1, 1000, Via::Ros2).await;
            println!(
                "ROS 2 round trip / plain round trip (medians, this run): {:.2}",
                ros2 / plain
            );
            let (cycle, trajectory) = last.expect("at least one cycle");
            bare_zenoh(1000, cycle, trajectory).await;
            bare_commit(1000);
        }
        if wanted(10) {
            run(10, 100, Via::Plain).await;
        }
        if wanted(100) {
            run(100, 60, Via::Plain).await;
        }
    });
}
