//! Loopback ports for the services the tests start.
//!
//! The old helper bound port 0, read the number back, let the socket go and handed the
//! number to a service that bound it later: in between, anything could take it (an outgoing
//! connection's ephemeral port, another test's port-0 bind, a test binary running beside
//! this one). Now:
//!
//! - ports come from a band *below* the kernel's ephemeral range
//!   (`/proc/sys/net/ipv4/ip_local_port_range`), so the kernel never hands one of them to an
//!   outgoing connection or to a port-0 bind;
//! - each process walks the band from an offset derived from its pid, and hands out every
//!   port at most once, so tests running in parallel threads never share a port and test
//!   binaries running side by side start far apart;
//! - a port is handed out only after a bind on it succeeded (nobody listens there now);
//! - the starters ([`super::service::start`], [`super::serve::serve`]) still retry on a
//!   fresh port when the service reports the address in use, which closes the last window
//!   (another program taking the port between the check and the service's bind).

use std::net::TcpListener;
use std::sync::atomic::{AtomicU64, Ordering};

/// How many fresh ports a starter tries before it gives up.
pub const ATTEMPTS: usize = 8;

/// The band `lo..hi` the ports come from: below the ephemeral range where there is room.
fn band() -> (u16, u16) {
    let (lo, hi) = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|t| {
            let mut v = t.split_whitespace().map(|w| w.parse::<u16>().ok());
            Some((v.next()??, v.next()??))
        })
        .unwrap_or((32768, 60999));
    if lo >= 12_000 {
        (lo - 10_000, lo)
    } else if hi < 60_000 {
        (hi + 1, 65_535)
    } else {
        // no room outside the ephemeral range: the bind check and the retries remain
        (20_000, 30_000)
    }
}

static NEXT: AtomicU64 = AtomicU64::new(0);

/// A loopback port nobody listens on, never handed out before by this process.
pub fn port() -> u16 {
    let (lo, hi) = band();
    let len = u64::from(hi - lo);
    let start = u64::from(std::process::id()).wrapping_mul(7919) % len;
    for _ in 0..len {
        let i = NEXT.fetch_add(1, Ordering::Relaxed);
        let p = lo + ((start + i) % len) as u16;
        if TcpListener::bind(("127.0.0.1", p)).is_ok() {
            return p;
        }
    }
    panic!("no free loopback port in {lo}..{hi}");
}

/// Whether a start failure says the address was taken (then a fresh port may work).
pub fn in_use(message: &str) -> bool {
    message.contains("Address already in use")
        || message.contains("os error 98")
        || message.contains("AddrInUse")
}
