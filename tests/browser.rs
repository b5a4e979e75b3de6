//! The dashboard in a real browser: headless Chromium (Debian's `chromium` and
//! `chromium-driver`, installed by `.ci/run`) driven over WebDriver. A therapist logs in,
//! watches a station learn live from a virtual robot, tightens alpha's bounds, halts the
//! station; each effect is checked on the page and on the Zenoh side. Screenshots are saved
//! under `target/screenshots/`.

mod common;

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::service::{
    add_account, config, get, robot, session, trajectory_as, until_unbound, Running,
};
use fantoccini::{Client, ClientBuilder, Locator};
use rehab_ilc::accounts::Role;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::ErrorCode;
use rehab_ilc::robot::{run_cycle, run_robot};
use serde_json::json;

const PASSWORD: &str = "correct horse battery";

/// `chromedriver` and its port, killed on drop.
struct Driver(Child, u16);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `chromedriver` on a port from `common::ports`; if it exits instead of listening (the
/// port was taken after all), tries again on a fresh port.
fn start_driver() -> Driver {
    let exe = std::env::var("CHROMEDRIVER").unwrap_or_else(|_| "/usr/bin/chromedriver".into());
    for _ in 0..common::ports::ATTEMPTS {
        let port = common::ports::port();
        let child = Command::new(&exe)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("{exe}: {e} (install Debian's chromium-driver)"));
        let mut driver = Driver(child, port);
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20) {
            if driver.0.try_wait().unwrap().is_some() {
                break; // exited: most likely the port was taken
            }
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                return driver;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    panic!(
        "{exe} did not listen on any of {} ports",
        common::ports::ATTEMPTS
    );
}

async fn browser(driver: &Driver, profile: &std::path::Path) -> Client {
    let args = [
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1400,1800",
    ];
    let mut args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    args.push(format!("--user-data-dir={}", profile.display()));
    let binary = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let caps = json!({ "goog:chromeOptions": { "binary": binary, "args": args } });
    let caps = caps.as_object().unwrap().clone();
    let start = Instant::now();
    loop {
        let mut b = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new());
        b.capabilities(caps.clone());
        match b.connect(&format!("http://127.0.0.1:{}", driver.1)).await {
            Ok(c) => return c,
            Err(e) if start.elapsed() < Duration::from_secs(20) => {
                let _ = e;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => panic!("webdriver: {e}"),
        }
    }
}

fn shots() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The screenshots the guides show (`docs/images/`), by the name this test gives them:
/// `REHAB_ILC_DOC_IMAGES=1 cargo test --test browser` writes them there again
/// (`tests/docs_book.rs` checks that every image there is one of these).
const DOC_IMAGES: &[(&str, &str)] = &[
    ("ward-1-1400x900", "overview.png"),
    ("2-station-learning", "station-learning.png"),
    ("4-halted", "halted.png"),
    ("5-alarm", "alarm.png"),
    ("6-acknowledged", "acknowledged.png"),
    ("ward-3-past-alarm", "past-alarm.png"),
    ("calibration-1-pending", "calibration.png"),
    ("clinic-3-warm-start", "patient-course.png"),
];

async fn screenshot(c: &Client, name: &str) {
    let png = c.screenshot().await.unwrap();
    if std::env::var("REHAB_ILC_DOC_IMAGES").as_deref() == Ok("1") {
        if let Some((_, doc)) = DOC_IMAGES.iter().find(|(shot, _)| *shot == name) {
            let images = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/images");
            std::fs::write(images.join(doc), &png).unwrap();
        }
    }
    std::fs::write(shots().join(format!("{name}.png")), png).unwrap();
}

/// The text of the first element matching `css`, read in one step inside the page (the live
/// page replaces elements while it updates; a WebDriver element handle may go stale).
async fn text(c: &Client, css: &str) -> String {
    let v = c
        .execute(
            "const e = document.querySelector(arguments[0]); return e ? e.textContent : '';",
            vec![json!(css)],
        )
        .await
        .unwrap();
    v.as_str().unwrap_or_default().to_string()
}

/// Polls the page until `ok(text of css)` or 30 s pass.
async fn wait_text(c: &Client, css: &str, what: &str, ok: impl Fn(&str) -> bool) -> String {
    let start = Instant::now();
    loop {
        let t = text(c, css).await;
        if ok(&t) {
            return t;
        }
        if start.elapsed() > Duration::from_secs(30) {
            screenshot(c, &format!("timeout-{}", what.replace(' ', "-"))).await;
            panic!("{what}: {css} shows {t:?}");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn next_cycle(summary: &str) -> u64 {
    summary
        .split("next cycle ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

async fn click(c: &Client, id: &str) {
    c.find(Locator::Id(id))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

async fn set_field(c: &Client, id: &str, value: &str) {
    let e = c.find(Locator::Id(id)).await.unwrap();
    e.clear().await.unwrap();
    e.send_keys(value).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_therapist_supervises_tightens_and_halts_in_a_real_browser() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["station-1", "station-2"])).await;
    let base = run.base.clone();
    let port = run.zenoh_port;
    let driver = start_driver();
    let c = browser(&driver, &dir.path().join("chromium-profile")).await;

    // log in
    c.goto(&format!("{base}/stations/station-1")).await.unwrap();
    assert!(c.current_url().await.unwrap().path().ends_with("/login"));
    set_field(&c, "name", "tom").await;
    set_field(&c, "password", "wrong password").await;
    click(&c, "login").await;
    wait_text(&c, "#login-error", "login refused", |t| t.contains("Wrong")).await;
    set_field(&c, "name", "tom").await;
    set_field(&c, "password", PASSWORD).await;
    click(&c, "login").await;
    wait_text(&c, "#card-station-1 .state", "overview", |t| {
        t == "adapting"
    })
    .await;
    assert!(text(&c, "#card-station-1 .robot").await.contains("offline"));

    // a virtual robot starts: the overview turns it online and counts cycles, no reload
    let mut opts = robot("station-1", KneeType::Varus, 10_000, 7, port);
    opts.speedup = 35.0; // a 7 s cycle in 0.2 s
    opts.patience = Duration::from_secs(60);
    let robot_task = tokio::spawn(async move { run_robot(&opts).await });
    wait_text(&c, "#card-station-1 .robot", "robot online", |t| {
        t == "online"
    })
    .await;
    wait_text(&c, "#card-station-1 .cycle", "overview counts", |t| {
        t.parse::<u64>().unwrap_or(0) >= 3
    })
    .await;
    screenshot(&c, "1-overview").await;

    // the station page learns live
    c.goto(&format!("{base}/stations/station-1")).await.unwrap();
    let first = next_cycle(&wait_text(&c, "#summary", "station page", |t| next_cycle(t) > 0).await);
    let later = wait_text(&c, "#summary", "live updates", |t| {
        next_cycle(t) >= first + 3
    })
    .await;
    assert!(next_cycle(&later) >= first + 3);
    let lines = c
        .find_all(Locator::Css("#plot-m polyline"))
        .await
        .unwrap()
        .len();
    assert!(lines >= 3, "M plot shows {lines} lines");
    let legend = text(&c, "#plot-alpha").await;
    assert!(legend.contains("limits [-2.5, 2.5] deg"), "{legend}");
    screenshot(&c, "2-station-learning").await;

    // an override outside the device's hard limits is refused on the page
    set_field(&c, "alpha-max", "4").await;
    click(&c, "btn-limits").await;
    wait_text(&c, "#control-message", "refused override", |t| {
        t.contains("refused")
    })
    .await;
    assert!(text(&c, "#lim-alpha .value").await.contains("[-2.5, 2.5]"));
    // the form shows what is in force again, and the trail says who tried what and why not
    wait_text(
        &c,
        "#audit tbody tr:first-child",
        "refusal in the trail",
        |t| {
            t.contains("tom") && t.contains("refused") && t.contains("tried") && t.contains("alpha")
        },
    )
    .await;
    let field: String = serde_json::from_value(
        c.execute("return document.getElementById('alpha-max').value;", vec![])
            .await
            .unwrap(),
    )
    .unwrap();
    assert_eq!(field, "2.5", "the form shows the limit in force");

    // tighten alpha's bounds: shown on the page, audited, respected over Zenoh
    set_field(&c, "alpha-min", "-0.4").await;
    set_field(&c, "alpha-max", "0.4").await;
    click(&c, "btn-limits").await;
    wait_text(&c, "#control-message", "override applied", |t| {
        t.contains("limits: done")
    })
    .await;
    wait_text(&c, "#lim-alpha .value", "limits shown", |t| {
        t == "[-0.4, 0.4]"
    })
    .await;
    // the trail reads as a sentence: "Limits changed by tom: tilt limits [deg] old → new"
    wait_text(&c, "#audit tbody tr:first-child", "audited", |t| {
        t.contains("Limits changed by tom: tilt limits [deg] [-2.5, 2.5] → [-0.4, 0.4]")
    })
    .await;
    wait_text(&c, "#plot-alpha", "limit lines", |t| {
        t.contains("limits [-0.4, 0.4] deg")
    })
    .await;
    let z = session(port).await;
    // the trajectory the virtual robot (the one the station serves) gets over Zenoh
    let bound = run
        .service
        .station("station-1")
        .unwrap()
        .view()
        .status
        .robot
        .unwrap();
    let t = trajectory_as(&z, "station-1", &bound).await;
    assert!(
        t.alpha.iter().all(|a| a.abs() <= 0.4 + 1e-9),
        "{:?}",
        t.alpha
    );
    // the robot keeps learning within them
    let at = next_cycle(&text(&c, "#summary").await);
    wait_text(&c, "#summary", "learning within", |t| {
        next_cycle(t) >= at + 2
    })
    .await;
    let t = trajectory_as(&z, "station-1", &bound).await;
    assert!(
        t.alpha.iter().all(|a| a.abs() <= 0.4 + 1e-9),
        "{:?}",
        t.alpha
    );
    let alarms = text(&c, "#alarms").await;
    assert!(!alarms.contains("law_failed"), "{alarms}");
    screenshot(&c, "3-alpha-tightened").await;

    // the halt button is in view at 1400x900 without scrolling, and stays in view scrolled down
    c.set_window_size(1400, 900).await.unwrap();
    let halt_in_view = || async {
        let v = c
            .execute(
                "const r = document.getElementById('btn-halt').getBoundingClientRect(); \
                 return [r.top, r.bottom, window.innerHeight, window.scrollY];",
                vec![],
            )
            .await
            .unwrap();
        let v: Vec<f64> = serde_json::from_value(v).unwrap();
        (v[0] >= 0.0 && v[1] <= v[2], v)
    };
    let (ok, at) = halt_in_view().await;
    assert!(ok, "halt button out of view at 1400x900: {at:?}");
    c.execute("window.scrollTo(0, document.body.scrollHeight);", vec![])
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let (ok, at) = halt_in_view().await;
    assert!(at[3] > 300.0, "the page scrolled: {at:?}");
    assert!(ok, "halt button out of view after scrolling: {at:?}");
    screenshot(&c, "3b-halt-in-view-scrolled").await;
    c.execute("window.scrollTo(0, 0);", vec![]).await.unwrap();
    c.set_window_size(1400, 1800).await.unwrap();

    // halt: one click, the page says halted, the robot's next trajectory says halt
    click(&c, "btn-halt").await;
    wait_text(&c, "#state", "halted badge", |t| t == "halted").await;
    wait_text(&c, "#summary", "halt shown", |t| t.contains("HALT")).await;
    let t = trajectory_as(&z, "station-1", &bound).await;
    assert!(t.halt);
    let status = run.service.station("station-1").unwrap().view().status;
    assert_eq!(status.state, rehab_ilc::protocol::LearningState::Halted);
    wait_text(&c, "#audit tbody tr:first-child", "halt audited", |t| {
        t.contains("halt")
    })
    .await;
    screenshot(&c, "4-halted").await;

    // a reading above the moment threshold: halted by the system, a red alarm with an
    // Acknowledge button; the therapist acknowledges it, attributably
    robot_task.abort();
    // its token gone while the station is halted: no `robot_offline` alarm after the resume
    until_unbound(&run.service, "station-1").await;
    click(&c, "btn-resume").await;
    wait_text(&c, "#state", "resumed", |t| t != "halted").await;
    let mut reading = None;
    for _ in 0..20 {
        let t = trajectory_as(&z, "station-1", &bound).await;
        let mut p = LegPressPatient::new(KneeType::Varus, t.ts, SimulationOptions::default());
        let mut cycle = run_cycle(&mut p, &t);
        cycle.m[30] = 45.0;
        match get(
            &z,
            "rehab/station-1/cycle",
            Some(serde_json::to_string(&cycle).unwrap()),
        )
        .await
        {
            Ok(r) => {
                reading = Some(r);
                break;
            }
            // the aborted robot's last cycle may still land first, and its token takes a
            // moment to vanish
            Err(e) => {
                assert!(
                    matches!(e.code, ErrorCode::WrongCycle | ErrorCode::StationBusy),
                    "{e:?}"
                );
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    }
    assert!(reading.expect("accepted").contains("\"halt\":true"));
    let alarm = wait_text(&c, "#alarms li.high.unacknowledged", "red alarm", |t| {
        t.contains("moment_above_threshold") && t.contains("Acknowledge")
    })
    .await;
    assert!(alarm.contains("condition present"), "{alarm}");
    screenshot(&c, "5-alarm").await;
    c.find(Locator::Css("#alarms li.high button.ack-button"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    wait_text(&c, "#alarms li.high", "acknowledged", |t| {
        t.contains("acknowledged by tom")
    })
    .await;
    let status = run.service.station("station-1").unwrap().view().status;
    let shown = status
        .alarms
        .iter()
        .find(|a| a.code == rehab_ilc::protocol::AlarmCode::MomentAboveThreshold)
        .unwrap();
    assert_eq!(shown.acknowledged_by.as_deref(), Some("tom"));
    assert_eq!(status.alarm_signal, None);
    wait_text(
        &c,
        "#audit tbody tr:first-child",
        "acknowledgement audited",
        |t| t.contains("tom") && t.contains("acknowledge"),
    )
    .await;
    screenshot(&c, "6-acknowledged").await;

    // the other station was never touched
    let other = run.service.station("station-2").unwrap().view();
    assert_eq!(other.status.cycle, 1);
    assert_eq!(other.snapshot.limits.alpha, [-2.5, 2.5]);

    // a 0.3 Nm moment is drawn to scale: not flattened by the 40 Nm threshold (drawn at the
    // edge instead, 0.01 of the height), nor blown up to full height (issue #26: the M axis
    // spans at least +-2 Nm, so 0.6 Nm peak to peak is about 0.13 of it)
    let t2 = trajectory_as(&z, "station-2", "none").await;
    let mut p = LegPressPatient::new(KneeType::Normal, t2.ts, SimulationOptions::default());
    let mut small = run_cycle(&mut p, &t2);
    let n = small.m.len();
    for (k, m) in small.m.iter_mut().enumerate() {
        *m = 0.3 * (2.0 * std::f64::consts::PI * k as f64 / (n - 1) as f64).sin();
    }
    get(
        &z,
        "rehab/station-2/cycle",
        Some(serde_json::to_string(&small).unwrap()),
    )
    .await
    .unwrap();
    c.goto(&format!("{base}/stations/station-2")).await.unwrap();
    wait_text(&c, "#summary", "station 2 page", |t| next_cycle(t) == 2).await;
    let spread: f64 = serde_json::from_value(
        c.execute(
            "const svg = document.getElementById('plot-m'); \
             const lines = svg.querySelectorAll('polyline'); \
             const ys = lines[lines.length - 1].getAttribute('points').trim().split(' ') \
               .map((p) => Number(p.split(',')[1])); \
             const frame = svg.querySelector('rect[stroke=\"#888\"]'); \
             return (Math.max(...ys) - Math.min(...ys)) / Number(frame.getAttribute('height'));",
            vec![],
        )
        .await
        .unwrap(),
    )
    .unwrap();
    assert!(
        (0.1..0.2).contains(&spread),
        "a 0.3 Nm cycle spans {spread:.2} of the plot's height"
    );
    let m_plot = text(&c, "#plot-m").await;
    assert!(m_plot.contains("above the scale"), "{m_plot}");
    // every legend sits above its plot's frame, none on the data
    let legends: serde_json::Value = c
        .execute(
            "const out = { shown: 0, covering: [] }; \
             for (const svg of document.querySelectorAll('svg')) { \
               const frame = svg.querySelector('rect[stroke=\"#888\"]'); \
               if (!frame) continue; \
               const top = Number(frame.getAttribute('y')); \
               for (const e of svg.querySelectorAll('text.legend')) { \
                 out.shown += 1; const b = e.getBBox(); \
                 if (b.y + b.height > top) out.covering.push(svg.id + ': ' + e.textContent); \
               } \
             } \
             return out;",
            vec![],
        )
        .await
        .unwrap();
    assert!(
        legends["shown"].as_u64().unwrap_or(0) >= 6,
        "legends: {legends}"
    );
    assert_eq!(legends["covering"], serde_json::json!([]), "{legends}");
    // the next trajectory has a line style and a legend entry of its own, and every sample,
    // the last one too (an end-of-cycle step), is drawn inside the frame, not on its border
    let lines: serde_json::Value = c
        .execute(
            "const out = { next: [], on_border: [] }; \
             for (const id of ['plot-alpha', 'plot-y']) { \
               const svg = document.getElementById(id); \
               const frame = svg.querySelector('rect[stroke=\"#888\"]'); \
               const left = Number(frame.getAttribute('x')); \
               const right = left + Number(frame.getAttribute('width')); \
               const legend = [...svg.querySelectorAll('text.legend')].map((t) => t.textContent); \
               const styles = [...svg.querySelectorAll('polyline')].map((p) => p.getAttribute('stroke-dasharray') + ' ' + p.getAttribute('stroke')); \
               out.next.push({ id, legend, styles }); \
               for (const p of svg.querySelectorAll('polyline')) { \
                 const xs = p.getAttribute('points').trim().split(' ').map((q) => Number(q.split(',')[0])); \
                 if (Math.min(...xs) <= left + 1 || Math.max(...xs) >= right - 1) out.on_border.push(id); \
               } \
             } \
             return out;",
            vec![],
        )
        .await
        .unwrap();
    for plot in lines["next"].as_array().unwrap() {
        let legend: Vec<String> = serde_json::from_value(plot["legend"].clone()).unwrap();
        let styles: Vec<String> = serde_json::from_value(plot["styles"].clone()).unwrap();
        assert!(
            legend.iter().any(|l| l.starts_with("next (cycle")),
            "{plot}"
        );
        let mut distinct = styles.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), styles.len(), "two lines look alike: {plot}");
    }
    assert_eq!(lines["on_border"], serde_json::json!([]), "{lines}");
    screenshot(&c, "7-small-moment-to-scale").await;

    // halt from the overview: one click on the station's row
    c.goto(&base).await.unwrap();
    wait_text(&c, "#card-station-2 .state", "overview again", |t| {
        t == "adapting" || t == "stable"
    })
    .await;
    c.find(Locator::Css("#card-station-2 button.halt-button"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    wait_text(
        &c,
        "#card-station-2 .state",
        "halted from the overview",
        |t| t == "halted",
    )
    .await;
    assert_eq!(
        run.service
            .station("station-2")
            .unwrap()
            .view()
            .status
            .state,
        rehab_ilc::protocol::LearningState::Halted
    );
    screenshot(&c, "8-overview-halted").await;

    z.close().await.unwrap();
    c.close().await.unwrap();
    drop(driver);
    run.stop().await;
}

/// Whether the checkbox `id` is checked.
async fn checked(c: &Client, id: &str) -> bool {
    c.execute(
        "return document.getElementById(arguments[0]).checked;",
        vec![json!(id)],
    )
    .await
    .unwrap()
    .as_bool()
    .unwrap()
}

/// Whether the element `id` is hidden.
async fn hidden(c: &Client, id: &str) -> bool {
    c.execute(
        "return document.getElementById(arguments[0]).hidden;",
        vec![json!(id)],
    )
    .await
    .unwrap()
    .as_bool()
    .unwrap()
}

/// A new patient's calibration step in the browser (issue #25): the session starts with a
/// calibration cycle (the default for a patient without sessions); the station page tells
/// the therapist to ask for a light push and offers to skip it; after the robot ran it the
/// page shows the fit and its quality; a therapist asks for it again and skips that one
/// (both audited); the patient's sessions table keeps the fit. Screenshots
/// `calibration-*.png`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_patients_calibration_step_in_a_real_browser() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1"]);
        c.stations[0].patient = None;
        c
    })
    .await;
    let (base, port) = (run.base.clone(), run.zenoh_port);
    let driver = start_driver();
    let c = browser(&driver, &dir.path().join("chromium-profile")).await;
    c.goto(&format!("{base}/patients")).await.unwrap();
    set_field(&c, "name", "tom").await;
    set_field(&c, "password", PASSWORD).await;
    click(&c, "login").await;
    wait_text(&c, "#card-s1 .patient", "idle station", |t| {
        t.contains("idle")
    })
    .await;
    c.goto(&format!("{base}/patients")).await.unwrap();
    set_field(&c, "new-pseudonym", "P-401").await;
    click(&c, "btn-add-patient").await;
    wait_text(&c, "#patient-P-401", "registered", |t| t.contains("20–70")).await;

    c.goto(&format!("{base}/patients/P-401")).await.unwrap();
    wait_text(&c, "#start-station", "idle station listed", |t| {
        t.contains("s1")
    })
    .await;
    assert!(
        checked(&c, "start-calibrate").await,
        "calibration is the default"
    );
    click(&c, "btn-start").await;
    wait_text(&c, "#patient-message", "session started", |t| {
        t.contains("with a calibration cycle")
    })
    .await;

    // the station page: what to tell the patient, and Skip
    c.goto(&format!("{base}/stations/s1")).await.unwrap();
    wait_text(&c, "#calibration-title", "calibration pending", |t| {
        t.contains("Calibration cycle 1")
    })
    .await;
    assert!(text(&c, "#calibration-text").await.contains("push lightly"));
    assert!(!hidden(&c, "btn-skip-calibration").await);
    assert!(hidden(&c, "btn-calibrate").await);
    screenshot(&c, "calibration-1-pending").await;

    // the robot runs it at a light push: the fit appears
    run_robot(&robot("s1", KneeType::Normal, 1, 11, port))
        .await
        .unwrap();
    let fit = wait_text(&c, "#calibration-text", "the fit", |t| {
        t.contains("This session's fit: gain")
    })
    .await;
    assert!(
        fit.contains("Nm/deg at 1000 N") && fit.contains("R²"),
        "{fit}"
    );
    assert!(hidden(&c, "btn-skip-calibration").await);
    assert!(!hidden(&c, "btn-calibrate").await);
    screenshot(&c, "calibration-2-fit").await;

    // again, then skipped: both audited
    click(&c, "btn-calibrate").await;
    wait_text(&c, "#calibration-title", "calibration pending again", |t| {
        t.contains("Calibration cycle 2")
    })
    .await;
    screenshot(&c, "calibration-3-again").await;
    click(&c, "btn-skip-calibration").await;
    wait_text(&c, "#calibration-title", "skipped", |t| t == "Calibration").await;
    let audit = wait_text(&c, "#audit tbody", "audited", |t| {
        t.contains("skip_calibration")
    })
    .await;
    assert!(audit.contains("calibrate"), "{audit}");

    // the patient's sessions table keeps the fit
    c.goto(&format!("{base}/patients/P-401")).await.unwrap();
    wait_text(
        &c,
        "#sessions tbody tr:nth-child(1) td:nth-child(11)",
        "the fit with the session",
        |t| t.contains("Nm/deg at 1000 N"),
    )
    .await;
    screenshot(&c, "calibration-4-patient").await;

    c.close().await.unwrap();
    drop(driver);
    run.stop().await;
}

/// Sets the value of the `<select>` `id` to `value` inside the page.
async fn select(c: &Client, id: &str, value: &str) {
    c.execute(
        "const s = document.getElementById(arguments[0]); s.value = arguments[1]; return s.value;",
        vec![json!(id), json!(value)],
    )
    .await
    .unwrap();
}

/// The clinic's workflow in the browser (issue #11): register a patient, start a session on an
/// idle station, watch its cycles arrive, end it from the station page, start the next one on
/// the other station and see the warm start in the progress plot and the sessions table.
/// Screenshots `clinic-*.png`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_therapist_runs_a_patient_across_two_stations_in_a_real_browser() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1", "s2"]);
        for s in &mut c.stations {
            s.patient = None;
        }
        c
    })
    .await;
    let (base, port) = (run.base.clone(), run.zenoh_port);
    let driver = start_driver();
    let c = browser(&driver, &dir.path().join("chromium-profile")).await;
    c.goto(&format!("{base}/patients")).await.unwrap();
    set_field(&c, "name", "tom").await;
    set_field(&c, "password", PASSWORD).await;
    click(&c, "login").await;
    wait_text(&c, "#card-s1 .patient", "idle stations", |t| {
        t.contains("idle")
    })
    .await;

    // register a patient
    c.goto(&format!("{base}/patients")).await.unwrap();
    set_field(&c, "new-pseudonym", "P-301").await;
    click(&c, "btn-add-patient").await;
    wait_text(&c, "#patient-P-301", "registered", |t| t.contains("20–70")).await;
    screenshot(&c, "clinic-1-patients").await;

    // start a session on s1 and watch its cycles arrive
    c.goto(&format!("{base}/patients/P-301")).await.unwrap();
    wait_text(&c, "#start-station", "idle stations listed", |t| {
        t.contains("s1")
    })
    .await;
    select(&c, "start-station", "s1").await;
    // a patient without sessions calibrates first by default; this session compares the
    // nominal start with the warm start below (the calibration's own test is
    // `a_new_patients_calibration_step_in_a_real_browser`)
    assert!(
        checked(&c, "start-calibrate").await,
        "calibration is the default"
    );
    click(&c, "start-calibrate").await;
    assert!(!checked(&c, "start-calibrate").await);
    click(&c, "btn-start").await;
    wait_text(&c, "#patient-message", "session started", |t| {
        t.contains("started on s1 from the nominal model")
    })
    .await;
    let mut opts = robot("s1", KneeType::Normal, 6, 3, port);
    opts.speedup = 35.0;
    run_robot(&opts).await.unwrap();
    let cycles = "#sessions tbody tr:nth-child(1) td:nth-child(5)";
    wait_text(&c, cycles, "cycles arrive", |t| t == "6").await;
    screenshot(&c, "clinic-2-first-session").await;

    // the overview's card: patient, where the session stands, the last cycle's M trace
    c.goto(&base).await.unwrap();
    wait_text(&c, "#card-s1 .progress", "card progress", |t| {
        t == "set 1 of 3 · repetition 7 of 10"
    })
    .await;
    assert_eq!(text(&c, "#card-s1 .patient").await, "P-301");
    assert!(text(&c, "#card-s1 svg.trace").await.contains("M, cycle 6"));
    assert!(!c
        .find_all(Locator::Css("#card-s1 svg.trace polyline"))
        .await
        .unwrap()
        .is_empty());
    assert_eq!(text(&c, "#card-s2 .progress").await, "idle: no session");
    // the robot's live samples of the running cycle show on the card as they come
    let z = session(port).await;
    let live = serde_json::json!({"cycle": 7, "first": 0, "m": [0.5, 0.8, 1.2, 1.0, 0.7, 0.4]});
    z.put("rehab/s1/live", live.to_string()).await.unwrap();
    wait_text(&c, "#card-s1 svg.trace", "live trace", |t| {
        t.contains("M, cycle 7 (running)")
    })
    .await;
    z.close().await.unwrap();
    screenshot(&c, "clinic-2b-overview-cards").await;

    // end it from the station page
    c.goto(&format!("{base}/stations/s1")).await.unwrap();
    wait_text(&c, "#summary", "station page", |t| t.contains("P-301")).await;
    click(&c, "btn-end-session").await;
    c.accept_alert().await.unwrap();
    wait_text(&c, "#summary", "idle", |t| t.contains("Idle")).await;

    // the next session on s2 starts warm
    c.goto(&format!("{base}/patients/P-301")).await.unwrap();
    wait_text(&c, "#start-station", "both idle", |t| t.contains("s2")).await;
    select(&c, "start-station", "s2").await;
    click(&c, "btn-start").await;
    wait_text(&c, "#patient-message", "warm start", |t| {
        t.contains("started on s2 from what session")
    })
    .await;
    let mut opts = robot("s2", KneeType::Normal, 2, 4, port);
    opts.speedup = 35.0;
    run_robot(&opts).await.unwrap();
    wait_text(
        &c,
        "#sessions tbody tr:nth-child(2) td:nth-child(5)",
        "second session",
        |t| t == "2",
    )
    .await;
    let from = text(&c, "#sessions tbody tr:nth-child(2) td:nth-child(10)").await;
    assert!(from.starts_with("session "), "{from}");
    let m = |row: usize| {
        let c = &c;
        async move {
            text(
                c,
                &format!("#sessions tbody tr:nth-child({row}) td:nth-child(7)"),
            )
            .await
            .parse::<f64>()
            .unwrap()
        }
    };
    let (m1, m2) = (m(1).await, m(2).await);
    assert!(m2 < 0.25 * m1, "first-cycle max |M|: {m1} then {m2}");
    let legend = text(&c, "#plot-progress").await;
    assert!(legend.contains("(warm start)"), "{legend}");
    assert_eq!(
        c.find_all(Locator::Css("#plot-progress polyline"))
            .await
            .unwrap()
            .len(),
        2
    );
    screenshot(&c, "clinic-3-warm-start").await;
    c.close().await.unwrap();
    run.stop().await;
}

/// In the page: a record of the dashboard's control requests (`__sent`: time, address, body)
/// and of pointer releases (`__ups`), and a way to make the next control requests fail
/// (`__fail`: "network", "503" or "422", one per request) without touching the server.
const RECORDER: &str = r#"
window.__sent = []; window.__ups = []; window.__fail = [];
const realFetch = window.fetch.bind(window);
window.fetch = (url, init) => {
  const u = String(url);
  if (u.endsWith('/control')) {
    window.__sent.push({ t: performance.now(), url: u, body: init && init.body });
    const f = window.__fail.shift();
    const answer = (status, message) => Promise.resolve(new Response(JSON.stringify({ field: null, message }),
      { status, headers: { 'Content-Type': 'application/json' } }));
    if (f === 'network') return Promise.reject(new TypeError('Failed to fetch'));
    if (f === '503') return answer(503, 'unavailable in the test');
    if (f === '422') return answer(422, 'refused in the test');
  }
  return realFetch(url, init);
};
document.addEventListener('pointerup', () => window.__ups.push(performance.now()), true);
return true;
"#;

/// What the card of `station` shows: state, button, press status, cycle.
async fn card_of(c: &Client, station: &str) -> serde_json::Value {
    c.execute(
        "const card = document.getElementById('card-' + arguments[0]); \
         if (!card) return null; \
         const b = card.querySelector('.halt-button'); \
         return { state: card.querySelector('.state').textContent, halted: card.classList.contains('halted'), \
           button: b.textContent, disabled: b.disabled, \
           status: card.querySelector('.press-status').textContent, \
           cycle: Number(card.querySelector('.cycle').textContent) };",
        vec![json!(station)],
    )
    .await
    .unwrap()
}

/// Polls the card of `station` until `ok(card)` or 30 s pass.
async fn wait_card(
    c: &Client,
    station: &str,
    what: &str,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let card = card_of(c, station).await;
        if ok(&card) {
            return card;
        }
        if start.elapsed() > Duration::from_secs(30) {
            screenshot(c, &format!("timeout-{}", what.replace(' ', "-"))).await;
            panic!("{what}: the card of {station} shows {card}");
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
}

/// A real mouse press through WebDriver: the pointer to the centre of `css`, the primary
/// button down, held for `hold`, up.
async fn press(c: &Client, css: &str, hold: Duration) {
    use fantoccini::actions::{InputSource, MouseActions, PointerAction, MOUSE_BUTTON_LEFT};
    let at: [f64; 2] = serde_json::from_value(
        c.execute(
            "const r = document.querySelector(arguments[0]).getBoundingClientRect(); \
             return [r.left + r.width / 2, r.top + r.height / 2];",
            vec![json!(css)],
        )
        .await
        .unwrap(),
    )
    .unwrap();
    let mouse = MouseActions::new("mouse".into())
        .then(PointerAction::MoveTo {
            duration: None,
            x: at[0].round(),
            y: at[1].round(),
        })
        .then(PointerAction::Down {
            button: MOUSE_BUTTON_LEFT,
        })
        .pause(hold)
        .then(PointerAction::Up {
            button: MOUSE_BUTTON_LEFT,
        });
    c.perform_actions(mouse).await.unwrap();
}

/// The control requests the page sent since the `from`-th, and the pointer releases since the
/// `ups`-th: (times of the requests, their addresses, times of the releases).
async fn sent_since(c: &Client, from: usize, ups: usize) -> (Vec<f64>, Vec<String>, Vec<f64>) {
    let v = c
        .execute(
            "return [window.__sent.slice(arguments[0]).map((s) => s.t), \
                     window.__sent.slice(arguments[0]).map((s) => s.url + ' ' + s.body), \
                     window.__ups.slice(arguments[1])];",
            vec![json!(from), json!(ups)],
        )
        .await
        .unwrap();
    serde_json::from_value(v).unwrap()
}

async fn counts(c: &Client) -> (usize, usize) {
    let v = c
        .execute(
            "return [window.__sent.length, window.__ups.length];",
            vec![],
        )
        .await
        .unwrap();
    serde_json::from_value(v).unwrap()
}

/// The halt entries of `station`'s audit trail made by `user`.
async fn halts_audited(base: &str, login: &common::dashboard::Login, station: &str) -> usize {
    let trail =
        common::dashboard::get_json(base, login, &format!("/api/stations/{station}/audit")).await;
    trail
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["action"] == "halt" && a["user"] == "tom")
        .count()
}

fn learning(s: rehab_ilc::protocol::LearningState) -> bool {
    use rehab_ilc::protocol::LearningState::{Converged, Learning};
    matches!(s, Learning | Converged)
}

/// Issue #30: the overview's Halt button acts on every press while the cards update live.
/// Three stations learn from virtual robots at 35 times real time (the cards update many
/// times a second); a therapist presses each card's Halt button with a real mouse, 5 presses
/// each of 50, 100, 200 and 300 ms, and resumes the station in between: every press halts
/// the station, on the press (before the release), with one request and one audit entry; no
/// pressable element of a card is ever replaced. Then a keyboard press (Enter: one request),
/// an undelivered press (shown on the card at once and retried until delivered) and a refused
/// one (shown, not retried). Screenshots `halt-*.png`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_press_of_halt_on_the_live_overview_halts_the_station() {
    use rehab_ilc::protocol::LearningState::Halted;
    let stations = ["s1", "s2", "s3"];
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &stations)).await;
    let (base, port) = (run.base.clone(), run.zenoh_port);
    let state = |id: &str| run.service.station(id).unwrap().view().status.state;
    let knees = [KneeType::Varus, KneeType::Normal, KneeType::Valgus];
    let robots: Vec<_> = stations
        .iter()
        .zip(knees)
        .enumerate()
        .map(|(i, (id, knee))| {
            let mut opts = robot(id, knee, 1_000_000, i as u64, port);
            opts.speedup = 35.0; // a 7 s cycle in 0.2 s, its live samples every 13 ms
            opts.patience = Duration::from_secs(60);
            tokio::spawn(async move { run_robot(&opts).await })
        })
        .collect();
    let driver = start_driver();
    let c = browser(&driver, &dir.path().join("chromium-profile")).await;
    c.goto(&base).await.unwrap();
    set_field(&c, "name", "tom").await;
    set_field(&c, "password", PASSWORD).await;
    click(&c, "login").await;
    for id in stations {
        wait_text(&c, &format!("#card-{id} .robot"), "robot online", |t| {
            t == "online"
        })
        .await;
        wait_text(&c, &format!("#card-{id} .cycle"), "cycles counted", |t| {
            t.parse::<u64>().unwrap_or(0) >= 3
        })
        .await;
    }
    // the same log-in's API as a client of its own, to resume and to read the audit trail
    let api = common::dashboard::log_in(&base, "tom", PASSWORD)
        .await
        .unwrap();

    // the cards update continuously, and not one of their elements is replaced
    c.execute(
        "window.__keep = [...document.querySelectorAll('#cards .card, #cards a, #cards button, #cards svg, #cards .press-status')]; \
         window.__updates = 0; \
         new MutationObserver(() => { window.__updates += 1; }).observe(document.getElementById('cards'), \
           { subtree: true, childList: true, characterData: true, attributes: true }); \
         return window.__keep.length;",
        vec![],
    )
    .await
    .unwrap();
    let same_elements = "const now = [...document.querySelectorAll('#cards .card, #cards a, #cards button, #cards svg, #cards .press-status')]; \
         return now.length === window.__keep.length && now.every((e, i) => e === window.__keep[i] && e.isConnected);";
    tokio::time::sleep(Duration::from_secs(5)).await;
    let updates: u64 =
        serde_json::from_value(c.execute("return window.__updates;", vec![]).await.unwrap())
            .unwrap();
    eprintln!("overview: {updates} card updates in 5 s");
    assert!(updates >= 50, "{updates} card updates in 5 s");
    assert_eq!(
        c.execute(same_elements, vec![]).await.unwrap(),
        json!(true),
        "an element of a card was replaced"
    );
    assert!(text(&c, "#card-s1 svg.trace").await.contains("(running)"));
    screenshot(&c, "halt-1-overview-live").await;

    c.execute(RECORDER, vec![]).await.unwrap();
    let holds = [50u64, 100, 200, 300];
    // per station and hold: presses that halted, and halts accepted before the release
    let mut halted = vec![vec![0usize; holds.len()]; stations.len()];
    let mut before_release = vec![vec![0usize; holds.len()]; stations.len()];
    let started = Instant::now();
    for (si, id) in stations.iter().enumerate() {
        let button = format!("#card-{id} .halt-button");
        for (hi, hold) in holds.iter().enumerate() {
            for _ in 0..5 {
                // a learning station whose card offers Halt
                let ready = wait_card(&c, id, "ready to halt", |d| {
                    d["button"] == "Halt" && d["disabled"] == false && d["halted"] == false
                })
                .await;
                assert!(learning(state(id)), "{id}: {ready}");
                let (sent0, ups0) = counts(&c).await;
                press(&c, &button, Duration::from_millis(*hold)).await;
                let at_release: String = serde_json::from_value(
                    c.execute(
                        "return document.querySelector(arguments[0]).textContent;",
                        vec![json!(format!("#card-{id} .press-status"))],
                    )
                    .await
                    .unwrap(),
                )
                .unwrap();
                let t0 = Instant::now();
                while state(id) != Halted && t0.elapsed() < Duration::from_secs(3) {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                if state(id) != Halted {
                    eprintln!("{id}: a {hold} ms press did not halt");
                    continue;
                }
                halted[si][hi] += 1;
                if at_release.starts_with("Halt accepted") {
                    before_release[si][hi] += 1;
                }
                // the card shows it
                wait_card(&c, id, "halt shown", |d| {
                    d["state"] == "halted"
                        && d["halted"] == true
                        && d["button"] == "Halted"
                        && d["disabled"] == true
                        && d["status"].as_str().is_some_and(|s| s.starts_with("Halt"))
                })
                .await;
                // one request, sent on the press, before the release
                let (sent, what, ups) = sent_since(&c, sent0, ups0).await;
                assert_eq!(sent.len(), 1, "{id}, {hold} ms: {what:?}");
                let expected = format!(r#"/api/stations/{id}/control {{"action":"halt"}}"#);
                assert!(what[0].ends_with(&expected), "{what:?}");
                assert_eq!(ups.len(), 1, "{id}, {hold} ms: releases {ups:?}");
                assert!(
                    sent[0] < ups[0],
                    "{id}, {hold} ms: sent at {} ms, released at {} ms",
                    sent[0],
                    ups[0]
                );
                let hold_ms = *hold as f64;
                assert!(
                    ups[0] - sent[0] > 0.5 * hold_ms,
                    "{id}: held {hold} ms, sent {} ms before the release",
                    ups[0] - sent[0]
                );
                if si == 0 && hi == holds.len() - 1 {
                    screenshot(&c, "halt-2-halted").await;
                }
                // resume over the API; the robot learns again, the card offers Halt again
                let (status, answer) = common::dashboard::send(
                    reqwest::Method::POST,
                    &base,
                    Some(&api),
                    &format!("/api/stations/{id}/control"),
                    r#"{"action":"resume"}"#,
                )
                .await;
                assert_eq!(status, reqwest::StatusCode::OK, "{answer}");
                assert_eq!(answer["changed"], true, "{answer}");
                let cycle = card_of(&c, id).await["cycle"].as_u64().unwrap();
                wait_card(&c, id, "resumed", |d| {
                    d["button"] == "Halt"
                        && d["disabled"] == false
                        && d["status"] == ""
                        && d["cycle"].as_u64().unwrap_or(0) > cycle
                })
                .await;
            }
        }
    }
    eprintln!(
        "{} presses in {:.1} s",
        stations.len() * holds.len() * 5,
        started.elapsed().as_secs_f64()
    );
    for (si, id) in stations.iter().enumerate() {
        for (hi, hold) in holds.iter().enumerate() {
            eprintln!(
                "{id}: {hold} ms presses: {} of 5 halted ({} accepted before the release)",
                halted[si][hi], before_release[si][hi]
            );
        }
    }
    for (si, id) in stations.iter().enumerate() {
        let total: usize = halted[si].iter().sum();
        assert_eq!(
            total, 20,
            "{id}: {total} of 20 presses halted: {:?}",
            halted[si]
        );
        assert_eq!(
            halts_audited(&base, &api, id).await,
            20,
            "{id}: one audited halt per press"
        );
    }
    assert_eq!(
        c.execute(same_elements, vec![]).await.unwrap(),
        json!(true),
        "an element of a card was replaced"
    );

    // the keyboard: Enter on the focused button halts once (no second request by a click)
    {
        use fantoccini::actions::{InputSource, KeyAction, KeyActions};
        use fantoccini::key::Key;
        wait_card(&c, "s2", "ready for the keyboard", |d| {
            d["button"] == "Halt" && d["disabled"] == false
        })
        .await;
        let (sent0, _) = counts(&c).await;
        c.execute(
            "document.querySelector('#card-s2 .halt-button').focus(); return true;",
            vec![],
        )
        .await
        .unwrap();
        let keys = KeyActions::new("keyboard".into())
            .then(KeyAction::Down {
                value: Key::Enter.into(),
            })
            .pause(Duration::from_millis(100))
            .then(KeyAction::Up {
                value: Key::Enter.into(),
            });
        c.perform_actions(keys).await.unwrap();
        wait_card(&c, "s2", "halted by the keyboard", |d| {
            d["state"] == "halted"
        })
        .await;
        assert_eq!(state("s2"), Halted);
        tokio::time::sleep(Duration::from_millis(500)).await;
        let (sent, what, _) = sent_since(&c, sent0, 0).await;
        assert_eq!(sent.len(), 1, "Enter: {what:?}");
        assert_eq!(halts_audited(&base, &api, "s2").await, 21);
    }

    // an undelivered press says so at once and is retried until delivered
    wait_card(&c, "s1", "ready for the retry", |d| {
        d["button"] == "Halt" && d["disabled"] == false
    })
    .await;
    let (sent0, _) = counts(&c).await;
    c.execute(
        "window.__fail = ['network', '503', 'network']; return true;",
        vec![],
    )
    .await
    .unwrap();
    press(&c, "#card-s1 .halt-button", Duration::from_millis(100)).await;
    let shown = wait_card(&c, "s1", "retrying shown", |d| {
        d["status"]
            .as_str()
            .is_some_and(|s| s.starts_with("Halt not delivered yet — retrying"))
    })
    .await;
    assert!(learning(state("s1")), "{shown}");
    screenshot(&c, "halt-3-retrying").await;
    wait_card(&c, "s1", "delivered on a retry", |d| {
        d["state"] == "halted" && d["status"].as_str().is_some_and(|s| s.starts_with("Halt"))
    })
    .await;
    assert_eq!(state("s1"), Halted);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (sent, what, _) = sent_since(&c, sent0, 0).await;
    assert_eq!(sent.len(), 4, "three failures, then delivered: {what:?}");
    assert!(
        sent.windows(2).all(|w| w[1] - w[0] >= 900.0),
        "retried every second: {sent:?}"
    );
    assert_eq!(halts_audited(&base, &api, "s1").await, 21);

    // a refusal is shown, not retried
    wait_card(&c, "s3", "ready for the refusal", |d| {
        d["button"] == "Halt" && d["disabled"] == false
    })
    .await;
    let (sent0, _) = counts(&c).await;
    c.execute("window.__fail = ['422']; return true;", vec![])
        .await
        .unwrap();
    press(&c, "#card-s3 .halt-button", Duration::from_millis(100)).await;
    wait_card(&c, "s3", "refusal shown", |d| {
        d["status"] == "Halt refused: refused in the test"
    })
    .await;
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let (sent, what, _) = sent_since(&c, sent0, 0).await;
    assert_eq!(sent.len(), 1, "a refusal is not retried: {what:?}");
    assert!(learning(state("s3")));
    screenshot(&c, "halt-4-refused").await;
    assert_eq!(halts_audited(&base, &api, "s3").await, 20);
    assert_eq!(
        c.execute(same_elements, vec![]).await.unwrap(),
        json!(true),
        "an element of a card was replaced"
    );

    for r in robots {
        r.abort();
    }
    c.close().await.unwrap();
    drop(driver);
    run.stop().await;
}

/// The ids of the overview's cards, in the order shown.
async fn card_order(c: &Client) -> Vec<String> {
    serde_json::from_value(
        c.execute(
            "return [...document.querySelectorAll('#cards .card')].map((e) => e.id.slice(5));",
            vec![],
        )
        .await
        .unwrap(),
    )
    .unwrap()
}

/// Clicks the first element matching `css`.
async fn click_css(c: &Client, css: &str) {
    c.find(Locator::Css(css))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
}

/// Whether the element matching `css` is shown (exists and not hidden).
async fn shown(c: &Client, css: &str) -> bool {
    c.execute(
        "const e = document.querySelector(arguments[0]); return !!e && !e.hidden;",
        vec![json!(css)],
    )
    .await
    .unwrap()
    .as_bool()
    .unwrap()
}

/// The ward, round two (issue #26), in a real browser at 1400x900 and 1024x768: the cards in
/// order of need (halted with a present alarm, unacknowledged alarms, prescription complete,
/// running, free), the reason in plain words, Resume and Acknowledge on the card, an alarm
/// that is over shown as past, a disabled Halt that does not look like one, every Halt in
/// view at 1024x768, the rest between sets counting down with "Go on now", and a complete
/// prescription with "Add a set" and "End session". Screenshots `ward-*.png`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ward_overview_sorts_by_need_and_speaks_plainly() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1", "s2", "s3"]);
        for s in &mut c.stations {
            s.patient = None;
        }
        c
    })
    .await;
    let (base, port) = (run.base.clone(), run.zenoh_port);
    let tom = common::dashboard::log_in(&base, "tom", PASSWORD)
        .await
        .unwrap();
    let tom = std::sync::Arc::new(tom);
    let post = |path: String, body: String| {
        let (base, tom) = (base.clone(), tom.clone());
        async move {
            let (s, v) =
                common::dashboard::send(reqwest::Method::POST, &base, Some(&*tom), &path, &body)
                    .await;
            assert!(s.is_success(), "{path}: {v}");
        }
    };
    for (p, rx, station) in [
        (
            "P-701",
            r#"{"sets": 2, "repetitions": 1, "rest_s": 600}"#,
            "s1",
        ),
        ("P-702", r#"{"sets": 3}"#, "s2"),
        ("P-703", r#"{"sets": 1, "repetitions": 1}"#, "s3"),
    ] {
        post(
            "/api/patients".into(),
            format!(r#"{{"pseudonym": "{p}", "prescription": {rx}}}"#),
        )
        .await;
        post(
            format!("/api/stations/{station}/session"),
            format!(r#"{{"patient": "{p}", "calibrate": false}}"#),
        )
        .await;
    }
    // s1 rests after its first set, s3 completes its prescription
    for s in ["s1", "s3"] {
        let report = run_robot(&robot(s, KneeType::Normal, 1, 5, port))
            .await
            .unwrap();
        assert_eq!(report.accepted, 1);
    }
    // their robots left: the robot_offline alarms are seen (acknowledged), so the hold
    // decides their order
    for s in ["s1", "s3"] {
        // the robot's token goes after its last answer: wait for its alarm, then see it
        let deadline = Instant::now() + Duration::from_secs(20);
        let st = loop {
            let st = common::dashboard::get_json(&base, &*tom, &format!("/api/stations/{s}")).await;
            let offline = st["status"]["alarms"]
                .as_array()
                .unwrap()
                .iter()
                .any(|a| a["code"] == "robot_offline");
            if offline || Instant::now() > deadline {
                break st;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        for a in st["status"]["alarms"].as_array().unwrap() {
            post(
                format!("/api/stations/{s}/control"),
                format!(r#"{{"action": "acknowledge", "alarm": {}}}"#, a["id"]),
            )
            .await;
        }
    }
    // s2: a knee moment above its 40 Nm limit halts it
    let z = session(port).await;
    let t2 = trajectory_as(&z, "s2", "none").await;
    let mut p = LegPressPatient::new(KneeType::Normal, t2.ts, SimulationOptions::default());
    let mut high = run_cycle(&mut p, &t2);
    for (k, m) in high.m.iter_mut().enumerate() {
        *m = 44.0 * (std::f64::consts::PI * k as f64 / 70.0).sin();
    }
    let _ = get(
        &z,
        "rehab/s2/cycle",
        Some(serde_json::to_string(&high).unwrap()),
    )
    .await;
    assert_eq!(
        run.service.station("s2").unwrap().view().status.state,
        rehab_ilc::protocol::LearningState::Halted
    );

    let driver = start_driver();
    let c = browser(&driver, &dir.path().join("chromium-profile")).await;
    c.set_window_size(1400, 900).await.unwrap();
    c.goto(&base).await.unwrap();
    set_field(&c, "name", "tom").await;
    set_field(&c, "password", PASSWORD).await;
    click(&c, "login").await;
    wait_text(&c, "#card-s2 .reason", "the halt's reason", |t| {
        t.starts_with("Halted: knee moment") && t.contains("above its 40 Nm limit")
    })
    .await;
    assert_eq!(
        card_order(&c).await,
        ["s2", "s3", "s1"],
        "halted, complete, resting"
    );
    assert!(shown(&c, "#card-s2 button.resume").await);
    assert!(shown(&c, "#card-s2 button.acknowledge").await);
    assert!(!shown(&c, "#card-s1 button.resume").await);
    // the disabled Halt of a halted station is not the red of one that acts
    let look: serde_json::Value = c
        .execute(
            "const b = document.querySelector('#card-s2 .halt-button'); \
             return { disabled: b.disabled, bg: getComputedStyle(b).backgroundColor, label: b.textContent };",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(look["disabled"], true);
    assert_ne!(look["bg"], "rgb(164, 22, 26)", "{look}");
    let live = text(&c, "#card-s2 .alarms").await;
    assert!(
        live.contains("knee moment 44.0 Nm") && !live.contains("(over)"),
        "{live}"
    );
    assert!(text(&c, "#card-s2 .state").await == "halted");
    let rest = text(&c, "#card-s1 .progress").await;
    assert!(
        rest.starts_with("rest: 9:") && rest.contains("left"),
        "{rest}"
    );
    assert!(shown(&c, "#card-s1 button.go-on").await);
    assert!(text(&c, "#card-s3 .progress")
        .await
        .starts_with("prescription complete"));
    assert!(
        shown(&c, "#card-s3 button.add-set").await
            && shown(&c, "#card-s3 button.end-session").await
    );
    screenshot(&c, "ward-1-1400x900").await;

    // a laptop: every card's Halt in view without scrolling
    c.set_window_size(1024, 768).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let in_view: Vec<bool> = serde_json::from_value(
        c.execute(
            "return [...document.querySelectorAll('#cards .halt-button')].map((b) => { \
               const r = b.getBoundingClientRect(); return r.top >= 0 && r.bottom <= window.innerHeight \
               && r.right <= window.innerWidth; });",
            vec![],
        )
        .await
        .unwrap(),
    )
    .unwrap();
    assert_eq!(in_view, [true, true, true]);
    screenshot(&c, "ward-2-1024x768").await;
    c.set_window_size(1400, 900).await.unwrap();

    // Resume from the card; the next cycle ends the moment's condition: the alarm is past,
    // not red, until acknowledged from the card
    click_css(&c, "#card-s2 button.resume").await;
    wait_text(&c, "#card-s2 .state", "resumed", |t| t != "halted").await;
    let t2 = trajectory_as(&z, "s2", "none").await;
    get(
        &z,
        "rehab/s2/cycle",
        Some(serde_json::to_string(&run_cycle(&mut p, &t2)).unwrap()),
    )
    .await
    .unwrap();
    wait_text(&c, "#card-s2 .alarms", "the alarm is over", |t| {
        t.contains("(over)")
    })
    .await;
    let class = c
        .execute(
            "return document.getElementById('card-s2').className;",
            vec![],
        )
        .await
        .unwrap();
    assert!(class.as_str().unwrap().contains("alarm-past"), "{class}");
    screenshot(&c, "ward-3-past-alarm").await;
    click_css(&c, "#card-s2 button.acknowledge").await;
    wait_text(&c, "#card-s2 .alarms", "acknowledged", |t| t == "no alarms").await;
    // the cards keep their places while the pointer is on them (a press lands where it was
    // aimed): still s2 first; once the pointer has left, the complete one comes first
    assert_eq!(card_order(&c).await[0], "s2", "no move under the pointer");
    c.execute(
        "document.activeElement.blur(); \
         document.getElementById('cards').dispatchEvent(new PointerEvent('pointerleave'));",
        vec![],
    )
    .await
    .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(card_order(&c).await[0], "s3");

    // the rest ends at once on "Go on now"; a set is added to the complete one
    click_css(&c, "#card-s1 button.go-on").await;
    wait_text(&c, "#card-s1 .progress", "the next set", |t| {
        t.starts_with("set 2 of 2")
    })
    .await;
    click_css(&c, "#card-s3 button.add-set").await;
    wait_text(&c, "#card-s3 .progress", "a set added", |t| {
        t.starts_with("rest:")
    })
    .await;
    screenshot(&c, "ward-4-go-on-and-add-set").await;

    // the station page: Resume beside Halt, the audit trail in sentences, the technical
    // figures behind a toggle; the robot's long id on hover only
    c.goto(&format!("{base}/stations/s2")).await.unwrap();
    let audit = wait_text(&c, "#audit tbody", "audit sentences", |t| {
        t.contains("Halted by the system") && t.contains("Resumed by tom")
    })
    .await;
    assert!(audit.contains("Alarm acknowledged by tom"), "{audit}");
    assert!(
        audit.contains("knee moment") || audit.contains("max |M|"),
        "{audit}"
    );
    let bar: serde_json::Value = c
        .execute(
            "const h = document.getElementById('btn-halt').getBoundingClientRect(),                r = document.getElementById('btn-resume').getBoundingClientRect();              return { same_row: Math.abs(h.top - r.top) < 5, in_view: r.bottom <= window.innerHeight,                details_open: document.getElementById('details').open };",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(
        bar,
        json!({"same_row": true, "in_view": true, "details_open": false})
    );
    screenshot(&c, "ward-5-station-page").await;
    // s3 rests after its added set: the countdown beside Halt ticks
    c.goto(&format!("{base}/stations/s3")).await.unwrap();
    let first = wait_text(&c, "#bar-state", "rest beside Halt", |t| {
        t.starts_with("Rest between sets:")
    })
    .await;
    wait_text(&c, "#bar-state", "the countdown ticks", |t| {
        t.starts_with("Rest between sets:") && t != first
    })
    .await;
    // the glossary says what the words mean
    c.goto(&format!("{base}/glossary")).await.unwrap();
    let words = wait_text(&c, "#glossary", "glossary", |t| {
        t.contains("Reset learning")
    })
    .await;
    for term in [
        "adapting",
        "stable",
        "Pause, Halt, End session",
        "Calibration",
        "past",
    ] {
        assert!(words.contains(term), "{term}");
    }

    z.close().await.unwrap();
    c.close().await.unwrap();
    drop(driver);
    run.stop().await;
}

/// The value of the input `id`.
async fn value(c: &Client, id: &str) -> String {
    c.execute(
        "return document.getElementById(arguments[0]).value;",
        vec![json!(id)],
    )
    .await
    .unwrap()
    .as_str()
    .unwrap()
    .to_string()
}

/// Forms that help (issue #26): a name, or a name with a birth year, is refused as a
/// pseudonym with the rule in words; an emptied field and a negative count are named and
/// nothing is saved; a value the service refuses keeps what was typed. Screenshots
/// `forms-*.png` at 1400x900 and 1024x768.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_forms_say_what_is_wrong_and_keep_what_was_typed() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1"]);
        c.stations[0].patient = None;
        c
    })
    .await;
    let base = run.base.clone();
    let driver = start_driver();
    let c = browser(&driver, &dir.path().join("chromium-profile")).await;
    c.set_window_size(1400, 900).await.unwrap();
    c.goto(&format!("{base}/patients")).await.unwrap();
    set_field(&c, "name", "tom").await;
    set_field(&c, "password", PASSWORD).await;
    click(&c, "login").await;
    c.goto(&format!("{base}/patients")).await.unwrap();
    for name in ["Anna Schmidt", "Anna-Schmidt-1950"] {
        set_field(&c, "new-pseudonym", name).await;
        click(&c, "btn-add-patient").await;
        let m = wait_text(&c, "#patient-message", "refused", |t| t.contains(name)).await;
        assert!(m.contains("one or two capital letters, a hyphen"), "{m}");
        assert_eq!(
            value(&c, "new-pseudonym").await,
            name,
            "what was typed stays"
        );
    }
    screenshot(&c, "forms-1-pseudonym-refused").await;
    set_field(&c, "new-pseudonym", "P-0042").await;
    click(&c, "btn-add-patient").await;
    wait_text(&c, "#patient-P-0042", "registered", |t| t.contains("20–70")).await;

    c.set_window_size(1024, 768).await.unwrap();
    c.goto(&format!("{base}/patients/P-0042")).await.unwrap();
    wait_text(&c, "#start-station", "page loaded", |t| t.contains("s1")).await;
    let saved = || async {
        let tom = common::dashboard::log_in(&base, "tom", PASSWORD)
            .await
            .unwrap();
        common::dashboard::get_json(&base, &tom, "/api/patients/P-0042").await["prescription"]
            .clone()
    };
    let before = saved().await;
    // an emptied field: named, nothing saved (never a silent 0)
    set_field(&c, "rx-rest", "").await;
    click(&c, "btn-rx").await;
    wait_text(&c, "#patient-message", "empty field", |t| {
        t.contains("rest between sets: enter a value")
    })
    .await;
    assert_eq!(saved().await, before);
    // a negative count: named in words
    set_field(&c, "rx-rest", "45").await;
    set_field(&c, "rx-reps", "-3").await;
    click(&c, "btn-rx").await;
    wait_text(&c, "#patient-message", "negative count", |t| {
        t.contains("repetitions: a whole number from 1, not -3")
    })
    .await;
    assert_eq!(value(&c, "rx-reps").await, "-3");
    assert_eq!(saved().await, before);
    screenshot(&c, "forms-2-field-named-1024x768").await;
    // refused by the service: the form keeps what was typed
    set_field(&c, "rx-reps", "12").await;
    set_field(&c, "rx-moment", "1000").await;
    click(&c, "btn-rx").await;
    let m = wait_text(&c, "#patient-message", "refused", |t| {
        t.contains("keeps what you typed")
    })
    .await;
    assert!(
        m.contains("moment_alarm") && m.contains("keeps what you typed"),
        "{m}"
    );
    assert_eq!(value(&c, "rx-moment").await, "1000");
    assert_eq!(value(&c, "rx-reps").await, "12");
    assert_eq!(saved().await, before);
    screenshot(&c, "forms-3-refused-keeps-input").await;

    c.close().await.unwrap();
    drop(driver);
    run.stop().await;
}
