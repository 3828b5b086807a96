//! Reading session files back: the list of a folder's sessions, a
//! session's summary without reading it whole, and the repair of a file
//! cut short.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use tandem_shared::session::replay::{INDEX_METADATA, RecordedFlow, SessionIndex};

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
}

/// Reads a session's summary and metadata from the end of the file (an
/// hour-long session is not read whole); a file without a summary (still
/// recording, or killed) is scanned message by message up to where it ends.
pub fn inspect(path: &Path) -> Result<SessionInfo> {
    let mut file = File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let size_bytes = file.metadata()?.len();
    let id = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let summary = read_summary(&mut file, size_bytes).ok().flatten();
    let mut counts = BTreeMap::new();
    let (mut first, mut last) = (u64::MAX, 0u64);
    let complete = summary.as_ref().is_some_and(|s| s.stats.is_some());
    let (mut started_unix_ms, mut indexed_decisions) = (None, None);
    match summary.as_ref().and_then(|s| s.stats.as_ref().map(|stats| (s, stats))) {
        Some((summary, stats)) => {
            for (id, count) in &stats.channel_message_counts {
                if let Some(channel) = summary.channels.get(id) {
                    counts.insert(channel.topic.clone(), *count);
                }
            }
            (first, last) = (stats.message_start_time, stats.message_end_time);
            started_unix_ms = read_metadata(&mut file, summary, "session")
                .and_then(|m| m.metadata.get("started_unix_ms")?.parse().ok());
            indexed_decisions = read_metadata(&mut file, summary, INDEX_METADATA)
                .and_then(|m| serde_json::from_str::<SessionIndex>(m.metadata.get("index")?).ok())
                .map(|index| index.decisions.len());
        }
        None => {
            let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
            for message in readable_messages(&bytes) {
                *counts.entry(message.channel.topic.clone()).or_insert(0) += 1;
                first = first.min(message.log_time);
                last = last.max(message.log_time);
            }
        }
    }
    Ok(SessionInfo {
        indexed_decisions,
        id,
        size_bytes,
        started_unix_ms,
        duration_s: if last >= first { (last - first) as f64 / 1e9 } else { 0.0 },
        counts,
        complete,
    })
}

/// The summary section, through mcap's sans-I/O reader: a seek to the
/// footer, a seek to the summary, and reads of just those bytes.
pub(super) fn read_summary(file: &mut File, size: u64) -> Result<Option<mcap::Summary>> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    use std::io::{Read, Seek};
    let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => reader.notify_seeked(file.seek(to)?),
        }
    }
    Ok(reader.finish())
}

/// One metadata record, by name, read where the summary says it is.
pub(super) fn read_metadata(file: &mut File, summary: &mcap::Summary, name: &str) -> Option<mcap::records::Metadata> {
    use std::io::{Read, Seek, SeekFrom};
    let index = summary.metadata_indexes.iter().find(|m| m.name == name)?;
    let mut record = vec![0u8; usize::try_from(index.length).ok()?];
    file.seek(SeekFrom::Start(index.offset)).ok()?;
    file.read_exact(&mut record).ok()?;
    let (&op, rest) = record.split_first()?;
    match mcap::parse_record(op, rest.get(8..)?).ok()? {
        mcap::records::Record::Metadata(metadata) => Some(metadata),
        _ => None,
    }
}

/// Every message of a file up to the first damaged record.
pub fn readable_messages(bytes: &[u8]) -> impl Iterator<Item = mcap::Message<'static>> + '_ {
    let stream =
        mcap::MessageStream::new_with_options(bytes, enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic));
    stream.into_iter().flatten().map_while(Result::ok)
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
    let bytes = std::fs::read(damaged).with_context(|| format!("cannot read {}", damaged.display()))?;
    write_into_place(out, |file| {
        let mut writer = write_options().create(BufWriter::new(file))?;
        let mut kept = 0;
        let mut flow = RecordedFlow::default();
        for message in readable_messages(&bytes) {
            // A message that does not parse is still kept; the index skips it.
            let _ = flow.add(&message.channel.topic, message.log_time, &message.data);
            writer.write(&message)?;
            kept += 1;
        }
        writer.write_metadata(&index_metadata(&flow.index())?)?;
        writer.finish()?;
        Ok(kept)
    })
}
