//! Rate limit on failed logins: after [`MAX_FAILURES`] failures within [`WINDOW`] for the same
//! key (an account name, or a client address), further attempts are refused until the oldest
//! failure leaves the window. Successful logins do not count.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

/// Failures allowed per key within [`WINDOW`].
pub const MAX_FAILURES: usize = 5;
/// The sliding window.
pub const WINDOW: Duration = Duration::from_secs(300);

/// Failed-login bookkeeping.
#[derive(Debug, Default)]
pub struct LoginLimiter {
    failures: HashMap<String, VecDeque<Instant>>,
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

    /// `Err(wait)` if any of `keys` is locked at `now`: how long until it may try again.
    pub fn check(&mut self, keys: &[&str], now: Instant) -> Result<(), Duration> {
        let mut wait = Duration::ZERO;
        for key in keys {
            if let Some(q) = self.failures.get_mut(*key) {
                while q.front().is_some_and(|t| now.duration_since(*t) >= WINDOW) {
                    q.pop_front();
                }
                if q.len() >= MAX_FAILURES {
                    if let Some(first) = q.front() {
                        wait = wait.max(WINDOW - now.duration_since(*first));
                    }
                }
            }
        }
        if wait.is_zero() {
            Ok(())
        } else {
            Err(wait)
        }
    }

    /// Records a failure for every key at `now`.
    pub fn fail(&mut self, keys: &[&str], now: Instant) {
        if self.failures.len() > 100_000 {
            // bound memory under a flood of distinct names: forget the stale ones
            self.failures
                .retain(|_, q| q.back().is_some_and(|t| now.duration_since(*t) < WINDOW));
        }
        for key in keys {
            self.failures
                .entry((*key).to_string())
                .or_default()
                .push_back(now);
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
