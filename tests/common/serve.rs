//! `rehab-ilc serve` as a child process, on a port from [`super::ports`]: started, waited for
//! until it serves, retried on a fresh port when its Zenoh listener finds the address taken,
//! and killed when dropped.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use super::ports;

/// How long a child may take to say it serves.
const READY: Duration = Duration::from_secs(60);

/// Writes `dir/rehab-ilc.toml`: the database in `dir`, Zenoh listening on `port`, and
/// `stations` (patients P-000, P-001, ..., as in [`super::service::config`]).
pub fn config_file(dir: &Path, port: u16, stations: &[&str]) -> PathBuf {
    let mut text = format!(
        "data_dir = {:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n",
        dir
    );
    for (i, id) in stations.iter().enumerate() {
        text.push_str(&format!(
            "[[station]]\nid = \"{id}\"\npatient = \"P-{i:03}\"\n"
        ));
    }
    let path = dir.join("rehab-ilc.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Lines a child printed on stdout so far.
type Output = Arc<Mutex<Vec<String>>>;

/// A running `rehab-ilc serve`.
pub struct Served {
    child: Option<Child>,
    output: Output,
    /// Its Zenoh port.
    pub port: u16,
    args: Vec<String>,
    config: PathBuf,
    /// Environment variables set for it.
    envs: Vec<(String, String)>,
}

/// Starts `rehab-ilc serve <args> --config <make(port)>` on a fresh port; `make` writes the
/// configuration for a port and returns its path. Returns once the service serves.
pub fn serve(args: &[&str], make: impl FnMut(u16) -> PathBuf) -> Served {
    serve_with_env(args, &[], make)
}

/// [`serve`] with the environment variables `envs` set for the service.
pub fn serve_with_env(
    args: &[&str],
    envs: &[(&str, &str)],
    mut make: impl FnMut(u16) -> PathBuf,
) -> Served {
    let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    let envs: Vec<(String, String)> = envs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let mut last = String::new();
    for _ in 0..ports::ATTEMPTS {
        let port = ports::port();
        let config = make(port);
        match spawn(&args, &envs, &config) {
            Ok((child, output)) => {
                return Served {
                    child: Some(child),
                    output,
                    port,
                    args,
                    config,
                    envs,
                }
            }
            Err(e) if ports::in_use(&e) => last = e,
            Err(e) => panic!("rehab-ilc serve did not start: {e}"),
        }
    }
    panic!(
        "rehab-ilc serve: no free port in {} attempts: {last}",
        ports::ATTEMPTS
    );
}

impl Served {
    /// What it printed on stdout so far, line by line.
    #[allow(dead_code)]
    pub fn output(&self) -> Vec<String> {
        self.output.lock().unwrap().clone()
    }

    /// Its process id, while it runs.
    #[allow(dead_code)]
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Sends it `signal` (`STOP`, `CONT`, `TERM`, ...) with kill(1).
    #[allow(dead_code)]
    pub fn signal(&self, signal: &str) {
        let pid = self.pid().expect("running");
        let ok = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(pid.to_string())
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(ok, "kill -{signal} {pid}");
    }

    /// Waits until it exits (after SIGTERM, say); its exit status, `None` if it still runs
    /// after `within`.
    #[allow(dead_code)]
    pub fn wait_exit(&mut self, within: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if let Some(status) = self.child.as_mut()?.try_wait().ok().flatten() {
                self.child = None;
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// Kills it with SIGKILL and reaps it.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            child.kill().unwrap();
            child.wait().unwrap();
        }
    }

    /// Starts it again on the same port and configuration (after [`Self::kill`]); retries
    /// for a while if the port is still held.
    pub fn restart(&mut self) {
        self.kill();
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match spawn(&self.args, &self.envs, &self.config) {
                Ok((child, output)) => {
                    self.child = Some(child);
                    self.output = output;
                    return;
                }
                Err(e) if ports::in_use(&e) && Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(100));
                }
                Err(e) => panic!("rehab-ilc serve did not restart on {}: {e}", self.port),
            }
        }
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Spawns the child and waits for its "serving" line; `Err(stderr)` if it exits first.
fn spawn(
    args: &[String],
    envs: &[(String, String)],
    config: &Path,
) -> Result<(Child, Output), String> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .arg("serve")
        .args(args)
        .envs(envs.iter().map(|(k, v)| (k, v)))
        .arg("--config")
        .arg(config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (ready, serving) = mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    let output: Output = Arc::default();
    let lines = output.clone();
    std::thread::spawn(move || {
        // the first line says it serves; the rest is kept and drained so the child never
        // blocks
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if line.starts_with("rehab-ilc serving") {
                let _ = ready.send(());
            }
            lines.lock().unwrap().push(line);
        }
    });
    // its log (stderr) is kept beside its configuration, for a failing test to be read
    let mut stderr = child.stderr.take().unwrap();
    let log = config.with_extension("log");
    let errors = std::thread::spawn(move || {
        let mut text = String::new();
        let mut file = std::fs::File::create(&log).ok();
        let mut chunk = [0u8; 4096];
        while let Ok(n) = stderr.read(&mut chunk) {
            if n == 0 {
                break;
            }
            if let Some(f) = file.as_mut() {
                let _ = std::io::Write::write_all(f, &chunk[..n]);
            }
            text.push_str(&String::from_utf8_lossy(&chunk[..n]));
        }
        text
    });
    let start = Instant::now();
    loop {
        match serving.recv_timeout(Duration::from_millis(50)) {
            Ok(()) => return Ok((child, output)),
            Err(mpsc::RecvTimeoutError::Timeout) if start.elapsed() < READY => {
                if child.try_wait().unwrap().is_none() {
                    continue;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("rehab-ilc serve did not serve within {READY:?}");
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {}
        }
        // it exited (or closed its output) without serving
        let _ = child.kill();
        let status = child.wait().unwrap();
        let text = errors.join().unwrap_or_default();
        return Err(format!("{status}: {text}"));
    }
}
