//! Rate limit on failed logins: after [`MAX_FAILURES`] failures within [`WINDOW`] for the same
//! key (an account name, or a client address), further attempts are refused until the oldest
//! failure leaves the window. Successful logins do not count.
//!
//! An attempt is counted when it *begins* ([`LoginLimiter::begin`]), under the same lock as
//! the check, and counts as a failure until it ends ([`LoginLimiter::end`]): concurrent
//! attempts cannot all pass the check before any of them has failed. So at most
//! [`MAX_FAILURES`] passwords are ever checked per key within the window, however many
//! requests arrive at once.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

/// Failures allowed per key within [`WINDOW`].
pub const MAX_FAILURES: usize = 5;
/// The sliding window.
pub const WINDOW: Duration = Duration::from_secs(300);
/// What a key locked only by attempts still in flight is told to wait: they end within a
/// password check.
const IN_FLIGHT_WAIT: Duration = Duration::from_secs(1);

/// One key's record: its failures in the window and its attempts in flight.
#[derive(Debug, Default)]
struct KeyRecord {
    failures: VecDeque<Instant>,
    in_flight: usize,
}

impl KeyRecord {
    fn forget_before(&mut self, now: Instant) {
        while self
            .failures
            .front()
            .is_some_and(|t| now.duration_since(*t) >= WINDOW)
        {
            self.failures.pop_front();
        }
    }

    /// How long this key must wait at `now` (zero: it may try).
    fn wait(&self, now: Instant) -> Duration {
        let counted = self.failures.len() + self.in_flight;
        if counted < MAX_FAILURES {
            return Duration::ZERO;
        }
        // a place is free once this many failures left the window (or attempts ended)
        let leave = counted + 1 - MAX_FAILURES;
        let by_window = (leave <= self.failures.len())
            .then(|| WINDOW.saturating_sub(now.duration_since(self.failures[leave - 1])));
        match (by_window, self.in_flight > 0) {
            (Some(w), true) => w.min(IN_FLIGHT_WAIT),
            (Some(w), false) => w,
            (None, _) => IN_FLIGHT_WAIT,
        }
    }
}

/// Failed-login bookkeeping.
#[derive(Debug, Default)]
pub struct LoginLimiter {
    keys: HashMap<String, KeyRecord>,
}

impl LoginLimiter {
    /// A limiter holding `failures` (key, Unix time [s]) as recorded in the store, so that a
    /// restart does not reset the count: `now` is the Unix time that corresponds to
    /// `instant`; failures outside the window are left out.
    pub fn restored(failures: &[(String, f64)], now: f64, instant: Instant) -> Self {
        let mut l = Self::default();
        for (key, at) in failures {
            let age = Duration::try_from_secs_f64((now - at).max(0.0)).unwrap_or(WINDOW);
            if age < WINDOW {
                if let Some(t) = instant.checked_sub(age) {
                    l.fail(&[key], t);
                }
            }
        }
        l
    }

    /// `Err(wait)` if any of `keys` is locked at `now` (its failures and attempts in flight
    /// reach [`MAX_FAILURES`]): how long until it may try again.
    pub fn check(&mut self, keys: &[&str], now: Instant) -> Result<(), Duration> {
        let mut wait = Duration::ZERO;
        for key in keys {
            if let Some(r) = self.keys.get_mut(*key) {
                r.forget_before(now);
                wait = wait.max(r.wait(now));
            }
        }
        if wait.is_zero() {
            Ok(())
        } else {
            Err(wait)
        }
    }

    /// Begins an attempt for `keys` at `now`: checked as [`check`](Self::check) does and, if
    /// admitted, counted against every key until [`end`](Self::end) (one call each).
    pub fn begin(&mut self, keys: &[&str], now: Instant) -> Result<(), Duration> {
        self.check(keys, now)?;
        self.bound_memory(now);
        for key in keys {
            self.keys.entry((*key).to_string()).or_default().in_flight += 1;
        }
        Ok(())
    }

    /// Ends an attempt [`begin`](Self::begin) admitted: a failure at `now` if `failed`
    /// (wrong password), otherwise nothing is left of it.
    pub fn end(&mut self, keys: &[&str], failed: bool, now: Instant) {
        for key in keys {
            if let Some(r) = self.keys.get_mut(*key) {
                r.in_flight = r.in_flight.saturating_sub(1);
            }
        }
        if failed {
            self.fail(keys, now);
        }
    }

    /// Records a failure for every key at `now`.
    pub fn fail(&mut self, keys: &[&str], now: Instant) {
        self.bound_memory(now);
        for key in keys {
            self.keys
                .entry((*key).to_string())
                .or_default()
                .failures
                .push_back(now);
        }
    }

    /// Under a flood of distinct names, forgets the keys with no recent failure and nothing
    /// in flight.
    fn bound_memory(&mut self, now: Instant) {
        if self.keys.len() > 100_000 {
            self.keys.retain(|_, r| {
                r.in_flight > 0
                    || r.failures
                        .back()
                        .is_some_and(|t| now.duration_since(*t) < WINDOW)
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locks_after_max_failures_and_unlocks_after_the_window() {
        let mut l = LoginLimiter::default();
        let t0 = Instant::now();
        for i in 0..MAX_FAILURES {
            assert!(l.check(&["anna", "10.0.0.1"], t0).is_ok(), "attempt {i}");
            l.fail(&["anna", "10.0.0.1"], t0);
        }
        assert!(l.check(&["anna"], t0).is_err());
        assert!(l.check(&["bert", "10.0.0.1"], t0).is_err(), "same address");
        assert!(l.check(&["bert", "10.0.0.2"], t0).is_ok());
        assert!(l.check(&["anna"], t0 + WINDOW).is_ok());
    }

    #[test]
    fn attempts_in_flight_count_until_they_end() {
        let mut l = LoginLimiter::default();
        let t0 = Instant::now();
        let keys = ["anna", "10.0.0.1"];
        let admitted = (0..40).filter(|_| l.begin(&keys, t0).is_ok()).count();
        assert_eq!(admitted, MAX_FAILURES, "no more begin than may fail");
        // one succeeds: its place is free again; the others fail and lock the keys
        l.end(&keys, false, t0);
        assert!(l.begin(&keys, t0).is_ok());
        for _ in 0..MAX_FAILURES {
            l.end(&keys, true, t0);
        }
        assert_eq!(l.check(&keys, t0), Err(WINDOW));
        assert!(l.check(&keys, t0 + WINDOW).is_ok());
    }

    #[test]
    fn a_restored_limiter_keeps_the_recent_failures_and_drops_the_old() {
        let now = 1_000_000.0;
        let recent: Vec<(String, f64)> = (0..MAX_FAILURES)
            .map(|i| ("anna".to_string(), now - 10.0 - i as f64))
            .chain((0..MAX_FAILURES).map(|_| ("bert".to_string(), now - 400.0)))
            .collect();
        let t0 = Instant::now() + WINDOW;
        let mut l = LoginLimiter::restored(&recent, now, t0);
        assert!(
            l.check(&["anna"], t0).is_err(),
            "recent failures still count"
        );
        assert!(
            l.check(&["bert"], t0).is_ok(),
            "failures older than the window do not"
        );
    }
}
