//! Reading session files back: the list of a folder's sessions, a
//! session's summary without reading it whole, and the repair of a file
//! cut short.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use anyhow::{Context, Result, anyhow, bail};
use serde::Serialize;
use tandem_shared::protocol::study::{Study, StudyMessage};
use tandem_shared::session::file::{
    FOOTER_TAIL, MessageReader, ReadEvent, metadata_range, parse_metadata, summary_from, summary_start,
};
use tandem_shared::session::index::{INDEX_METADATA, SessionIndex, SessionPart};
use tandem_shared::session::replay::RecordedFlow;
use tandem_shared::session::topics;

use super::{index_metadata, same_file, write_into_place, write_options};

/// The session files in `dir`, newest first.
pub fn session_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(Result::ok)
        // Regular files only: a symlink in the folder is not followed.
        .filter(|entry| entry.file_type().is_ok_and(|t| t.is_file()))
        .map(|entry| entry.path())
        .filter(|path| path.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files.reverse();
    Ok(files)
}

/// What a session file holds.
#[derive(Debug, Clone, Serialize)]
pub struct SessionInfo {
    /// The file's name without `.mcap`: how clients address it (REST
    /// never tells them the server's folders).
    pub id: String,
    pub size_bytes: u64,
    /// Unix ms at the start, from the file's `session` metadata.
    pub started_unix_ms: Option<u64>,
    pub duration_s: f64,
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
    /// False for a file still being written, or cut short (see `repair`).
    pub complete: bool,
    /// Decisions in the file's `tandem.index` (none in a file cut short).
    pub indexed_decisions: Option<usize>,
    /// Which part of its session the file is, if the session rolled over
    /// into several (from its `tandem.index`): how the list groups them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub part: Option<SessionPart>,
    /// The study the session belongs to: a correction's (its sidecar,
    /// [`super::StudySidecar`]), else as recorded (its `tandem.index`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub study: Option<Study>,
}

/// Reads a session's summary and metadata from the end of the file (an
/// hour-long session is not read whole); a file without a summary (still
/// recording, or killed), or whose summary points outside the file, is
/// streamed message by message up to where it ends.
pub fn inspect(path: &Path) -> Result<SessionInfo> {
    inspect_with_index(path).map(|(info, _)| info)
}

/// [`inspect`], and the file's index when it has a summary and the index
/// reads.
fn inspect_with_index(path: &Path) -> Result<(SessionInfo, Option<SessionIndex>)> {
    let mut file = File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let size_bytes = file.metadata()?.len();
    let id = super::session_id(path);
    let mut info = SessionInfo {
        id,
        size_bytes,
        started_unix_ms: None,
        duration_s: 0.0,
        counts: BTreeMap::new(),
        complete: false,
        indexed_decisions: None,
        part: None,
        study: None,
    };
    let summary = read_summary(&mut file, size_bytes).ok().flatten();
    let mut read_index = None;
    let (mut first, mut last) = (u64::MAX, 0u64);
    match summary.as_ref().and_then(|s| s.stats.as_ref().map(|stats| (s, stats))) {
        Some((summary, stats)) => {
            info.complete = true;
            for (id, count) in &stats.channel_message_counts {
                if let Some(channel) = summary.channels.get(id) {
                    info.counts.insert(channel.topic.clone(), *count);
                }
            }
            (first, last) = (stats.message_start_time, stats.message_end_time);
            info.started_unix_ms = read_metadata(&mut file, summary, "session")
                .and_then(|m| m.metadata.get("started_unix_ms")?.parse().ok());
            let index = read_metadata(&mut file, summary, INDEX_METADATA)
                .and_then(|m| serde_json::from_str::<SessionIndex>(m.metadata.get("index")?).ok());
            info.indexed_decisions = index.as_ref().map(|index| index.decisions.len());
            info.part = index.as_ref().and_then(|index| index.part.clone());
            info.study = index.as_ref().and_then(|index| index.study.clone());
            read_index = index;
        }
        None => {
            for message in FileMessages::open(path)? {
                if message.channel.topic == topics::CONFIG {
                    // A later part cut short still says where it lies.
                    info.part = SessionPart::of_config(&message.data).ok().flatten();
                }
                if message.channel.topic == topics::STUDY
                    && let Ok(set) = serde_json::from_slice::<StudyMessage>(&message.data)
                {
                    info.study = Some(set.study).filter(|s| !s.is_empty());
                }
                *info.counts.entry(message.channel.topic.clone()).or_insert(0) += 1;
                first = first.min(message.log_time);
                last = last.max(message.log_time);
            }
        }
    }
    info.duration_s = if last >= first { (last - first) as f64 / 1e9 } else { 0.0 };
    Ok((info, read_index))
}

/// What a complete session file says about its trials: its index (every
/// trial mark, every action) and the system it began with (its first
/// `/tandem/config`). `None` for a file without a summary (still being
/// recorded, or cut short: `tandem sessions repair` makes it whole).
pub struct IndexedSession {
    pub info: SessionInfo,
    pub index: SessionIndex,
    pub system: tandem_shared::robot::controller::System,
}

/// Reads [`IndexedSession`] from `path`.
pub fn read_indexed(path: &Path) -> Result<Option<IndexedSession>> {
    let (info, index) = inspect_with_index(path)?;
    if !info.complete {
        return Ok(None);
    }
    let index = index.ok_or_else(|| anyhow!("{} has no readable tandem.index", path.display()))?;
    let config = FileMessages::open(path)?
        .find(|m| m.channel.topic == topics::CONFIG)
        .ok_or_else(|| anyhow!("{} has no {}", path.display(), topics::CONFIG))?;
    let config: topics::SessionConfig = serde_json::from_slice(&config.data)
        .with_context(|| format!("{}: its {} does not parse", path.display(), topics::CONFIG))?;
    Ok(Some(IndexedSession { info, index, system: config.system }))
}

/// The files of `path`'s session from its first part through `path` (a
/// session in one file: `path` alone), each part's `previous` found beside
/// it; a part whose earlier parts are missing is an error that names the
/// missing one.
pub fn parts_through(path: &Path) -> Result<Vec<PathBuf>> {
    let mut chain = vec![path.to_owned()];
    let mut at = inspect(path)?.part;
    while let Some(SessionPart { previous: Some(previous), number, session, .. }) = at {
        let file = path.with_file_name(format!("{previous}.mcap"));
        let found = inspect(&file).with_context(|| {
            format!(
                "{} is part {number} of session {session}: its flow goes on from part {}, {}, which is not readable",
                path.display(),
                number - 1,
                file.display()
            )
        })?;
        at = found.part.filter(|p| p.number + 1 == number && p.session == session);
        if at.is_none() {
            bail!(
                "{} is not part {} of session {session}, which {} goes on from",
                file.display(),
                number - 1,
                path.display()
            );
        }
        chain.push(file);
    }
    chain.reverse();
    Ok(chain)
}

/// [`inspect`] with the results of files without a summary remembered, so a
/// file cut short is scanned once, not at every listing: the key is the
/// path, size and modification time, so a file that changes is read again.
/// One file is inspected by one caller at a time: twenty listings at once
/// wait for the first one's scan, and take its result.
#[derive(Default)]
pub struct InspectCache {
    scanned: Mutex<HashMap<PathBuf, (FileStamp, SessionInfo)>>,
    /// A lock per file being inspected now.
    inspecting: Mutex<HashMap<PathBuf, Arc<Mutex<()>>>>,
    /// How many files cut short have been scanned (for the tests).
    scans: AtomicU64,
}

/// A file's size and modification time: what says it has not changed.
type FileStamp = (u64, Option<SystemTime>);

/// Files remembered at most; the cache is emptied beyond that.
const CACHE_MAX: usize = 4096;

impl InspectCache {
    /// The summary of the session at `path` (blocking: call it from the
    /// blocking pool).
    pub fn inspect(&self, path: &Path) -> Result<SessionInfo> {
        if let Some(info) = self.remembered(path, stamp(path)?) {
            return Ok(info);
        }
        let lock = self
            .inspecting
            .lock()
            .map_err(|_| anyhow!("the session cache is poisoned"))?
            .entry(path.to_owned())
            .or_default()
            .clone();
        let inspected = {
            let _one_at_a_time = lock.lock().map_err(|_| anyhow!("the session cache is poisoned"))?;
            self.inspect_alone(path)
        };
        if let Ok(mut inspecting) = self.inspecting.lock()
            && Arc::strong_count(&lock) <= 2
        {
            inspecting.remove(path);
        }
        inspected
    }

    /// [`InspectCache::inspect`] once this caller is the only one at `path`:
    /// a caller that waited finds the result remembered.
    fn inspect_alone(&self, path: &Path) -> Result<SessionInfo> {
        let key = stamp(path)?;
        if let Some(info) = self.remembered(path, key) {
            return Ok(info);
        }
        let info = inspect(path)?;
        if !info.complete {
            self.scans.fetch_add(1, Ordering::Relaxed);
            if let Ok(mut cache) = self.scanned.lock() {
                if cache.len() >= CACHE_MAX {
                    cache.clear();
                }
                cache.insert(path.to_owned(), (key, info.clone()));
            }
        }
        Ok(info)
    }

    /// The summary remembered for `path`, if the file has not changed since
    /// (it still has the stamp `now`).
    fn remembered(&self, path: &Path, now: FileStamp) -> Option<SessionInfo> {
        let remembered = self.scanned.lock().ok().and_then(|c| c.get(path).cloned());
        remembered.filter(|(stamp, _)| *stamp == now).map(|(_, info)| info)
    }

    /// How many files cut short have been scanned.
    #[cfg(test)]
    fn scans(&self) -> u64 {
        self.scans.load(Ordering::Relaxed)
    }
}

/// What says a file has not changed: its size and modification time.
fn stamp(path: &Path) -> Result<FileStamp> {
    let meta = std::fs::metadata(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok((meta.len(), meta.modified().ok()))
}

/// The summary section, read from the file's tail (the footer says where
/// it starts) and checked record by record before mcap parses it; a
/// summary that points outside the file is an error, a file without one
/// is `None`.
pub(super) fn read_summary(file: &mut File, size: u64) -> Result<Option<mcap::Summary>> {
    use std::os::unix::fs::FileExt;
    let footer_len = FOOTER_TAIL.min(size);
    let mut footer = vec![0u8; footer_len as usize];
    file.read_exact_at(&mut footer, size - footer_len)?;
    let Some(start) = summary_start(&footer, size)? else { return Ok(None) };
    let mut tail = vec![0u8; (size - start) as usize];
    file.read_exact_at(&mut tail, start)?;
    Ok(summary_from(&tail, start, size)?)
}

/// One metadata record, by name, read where the summary says it is (the
/// summary has been checked: the record lies inside the file).
pub(super) fn read_metadata(file: &mut File, summary: &mcap::Summary, name: &str) -> Option<mcap::records::Metadata> {
    use std::os::unix::fs::FileExt;
    let index = summary.metadata_indexes.iter().find(|m| m.name == name)?;
    let (start, end) = metadata_range(index, file.metadata().ok()?.len()).ok()?;
    let mut record = vec![0u8; usize::try_from(end - start).ok()?];
    file.read_exact_at(&mut record, start).ok()?;
    parse_metadata(name, start, &record).ok()
}

/// Every message of a session file in the order written, up to its first
/// damaged record, streamed: memory is one record, however large the file.
pub struct FileMessages {
    file: BufReader<File>,
    reader: MessageReader,
    /// Why reading stopped early, once it has.
    pub damage: Option<String>,
}

impl FileMessages {
    /// The messages of `file` from where it stands (a file just opened: its start).
    pub fn new(file: File) -> Self {
        let reader = MessageReader::with_decompress(native_decompress);
        FileMessages { file: BufReader::with_capacity(1 << 16, file), reader, damage: None }
    }

    pub fn open(path: &Path) -> Result<Self> {
        Ok(Self::new(File::open(path).with_context(|| format!("cannot read {}", path.display()))?))
    }
}

/// zstd through the C library, whose single-shot decoder writes into at
/// most `size` bytes (more is an error); anything else through the shared
/// decoders. Measured on a session's chunks: 1.3 GB/s against ruzstd's
/// 0.2 GB/s, which made `tandem replay` of an hour 3 s slower. One
/// decoder's context per thread, kept: making one per chunk was 5 % of a
/// study report's time.
fn native_decompress(compression: &str, data: &[u8], size: usize) -> Result<Vec<u8>, String> {
    thread_local! {
        static ZSTD: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> = const { std::cell::RefCell::new(None) };
    }
    match compression {
        "zstd" => ZSTD.with_borrow_mut(|kept| {
            let decompressor = match kept {
                Some(d) => d,
                None => kept.insert(zstd::bulk::Decompressor::new().map_err(|e| e.to_string())?),
            };
            decompressor.decompress(data, size).map_err(|e| e.to_string())
        }),
        other => tandem_shared::session::file::decompress(other, data, size),
    }
}

impl Iterator for FileMessages {
    type Item = mcap::Message<'static>;

    fn next(&mut self) -> Option<Self::Item> {
        use std::io::Read;
        loop {
            match self.reader.next_event()? {
                Ok(ReadEvent::Need(n)) => match self.file.read(self.reader.insert(n)) {
                    Ok(read) => self.reader.notify_read(read),
                    Err(e) => {
                        self.damage = Some(format!("cannot read: {e}"));
                        return None;
                    }
                },
                Ok(ReadEvent::Message(message)) => return Some(message),
                Err(e) => {
                    self.damage = Some(e.to_string());
                    return None;
                }
            }
        }
    }
}

/// Rewrites a session cut short (killed, power lost) as a complete file:
/// every message up to the damage, with a summary and indexes. Returns how
/// many messages it kept.
///
/// `out` must not exist, and is never the damaged file however it is spelt
/// (a symlink, `./`, another case of a path through a link): the repair is
/// written beside it and linked into place when complete.
pub fn repair(damaged: &Path, out: &Path) -> Result<u64> {
    if same_file(damaged, out) {
        bail!("{} is the damaged file itself; a repair never writes over its input", out.display());
    }
    let messages = FileMessages::open(damaged)?;
    write_into_place(out, |file| {
        let mut writer = write_options().create(BufWriter::new(file))?;
        let mut kept = 0;
        let mut flow = RecordedFlow::default();
        for message in messages {
            // A message that does not parse is still kept; the index skips it.
            let _ = flow.add(&message.channel, message.log_time, &message.data);
            writer.write(&message)?;
            kept += 1;
        }
        writer.write_metadata(&index_metadata(&flow.index())?)?;
        writer.finish()?;
        Ok(kept)
    })
}

#[cfg(test)]
mod cache_tests {
    use super::*;

    #[test]
    fn a_file_cut_short_is_scanned_once_however_many_ask_at_once() {
        let dir = tempfile::tempdir().unwrap();
        let session = dir.path().join("session.mcap");
        super::super::write_example_session(&session, 150);
        // Cut short: the summary and the footer gone, as a kill leaves it.
        let bytes = std::fs::read(&session).unwrap();
        let tail = &bytes[bytes.len() - FOOTER_TAIL as usize..];
        // The data section ends with a data-end record (opcode 0x0f, 13 bytes).
        let data_end = summary_start(tail, bytes.len() as u64).unwrap().unwrap() as usize - 13;
        assert_eq!(bytes[data_end], 0x0f);
        std::fs::write(&session, &bytes[..data_end]).unwrap();
        let cache = InspectCache::default();
        let infos: Vec<SessionInfo> = std::thread::scope(|scope| {
            let askers: Vec<_> = (0..8).map(|_| scope.spawn(|| cache.inspect(&session).unwrap())).collect();
            askers.into_iter().map(|a| a.join().unwrap()).collect()
        });
        let total = |info: &SessionInfo| info.counts.values().sum::<u64>();
        assert!(!infos[0].complete && total(&infos[0]) > 0, "{:?}", infos[0].counts);
        assert!(infos.iter().all(|i| i.counts == infos[0].counts), "one answer for all");
        assert_eq!(cache.scans(), 1, "eight at once, one scan");
        // A file that changes is scanned again.
        std::fs::write(&session, &bytes[..data_end / 2]).unwrap();
        let shorter = cache.inspect(&session).unwrap();
        assert!(total(&shorter) < total(&infos[0]));
        assert_eq!(cache.scans(), 2);
        assert!(cache.inspecting.lock().unwrap().is_empty(), "no lock left behind");
    }
}
