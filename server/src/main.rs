//! `tandem`: the command-line entry point. Each subcommand lives in
//! [`commands`]; this file only parses arguments and reports errors.
//!
//! Errors go to stderr as one line, `error: <what went wrong>`, with the
//! file, line or field and what was expected, and the exit code is 1
//! (2 for a command line that does not parse). Nothing panics on bad input.

#[cfg(not(target_arch = "wasm32"))]
mod accounts;
mod commands;
mod config;
#[cfg(not(target_arch = "wasm32"))]
mod export;
#[cfg(not(target_arch = "wasm32"))]
mod foxglove_view;
#[cfg(not(target_arch = "wasm32"))]
mod import;
mod input;
#[cfg(not(target_arch = "wasm32"))]
mod live;
#[cfg(all(test, not(target_arch = "wasm32")))]
mod mutation_tests;
mod plots;
#[cfg(not(target_arch = "wasm32"))]
mod record;
#[cfg(not(target_arch = "wasm32"))]
mod ros;
#[cfg(not(target_arch = "wasm32"))]
mod rtlog;
#[cfg(not(target_arch = "wasm32"))]
mod serve;
#[cfg(not(target_arch = "wasm32"))]
mod study;

use std::io::{BufWriter, Write};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Tandem: human-robot collaboration with Hierarchical Intention Tracking (HIT-ITVT).
#[derive(Debug, Parser)]
#[command(name = "tandem", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Track one intention tree along a wrist trajectory; prints every node's posterior as CSV.
    Track(commands::track::TrackArgs),
    /// Run the full IT/VT decision flow over a trial; prints events as JSON lines.
    Itvt(commands::itvt::ItvtArgs),
    /// Run the paper's experiment on the simulated workcell; prints Table I.
    Eval(commands::eval::EvalArgs),
    /// Serve the live system (the simulated workcell) with its API and operator UI.
    #[cfg(not(target_arch = "wasm32"))]
    Serve(Box<serve::ServeArgs>),
    /// Recorded sessions: list, show, repair, import a rosbag2 bag, export one.
    #[cfg(not(target_arch = "wasm32"))]
    Sessions(commands::sessions::SessionsArgs),
    /// A study: its plan (new, show) and where it stands (status).
    #[cfg(not(target_arch = "wasm32"))]
    Study(commands::study::StudyArgs),
    /// The users file: add a user with a new token, or remove one.
    #[cfg(not(target_arch = "wasm32"))]
    Users(commands::users::UsersArgs),
    /// Re-run a recorded session's decisions, with other thresholds if given; prints events and differences as JSON lines.
    #[cfg(not(target_arch = "wasm32"))]
    Replay(commands::replay::ReplayArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stdout = std::io::stdout().lock();
    let mut out = BufWriter::new(stdout);
    let result = match &cli.command {
        Command::Track(args) => commands::track::run(args, &mut out),
        Command::Itvt(args) => commands::itvt::run(args, &mut out),
        Command::Eval(args) => commands::eval::run(args, &mut out),
        #[cfg(not(target_arch = "wasm32"))]
        Command::Sessions(args) => commands::sessions::run(args, &mut out),
        #[cfg(not(target_arch = "wasm32"))]
        Command::Replay(args) => commands::replay::run(args, &mut out),
        #[cfg(not(target_arch = "wasm32"))]
        Command::Study(args) => commands::study::run(args, &mut out),
        #[cfg(not(target_arch = "wasm32"))]
        Command::Users(args) => commands::users::run(args, &mut out),
        #[cfg(not(target_arch = "wasm32"))]
        Command::Serve(args) => {
            let _flush_at_exit = init_logging();
            let result = serve::run(args);
            rtlog::drain();
            result
        }
    }
    .and_then(|()| Ok(out.flush()?));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // A closed pipe (`tandem track ... | head`) is the reader's choice, not an error.
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Logs to stderr through a worker thread (a blocked stderr drops lines,
/// it never blocks the thread that logs), and starts the real-time
/// threads' lock-free log ([`rtlog`]). `RUST_LOG` sets the level (default
/// `info`). The guard flushes what is left at exit.
#[cfg(not(target_arch = "wasm32"))]
fn init_logging() -> tracing_appender::non_blocking::WorkerGuard {
    // RustDDS logs every discovery step at info: only its warnings by default.
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "info,rustdds=error,ros2_client=warn".into());
    let (writer, guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
        .lossy(true)
        .buffered_lines_limit(4096)
        .thread_name("tandem-stderr")
        .finish(std::io::stderr());
    rtlog::watch_stderr_losses(writer.error_counter());
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(writer).init();
    rtlog::start();
    guard
}

fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error.chain().any(|cause| {
        let io = cause.downcast_ref::<std::io::Error>().or_else(|| {
            cause.downcast_ref::<csv::Error>().and_then(|e| match e.kind() {
                csv::ErrorKind::Io(io) => Some(io),
                _ => None,
            })
        });
        io.is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    })
}
