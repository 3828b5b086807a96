//! The control thread's real-time side: its priority (SCHED_FIFO), how it
//! waits for a deadline (sleep, then spin), the wake-up latency it measures
//! at start, and its lateness, period by period, for `/api/health`.

use std::sync::atomic::{AtomicU32, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use crate::rtlog::{self, Level};

/// How many control periods of lateness the loop remembers (8 s at 500 Hz).
pub(super) const TIMING_RING: usize = 4096;

/// The control loop's lateness, period by period: how long after its
/// deadline each period started (µs). Lock-free: the loop writes, any
/// reader copies.
pub struct LoopTiming {
    pub(super) lateness_us: Vec<AtomicU32>,
    pub(super) next: AtomicUsize,
}

impl Default for LoopTiming {
    fn default() -> Self {
        Self::new()
    }
}

impl LoopTiming {
    pub fn new() -> Self {
        LoopTiming { lateness_us: (0..TIMING_RING).map(|_| AtomicU32::new(0)).collect(), next: AtomicUsize::new(0) }
    }

    pub fn record(&self, lateness: Duration) {
        let i = self.next.fetch_add(1, Ordering::Relaxed) % TIMING_RING;
        self.lateness_us[i].store(lateness.as_micros().min(u32::MAX as u128) as u32, Ordering::Relaxed);
    }

    /// The median, 99th percentile and largest of the recent samples (µs),
    /// and how many there are.
    pub fn summary(&self) -> TimingSummary {
        let mut recent = self.recent_us();
        recent.sort_unstable();
        let percentile = |p: f64| recent.get(((recent.len() as f64 - 1.0) * p).round() as usize).copied();
        TimingSummary { count: recent.len(), p50: percentile(0.5), p99: percentile(0.99), max: recent.last().copied() }
    }

    /// The last (up to) `TIMING_RING` latenesses, oldest first (µs).
    pub fn recent_us(&self) -> Vec<u32> {
        let n = self.next.load(Ordering::Relaxed);
        let count = n.min(TIMING_RING);
        (n - count..n).map(|i| self.lateness_us[i % TIMING_RING].load(Ordering::Relaxed)).collect()
    }
}

/// [`LoopTiming::summary`]: `None`s while there are no samples.
#[derive(Debug, Clone, Copy)]
pub struct TimingSummary {
    pub count: usize,
    pub p50: Option<u32>,
    pub p99: Option<u32>,
    pub max: Option<u32>,
}

/// Real-time priority for the control thread (SCHED_FIFO, as the UR driver's
/// own control thread runs): without it, on a small machine, the web workers
/// and the clients preempt the loop and periods start hundreds of
/// microseconds late. Where the system refuses (no CAP_SYS_NICE), the loop
/// runs at normal priority and says so once.
pub(super) fn raise_to_real_time() {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    let priority = ThreadPriority::Crossplatform(CONTROL_PRIORITY.try_into().expect("a valid priority"));
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    match set_thread_priority_and_policy(thread_native_id(), priority, policy) {
        Ok(()) => rtlog::log(Level::Info, format!("control loop runs at SCHED_FIFO priority {CONTROL_PRIORITY}")),
        Err(e) => rtlog::log(
            Level::Warn,
            format!("control loop runs at normal priority ({e:?}): grant CAP_SYS_NICE for steadier periods"),
        ),
    }
}

/// Sleep this close to a deadline, then spin: thread sleeps overshoot by
/// tens of microseconds, a 500 Hz loop cannot afford more.
pub(super) const SPIN_BEFORE_DEADLINE: Duration = Duration::from_micros(300);

/// How long before a frame is due, and after it is published, idle CPUs
/// are held awake (wall time): the fan-out to 50 clients takes about 1 ms.
pub(super) const WAKE_LEAD: Duration = Duration::from_millis(3);
pub(super) const WAKE_TAIL: Duration = Duration::from_millis(4);

/// The CPUs' wake-up latency around each frame (Linux PM QoS: a value
/// written to `/dev/cpu_dma_latency`, held open, as `cyclictest` does).
/// From a little before a frame is due until it has gone out to the
/// clients, the loop asks for 0 µs: idle CPUs poll instead of halting, so
/// the threads the frame wakes (the relay, then each client's writer) run
/// within tens of microseconds, not the hundreds a halted (virtual) CPU
/// takes: on this 2-core VM a lone client's frames arrive in about 0.25 ms
/// instead of 0.45 ms (p50). Between frames it lifts the request, so that
/// idle CPUs sleep for the other ~80 % of the time: holding it always cost
/// this VM multi-millisecond stalls (its host throttles busy vCPUs) and,
/// once, a control jitter p99 of 0.35 ms.
pub struct WakeLatency {
    pub(super) file: Option<std::fs::File>,
    pub(super) held: bool,
}

impl WakeLatency {
    /// No request: the kernel's default (idle CPUs sleep as they like).
    const LOOSE_US: i32 = 2_000_000_000;

    /// Opens the device where the system allows it (root, or write access);
    /// else says once what it costs and goes on without.
    pub fn open() -> Self {
        let mut wake = WakeLatency { file: None, held: true };
        match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
            Ok(file) => wake.file = Some(file),
            Err(e) => tracing::warn!(
                "cannot ask for low CPU wake-up latency (/dev/cpu_dma_latency: {e}): state frames may reach \
                 clients a few hundred microseconds later"
            ),
        }
        wake.hold(false);
        wake
    }

    /// No requests at all: for `--allow-deep-idle` and the unit tests.
    pub fn none() -> Self {
        WakeLatency { file: None, held: false }
    }

    /// Asks for 0 µs (or lifts the request). A plain write: it never waits
    /// on another thread.
    pub(super) fn hold(&mut self, held: bool) {
        use std::io::Write;
        if held == self.held {
            return;
        }
        self.held = held;
        if let Some(file) = &mut self.file {
            let value = if held { 0 } else { Self::LOOSE_US };
            let _ = file.write_all(&value.to_ne_bytes());
        }
    }
}

/// The control thread's SCHED_FIFO priority: above the kernel's threaded
/// interrupt handlers' default of 50 would starve them, so below.
pub(super) const CONTROL_PRIORITY: u8 = 40;

pub(super) fn wait_until(deadline: Instant) {
    let now = Instant::now();
    if deadline <= now {
        return;
    }
    if deadline - now > SPIN_BEFORE_DEADLINE {
        std::thread::sleep(deadline - now - SPIN_BEFORE_DEADLINE);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}
