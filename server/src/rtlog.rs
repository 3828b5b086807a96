//! Logging from the real-time threads without waiting on anyone.
//!
//! `tracing` writes under locks that web tasks take too (the writer's, the
//! subscriber's), and stderr itself blocks when nobody reads it (a full
//! pipe, a stalled journal). The control thread must take neither, so it
//! logs through this module: a line is formatted on the control thread,
//! pushed onto a lock-free queue ([`ArrayQueue::force_push`], which drops
//! the oldest line when full, counted in [`lost`]), and a logging thread
//! hands it to `tracing`. A panic hook does the same for panics, so that a
//! panicking control step does not block on stderr either.
//!
//! ```text
//! control thread ─▶ log!(...) ─▶ queue (lock-free) ─▶ tandem-log thread ─▶ tracing ─▶ non-blocking writer ─▶ stderr
//! ```

use std::sync::LazyLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crossbeam_queue::ArrayQueue;

/// How bad a line is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Info,
    Warn,
    Error,
}

/// Room for this many lines between two drains of the logging thread.
const CAPACITY: usize = 1024;

/// How often the logging thread drains the queue.
const DRAIN_PERIOD: Duration = Duration::from_millis(20);

static QUEUE: LazyLock<ArrayQueue<(Level, String)>> = LazyLock::new(|| ArrayQueue::new(CAPACITY));
static LOST: AtomicU64 = AtomicU64::new(0);

/// Queues a line (lock-free, never blocks). Before [`start`] the lines wait
/// in the queue.
pub fn log(level: Level, line: String) {
    if QUEUE.force_push((level, line)).is_some() {
        LOST.fetch_add(1, Ordering::Relaxed);
    }
}

/// Lines dropped because the queue was full (the logging thread stalled).
pub fn lost() -> u64 {
    LOST.load(Ordering::Relaxed)
}

/// The stderr writer's count of lines it dropped (stderr blocked), once
/// [`watch_stderr_losses`] has been given it.
static STDERR_LOST: std::sync::OnceLock<tracing_appender::non_blocking::ErrorCounter> = std::sync::OnceLock::new();

/// Lines the stderr writer dropped because stderr was blocked.
pub fn stderr_lost() -> u64 {
    STDERR_LOST.get().map_or(0, |c| c.dropped_lines() as u64)
}

/// Counts the stderr writer's losses in [`stderr_lost`].
pub fn watch_stderr_losses(counter: tracing_appender::non_blocking::ErrorCounter) {
    let _ = STDERR_LOST.set(counter);
}

/// Starts the logging thread, and routes panics' messages through the
/// queue (with the thread's name). Call once, at start.
pub fn start() {
    std::panic::set_hook(Box::new(|info| {
        let thread = std::thread::current();
        let name = thread.name().unwrap_or("unnamed");
        log(Level::Error, format!("thread {name} panicked: {info}"));
    }));
    let spawned = std::thread::Builder::new().name("tandem-log".into()).spawn(|| {
        loop {
            drain();
            std::thread::sleep(DRAIN_PERIOD);
        }
    });
    if let Err(e) = spawned {
        tracing::error!("cannot start the logging thread ({e}): the control loop's lines are lost");
    }
}

/// Hands every queued line to `tracing` (the logging thread; and at exit).
pub fn drain() {
    while let Some((level, line)) = QUEUE.pop() {
        match level {
            Level::Info => tracing::info!(target: "tandem::control", "{line}"),
            Level::Warn => tracing::warn!(target: "tandem::control", "{line}"),
            Level::Error => tracing::error!(target: "tandem::control", "{line}"),
        }
    }
}

/// A caught panic's message.
pub fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        (*s).to_owned()
    } else if let Some(s) = panic.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".to_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_its_oldest_lines_and_counts_them() {
        let before = lost();
        for i in 0..CAPACITY + 5 {
            log(Level::Info, format!("line {i}"));
        }
        assert!(lost() >= before + 5);
        let first = QUEUE.pop().unwrap().1;
        assert_ne!(first, "line 0", "the oldest went first");
        drain();
        assert!(QUEUE.is_empty());
    }

    #[test]
    fn panic_messages_are_read_from_either_payload() {
        let caught = std::panic::catch_unwind(|| panic!("boom {}", 1)).unwrap_err();
        assert_eq!(panic_message(&*caught), "boom 1");
        let caught = std::panic::catch_unwind(|| std::panic::panic_any(7u8)).unwrap_err();
        assert_eq!(panic_message(&*caught), "a panic without a message");
    }
}
