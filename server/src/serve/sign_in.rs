//! Failed sign-ins, per peer address: each is logged with the address, and
//! after [`FREE_FAILURES`] in a minute from one address every further
//! answer to that address waits [`PENALTY`], so guessing the 128-bit token
//! costs an attacker time as well as luck, and the log shows who tried.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Failures from one address within [`WINDOW`] that are answered at once.
pub const FREE_FAILURES: usize = 5;
pub const WINDOW: Duration = Duration::from_secs(60);
/// How long an answer waits after the free failures.
pub const PENALTY: Duration = Duration::from_secs(1);
/// Addresses remembered at most (a flood from many addresses cannot grow
/// the table without bound; the oldest are forgotten first).
const MAX_ADDRESSES: usize = 4096;

#[derive(Debug, Default)]
pub struct FailedSignIns {
    recent: Mutex<HashMap<IpAddr, VecDeque<Instant>>>,
}

impl FailedSignIns {
    /// Notes a failed sign-in from `peer` at `now` (`how`: "websocket auth",
    /// "REST bearer"); returns how long to hold the answer.
    pub fn failed(&self, peer: IpAddr, now: Instant, how: &str) -> Duration {
        let mut recent = self.recent.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if recent.len() >= MAX_ADDRESSES && !recent.contains_key(&peer) {
            recent.retain(|_, times| times.back().is_some_and(|t| now.duration_since(*t) < WINDOW));
            if recent.len() >= MAX_ADDRESSES
                && let Some(oldest) = recent.iter().min_by_key(|(_, t)| t.back().copied()).map(|(a, _)| *a)
            {
                recent.remove(&oldest);
            }
        }
        let times = recent.entry(peer).or_default();
        while times.front().is_some_and(|t| now.duration_since(*t) >= WINDOW) {
            times.pop_front();
        }
        times.push_back(now);
        let count = times.len();
        let delay = if count > FREE_FAILURES { PENALTY } else { Duration::ZERO };
        tracing::warn!(%peer, failures_last_minute = count, "failed sign-in ({how}): wrong operator token");
        delay
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn five_failures_a_minute_are_free_then_each_waits_and_a_minute_later_free_again() {
        let failures = FailedSignIns::default();
        let (a, b): (IpAddr, IpAddr) = ("10.0.0.1".parse().unwrap(), "10.0.0.2".parse().unwrap());
        let t0 = Instant::now();
        for i in 0..FREE_FAILURES {
            assert_eq!(failures.failed(a, t0 + Duration::from_secs(i as u64), "test"), Duration::ZERO);
        }
        assert_eq!(failures.failed(a, t0 + Duration::from_secs(10), "test"), PENALTY);
        assert_eq!(failures.failed(b, t0 + Duration::from_secs(10), "test"), Duration::ZERO, "per address");
        // A minute after the first ones, they no longer count.
        assert_eq!(failures.failed(a, t0 + Duration::from_secs(75), "test"), Duration::ZERO);
    }

    #[test]
    fn the_table_stays_bounded() {
        let failures = FailedSignIns::default();
        let now = Instant::now();
        for i in 0..(MAX_ADDRESSES as u32 + 100) {
            failures.failed(IpAddr::from(i.to_be_bytes()), now, "test");
        }
        assert!(failures.recent.lock().unwrap().len() <= MAX_ADDRESSES);
    }
}
