//! The control thread: one period every 2 ms, whatever happens. It takes
//! commands, steps the plant under `catch_unwind` (a panic holds the robot
//! for good and says why), publishes frames at 30 Hz of session time, and
//! holds at once when a stop signal comes.
//!
//! A simulated cell keeps no real time: when its records come faster than
//! the recorder writes them (a simulation stepped at full speed, or run at
//! a high multiple of real time), it waits for the recorder, so that a
//! simulated study's recordings lose nothing. A real robot's periods never
//! wait: its records are dropped and counted instead.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::{Duration, Instant};

use tandem_shared::protocol::trial::{Mark, TrialMark};
use tandem_shared::protocol::{ErrorCode, ProtocolError, SPEED_RANGE, StateFrame, ThresholdsMessage};
use tandem_shared::robot::core::{CONTROL_PERIOD_S, TRACKING_PERIOD_S};
use tandem_shared::robot::streams::{HoldCause, SafetyEvent};

#[cfg(feature = "fault-injection")]
use super::Fault;
use super::outbox::{OUTBOX_CAPACITY, Outgoing, Outlets};
use super::realtime::{WAKE_LEAD, WAKE_TAIL, WakeLatency, wait_until};
use super::{Applied, Command, Failure, Plant, Published, Request, unix_now_us};
use crate::rtlog::{self, Level};

/// The control thread's state.
pub(super) struct ControlLoop {
    pub(super) plant: Box<dyn Plant>,
    pub(super) trial: u64,
    pub(super) inbox: Receiver<Request>,
    pub(super) outlets: Arc<Outlets>,
    pub(super) speed: f64,
    pub(super) paused: bool,
    pub(super) pending_steps: u32,
    /// Stepping the paused simulation until a frame shows its human
    /// finished (`sim_control finish`).
    pub(super) finishing: bool,
    pub(super) seq: u64,
    pub(super) next_frame_t: f64,
    pub(super) wake: WakeLatency,
    /// When the last frame went out (wall time).
    pub(super) last_frame_at: Instant,
    /// The stop signal's hold has been applied.
    pub(super) held_for_signal: bool,
    /// An operator's e-stop holds the robot (since the last resume).
    pub(super) estopped: bool,
    /// A trial is open (`tandem_shared::protocol::trial`).
    pub(super) trial_open: bool,
    #[cfg(feature = "fault-injection")]
    pub(super) panic_next_step: bool,
    /// The recorder, which a simulated cell waits for.
    pub(super) recorder: Option<crate::record::RecorderHandle>,
}

/// The most simulated time the loop catches up on after a stall.
pub(super) const MAX_BACKLOG: Duration = Duration::from_secs(1);

impl ControlLoop {
    pub(super) fn run(&mut self) {
        let mut deadline = Instant::now();
        loop {
            if self.outlets.stop.load(Ordering::SeqCst) {
                // Held before leaving (after a fault, the hold alone).
                if self.faulted() {
                    self.fail_safe();
                } else {
                    let _ = self.plant.set_estop(true);
                    let last = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        self.step();
                        self.publish_frame();
                    }));
                    if last.is_err() {
                        self.fail_safe();
                    }
                }
                self.outlets.finished.store(true, Ordering::SeqCst);
                self.outlets.ring();
                return;
            }
            self.serve_requests();
            self.hold_for_signal();
            if self.faulted() {
                self.fail_safe();
                deadline += Duration::from_secs_f64(CONTROL_PERIOD_S);
                wait_until(deadline);
                deadline = deadline.max(Instant::now());
                continue;
            }
            let running = !self.paused || self.pending_steps > 0;
            if !running {
                std::thread::sleep(Duration::from_millis(1));
                deadline = Instant::now();
                continue;
            }
            self.pending_steps = self.pending_steps.saturating_sub(1);
            self.wait_for_the_recorder();
            // A panic in a step must hold the robot, not kill the thread
            // and leave the arm on its last command.
            let stepped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.step()));
            if let Err(panic) = stepped {
                self.on_panic(&*panic);
                continue;
            }
            // The human has finished: the next trial starts, unless an
            // open trial waits for its end.
            if self.plant.trial_over()
                && !self.trial_open
                && let Err(e) = self.start_trial(self.trial + 1)
            {
                rtlog::log(Level::Error, format!("cannot start trial {}: {e}", self.trial + 1));
            }
            if !self.paused {
                deadline += Duration::from_secs_f64(CONTROL_PERIOD_S / self.speed);
                wait_until(deadline);
                self.outlets.timing.record(Instant::now().saturating_duration_since(deadline));
                // A simulation that fell behind (the process was descheduled)
                // catches up, its steps take microseconds: frames keep their
                // count. Only past a whole second of backlog does it give the
                // time up. A real robot's periods are real time: missed ones
                // are gone.
                let now = Instant::now();
                let backlog = if self.plant.simulated() { MAX_BACKLOG } else { Duration::ZERO };
                if now > deadline + backlog {
                    deadline = now;
                }
            }
        }
    }

    /// A simulated cell waits (up to a second at a time, serving commands)
    /// while the relay's queue or the recorder's is over half full.
    fn wait_for_the_recorder(&mut self) {
        if !self.plant.simulated() {
            return;
        }
        let busy = |l: &ControlLoop| {
            l.outlets.outbox.len() > OUTBOX_CAPACITY / 2 || l.recorder.as_ref().is_some_and(|r| r.busy())
        };
        let limit = Instant::now() + Duration::from_secs(1);
        while busy(self) && Instant::now() < limit && !self.outlets.stop.load(Ordering::SeqCst) {
            self.serve_requests();
            std::thread::sleep(Duration::from_micros(500));
        }
    }

    /// A step panicked: hold the robot, say why (the clients, `/api/health`,
    /// the log), and from now on only hold.
    pub(super) fn on_panic(&mut self, panic: &(dyn std::any::Any + Send)) {
        let reason = format!("a control step panicked: {}", rtlog::panic_message(panic));
        rtlog::log(Level::Error, format!("{reason}; the robot is held, and stays held until Tandem restarts"));
        self.outlets.fault.store(Some(Arc::new(Failure::now(reason.clone()))));
        self.fail_safe();
        self.emit_hold(HoldCause::ControlLoop, reason);
    }

    /// Whether a step has panicked: from then on the loop only holds.
    pub(super) fn faulted(&self) -> bool {
        self.outlets.fault.load().is_some()
    }

    /// Tells the clients (and the recording) that `stream` holds the robot.
    pub(super) fn emit_hold(&self, stream: HoldCause, detail: String) {
        let event = SafetyEvent { t: self.plant.t(), stream, fresh: false, silent_s: None, detail: Some(detail) };
        self.outlets.emit(Outgoing::Published(Published::Safety(event)));
    }

    /// The hold after a fault; a plant that panics even here is left to the
    /// ROS node's watchdog, which holds the arm when commands stop.
    pub(super) fn fail_safe(&mut self) {
        let plant = &mut self.plant;
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| plant.fail_safe())).is_err() {
            rtlog::log(Level::Error, "the plant's hold panicked too".into());
        }
    }

    /// A stop signal arrived: hold the robot now, before the server drains
    /// its connections.
    pub(super) fn hold_for_signal(&mut self) {
        if self.held_for_signal || !self.outlets.hold_now.load(Ordering::SeqCst) {
            return;
        }
        self.held_for_signal = true;
        let _ = self.plant.set_estop(true);
        // The flow's calls so far go first: records stay in time order.
        self.flush_flow_inputs();
        self.emit_hold(HoldCause::Shutdown, "Tandem is stopping (SIGTERM or Ctrl-C)".into());
    }

    pub(super) fn step(&mut self) {
        #[cfg(feature = "fault-injection")]
        if std::mem::take(&mut self.panic_next_step) {
            panic!("an injected fault (test build)");
        }
        let events = self.plant.step();
        let safety = self.plant.take_safety_events();
        if !events.is_empty() || !safety.is_empty() {
            // The calls that led to an event are recorded before it: the
            // recorder takes a time that goes back for a new trial.
            self.flush_flow_inputs();
        }
        for event in safety {
            self.outlets.emit(Outgoing::Published(Published::Safety(event)));
        }
        for event in events {
            self.outlets.emit(Outgoing::Published(Published::Event(event)));
        }
        if self.plant.t() + 1e-12 >= self.next_frame_t {
            // Real time may jump (a stalled period): one frame, not a burst.
            self.next_frame_t = (self.next_frame_t + TRACKING_PERIOD_S).max(self.plant.t() - TRACKING_PERIOD_S);
            self.publish_frame();
            self.last_frame_at = Instant::now();
            if self.finishing && self.plant.trial_over() {
                self.finishing = false;
                self.pending_steps = 0;
            }
        }
        let until_frame = Duration::from_secs_f64(((self.next_frame_t - self.plant.t()) / self.speed).max(0.0));
        self.wake.hold(until_frame <= WAKE_LEAD || self.last_frame_at.elapsed() <= WAKE_TAIL);
    }

    pub(super) fn serve_requests(&mut self) {
        loop {
            match self.inbox.try_recv() {
                Ok(request) => {
                    let answer = self.apply(request.command);
                    self.outlets.emit(Outgoing::Reply(request.reply, answer));
                }
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return,
            }
        }
    }

    pub(super) fn apply(&mut self, command: Command) -> Result<Applied, ProtocolError> {
        if let Some(fault) = self.outlets.fault.load_full() {
            // Only holding is left; everything else would step a broken model.
            return match command {
                Command::Estop => Ok(self.operator_stop()),
                _ => Err(ProtocolError::new(ErrorCode::Unavailable, format!("{fault}: restart Tandem"))),
            };
        }
        let sim_only =
            matches!(command, Command::Pause | Command::Play | Command::Step(_) | Command::Speed(_) | Command::Finish);
        if sim_only && !self.plant.simulated() {
            return Err(ProtocolError::new(ErrorCode::Unavailable, "sim_control needs the simulated workcell"));
        }
        match command {
            Command::SetThresholds { patch, by } => {
                let next = patch.apply(&self.plant.thresholds())?;
                self.plant.set_thresholds(next)?;
                self.outlets.thresholds.store(Arc::new(next));
                let message = ThresholdsMessage { thresholds: next, changed_by: by, t: self.plant.t() };
                self.outlets.emit(Outgoing::Published(Published::Thresholds(message)));
            }
            Command::Estop => {
                self.plant.set_estop(true)?;
                return Ok(self.operator_stop());
            }
            Command::Resume => {
                self.plant.set_estop(false)?;
                self.estopped = false;
            }
            Command::ResetTrial => {
                if self.trial_open {
                    // A trial redone is a deviation: it ends, with its reason, and a new one starts.
                    return Err(ProtocolError::unavailable(
                        "a trial is open: end it (as invalid, with why) before a reset",
                    ));
                }
                self.start_trial(self.trial).map_err(|e| ProtocolError::unavailable(e.to_string()))?;
            }
            Command::SetSystem(system) => {
                if self.trial_open {
                    return Err(ProtocolError::unavailable("set_system waits for the open trial's end (trial_end)"));
                }
                if !self.plant.held() {
                    return Err(ProtocolError::unavailable("set_system needs the robot held: e-stop it first"));
                }
                self.flush_flow_inputs();
                self.plant.set_system(system)?;
                self.outlets.system.store(Arc::new(system));
                if self.plant.simulated() {
                    self.next_frame_t = 0.0;
                }
            }
            Command::TrialStart { by, study } => {
                if self.trial_open {
                    return Err(ProtocolError::unavailable("a trial is open: end it first (trial_end)"));
                }
                // A study's participant is a person of their own in
                // simulation, and their trial j is the simulator's trial
                // j - 1 under every system (`tandem_shared::sim::participant`).
                let participant = study.as_ref().filter(|s| !s.participant.is_empty());
                self.plant.set_participant(participant.map(|s| s.participant.as_str()));
                let index =
                    participant.and_then(|s| s.trial).map_or(self.trial + 1, |t| u64::from(t.saturating_sub(1)));
                self.start_trial(index).map_err(|e| ProtocolError::unavailable(e.to_string()))?;
                self.trial_open = true;
                self.emit_mark(Mark::Start { system: Some(self.plant.system()), study }, by);
            }
            Command::TrialEnd { mark, by } => {
                if !self.trial_open {
                    return Err(ProtocolError::unavailable("no trial is open: trial_end needs a trial_start first"));
                }
                self.trial_open = false;
                self.emit_mark(mark, by);
            }
            Command::MarkFailure { part, by } => {
                if !self.trial_open {
                    return Err(ProtocolError::unavailable("no trial is open: a failure is marked in a trial"));
                }
                self.emit_mark(Mark::Failure { part }, by);
            }
            Command::Pause => {
                self.paused = true;
                self.pending_steps = 0;
                self.finishing = false;
            }
            Command::Play => {
                self.paused = false;
                self.pending_steps = 0;
                self.finishing = false;
            }
            Command::Finish => {
                if !self.trial_open {
                    return Err(ProtocolError::unavailable(
                        "finish runs an open trial to its end: start one (trial_start)",
                    ));
                }
                // Paused, stepping as fast as the machine allows, until the
                // first frame that shows the human finished (`step`).
                self.paused = true;
                self.pending_steps = u32::MAX;
                self.finishing = true;
            }
            Command::Step(periods) => {
                if !self.paused {
                    return Err(ProtocolError::new(ErrorCode::Unavailable, "step needs a paused simulation"));
                }
                self.pending_steps = self.pending_steps.saturating_add(periods);
            }
            Command::Speed(factor) => {
                let (lo, hi) = SPEED_RANGE;
                if !(factor.is_finite() && (lo..=hi).contains(&factor)) {
                    return Err(ProtocolError::out_of_range("factor", factor, format!("[{lo}, {hi}]")));
                }
                self.speed = factor;
            }
            #[cfg(feature = "fault-injection")]
            Command::InjectFault(Fault::ControlPanic) => self.panic_next_step = true,
            #[cfg(feature = "fault-injection")]
            Command::InjectFault(Fault::NodeFailure) => self.plant.inject_node_failure()?,
        }
        self.outlets.paused.store(self.paused, Ordering::Relaxed);
        Ok(Applied::Done)
    }

    /// The plant's trial `index`, from its start (the current one again
    /// for a reset); the flow's calls so far are recorded first.
    fn start_trial(&mut self, index: u64) -> anyhow::Result<()> {
        self.flush_flow_inputs();
        self.plant.start_trial(index)?;
        self.trial = index;
        if self.plant.simulated() {
            self.next_frame_t = 0.0;
        }
        Ok(())
    }

    /// Records and announces a trial mark at the plant's time.
    fn emit_mark(&self, mark: Mark, by: String) {
        let mark = TrialMark { t: self.plant.t(), mark, by };
        self.outlets.emit(Outgoing::Published(Published::Trial(mark)));
    }

    /// An operator's e-stop has been carried out: whether it changed
    /// anything (the first since the last resume).
    fn operator_stop(&mut self) -> Applied {
        if std::mem::replace(&mut self.estopped, true) { Applied::AlreadyStopped } else { Applied::Done }
    }

    /// Hands the flow calls logged so far to the recorder. Called before
    /// every frame, every event and every change of world, so that a
    /// recording keeps them in order (and each batch within one trial).
    pub(super) fn flush_flow_inputs(&mut self) {
        let inputs = self.plant.take_flow_inputs();
        if !inputs.is_empty() {
            self.outlets.emit(Outgoing::FlowInputs(inputs));
        }
    }

    pub(super) fn publish_frame(&mut self) {
        self.flush_flow_inputs();
        self.seq += 1;
        let frame = Arc::new(StateFrame {
            seq: self.seq,
            created_us: unix_now_us(),
            trial_open: self.trial_open,
            ..self.plant.frame()
        });
        self.plant.published(&frame);
        self.outlets.latest.store(Some(frame.clone()));
        self.outlets.emit(Outgoing::Frame(frame));
    }
}
