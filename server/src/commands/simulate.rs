//! `tandem study simulate DIR`: a study's whole plan run headless on the
//! simulated workcell, through the path a live study takes. It starts
//! `tandem serve --study DIR` (this binary, on a loopback port, with a
//! token of its own) and drives it over the websocket with the commands
//! the UI sends, so a simulated study leaves exactly the records a real
//! one does: sessions in the study's folder, each trial's start, failures
//! and end on `/tandem/trials`.
//!
//! Each trial, as an operator would run it:
//! 1. pause the simulation; e-stop if the plan's next system is another
//!    (the switch needs the robot held); `study_next`; resume; so that the
//!    robot is held for no simulated time;
//! 2. run the trial to its end (`sim_control finish`: the simulation
//!    steps, paused, as fast as the machine allows, until the first state
//!    frame that shows the simulated human finished, `truth.finished`);
//! 3. mark each part left unassembled (`mark_failure`, from
//!    `truth.unassembled`), and end the trial as completed.
//!
//! So a trial ends at the first state frame (30 Hz) after the human
//! finished, the same in every run of the same seed. With `--trial-s S`
//! a trial that finished sooner is stepped on, paused, until the first
//! frame at or after S s of its time, and then ended: recordings of a
//! study's real size, for a dry run of its disk and its report.
//! Each participant is a simulated person of their own
//! (`tandem_shared::sim::participant`), set by the server from the study
//! fields that `study_next` sets. At the end the server is stopped with
//! SIGTERM, as a service manager would, and finishes its recording.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use futures_util::{SinkExt, StreamExt};
use tandem_shared::protocol::study::StudyProgress;
use tandem_shared::protocol::trial::Outcome;
use tandem_shared::protocol::{ClientMessage, Reply, ServerMessage, SimAction, StateFrame};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::core::{CONTROL_PERIOD_S, TRACKING_PERIOD_S};
use tokio_tungstenite::tungstenite::Message;

/// The longest wait for any one answer of the server.
const ANSWER_LIMIT: Duration = Duration::from_secs(30);
/// The longest one simulated trial may take here (the workcell's own
/// time limit ends a trial well before).
const TRIAL_LIMIT: Duration = Duration::from_secs(600);

/// Runs the plan in `dir`; prints one line per trial and a summary.
pub fn run(dir: &Path, seed: u64, trial_s: Option<f64>, out: &mut impl Write) -> Result<()> {
    let plan = crate::study::load_plan(dir)?;
    let started = Instant::now();
    let server = StudyServer::start(dir, seed)?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let driven = runtime.block_on(async {
        let mut driver = Driver::connect(&server.ws_url).await?;
        driver.run_plan(&server.token, trial_s, out).await
    });
    let stopped = server.stop();
    let trials = driven?;
    stopped?;
    writeln!(
        out,
        "study {}: {trials} trials simulated in {:.1} s (seed {seed}); the sessions are in {}",
        plan.study,
        started.elapsed().as_secs_f64(),
        dir.display()
    )?;
    Ok(())
}

/// `tandem serve --study DIR`, as a child process.
struct StudyServer {
    child: Child,
    ws_url: String,
    token: String,
}

impl StudyServer {
    fn start(dir: &Path, seed: u64) -> Result<StudyServer> {
        let token = crate::serve::generate_token()?;
        let exe = std::env::current_exe().context("cannot find the tandem binary to serve the study")?;
        let mut child = Command::new(exe)
            .arg("serve")
            .arg("--study")
            .arg(dir)
            .args(["--bind", "127.0.0.1:0", "--seed", &seed.to_string()])
            // The token goes by the environment, never the command line (`ps`).
            .env("TANDEM_OPERATOR_TOKEN", &token)
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("cannot start tandem serve for the study")?;
        let stdout = child.stdout.take().context("the server's stdout")?;
        // Its first line is its URL; it goes on without a reader.
        let url = BufReader::new(stdout).lines().next().transpose()?;
        let Some(url) = url.filter(|u| u.starts_with("http://")) else {
            let status = child.wait()?;
            bail!("tandem serve --study {} did not start ({status}): its error is above", dir.display());
        };
        let ws_url = format!("ws://{}ws", url.trim_start_matches("http://"));
        Ok(StudyServer { child, ws_url, token })
    }

    /// SIGTERM, then waits for the server to finish its recording.
    fn stop(mut self) -> Result<()> {
        let pid = rustix::process::Pid::from_child(&self.child);
        rustix::process::kill_process(pid, rustix::process::Signal::TERM).context("cannot stop the study's server")?;
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the study's server ended with {status}");
        }
        Ok(())
    }
}

impl Drop for StudyServer {
    fn drop(&mut self) {
        // An error on the way: the server must not outlive the command.
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

type Socket = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The websocket client, with what the server last said.
struct Driver {
    socket: Socket,
    next_id: u64,
    progress: Option<StudyProgress>,
    /// How many `study_progress` messages have come.
    progress_count: u64,
    frame: Option<StateFrame>,
    system: System,
}

impl Driver {
    async fn connect(url: &str) -> Result<Driver> {
        let (socket, _) = tokio_tungstenite::connect_async(url).await.with_context(|| format!("cannot open {url}"))?;
        let mut driver =
            Driver { socket, next_id: 1, progress: None, progress_count: 0, frame: None, system: System::default() };
        loop {
            if let ServerMessage::Hello(hello) = driver.next().await? {
                driver.system = hello.system;
                driver.progress = hello.study_progress;
                return Ok(driver);
            }
        }
    }

    /// The next message, noting what it says.
    async fn next(&mut self) -> Result<ServerMessage> {
        loop {
            let message = tokio::time::timeout(ANSWER_LIMIT, self.socket.next())
                .await
                .map_err(|_| anyhow!("the study's server said nothing for {ANSWER_LIMIT:?}"))?
                .ok_or_else(|| anyhow!("the study's server closed the connection"))??;
            let Message::Text(text) = message else { continue };
            let message: ServerMessage = serde_json::from_str(&text).context("a server message that does not parse")?;
            match &message {
                ServerMessage::StudyProgress(p) => {
                    self.progress = Some(p.clone());
                    self.progress_count += 1;
                }
                ServerMessage::State(frame) => {
                    self.system = frame.system;
                    self.frame = Some((**frame).clone());
                }
                _ => {}
            }
            return Ok(message);
        }
    }

    /// Sends a command and waits for its reply.
    async fn send(&mut self, make: impl FnOnce(Option<u64>) -> ClientMessage) -> Result<Reply> {
        let id = self.next_id;
        self.next_id += 1;
        let text = serde_json::to_string(&make(Some(id)))?;
        self.socket.send(Message::Text(text.into())).await?;
        loop {
            if let ServerMessage::Reply(reply) = self.next().await?
                && reply.id == Some(id)
            {
                return Ok(reply);
            }
        }
    }

    /// Sends a command that must be carried out.
    async fn must(&mut self, what: &str, make: impl FnOnce(Option<u64>) -> ClientMessage) -> Result<()> {
        let reply = self.send(make).await?;
        match reply.error {
            None if reply.ok => Ok(()),
            Some(e) => bail!("{what} was refused: {}", e.message),
            None => bail!("{what} was refused"),
        }
    }

    async fn sim(&mut self, action: SimAction, periods: Option<u32>) -> Result<()> {
        self.must("sim_control", |id| ClientMessage::SimControl { id, action, periods, factor: None }).await
    }

    /// Every planned trial, in the plan's order: how many ran.
    async fn run_plan(&mut self, token: &str, trial_s: Option<f64>, out: &mut impl Write) -> Result<u32> {
        let token = token.to_owned();
        self.must("auth", |id| ClientMessage::Auth { id, token }).await?;
        let mut trials = 0;
        while let Some(next) = self.progress.as_ref().context("the server runs no study")?.next.clone() {
            self.sim(SimAction::Pause, None).await?;
            let switch = self.system != next.system;
            if switch {
                self.must("estop", |id| ClientMessage::Estop { id }).await?;
            }
            self.must("study_next", |id| ClientMessage::StudyNext { id }).await?;
            if switch {
                self.must("resume", |id| ClientMessage::Resume { id }).await?;
            }
            let done = self.until_finished(&next.label).await?;
            let unassembled = done.truth.as_ref().map_or(Vec::new(), |t| t.unassembled.clone());
            for part in unassembled {
                self.must("mark_failure", |id| ClientMessage::MarkFailure { id, part: Some(part) }).await?;
            }
            let done = match trial_s {
                Some(s) if done.t < s => self.until_trial_time(s, &next.label).await?,
                _ => done,
            };
            let before = self.progress_count;
            let end = |id| ClientMessage::TrialEnd { id, outcome: Outcome::Completed, reason: None };
            self.must("trial_end", end).await?;
            while self.progress_count == before {
                self.next().await?;
            }
            trials += 1;
            writeln!(out, "{}: {:.1} s", next.label, done.t)?;
        }
        Ok(trials)
    }

    /// Steps the paused simulation on to the first frame at or after
    /// `trial_s` of the open trial's time.
    async fn until_trial_time(&mut self, trial_s: f64, label: &str) -> Result<StateFrame> {
        let from = self.frame.as_ref().map_or(0.0, |f| f.t);
        // A frame period more: frames come at 30 Hz, the steps at 500 Hz.
        let periods = ((trial_s - from + TRACKING_PERIOD_S) / CONTROL_PERIOD_S).ceil().max(1.0) as u32;
        self.sim(SimAction::Step, Some(periods)).await?;
        let reached = format!("{label}: the simulation had not reached {trial_s} s");
        self.until_frame(&reached, |frame| frame.t + 1e-9 >= trial_s).await
    }

    /// Runs the open trial to its end (`sim_control finish`); the frame
    /// that shows its human finished. No frame of the trial before can
    /// come after it: that trial's last was its finished frame, which was
    /// waited for, and nothing steps between.
    async fn until_finished(&mut self, label: &str) -> Result<StateFrame> {
        // The trial before's finished frame is the newest seen until this
        // trial's first arrives.
        self.frame = None;
        self.sim(SimAction::Finish, None).await?;
        let finished = format!("{label}: the simulated trial had not finished");
        self.until_frame(&finished, |frame| frame.truth.as_ref().is_some_and(|t| t.finished)).await
    }

    /// The first frame of the open trial that is `wanted`, within
    /// [`TRIAL_LIMIT`]; past it, `failed` and the limit are the error.
    async fn until_frame(&mut self, failed: &str, wanted: impl Fn(&StateFrame) -> bool) -> Result<StateFrame> {
        let deadline = Instant::now() + TRIAL_LIMIT;
        loop {
            if let Some(frame) = &self.frame
                && frame.trial_open
                && wanted(frame)
            {
                return Ok(frame.clone());
            }
            if Instant::now() > deadline {
                bail!("{failed} after {TRIAL_LIMIT:?}");
            }
            self.next().await?;
        }
    }
}
