//! A throw-away PostgreSQL server for the tests: a cluster created by `initdb` in a temp
//! dir, run by `pg_ctl` on a loopback port (as the `postgres` user when the tests run as
//! root: the server refuses to run as root), with a password (SCRAM) the way a clinic's
//! server asks for one, and removed when dropped. The binaries come from Debian's
//! `postgresql` package (`/usr/lib/postgresql/<version>/bin`), `$REHAB_PG_BIN`, or `PATH`.

use std::path::{Path, PathBuf};
use std::process::Command;

use rehab_ilc::storage::PgSettings;

use super::ports;

/// The cluster's superuser and the password the tests connect with.
pub const USER: &str = "rehab";
const PASSWORD: &str = "throw-away-test-password";

/// A running throw-away server.
pub struct PgCluster {
    dir: tempfile::TempDir,
    bin: PathBuf,
    run_as: Option<&'static str>,
    port: u16,
    /// Server options beyond the defaults (`-c name=value ...`).
    options: String,
}

/// The directory of `initdb` and `pg_ctl`.
fn bindir() -> PathBuf {
    if let Some(dir) = std::env::var_os("REHAB_PG_BIN") {
        return PathBuf::from(dir);
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path().join("bin"))
        .filter(|b| b.join("initdb").exists())
        .collect();
    found.sort_by_key(|p| {
        p.parent()
            .and_then(|v| v.file_name())
            .and_then(|v| v.to_str())
            .and_then(|v| v.parse::<u32>().ok())
            .unwrap_or(0)
    });
    if let Some(newest) = found.pop() {
        return newest;
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .find(|p| p.join("initdb").exists())
        .expect(
            "PostgreSQL is not installed (Debian: apt-get install postgresql; .ci/run does): \
             no initdb in /usr/lib/postgresql/*/bin, $REHAB_PG_BIN or PATH",
        )
}

/// Whether the tests run as root.
pub fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

impl PgCluster {
    /// Creates and starts a cluster.
    pub fn start() -> Self {
        Self::start_on(None, None)
    }

    /// Creates and starts a cluster whose directory is made in `parent` (default: the temp
    /// dir), with its WAL in `waldir` if given (1 MiB segments then, for small disks).
    pub fn start_on(parent: Option<&Path>, waldir: Option<&Path>) -> Self {
        let mut builder = tempfile::Builder::new();
        builder.prefix("rehab-pg-");
        let dir = match parent {
            Some(p) => builder.tempdir_in(p),
            None => builder.tempdir(),
        }
        .expect("temp dir");
        let run_as = is_root().then_some("postgres");
        std::fs::write(dir.path().join("pw"), PASSWORD).unwrap();
        if let Some(user) = run_as {
            let ok = Command::new("chown")
                .args(["-R", user])
                .arg(dir.path())
                .args(waldir)
                .status()
                .map(|s| s.success())
                .unwrap_or(false);
            assert!(
                ok,
                "the tests run as root: the server must run as the `postgres` user of Debian's package"
            );
        }
        let mut cluster = Self {
            dir,
            bin: bindir(),
            run_as,
            port: 0,
            // a WAL on a small disk: checkpoints often, few segments kept
            options: if waldir.is_some() {
                "-c max_wal_size=8MB -c min_wal_size=2MB".into()
            } else {
                String::new()
            },
        };
        let data = cluster.data();
        let pw = cluster.dir.path().join("pw");
        let mut args = vec![
            "-D",
            path(&data),
            "-U",
            USER,
            "--pwfile",
            path(&pw),
            "--auth-host=scram-sha-256",
            "--auth-local=trust",
            "-E",
            "UTF8",
            "--no-sync",
        ];
        let wal = waldir.map(|w| w.join("pg_wal"));
        if let Some(w) = &wal {
            args.extend(["--waldir", path(w), "--wal-segsize=1"]);
        }
        cluster.run("initdb", &args);
        for _ in 0..ports::ATTEMPTS {
            cluster.port = ports::port();
            if cluster.try_start() {
                return cluster;
            }
        }
        panic!("postgres did not start: {}", cluster.log());
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    fn command(&self, program: &str) -> Command {
        let exe = self.bin.join(program);
        match self.run_as {
            Some(user) => {
                let mut c = Command::new("runuser");
                c.args(["-u", user, "--"]).arg(exe);
                c
            }
            None => Command::new(exe),
        }
    }

    fn run(&self, program: &str, args: &[&str]) {
        let out = self
            .command(program)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("{program}: {e}"));
        assert!(
            out.status.success(),
            "{program} failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn try_start(&self) -> bool {
        let opts = format!(
            "-p {} -k {} -c listen_addresses=127.0.0.1 -c max_connections=200 {}",
            self.port,
            self.dir.path().display(),
            self.options
        );
        let log = self.dir.path().join("log");
        self.command("pg_ctl")
            .args(["-D", path(&self.data()), "-l", path(&log), "-w", "-t", "60"])
            .args(["-o", &opts, "start"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    }

    /// Starts the server again on its port if it stopped (what a supervisor such as systemd's
    /// `Restart=on-failure` does: PostgreSQL shuts down when it cannot write its WAL);
    /// whether it had stopped.
    #[allow(dead_code)]
    pub fn restart_if_down(&self) -> bool {
        let running = self
            .command("pg_ctl")
            .args(["-D", path(&self.data()), "status"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if running {
            return false;
        }
        assert!(self.try_start(), "postgres did not restart: {}", self.log());
        true
    }

    /// The server's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("log")).unwrap_or_default()
    }

    /// The loopback port.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The connection string of database `db` (no password: it is passed apart).
    pub fn conninfo(&self, db: &str) -> String {
        format!(
            "host=127.0.0.1 port={} user={USER} dbname={db} connect_timeout=2",
            self.port
        )
    }

    /// Settings for database `db`, with the password.
    pub fn settings(&self, db: &str) -> PgSettings {
        PgSettings {
            conninfo: self.conninfo(db),
            password: Some(PASSWORD.into()),
        }
    }

    /// The password (what a deployment keeps in a file or the environment).
    pub fn password(&self) -> &'static str {
        PASSWORD
    }

    /// Creates an empty database `db` and returns its settings.
    pub fn create_db(&self, db: &str) -> PgSettings {
        let mut c = self.settings("postgres").connect().expect("connect");
        c.batch_execute(&format!("CREATE DATABASE {db}"))
            .expect("create database");
        self.settings(db)
    }

    /// Stops the server abruptly (the database is lost to its clients).
    pub fn stop(&self) {
        self.run(
            "pg_ctl",
            &["-D", path(&self.data()), "-m", "immediate", "stop"],
        );
    }

    /// Starts it again on the same port after [`PgCluster::stop`].
    pub fn restart(&self) {
        assert!(self.try_start(), "postgres did not restart: {}", self.log());
    }
}

impl Drop for PgCluster {
    fn drop(&mut self) {
        let _ = self
            .command("pg_ctl")
            .args(["-D", path(&self.data()), "-m", "immediate", "stop"])
            .output();
    }
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}
