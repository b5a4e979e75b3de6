//! The real Zenoh router for the tests: the binary (`$ZENOHD`, `zenohd` on `PATH`, else
//! `$CARGO_HOME/bin/zenohd`; `.ci/run` installs it) and a plain TCP router on loopback.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::ports;

/// How to install the router.
pub const INSTALL: &str = "install it with `cargo install zenohd --version 1.10.2 --locked` \
                           (the Zenoh version of Cargo.lock), or point $ZENOHD at it";

/// The zenohd binary: `$ZENOHD`, `zenohd` on `PATH`, `$CARGO_HOME/bin/zenohd`.
pub fn binary() -> PathBuf {
    if let Some(p) = std::env::var_os("ZENOHD").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        assert!(
            p.is_file(),
            "ZENOHD={} is not a file; {INSTALL}",
            p.display()
        );
        return p;
    }
    let on_path = std::env::var_os("PATH")
        .map(|paths| std::env::split_paths(&paths).collect::<Vec<_>>())
        .unwrap_or_default();
    let cargo_home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cargo")));
    on_path
        .into_iter()
        .chain(cargo_home.map(|h| h.join("bin")))
        .map(|dir| dir.join("zenohd"))
        .find(|p| p.is_file())
        .unwrap_or_else(|| {
            panic!("no zenohd binary (ZENOHD unset, none on PATH or in $CARGO_HOME/bin); {INSTALL}")
        })
}

/// A plain TCP router on a loopback port, killed when dropped.
pub struct Router {
    child: Child,
    /// Its port.
    pub port: u16,
}

impl Router {
    /// Starts a router and waits until it accepts connections.
    pub fn start() -> Self {
        for _ in 0..ports::ATTEMPTS {
            let port = ports::port();
            let mut child = Command::new(binary())
                .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
                .arg("--no-multicast-scouting")
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("zenohd starts");
            let deadline = Instant::now() + Duration::from_secs(20);
            while Instant::now() < deadline {
                if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                    return Self { child, port };
                }
                if let Ok(Some(_)) = child.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        panic!("zenohd did not start");
    }

    /// The endpoint to connect to.
    pub fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
