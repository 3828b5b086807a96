//! A session recording read in the browser, a byte range at a time: from
//! the server (HTTP range requests) or from a local file (`Blob.slice`).
//!
//! Opening reads the footer, the summary (channels, chunk indexes) and the
//! `tandem.index` metadata: a few hundred kilobytes of an hour-long file.
//! After that, [`Recording::messages`] reads only the chunks that hold the
//! time window asked for, and unpacks them (zstd or lz4, in pure Rust). The
//! reading is `tandem_shared::session::file`'s, on the `mcap` crate's
//! sans-I/O parsers; this module only moves bytes.
//!
//! A file without a summary (cut short) is read whole, up to its damage.
//! The session being recorded has one: the server serves it as a live view
//! (its chunks so far and a summary made from the recorder's account), and
//! every read after the first is pinned to the size first seen (`?size=`),
//! so that the view cannot change under a reader. [`Recording::live`] says
//! it is one; opening it again gives the newer view, and an open whose view
//! moves on while it reads starts again by itself.
//!
//! The file's log times are Unix epoch ns (older sessions' count from 0);
//! everything this module gives or takes is session time, ns since the
//! earliest log time ([`topics::session_ns`]), so the pages never see the
//! difference; a later part of a session that rolled over counts from its
//! first part's start (its index says where), so it opens an hour in.
//!
//! A file can be damaged or hostile: every length it claims is checked
//! (`tandem_shared::session::file`) before anything is allocated, and every
//! failure is an `Err` the page shows. Nothing here may panic: the wasm
//! instance that reads the file also runs the live page's e-stop.

use futures_util::StreamExt;
use tandem_shared::session::file::{
    FOOTER_TAIL, chunk_messages, chunks_of_topics, messages_in, metadata_range, parse_metadata, summary_from,
    summary_start,
};
use tandem_shared::session::index::{INDEX_METADATA, SessionIndex};
use tandem_shared::session::topics;
use wasm_bindgen::JsCast;
use wasm_bindgen_futures::JsFuture;

/// Where the bytes come from.
#[derive(Clone)]
pub enum Source {
    /// A session on this page's server: `GET /api/sessions/{id}/file`.
    Server { id: String },
    /// A file the user picked.
    Local(web_sys::File),
}

/// One message: its channel, session time (ns) and payload.
pub struct Message {
    /// Its channel: topic, and the message encoding (flow inputs are
    /// protobuf, or an older session's JSON).
    pub channel: std::sync::Arc<mcap::Channel<'static>>,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// What reading needs: the summary, or (for a file without one) every message.
enum Layout {
    Indexed(Box<mcap::Summary>),
    Whole(Vec<Message>),
}

pub struct Recording {
    source: Source,
    size: u64,
    layout: Layout,
    pub index: SessionIndex,
    /// First and last session times (ns): `start_ns` is 0 unless the file
    /// lost its first messages, or is a later part of its session.
    pub start_ns: u64,
    pub end_ns: u64,
    /// Session time 0: the file's earliest log time, or for a part of a
    /// session that rolled over, its first part's start.
    origin_ns: u64,
    /// Bytes fetched so far, and the time spent waiting for them (ms, the
    /// wait for the next of several requests in flight counted once; for
    /// the figures).
    pub fetched: std::cell::Cell<u64>,
    pub fetch_ms: std::cell::Cell<f64>,
    /// A live view of the session being recorded (the server says so).
    pub live: bool,
}

/// At most this many bytes of consecutive chunks are read in one request:
/// the largest range the server reads whole (larger ones it streams, more
/// slowly), about 30 s of a session.
const RUN_BYTES: u64 = 1 << 20;

/// At most this many requests of one read in flight at once: the six
/// connections a browser opens to a server. The page's websocket (the
/// e-stop) is not one of them; another request (a live session's newer
/// view) waits for the first of these to finish, about 10 ms. An hour's
/// what-if took 1.73 s with four, 1.44 s with six (the replay bench).
const IN_FLIGHT: usize = 6;

/// The largest file without a summary that is read whole (bytes).
const WHOLE_MAX: u64 = 256 << 20;

/// How many times opening the session being recorded starts again when
/// the live view it pinned moves on while it reads (its part ended and is a
/// complete file now, or the views the server keeps went past it): each try
/// reads a few hundred kilobytes, and a view is kept for seconds.
const OPEN_TRIES: u32 = 3;

impl Recording {
    /// Opens `source`: its size, then its summary and index. The session
    /// being recorded is opened again, at its newer size, when the view
    /// first seen moves on under the reads (the server answers 412): the
    /// page then shows what is there now instead of an error.
    pub async fn open(source: Source) -> Result<Recording, String> {
        let (mut size, mut live) = size_of(&source).await?;
        let mut tries = 1;
        loop {
            let error = match Self::open_at(source.clone(), size, live).await {
                Err(error) if live && tries < OPEN_TRIES => error,
                opened => return opened,
            };
            // Moved on: the server's file has another size now.
            match size_of(&source).await {
                Ok((now, now_live)) if now != size => (size, live) = (now, now_live),
                _ => return Err(error),
            }
            tries += 1;
        }
    }

    async fn open_at(source: Source, size: u64, live: bool) -> Result<Recording, String> {
        let mut recording = Recording {
            live,
            source,
            size,
            layout: Layout::Whole(Vec::new()),
            index: SessionIndex::default(),
            start_ns: 0,
            end_ns: 0,
            origin_ns: 0,
            fetched: std::cell::Cell::new(0),
            fetch_ms: std::cell::Cell::new(0.0),
        };
        match recording.read_summary().await? {
            Some(summary) => {
                let started = crate::perf::now_ms();
                recording.index = recording.read_index(&summary).await?.unwrap_or_default();
                crate::perf::record("replay_index_ms", crate::perf::now_ms() - started);
                if let Some(stats) = &summary.stats {
                    // A later part of a session is on the session's clock:
                    // it starts where the part before it ended.
                    let part_origin = recording.index.part.as_ref().map(|p| p.origin_unix_ns);
                    recording.origin_ns = part_origin.unwrap_or(stats.message_start_time);
                    recording.start_ns = topics::session_ns(stats.message_start_time, recording.origin_ns);
                    recording.end_ns = topics::session_ns(stats.message_end_time, recording.origin_ns);
                }
                recording.layout = Layout::Indexed(Box::new(summary));
            }
            None if size <= WHOLE_MAX => recording.read_whole().await?,
            None => {
                let mb = size as f64 / 1e6;
                return Err(format!(
                    "this file has no summary (cut short, or still being written) and is too large ({mb:.0} MB) \
                     to read whole here: `tandem sessions repair` gives it one"
                ));
            }
        }
        Ok(recording)
    }

    pub fn source(&self) -> &Source {
        &self.source
    }

    /// The file's size (bytes).
    pub fn size(&self) -> u64 {
        self.size
    }

    /// Whether the file had its index (a file cut short has none).
    pub fn indexed(&self) -> bool {
        matches!(self.layout, Layout::Indexed(_))
    }

    /// The summary: the footer says where it starts; the section is read
    /// in one range and checked record by record before it is parsed. A
    /// file without a footer (cut short, still being written) has none.
    async fn read_summary(&self) -> Result<Option<mcap::Summary>, String> {
        let footer_from = self.size.saturating_sub(FOOTER_TAIL);
        let footer = self.read(footer_from, self.size).await?;
        let Some(start) = summary_start(&footer, self.size).map_err(|e| e.to_string())? else { return Ok(None) };
        let started = crate::perf::now_ms();
        let tail = self.read(start, self.size).await?;
        let read = crate::perf::now_ms();
        let summary = summary_from(&tail, start, self.size).map_err(|e| e.to_string());
        crate::perf::record("replay_summary_read_ms", read - started);
        crate::perf::record("replay_summary_parse_ms", crate::perf::now_ms() - read);
        summary
    }

    async fn read_index(&self, summary: &mcap::Summary) -> Result<Option<SessionIndex>, String> {
        let Some(at) = summary.metadata_indexes.iter().find(|m| m.name == INDEX_METADATA) else { return Ok(None) };
        let (start, end) = metadata_range(at, self.size).map_err(|e| e.to_string())?;
        let bytes = self.read(start, end).await?;
        let metadata = parse_metadata(INDEX_METADATA, start, &bytes).map_err(|e| e.to_string())?;
        let json = metadata.metadata.get("index").ok_or("the session index has no `index` entry")?;
        serde_json::from_str(json).map(Some).map_err(|e| format!("the session index does not parse: {e}"))
    }

    /// A file without a summary: every message up to the damage, and an
    /// index rebuilt from them.
    async fn read_whole(&mut self) -> Result<(), String> {
        let bytes = self.read(0, self.size).await?;
        let mut messages = Vec::new();
        let mut flow = tandem_shared::session::replay::RecordedFlow::default();
        // Up to the damage: a file cut short is read as far as it goes.
        let (readable, damage) = messages_in(&bytes);
        if let (true, Some(damage)) = (readable.is_empty(), damage) {
            return Err(damage.to_string());
        }
        for message in &readable {
            let _ = flow.add(&message.channel, message.log_time, &message.data);
        }
        // A later part's config says where the session's clock starts.
        let earliest = readable.iter().map(|m| m.log_time).min().unwrap_or(0);
        self.origin_ns = flow.part().map_or(earliest, |p| p.origin_unix_ns);
        self.start_ns = topics::session_ns(earliest, self.origin_ns);
        for message in readable {
            messages.push(Message {
                channel: message.channel.clone(),
                log_time: topics::session_ns(message.log_time, self.origin_ns),
                data: message.data.into_owned(),
            });
        }
        self.end_ns = messages.iter().map(|m| m.log_time).max().unwrap_or(0);
        self.index = flow.index();
        self.layout = Layout::Whole(messages);
        Ok(())
    }

    /// The messages of `topic_names` logged in `[start_ns, end_ns)` (session
    /// time), in log-time order. Reads only the chunks that overlap the
    /// window.
    pub async fn messages(&self, topic_names: &[&str], start_ns: u64, end_ns: u64) -> Result<Vec<Message>, String> {
        Ok(self.messages_while(topic_names, start_ns, end_ns, &|| true).await?.unwrap_or_default())
    }

    /// [`Recording::messages`] while `wanted()` holds, asked before each
    /// read and after it: `None` once it does not (a newer seek has moved
    /// on), so a stale read is never unpacked. The page has one thread: a
    /// chunk unpacked for nobody is a seek's frame shown that much later.
    pub async fn messages_while(
        &self,
        topic_names: &[&str],
        start_ns: u64,
        end_ns: u64,
        wanted: &dyn Fn() -> bool,
    ) -> Result<Option<Vec<Message>>, String> {
        let mut out = Vec::new();
        let read = self.each_run(topic_names, start_ns, end_ns, wanted, &mut |run| out.extend(run)).await?;
        // Chunks may overlap in time (a message logged late); the pages
        // take messages in log-time order, as written within one time.
        out.sort_by_key(|m| m.log_time);
        Ok(read.then_some(out))
    }

    /// The messages of `topic_names` logged in `[start_ns, end_ns)`, handed
    /// to `each` a request's run of chunks at a time, in file order (each
    /// run's in log-time order), while `wanted()` holds, as in
    /// [`Recording::messages_while`]: false once it does not. Only chunks
    /// that hold those topics are unpacked; a what-if reads a whole
    /// session's flow inputs this way without holding them all at once.
    pub async fn each_run(
        &self,
        topic_names: &[&str],
        start_ns: u64,
        end_ns: u64,
        wanted: &dyn Fn() -> bool,
        each: &mut dyn FnMut(Vec<Message>),
    ) -> Result<bool, String> {
        let summary = match &self.layout {
            Layout::Whole(all) => {
                let in_window = |m: &&Message| {
                    topic_names.contains(&m.channel.topic.as_str()) && (start_ns..end_ns).contains(&m.log_time)
                };
                let copy =
                    |m: &Message| Message { channel: m.channel.clone(), log_time: m.log_time, data: m.data.clone() };
                each(all.iter().filter(in_window).map(copy).collect());
                return Ok(true);
            }
            Layout::Indexed(summary) => summary,
        };
        let (from_ns, to_ns) = (self.origin_ns.saturating_add(start_ns), self.origin_ns.saturating_add(end_ns));
        let chunks = chunks_of_topics(summary, topic_names, from_ns, to_ns);
        let end_of = |c: &mcap::records::ChunkIndex| c.chunk_start_offset.saturating_add(c.chunk_length);
        // Runs of chunks, each read in one request (with the message
        // indexes between them): a second's chunk is tens of kilobytes, and
        // a request per chunk made a seek a string of round trips.
        let mut runs = Vec::new();
        let mut next = 0;
        while next < chunks.len() {
            let start = chunks[next].chunk_start_offset;
            let mut last = next;
            while last + 1 < chunks.len() && end_of(chunks[last + 1]).saturating_sub(start) <= RUN_BYTES {
                last += 1;
            }
            runs.push((next, last));
            next = last + 1;
        }
        // A few requests in flight while the page unpacks the one before:
        // a what-if reads an hour in about a hundred runs, and one at a
        // time it waited on each.
        let mut reads = futures_util::stream::iter(runs.iter().map(|&(first, last)| {
            let (start, end) = (chunks[first].chunk_start_offset, end_of(chunks[last]));
            async move { if wanted() { self.read_untimed(start, end.max(start)).await.map(Some) } else { Ok(None) } }
        }))
        .buffered(IN_FLIGHT);
        for &(first, last) in &runs {
            let waiting = crate::perf::now_ms();
            let read = reads.next().await;
            self.fetch_ms.set(self.fetch_ms.get() + (crate::perf::now_ms() - waiting));
            let Some(bytes) = read.transpose()?.flatten() else { return Ok(false) };
            if !wanted() {
                return Ok(false);
            }
            let start = chunks[first].chunk_start_offset;
            let mut run = Vec::new();
            for chunk in &chunks[first..=last] {
                let at = (chunk.chunk_start_offset - start) as usize;
                let record = at.checked_add(chunk.chunk_length as usize).and_then(|end| bytes.get(at..end));
                let record = record.ok_or("the recording is damaged: its chunk indexes overlap")?;
                let messages =
                    chunk_messages(summary, chunk, record).map_err(|e| format!("the recording is damaged: {e}"))?;
                let in_window = |m: &mcap::Message| {
                    topic_names.contains(&m.channel.topic.as_str()) && (from_ns..to_ns).contains(&m.log_time)
                };
                run.extend(messages.into_iter().filter(in_window).map(|m| Message {
                    channel: m.channel,
                    log_time: topics::session_ns(m.log_time, self.origin_ns),
                    data: m.data.into_owned(),
                }));
            }
            run.sort_by_key(|m| m.log_time);
            each(run);
        }
        Ok(true)
    }

    /// Bytes `from..to`, counting the time waited for them.
    async fn read(&self, from: u64, to: u64) -> Result<Vec<u8>, String> {
        let started = crate::perf::now_ms();
        let bytes = self.read_untimed(from, to).await;
        self.fetch_ms.set(self.fetch_ms.get() + (crate::perf::now_ms() - started));
        bytes
    }

    async fn read_untimed(&self, from: u64, to: u64) -> Result<Vec<u8>, String> {
        if to < from || to > self.size {
            return Err(format!("the recording is damaged: it points at bytes {from}..{to} of {}", self.size));
        }
        let bytes = read_range(&self.source, self.size, from, to).await?;
        self.fetched.set(self.fetched.get() + bytes.len() as u64);
        if bytes.len() as u64 != to - from {
            return Err(format!("asked for bytes {from}..{to}, got {}", bytes.len()));
        }
        Ok(bytes)
    }
}

/// The file's size, and whether it is the live view of a session being
/// recorded (the server's `X-Tandem-Live` header).
async fn size_of(source: &Source) -> Result<(u64, bool), String> {
    match source {
        Source::Local(file) => Ok((file.size() as u64, false)),
        Source::Server { id } => {
            // A one-byte range answers with the total in Content-Range.
            let response = fetch(&file_url(id, None), Some("bytes=0-0")).await?;
            let header = |name: &str| response.headers().get(name).ok().flatten().unwrap_or_default();
            let range = header("content-range");
            let size = range
                .rsplit('/')
                .next()
                .and_then(|total| total.parse().ok())
                .ok_or_else(|| format!("the server did not say the file's size (Content-Range: {range:?})"))?;
            Ok((size, header("x-tandem-live") == "1"))
        }
    }
}

/// The session's file; with `size`, pinned to the file (or the live view
/// of a session being recorded) of that size, so that every read after
/// the first is of the same file.
fn file_url(id: &str, size: Option<u64>) -> String {
    let url = format!("/api/sessions/{}/file", js_sys::encode_uri_component(id));
    match size {
        Some(size) => format!("{url}?size={size}"),
        None => url,
    }
}

/// Bytes `[from, to)` of `source`, whose size is `size`.
async fn read_range(source: &Source, size: u64, from: u64, to: u64) -> Result<Vec<u8>, String> {
    if to <= from {
        return Ok(Vec::new());
    }
    let buffer = match source {
        Source::Local(file) => {
            let blob = file.slice_with_f64_and_f64(from as f64, to as f64).map_err(js_error)?;
            JsFuture::from(blob.array_buffer()).await.map_err(js_error)?
        }
        Source::Server { id } => {
            let range = format!("bytes={from}-{}", to - 1);
            let response = fetch(&file_url(id, Some(size)), Some(&range)).await?;
            if response.status() != 206 {
                return Err(format!("the server answered {} to a range request", response.status()));
            }
            JsFuture::from(response.array_buffer().map_err(js_error)?).await.map_err(js_error)?
        }
    };
    Ok(js_sys::Uint8Array::new(&buffer).to_vec())
}

async fn fetch(url: &str, range: Option<&str>) -> Result<web_sys::Response, String> {
    let init = web_sys::RequestInit::new();
    let headers = web_sys::Headers::new().map_err(js_error)?;
    if let Some(range) = range {
        headers.set("Range", range).map_err(js_error)?;
    }
    init.set_headers(&headers);
    let request = web_sys::Request::new_with_str_and_init(url, &init).map_err(js_error)?;
    let response = JsFuture::from(leptos::prelude::window().fetch_with_request(&request)).await.map_err(js_error)?;
    let response: web_sys::Response = response.dyn_into().map_err(js_error)?;
    if !response.ok() {
        return Err(format!("{url}: HTTP {}", response.status()));
    }
    Ok(response)
}

/// A whole (small) response body as text, e.g. `/api/sessions`.
pub async fn fetch_text(url: &str) -> Result<String, String> {
    let response = fetch(url, None).await?;
    let text = JsFuture::from(response.text().map_err(js_error)?).await.map_err(js_error)?;
    text.as_string().ok_or_else(|| format!("{url}: the body is not text"))
}

fn js_error(e: wasm_bindgen::JsValue) -> String {
    e.as_string().unwrap_or_else(|| format!("{e:?}"))
}
