//! Submit-to-reply latency of the station service over TCP loopback, and sustained throughput
//! (`cargo bench --bench service`). NOILC, N + 1 = 71, every cycle committed to SQLite
//! (WAL, synchronous = FULL) before the reply. Prints median and p99 per station count.

use std::net::TcpListener;
use std::time::{Duration, Instant};

use rehab_ilc::app::{App, ServeConfig};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::problem::{LawName, LawSpec};
use rehab_ilc::protocol::TrajectoryMsg;
use rehab_ilc::robot::run_cycle;
use rehab_ilc::service::ZenohSettings;
use rehab_ilc::station::{StationId, StationSpec};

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

async fn station_loop(s: zenoh::Session, id: String, cycles: usize) -> Vec<f64> {
    let mut t = ask(&s, &format!("rehab/{id}/trajectory"), None).await;
    let mut patient = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
    let mut lat = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let msg = run_cycle(&mut patient, &t);
        let payload = serde_json::to_string(&msg).unwrap();
        let start = Instant::now();
        t = ask(&s, &format!("rehab/{id}/cycle"), Some(payload)).await;
        lat.push(start.elapsed().as_secs_f64());
    }
    lat
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

async fn run(stations: usize, cycles: usize) {
    let dir = tempfile::tempdir().unwrap();
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut cfg = ServeConfig {
        data_dir: dir.path().to_path_buf(),
        zenoh: ZenohSettings {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohSettings::default()
        },
        stations: Vec::new(),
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
    let tasks: Vec<_> = (0..stations)
        .map(|i| tokio::spawn(station_loop(session.clone(), format!("s{i}"), cycles)))
        .collect();
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    let wall = start.elapsed().as_secs_f64();
    all.sort_by(f64::total_cmp);
    println!(
        "stations {stations:>3}: {} cycles, latency median {:.2} ms, p99 {:.2} ms, throughput {:.0} cycles/s",
        all.len(),
        percentile(&all, 0.5) * 1e3,
        percentile(&all, 0.99) * 1e3,
        all.len() as f64 / wall
    );
    session.close().await.unwrap();
    service.close().await;
}

fn main() {
    // `cargo test --benches` runs this with --bench absent: keep that quick
    let quick = !std::env::args().any(|a| a == "--bench");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        if quick {
            run(2, 3).await;
            return;
        }
        run(1, 400).await;
        run(10, 100).await;
        run(100, 20).await;
    });
}
