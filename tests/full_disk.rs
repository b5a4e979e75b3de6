//! A full disk under the database (issue #31, point 1), on size-limited filesystems the test
//! mounts itself (a tmpfs; as root, as CI runs): with the robot's cycles coming in over Zenoh,
//! submissions get `storage` refusals (never a crash, never an acknowledgement before the
//! commit), the ward sees the alarm `storage_failed` at once, nothing acknowledged is lost,
//! the database passes its integrity check, and the service recovers by itself within
//! seconds of space coming back. SQLite (its database and WAL in one directory) here;
//! PostgreSQL with its data directory, or its WAL directory alone, on the small filesystem.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::service::{config, get, session, start};
use rehab_ilc::app::{App, DATABASE};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{AlarmCode, ErrorCode, TrajectoryMsg};
use rehab_ilc::robot::run_cycle;

/// A tmpfs of `size` mounted on a fresh directory, unmounted when dropped.
pub struct SmallDisk {
    dir: tempfile::TempDir,
}

impl SmallDisk {
    /// Mounts it; `None` (and a note) when the tests do not run as root.
    pub fn mount(size: &str) -> Option<Self> {
        if !common::postgres::is_root() {
            eprintln!("full_disk: skipped, mounting a tmpfs needs root (CI runs as root)");
            return None;
        }
        let dir = tempfile::Builder::new()
            .prefix("rehab-full-")
            .tempdir()
            .unwrap();
        let out = Command::new("mount")
            .args([
                "-t",
                "tmpfs",
                "-o",
                &format!("size={size},mode=0777"),
                "tmpfs",
            ])
            .arg(dir.path())
            .output()
            .unwrap();
        if !out.status.success() {
            let why = String::from_utf8_lossy(&out.stderr).to_lowercase();
            // a container without the right to mount: say so loudly, run nothing
            let denied = ["permission denied", "not permitted", "superuser"]
                .iter()
                .any(|w| why.contains(w));
            assert!(denied, "mount -t tmpfs failed: {why}");
            eprintln!("full_disk: SKIPPED, this machine may not mount a tmpfs: {why}");
            return None;
        }
        Some(Self { dir })
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Fills what is left of it with a file (until the filesystem says it is full).
    pub fn fill(&self) -> PathBuf {
        let path = self.path().join("filler");
        let mut f = std::fs::File::create(&path).unwrap();
        let chunk = vec![0u8; 64 << 10];
        while f.write_all(&chunk).is_ok() {}
        // the last bytes a partial chunk did not take
        while f.write_all(&[0u8; 512]).is_ok() {}
        let _ = f.flush();
        path
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount")
            .arg("-l")
            .arg(self.dir.path())
            .status();
    }
}

/// The robot's side: one simulated patient, the cycles it had acknowledged.
struct Robot {
    patient: LegPressPatient,
    pending: TrajectoryMsg,
    acknowledged: Vec<u64>,
}

/// What happened to one offered cycle.
#[derive(Debug, PartialEq)]
enum Fate {
    Acknowledged,
    Storage,
}

impl Robot {
    fn new(first: TrajectoryMsg) -> Self {
        Self {
            patient: LegPressPatient::new(KneeType::Normal, first.ts, SimulationOptions::default()),
            pending: first,
            acknowledged: Vec::new(),
        }
    }

    /// Runs the pending trajectory and offers the cycle until answered: acknowledged (the
    /// next trajectory) or refused with `storage`; any other answer fails the test.
    async fn offer(
        &mut self,
        z: &zenoh::Session,
        msg: Option<&rehab_ilc::protocol::CycleMsg>,
    ) -> (Fate, rehab_ilc::protocol::CycleMsg) {
        let msg = match msg {
            Some(m) => m.clone(),
            None => run_cycle(&mut self.patient, &self.pending),
        };
        let payload = serde_json::to_string(&msg).unwrap();
        match get(z, "rehab/s1/cycle", Some(payload)).await {
            Ok(next) => {
                self.acknowledged.push(msg.cycle);
                self.pending = serde_json::from_str(&next).unwrap();
                (Fate::Acknowledged, msg)
            }
            Err(e) if e.code == ErrorCode::Storage => (Fate::Storage, msg),
            Err(e) => panic!("cycle {}: {e:?}", msg.cycle),
        }
    }
}

fn storage_alarm(app: &App) -> Option<bool> {
    app.station("s1")
        .unwrap()
        .view()
        .status
        .alarms
        .iter()
        .find(|a| a.code == AlarmCode::StorageFailed)
        .map(|a| a.active)
}

/// The robot against the service while the disk fills and empties again; returns the cycles
/// acknowledged and how long the recovery took.
async fn through_a_full_disk(
    app: &App,
    port: u16,
    fill: impl FnOnce() -> PathBuf,
    supervise: impl Fn(),
) -> (Vec<u64>, Duration) {
    let z = session(port).await;
    let first = common::service::trajectory(&z, "s1").await;
    let mut robot = Robot::new(first);
    for _ in 0..3 {
        assert_eq!(robot.offer(&z, None).await.0, Fate::Acknowledged);
    }
    let filler = fill();
    // cycles go on until the store refuses one (free pages inside the files may take a few)
    let mut refused = None;
    for _ in 0..200 {
        let (fate, msg) = robot.offer(&z, None).await;
        if fate == Fate::Storage {
            refused = Some(msg);
            break;
        }
    }
    let refused = refused.expect("a full disk refuses a cycle with `storage`");
    // the ward sees it at once; the service answers, refuses the same cycle again
    assert_eq!(storage_alarm(app), Some(true), "storage_failed shown");
    let status = get(&z, "rehab/s1/status", None).await.unwrap();
    assert!(status.contains("storage_failed"), "{status}");
    for _ in 0..3 {
        assert_eq!(robot.offer(&z, Some(&refused)).await.0, Fate::Storage);
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // space comes back: the robot's retry goes through within seconds, the alarm ends
    std::fs::remove_file(filler).unwrap();
    let freed = Instant::now();
    // the database's supervisor does its part (PostgreSQL stops when it cannot write its WAL)
    supervise();
    loop {
        let (fate, _) = robot.offer(&z, Some(&refused)).await;
        if fate == Fate::Acknowledged {
            break;
        }
        assert!(
            freed.elapsed() < Duration::from_secs(30),
            "no recovery within 30 s"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let recovery = freed.elapsed();
    assert_ne!(storage_alarm(app), Some(true), "storage_failed ended");
    for _ in 0..2 {
        assert_eq!(robot.offer(&z, None).await.0, Fate::Acknowledged);
    }
    z.close().await.unwrap();
    (robot.acknowledged, recovery)
}

/// SQLite on a 3 MiB tmpfs: the database and its WAL fill the disk.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sqlite_on_a_full_disk_refuses_keeps_everything_and_recovers() {
    let Some(disk) = SmallDisk::mount("3m") else {
        return;
    };
    let data = disk.path().to_path_buf();
    let (app, port) = start(|port| config(&data, port, &["s1"])).await;
    let (acknowledged, recovery) = through_a_full_disk(&app, port, || disk.fill(), || {}).await;
    println!(
        "full disk (SQLite): {} cycles acknowledged, recovered {:.2} s after space came back",
        acknowledged.len(),
        recovery.as_secs_f64()
    );
    app.close().await;
    // nothing acknowledged is lost, nothing else was stored, the database is whole
    let c = common::sql(&data.join(DATABASE));
    let check: String = c
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(check, "ok");
    let mut stored: Vec<u64> = c
        .prepare("SELECT cycle FROM cycles ORDER BY cycle")
        .unwrap()
        .query_map([], |r| r.get::<_, i64>(0))
        .unwrap()
        .map(|r| r.unwrap() as u64)
        .collect();
    stored.dedup();
    assert_eq!(stored, acknowledged);
    // the storage alarm is on the record too: raised and ended
    let changes: Vec<String> = c
        .prepare("SELECT change FROM alarm_log WHERE payload LIKE '%storage_failed%' ORDER BY id")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(
        changes,
        ["raised"],
        "its raise stored with the first commit that worked"
    );
    let ended: i64 = c
        .query_row(
            "SELECT COUNT(*) FROM alarm_log WHERE change = 'ended' AND alarm = (SELECT alarm FROM alarm_log WHERE payload LIKE '%storage_failed%')",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(ended, 1);
    drop(disk);
}

/// A service on PostgreSQL (`cluster`, database `db`): one instance, its lease long enough
/// that failing renewals during the test do not give the station away.
async fn on_postgres(
    dir: &Path,
    cluster: &common::postgres::PgCluster,
    db: &str,
) -> (App, u16, rehab_ilc::storage::PgSettings) {
    let settings = tokio::task::block_in_place(|| cluster.create_db(db));
    let password = dir.join("pg-password");
    std::fs::write(&password, cluster.password()).unwrap();
    let key = dir.join("instance.key");
    std::fs::write(&key, "0123456789abcdef".repeat(4)).unwrap();
    let conninfo = settings.conninfo.clone();
    let (app, port) = start(|port| {
        let mut c = config(dir, port, &["s1"]);
        c.storage.postgres = Some(conninfo.clone());
        c.storage.password_file = Some(password.clone());
        c.storage.instance_key_file = Some(key.clone());
        c.storage.lease_ms = 60_000;
        c
    })
    .await;
    let deadline = Instant::now() + Duration::from_secs(30);
    while app.station("s1").is_none() {
        assert!(Instant::now() < deadline, "s1 hosted");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    (app, port, settings)
}

/// What PostgreSQL holds of station `s1` after the test: its cycle numbers, once its tables
/// and indexes pass `amcheck`'s checks.
fn stored_on_postgres(settings: &rehab_ilc::storage::PgSettings) -> Vec<u64> {
    let mut c = settings.connect().unwrap();
    // PostgreSQL's own integrity check (`amcheck`, in Debian's package): every table's heap
    // (`verify_heapam` reports no damaged tuple) and every B-tree index (`bt_index_check`)
    c.batch_execute("CREATE EXTENSION IF NOT EXISTS amcheck")
        .unwrap();
    for table in [
        "cycles",
        "trajectories",
        "alarm_log",
        "audit",
        "chain_heads",
        "sessions",
    ] {
        let damaged = c
            .query(&format!("SELECT * FROM verify_heapam('{table}')"), &[])
            .unwrap();
        assert!(
            damaged.is_empty(),
            "{table}: {} damaged tuples",
            damaged.len()
        );
    }
    let indexes = c
        .query(
            "SELECT bt_index_check(i.indexrelid) FROM pg_index i
             JOIN pg_class c ON c.oid = i.indexrelid JOIN pg_am am ON am.oid = c.relam
             JOIN pg_namespace n ON n.oid = c.relnamespace
             WHERE am.amname = 'btree' AND n.nspname = 'public'",
            &[],
        )
        .unwrap();
    assert!(!indexes.is_empty(), "the B-tree indexes were checked");
    let mut cycles: Vec<u64> = c
        .query("SELECT cycle FROM cycles ORDER BY cycle", &[])
        .unwrap()
        .iter()
        .map(|r| r.get::<_, i64>(0) as u64)
        .collect();
    cycles.dedup();
    cycles
}

/// Where the small disk goes under PostgreSQL.
#[derive(Clone, Copy)]
enum OnTheSmallDisk {
    /// The whole data directory.
    Data,
    /// Only the WAL directory.
    Wal,
}

/// A service on PostgreSQL through a full disk (`what` on a tmpfs of `size`): refused, kept,
/// recovered; the stored cycles are exactly the acknowledged ones and pass `amcheck`.
async fn postgres_through_a_full_disk(what: OnTheSmallDisk, size: &str) {
    let Some(disk) = SmallDisk::mount(size) else {
        return;
    };
    let cluster = match what {
        OnTheSmallDisk::Data => common::postgres::PgCluster::start_on(Some(disk.path()), None),
        OnTheSmallDisk::Wal => common::postgres::PgCluster::start_on(None, Some(disk.path())),
    };
    let log = LogOnPanic(&cluster);
    let dir = tempfile::tempdir().unwrap();
    let (name, db) = match what {
        OnTheSmallDisk::Data => ("data", "full_data"),
        OnTheSmallDisk::Wal => ("WAL", "full_wal"),
    };
    let (app, port, settings) = on_postgres(dir.path(), &cluster, db).await;
    let (acknowledged, recovery) = through_a_full_disk(
        &app,
        port,
        || disk.fill(),
        || {
            if cluster.restart_if_down() {
                println!("postgres had stopped; restarted as its supervisor would");
            }
        },
    )
    .await;
    println!(
        "full disk (PostgreSQL {name}): {} cycles acknowledged, recovered {:.2} s after space came back",
        acknowledged.len(),
        recovery.as_secs_f64()
    );
    app.close().await;
    let stored = tokio::task::block_in_place(|| stored_on_postgres(&settings));
    assert_eq!(stored, acknowledged);
    drop(log);
    drop(cluster);
    drop(disk);
}

/// Prints the server's log when the test fails.
struct LogOnPanic<'a>(&'a common::postgres::PgCluster);

impl Drop for LogOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("postgres log:\n{}", self.0.log());
        }
    }
}

/// PostgreSQL with its whole data directory on a small disk.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_with_its_data_on_a_full_disk_refuses_keeps_everything_and_recovers() {
    postgres_through_a_full_disk(OnTheSmallDisk::Data, "96m").await;
}

/// PostgreSQL with only its WAL directory on a small disk.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_with_its_wal_on_a_full_disk_refuses_keeps_everything_and_recovers() {
    postgres_through_a_full_disk(OnTheSmallDisk::Wal, "32m").await;
}
