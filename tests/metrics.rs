//! Prometheus metrics (issue #28, point 3): `rehab-ilc serve --metrics ADDR` under a robot,
//! scraped by a real Prometheus server (Debian's `prometheus`, started here on loopback with
//! the scrape job of `deploy/prometheus.yml`), whose query API shows the cycle counter rising
//! and a round-trip quantile; and `/metrics` itself: no login, no patient, the counters as
//! the station counted them, refusals by code.

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::dashboard::http;
use common::serve::{config_file, serve};
use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::{CycleMsg, TrajectoryMsg};
use rehab_ilc::robot::run_robot;
use serde_json::Value;

/// The Prometheus server binary: `$PROMETHEUS`, else Debian's `/usr/bin/prometheus`.
fn prometheus_bin() -> String {
    std::env::var("PROMETHEUS").unwrap_or_else(|_| "prometheus".into())
}

/// A Prometheus server scraping `target` every second; killed when dropped.
struct Prometheus {
    child: Child,
    base: String,
}

impl Drop for Prometheus {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `deploy/prometheus.yml`'s rehab-ilc job, pointed at `target` and scraping every second.
fn scrape_config(target: &str) -> String {
    let deploy = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/prometheus.yml"),
    )
    .unwrap();
    assert!(
        deploy.contains("127.0.0.1:9464") && deploy.contains("job_name: rehab-ilc"),
        "deploy/prometheus.yml scrapes rehab-ilc on its default address"
    );
    let rules = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/prometheus-alerts.yml");
    deploy
        .replace("127.0.0.1:9464", target)
        .replace("scrape_interval: 15s", "scrape_interval: 1s")
        .replace("evaluation_interval: 15s", "evaluation_interval: 1s")
        .replace("prometheus-alerts.yml", rules.to_str().unwrap())
}

fn start_prometheus(dir: &Path, target: &str) -> Prometheus {
    let config = dir.join("prometheus.yml");
    std::fs::write(&config, scrape_config(target)).unwrap();
    let check = Command::new("promtool")
        .args(["check", "config", config.to_str().unwrap()])
        .output();
    if let Ok(out) = check {
        // promtool comes with Debian's package; it checks the alert rules too
        assert!(
            out.status.success(),
            "promtool: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let port = common::ports::port();
    let child = Command::new(prometheus_bin())
        .arg(format!("--config.file={}", config.display()))
        .arg(format!(
            "--storage.tsdb.path={}",
            dir.join("tsdb").display()
        ))
        .arg(format!("--web.listen-address=127.0.0.1:{port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} (Debian's prometheus package; .ci/run installs it): {e}",
                prometheus_bin()
            )
        });
    Prometheus {
        child,
        base: format!("http://127.0.0.1:{port}"),
    }
}

/// The answer of Prometheus's HTTP API at `path` (`api/v1/...`) with `params`; `null` while
/// Prometheus does not answer yet.
async fn api(p: &Prometheus, path: &str, params: &[(&str, &str)]) -> Value {
    let Ok(r) = http()
        .get(format!("{}/{path}", p.base))
        .query(params)
        .send()
        .await
    else {
        return Value::Null;
    };
    r.json().await.unwrap_or_default()
}

/// The instant vector of `query` from Prometheus's query API.
async fn query(p: &Prometheus, query: &str) -> Vec<Value> {
    let body = api(p, "api/v1/query", &[("query", query)]).await;
    body["data"]["result"]
        .as_array()
        .cloned()
        .unwrap_or_default()
}

/// The single value of `query`, if Prometheus has one.
async fn value(p: &Prometheus, q: &str) -> Option<f64> {
    let result = query(p, q).await;
    result.first()?["value"][1].as_str()?.parse().ok()
}

/// The text of `GET http://<addr>/metrics`.
async fn scrape(addr: &str) -> String {
    http()
        .get(format!("http://{addr}/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

/// The value of the sample `line` starts (`name{labels}`) in a scrape.
fn sample(text: &str, line: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(line)?.strip_prefix(' ')?.parse().ok())
}

/// Submits `station`'s pending cycle with a moment of 250 Nm at one sample (beyond any
/// knee: an implausible measurement, a hazard); returns the answer.
async fn hazard(s: &zenoh::Session, station: &str) -> TrajectoryMsg {
    let t: TrajectoryMsg = serde_json::from_str(
        &common::service::get(s, &format!("rehab/{station}/trajectory"), None)
            .await
            .unwrap(),
    )
    .unwrap();
    let n = t.alpha.len();
    let mut m = vec![5.0; n];
    m[10] = 250.0;
    let cycle = CycleMsg {
        cycle: t.cycle,
        alpha: t.alpha.clone(),
        y: t.y.clone(),
        m,
        theta: vec![-50.0; n],
        aborted: false,
        force: None,
    };
    let answer = common::service::get(
        s,
        &format!("rehab/{station}/cycle"),
        Some(serde_json::to_string(&cycle).unwrap()),
    )
    .await
    .expect("a hazard is answered with the halt trajectory");
    serde_json::from_str(&answer).unwrap()
}

/// `serve --no-dashboard --metrics <addr>` hosting `stations`, once its metrics listener is up.
fn serve_with_metrics(dir: &Path, stations: &[&str]) -> (common::serve::Served, String) {
    let addr = format!("127.0.0.1:{}", common::ports::port());
    let served = serve(&["--no-dashboard", "--metrics", &addr], |p| {
        config_file(dir, p, stations)
    });
    // the listener binds just after the service says it serves
    let said = format!("metrics on http://{addr}/metrics");
    let deadline = Instant::now() + Duration::from_secs(20);
    while !served.output().contains(&said) {
        assert!(Instant::now() < deadline, "{:?}", served.output());
        std::thread::sleep(Duration::from_millis(20));
    }
    (served, addr)
}

#[test]
fn prometheus_scrapes_the_cycle_counter_rising_and_a_round_trip_quantile() {
    let dir = tempfile::tempdir().unwrap();
    let (served, addr) = serve_with_metrics(dir.path(), &["s1", "s2"]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    // a robot at 7 cycles per second (speedup 50) until the checks are done
    let mut opts = common::service::robot("s1", KneeType::Normal, 1_000_000, 7, served.port);
    opts.speedup = 50.0;
    let robot = rt.spawn(async move { run_robot(&opts).await });
    let zenoh_port = served.port;
    let scraped = rt.block_on(async {
        // two refusals no station sees and one it does
        let s = common::service::session(zenoh_port).await;
        let malformed = common::service::get(&s, "rehab/s2/cycle", Some("[]".into())).await;
        assert_eq!(
            malformed.unwrap_err().code,
            rehab_ilc::protocol::ErrorCode::Malformed
        );
        let unknown = common::service::get(&s, "rehab/nowhere/cycle", Some("{}".into())).await;
        assert_eq!(
            unknown.unwrap_err().code,
            rehab_ilc::protocol::ErrorCode::UnknownStation
        );

        // and a hazard on s2 (250 Nm): it halts with its high alarm
        let halted = hazard(&s, "s2").await;
        assert!(halted.halt);

        let prometheus = start_prometheus(dir.path(), &addr);
        // the counter, as Prometheus stored it, rises between two scrapes
        let q = "rehab_ilc_cycles_accepted_total{job=\"rehab-ilc\",station=\"s1\"}";
        let deadline = Instant::now() + Duration::from_secs(60);
        let first = loop {
            match value(&prometheus, q).await {
                Some(v) if v > 0.0 => break v,
                _ => {
                    assert!(Instant::now() < deadline, "Prometheus never scraped {q}");
                    tokio::time::sleep(Duration::from_millis(250)).await;
                }
            }
        };
        let later = loop {
            match value(&prometheus, q).await {
                Some(v) if v > first => break v,
                _ => {
                    assert!(Instant::now() < deadline, "{q} stayed at {first}");
                    tokio::time::sleep(Duration::from_millis(250)).await;
                }
            }
        };
        println!("metrics: cycles accepted as scraped by Prometheus: {first} then {later}");
        // a round-trip quantile from the histogram, a number of seconds
        let p90 =
            "histogram_quantile(0.9, sum by (le) (rate(rehab_ilc_round_trip_seconds_bucket[10s])))";
        let quantile = loop {
            match value(&prometheus, p90).await {
                Some(v) if v.is_finite() && v > 0.0 => break v,
                _ => {
                    assert!(Instant::now() < deadline, "no round-trip quantile: {p90}");
                    tokio::time::sleep(Duration::from_millis(250)).await;
                }
            }
        };
        assert!(quantile < 1.0, "a round trip's p90 of {quantile} s");
        println!(
            "metrics: round trip p90 over 10 s, by Prometheus: {:.2} ms",
            quantile * 1e3
        );
        for (q, want) in [
            ("rehab_ilc_database_up", 1.0),
            ("rehab_ilc_zenoh_up", 1.0),
            ("rehab_ilc_station_hosted{station=\"s2\"}", 1.0),
            (
                "rehab_ilc_refusals_total{station=\"s2\",code=\"malformed\"}",
                1.0,
            ),
            (
                "rehab_ilc_refusals_total{station=\"-\",code=\"unknown_station\"}",
                1.0,
            ),
            // one state at a time, and the robot's station learns
            ("sum(rehab_ilc_station_state{station=\"s1\"})", 1.0),
            (
                "sum(rehab_ilc_station_state{station=\"s1\",state=~\"learning|converged\"})",
                1.0,
            ),
            (
                "rehab_ilc_station_state{station=\"s1\",state=\"halted\"}",
                0.0,
            ),
            (
                "rehab_ilc_station_state{station=\"s2\",state=\"halted\"}",
                1.0,
            ),
            (
                "rehab_ilc_halts_total{station=\"s2\",code=\"implausible_measurement\"}",
                1.0,
            ),
            (
                "rehab_ilc_refusals_total{station=\"s1\",code=\"storage\"}",
                0.0,
            ),
            ("rehab_ilc_robot_online{station=\"s1\"}", 1.0),
        ] {
            assert_eq!(value(&prometheus, q).await, Some(want), "{q}");
        }
        // the alert rules load and none fires on a healthy service
        let rules = api(&prometheus, "api/v1/rules", &[]).await;
        let names: Vec<&str> = rules["data"]["groups"]
            .as_array()
            .into_iter()
            .flatten()
            .flat_map(|g| g["rules"].as_array().into_iter().flatten())
            .filter_map(|r| r["name"].as_str())
            .collect();
        for alert in [
            "RehabIlcStationHalted",
            "RehabIlcDatabaseDown",
            "RehabIlcLeaseFlapping",
        ] {
            assert!(names.contains(&alert), "{alert} not loaded: {names:?}");
        }
        // the halted s2 has its alert pending (it fires after 10 minutes), nothing fires
        let pending =
            "ALERTS{alertname=\"RehabIlcStationHalted\",station=\"s2\",alertstate=\"pending\"}";
        while query(&prometheus, pending).await.is_empty() {
            assert!(Instant::now() < deadline, "no {pending}");
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        let firing = query(&prometheus, "ALERTS{alertstate=\"firing\"}").await;
        assert!(firing.is_empty(), "{firing:?}");
        // every panel of the Grafana dashboard is a query Prometheus takes, over metrics the
        // service exports
        let exported = scrape(&addr).await;
        let dashboard: Value = serde_json::from_str(
            &std::fs::read_to_string(
                Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/grafana/rehab-ilc.json"),
            )
            .unwrap(),
        )
        .unwrap();
        let exprs: Vec<String> = dashboard["panels"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|p| p["targets"].as_array().cloned().unwrap_or_default())
            .filter_map(|t| t["expr"].as_str().map(str::to_string))
            .collect();
        assert!(exprs.len() >= 10, "{exprs:?}");
        for expr in &exprs {
            let r = api(&prometheus, "api/v1/query", &[("query", expr.as_str())]).await;
            assert_eq!(r["status"], "success", "{expr}: {r}");
            for name in expr
                .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .filter(|w| w.starts_with("rehab_ilc_"))
            {
                let family = ["_total", "_bucket", "_count", "_sum"]
                    .iter()
                    .find_map(|s| name.strip_suffix(s))
                    .unwrap_or(name);
                assert!(
                    exported.contains(&format!("# TYPE {family} ")),
                    "{expr}: {name} is not exported"
                );
            }
        }
        drop(prometheus);
        later
    });
    robot.abort();
    // the submission in flight, if any, is answered within this
    std::thread::sleep(Duration::from_millis(500));

    // /metrics itself: no login, OpenMetrics, no patient; the count the station counted
    rt.block_on(async {
        let r = http()
            .get(format!("http://{addr}/metrics"))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let kind = r.headers()["content-type"].to_str().unwrap().to_string();
        assert!(kind.starts_with("application/openmetrics-text"), "{kind}");
        let text = r.text().await.unwrap();
        assert!(!text.contains("P-0"), "a pseudonym in the metrics:\n{text}");
        let accepted = sample(&text, "rehab_ilc_cycles_accepted_total{station=\"s1\"}")
            .expect("the cycle counter");
        assert!(accepted >= scraped, "{text}");
        // every accepted cycle of s1 was learned from (s2's hazard was not)
        assert_eq!(
            sample(&text, "rehab_ilc_law_step_seconds_count"),
            Some(accepted),
            "{text}"
        );
        // every commit timed and gone through: s1's cycles and s2's hazard
        let commits = sample(&text, "rehab_ilc_commit_seconds_count{result=\"ok\"}");
        assert_eq!(commits, Some(accepted + 1.0), "{text}");
        // the round trips of the cycles stations took (refusals before a station are not)
        let trips = sample(&text, "rehab_ilc_round_trip_seconds_count");
        // (a retry or a refusal by the station would add one)
        assert!(trips >= Some(accepted + 1.0), "{text}");
        println!("metrics: {accepted} cycles of s1 counted, each timed");
    });
    drop(served);
}

/// A hazard halts the station: the halt and its high alarm are counted, the state gauge
/// says halted and the high alarms gauge counts it.
#[test]
fn a_hazard_is_counted_and_the_halt_shows_in_the_gauges() {
    let dir = tempfile::tempdir().unwrap();
    let (served, addr) = serve_with_metrics(dir.path(), &["s1"]);
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let s = common::service::session(served.port).await;
        let next = hazard(&s, "s1").await;
        assert!(next.halt);
        let text = scrape(&addr).await;
        for (line, want) in [
            (
                "rehab_ilc_halts_total{station=\"s1\",code=\"implausible_measurement\"}",
                1.0,
            ),
            (
                "rehab_ilc_alarms_raised_total{station=\"s1\",priority=\"high\",code=\"implausible_measurement\"}",
                1.0,
            ),
            ("rehab_ilc_station_state{station=\"s1\",state=\"halted\"}", 1.0),
            ("rehab_ilc_station_state{station=\"s1\",state=\"learning\"}", 0.0),
            ("rehab_ilc_alarms_active{station=\"s1\",priority=\"high\"}", 1.0),
            ("rehab_ilc_cycles_accepted_total{station=\"s1\"}", 1.0),
        ] {
            assert_eq!(sample(&text, line), Some(want), "{line}\n{text}");
        }
        s.close().await.unwrap();
    });
    drop(served);
}
