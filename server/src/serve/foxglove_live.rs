//! `tandem serve --foxglove ADDR`: the live cell for Foxglove (or
//! Lichtblick), through the `foxglove` crate's WebSocket server, on the
//! channels every recording holds ([`crate::foxglove_view`]), and for the
//! plot and state panels the posteriors and mode (`/tandem/intentions`) and
//! the force (`/tandem/wrench`): Tandem's JSON channels, their schemas from
//! `tandem_shared::session::topics`, as in a session.
//!
//! Read-only: the server advertises no capability (no client publishing,
//! no parameters, no services), so a Foxglove client can watch but never
//! command. Off unless asked for, and the address is the caller's (the
//! docs' is loopback); beyond loopback it says, at start, that anyone
//! who reaches the port sees the cell.
//!
//! Data flow: the cell's frame wake-ups and its broadcast of events and
//! safety messages ([`Live`]) → one task on the server's runtime that turns
//! them into Foxglove messages (the control thread never waits for it) →
//! the crate's per-client queues.
//!
//! The slow-client rule of `/ws`, as far as the crate allows:
//! - frames may drop. The task skips frames it could not keep up with,
//!   counted in `/api/health` (`foxglove.frames_skipped`). The crate's own
//!   per-client data queue ([`BACKLOG`] messages) drops its oldest message
//!   when full, and counts nothing (it logs "outbox full" at most every
//!   30 s);
//! - safety messages are sent twice: as `foxglove.Log` on [`LOG`], and as a
//!   warning or error `status` (Foxglove shows it in its problems list),
//!   which goes on the crate's control queue: never dropped; a client that
//!   lets it fill is disconnected, and sees everything again on
//!   reconnecting;
//! - events go as `foxglove.Log` on [`LOG`], on the data queue: a client
//!   more than [`BACKLOG`] messages behind (about 6 s of the cell) can lose
//!   them. The crate sends info statuses on that queue too, so sending them
//!   as statuses would not help; the recording has them all.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context as _, Result};
use foxglove::schemas::{FrameTransforms, Log, SceneUpdate};
use foxglove::websocket::Status;
use foxglove::{
    Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};
use serde::Serialize;
use tandem_shared::protocol::StateFrame;
use tandem_shared::robot::streams::SafetyEvent;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::session::topics::{self, Wrench};
use tokio::sync::broadcast::error::RecvError;

use crate::foxglove_view::{self, LOG, REGIONS, SCENE, Scene, TRANSFORMS};
use crate::live::{Live, Published};

/// Messages a client's data queue holds: about 6 s of the cell (four
/// messages a frame at 30 Hz, and the force's 500 samples a second), a few
/// MB at most.
pub const BACKLOG: usize = 4096;

/// What `/api/health` says of the Foxglove server.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FoxgloveStatus {
    /// Where it listens.
    pub address: String,
    pub clients: usize,
    /// Frames the task did not turn into messages: it was behind.
    pub frames_skipped: u64,
    /// The task that follows the cell is alive (a panic in it stops the
    /// Foxglove channels, never the cell).
    pub following: bool,
}

/// The running server; dropping it leaves it running, [`stop`](Self::stop)
/// ends it.
pub struct FoxgloveLive {
    server: Arc<WebSocketServerHandle>,
    address: SocketAddr,
    frames_skipped: Arc<AtomicU64>,
    /// Until [`follow`](Self::follow).
    follower: Option<Follower>,
    task: Option<tokio::task::JoinHandle<()>>,
}

/// The channels, in one context of their own (not the crate's global one).
struct Channels {
    /// The server and the channels hold it weakly: it lives as long as this.
    _context: Arc<Context>,
    scene: Channel<SceneUpdate>,
    regions: Channel<SceneUpdate>,
    transforms: Channel<FrameTransforms>,
    log: Channel<Log>,
    /// Tandem's own JSON channels, as sessions have them.
    intentions: Arc<RawChannel>,
    wrench: Arc<RawChannel>,
}

/// Tandem's channel of `topic` (its schema and encodings from the session format).
fn json_channel(context: &Arc<Context>, topic: &str) -> Result<Arc<RawChannel>> {
    let channel = topics::channels()
        .into_iter()
        .find(|c| c.topic == topic)
        .with_context(|| format!("the session format has no channel {topic}"))?;
    Ok(ChannelBuilder::new(channel.topic)
        .context(context)
        .message_encoding(channel.message_encoding)
        .schema(Schema::new(channel.schema_name, channel.schema_encoding, channel.schema))
        .build_raw()?)
}

/// `message` as JSON on `channel`, if anyone listens.
fn log_json(channel: &RawChannel, message: &impl Serialize, log_time_ns: u64) {
    if channel.has_sinks()
        && let Ok(json) = serde_json::to_vec(message)
    {
        channel.log_with_meta(&json, PartialMetadata::with_log_time(log_time_ns));
    }
}

impl Channels {
    fn new(context: &Arc<Context>) -> Result<Channels> {
        Ok(Channels {
            _context: context.clone(),
            scene: ChannelBuilder::new(SCENE).context(context).build(),
            regions: ChannelBuilder::new(REGIONS).context(context).build(),
            transforms: ChannelBuilder::new(TRANSFORMS).context(context).build(),
            log: ChannelBuilder::new(LOG).context(context).build(),
            intentions: json_channel(context, topics::INTENTIONS)?,
            wrench: json_channel(context, topics::WRENCH)?,
        })
    }
}

impl FoxgloveLive {
    /// Listens on `address`, for the cell `cell` (the regions and cameras
    /// to draw): before the cell starts, so that a port in use is an error
    /// that leaves nothing moving. Call on the server's runtime.
    pub async fn bind(address: SocketAddr, cell: &Workcell) -> Result<FoxgloveLive> {
        let context = Context::new();
        let channels = Channels::new(&context)?;
        let server = WebSocketServer::new()
            .name("tandem")
            .context(&context)
            .bind(address.ip().to_string(), address.port())
            .message_backlog_size(BACKLOG)
            .tokio_runtime(&tokio::runtime::Handle::current())
            .start()
            .await
            .with_context(|| format!("cannot serve Foxglove on {address}"))?;
        let server = Arc::new(server);
        let address = SocketAddr::new(address.ip(), server.port());
        if !address.ip().is_loopback() {
            tracing::warn!(
                "Foxglove server on {address}, beyond this machine: it has no sign-in, so whoever reaches the \
                 port sees the cell (read-only)"
            );
        }
        tracing::info!("Foxglove WebSocket server on ws://{address} (read-only)");
        let frames_skipped = Arc::new(AtomicU64::new(0));
        let follower = Follower {
            scene: Scene::new(cell),
            channels,
            server: server.clone(),
            frames_skipped: frames_skipped.clone(),
        };
        Ok(FoxgloveLive { server, address, frames_skipped, follower: Some(follower), task: None })
    }

    /// From now on, `live`'s frames, events and safety messages go out.
    /// Call on the server's runtime.
    pub fn follow(&mut self, live: &Live) {
        if let Some(follower) = self.follower.take() {
            let task = follower.run(live.subscribe_frames(), live.subscribe(), live.latest_reader());
            self.task = Some(tokio::spawn(task));
        }
    }

    pub fn status(&self) -> FoxgloveStatus {
        FoxgloveStatus {
            address: self.address.to_string(),
            clients: self.server.client_count(),
            frames_skipped: self.frames_skipped.load(Ordering::Relaxed),
            following: self.task.as_ref().is_some_and(|t| !t.is_finished()),
        }
    }

    /// Closes every client and the listener.
    pub async fn stop(mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
            let _ = task.await;
        }
        drop(self.follower.take());
        if let Ok(server) = Arc::try_unwrap(self.server) {
            server.stop().wait().await;
        }
    }
}

/// The task: the cell's frames, events and safety messages as Foxglove
/// messages.
struct Follower {
    scene: Scene,
    channels: Channels,
    server: Arc<WebSocketServerHandle>,
    frames_skipped: Arc<AtomicU64>,
}

impl Follower {
    async fn run(
        mut self,
        mut frames: tokio::sync::broadcast::Receiver<u64>,
        mut published: tokio::sync::broadcast::Receiver<Published>,
        latest: impl Fn() -> Option<Arc<StateFrame>> + Send,
    ) {
        let mut last_seq = None;
        loop {
            tokio::select! {
                biased;
                message = published.recv() => match message {
                    Ok(Published::Event(event)) => {
                        let ns = now_ns();
                        self.channels.log.log_with_time(&foxglove_view::event_log(&event, ns), ns);
                    }
                    Ok(Published::Safety(safety)) => self.safety(&safety),
                    Ok(Published::Trial(mark)) => {
                        let ns = now_ns();
                        self.channels.log.log_with_time(&foxglove_view::trial_log(&mark, ns), ns);
                    }
                    Ok(
                        Published::Thresholds(_)
                        | Published::Notice(_)
                        | Published::Study(_)
                        | Published::Note(_)
                        | Published::StudyProgress(_),
                    ) => {}
                    Err(RecvError::Lagged(n)) => tracing::warn!(lost = n, "the Foxglove server fell behind the cell's events"),
                    Err(RecvError::Closed) => return,
                },
                tick = frames.recv() => {
                    match tick {
                        Ok(_) | Err(RecvError::Lagged(_)) => {}
                        Err(RecvError::Closed) => return,
                    }
                    let Some(frame) = latest() else { continue };
                    match last_seq {
                        Some(last) if frame.seq <= last => continue,
                        Some(last) => {
                            self.frames_skipped.fetch_add(frame.seq - last - 1, Ordering::Relaxed);
                        }
                        None => {}
                    }
                    last_seq = Some(frame.seq);
                    self.frame(&frame);
                }
            }
        }
    }

    /// One frame, if anyone listens: encoding is the task's whole cost.
    fn frame(&mut self, frame: &StateFrame) {
        let ns = now_ns();
        let c = &self.channels;
        if c.scene.has_sinks() {
            c.scene.log_with_time(&self.scene.update(frame, ns), ns);
        }
        if c.transforms.has_sinks() {
            c.transforms.log_with_time(&self.scene.transforms(frame, ns), ns);
        }
        // Always computed: it remembers what it last sent.
        if let Some(regions) = self.scene.regions(frame, ns) {
            c.regions.log_with_time(&regions, ns);
        }
        log_json(&c.intentions, &frame.snapshot(), ns);
        // The frame's force samples (500 Hz) in one message, as recorded,
        // stamped back from the frame's time to the first one's.
        if let Some(first) = frame.forces.first() {
            let behind_ns = ((frame.t - first.t).max(0.0) * 1e9) as u64;
            log_json(&c.wrench, &Wrench { samples: frame.forces.clone() }, ns.saturating_sub(behind_ns));
        }
    }

    /// A safety message: logged, and a status that is never dropped.
    fn safety(&self, safety: &SafetyEvent) {
        let ns = now_ns();
        let log = foxglove_view::safety_log(safety, ns);
        let status = if safety.fresh { Status::warning(&log.message) } else { Status::error(&log.message) };
        self.server.publish_status(status.with_id(format!("safety/{:?}", safety.stream)));
        self.channels.log.log_with_time(&log, ns);
    }
}

/// Now, in Unix epoch ns: the live channels' log times.
fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}
