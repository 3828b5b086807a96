//! Reading session files that may be damaged or hostile, the same way in
//! the server, the CLI and the browser.
//!
//! Parsing is the `mcap` crate's sans-I/O readers; this module bounds them.
//! A file can claim any length, and the readers allocate what it claims, so
//! before anything is allocated:
//! - every record, chunk and decompressed chunk is at most
//!   [`MAX_RECORD_BYTES`] (a Tandem chunk is about a second, well under a
//!   megabyte; a rosbag2 chunk is 768 KiB by default);
//! - every offset and length in the summary lies inside the file
//!   ([`check_summary`]), and an uncompressed chunk's two sizes agree (the
//!   indexed reader assumes it, and panics when they do not).
//!
//! A failure is a [`FileError`] that says where, never a panic: the browser
//! runs the e-stop button in the same wasm instance.
//!
//! Two readers, both fed bytes by their caller:
//! - [`MessageReader`] reads a file front to back without its summary (a
//!   file still being written, or cut short): it holds at most one chunk,
//!   and stops at the first damaged record.
//! - [`chunks_in_window`] (or [`chunks_of_topics`]) and [`chunk_messages`]
//!   read by the summary: the chunks that overlap a time window (and hold
//!   the topics asked for), each located by its chunk index and unpacked
//!   alone (a seek reads one chunk).
//!
//! Both take each chunk whole and unpack it here ([`decompress`], pure Rust,
//! so the browser reads the zstd chunks the server writes): mcap's own
//! streaming decompression (0.24, when this was written) looped for ever on
//! a compressed chunk whose sizes lie (a chunk that claims more uncompressed
//! bytes than its compressed ones hold), and its codecs are C libraries
//! that do not build for the browser.

use std::collections::HashMap;
use std::sync::Arc;

use mcap::records::{ChunkIndex, Metadata, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::summary_reader::SummaryReaderOptions;
use mcap::{Channel, McapError, Message, Schema, Summary};

/// The largest record, chunk or decompressed chunk any reader accepts.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// What is wrong with a session file.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("not a readable MCAP file: {0}")]
    Mcap(#[from] McapError),
    #[error("the chunk at byte {offset}: {problem}")]
    Chunk { offset: u64, problem: String },
    #[error("the metadata record '{name}' at byte {offset}: {problem}")]
    Metadata { name: String, offset: u64, problem: String },
    #[error("the summary section: {0}")]
    Summary(String),
    #[error("a record (opcode {op:#04x}, {len} bytes) whose fields claim more bytes than it holds")]
    Record { op: u8, len: usize },
}

/// The footer record and the end magic: the last bytes of a complete file.
pub const FOOTER_TAIL: u64 = 1 + 8 + 20 + 8;

/// Where the summary section starts, from the file's last [`FOOTER_TAIL`]
/// bytes; `None` for a file without one (cut short, still being written,
/// or written without a summary). A section longer than
/// [`MAX_RECORD_BYTES`] is an error, before anyone reads it.
pub fn summary_start(tail: &[u8], file_size: u64) -> Result<Option<u64>, FileError> {
    let footer = || {
        let footer = tail.strip_suffix(mcap::MAGIC)?;
        let (&op, rest) = footer.split_first()?;
        let start = u64::from_le_bytes(rest.get(8..16)?.try_into().ok()?);
        let inside = start >= mcap::MAGIC.len() as u64 && start <= file_size.saturating_sub(FOOTER_TAIL);
        (op == 0x02 && inside).then_some(start)
    };
    match footer() {
        Some(start) if file_size - start > MAX_RECORD_BYTES as u64 => {
            Err(FileError::Summary(format!("{} bytes, over the limit", file_size - start)))
        }
        start => Ok(start),
    }
}

/// The summary of a file whose bytes from `start` (the summary section,
/// the footer and the end magic) are `tail`: every record of it checked
/// first ([`check_record`]), then parsed by mcap's summary reader, then
/// its offsets checked against the file ([`check_summary`]).
pub fn summary_from(tail: &[u8], start: u64, file_size: u64) -> Result<Option<Summary>, FileError> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader};
    let section = tail.len().checked_sub(FOOTER_TAIL as usize).map(|end| &tail[..end]);
    let mut rest = section.ok_or(FileError::Summary("shorter than its footer".into()))?;
    while !rest.is_empty() {
        let (op, body, after) = split_record(rest).ok_or(FileError::Summary("a record runs past its end".into()))?;
        check_record(op, body)?;
        rest = after;
    }
    let mut reader = SummaryReader::new_with_options(summary_reader_options(file_size));
    let mut pos = 0u64;
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::SeekRequest(to) => {
                pos = match to {
                    std::io::SeekFrom::Start(p) => p,
                    std::io::SeekFrom::End(back) => file_size.saturating_add_signed(back),
                    std::io::SeekFrom::Current(d) => pos.saturating_add_signed(d),
                };
                reader.notify_seeked(pos);
            }
            SummaryReadEvent::ReadRequest(n) => {
                let from = pos.checked_sub(start).and_then(|f| usize::try_from(f).ok());
                let from = from.filter(|f| *f <= tail.len()).ok_or(FileError::Summary("reads outside it".into()))?;
                let n = n.min(tail.len() - from);
                reader.insert(n).copy_from_slice(&tail[from..from + n]);
                reader.notify_read(n);
                pos += n as u64;
            }
        }
    }
    let summary = reader.finish();
    if let Some(summary) = &summary {
        check_summary(summary, file_size)?;
    }
    Ok(summary)
}

/// A record's opcode, body and what follows it, if its length fits.
pub fn split_record(bytes: &[u8]) -> Option<(u8, &[u8], &[u8])> {
    let (&op, rest) = bytes.split_first()?;
    let len = usize::try_from(u64::from_le_bytes(rest.get(..8)?.try_into().ok()?)).ok()?;
    let body = rest.get(8..8usize.checked_add(len)?)?;
    Some((op, body, &rest[8 + len..]))
}

/// Checks that every length inside a record (strings, byte arrays, maps
/// and the strings in them) fits in the record, before mcap parses it:
/// its parser allocates what a length claims (up to 4 GiB for a string)
/// before it finds the bytes missing. The layouts are the MCAP spec's.
pub fn check_record(op: u8, body: &[u8]) -> Result<(), FileError> {
    let mut f = Fields(body);
    let fits = match op {
        0x01 => f.string() && f.string(),                                           // header
        0x03 => f.skip(2) && f.string() && f.string() && f.bytes32(),               // schema
        0x04 => f.skip(4) && f.string() && f.string() && f.string_map(),            // channel
        0x06 => f.skip(28) && f.string() && f.skip(8),                              // chunk (records after)
        0x07 => f.skip(2) && f.bytes32(),                                           // message index
        0x08 => f.skip(32) && f.bytes32() && f.skip(8) && f.string() && f.skip(16), // chunk index
        0x09 => f.skip(16) && f.string() && f.string() && f.bytes64(),              // attachment
        0x0A => f.skip(40) && f.string() && f.string(),                             // attachment index
        0x0B => f.skip(42) && f.bytes32(),                                          // statistics
        0x0C => f.string() && f.string_map(),                                       // metadata
        0x0D => f.skip(16) && f.string(),                                           // metadata index
        _ => true, // fixed layouts, or unknown (skipped)
    };
    if fits { Ok(()) } else { Err(FileError::Record { op, len: body.len() }) }
}

/// A cursor over a record's fields; each step is false when it would run
/// past the record.
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn skip(&mut self, n: usize) -> bool {
        match self.0.get(n..) {
            Some(rest) => {
                self.0 = rest;
                true
            }
            None => false,
        }
    }

    fn len32(&mut self) -> Option<usize> {
        let len = u32::from_le_bytes(self.0.get(..4)?.try_into().ok()?) as usize;
        self.skip(4).then_some(len)
    }

    /// A string or byte array with a u32 length.
    fn bytes32(&mut self) -> bool {
        self.len32().is_some_and(|len| self.skip(len))
    }

    fn string(&mut self) -> bool {
        self.bytes32()
    }

    /// A byte array with a u64 length.
    fn bytes64(&mut self) -> bool {
        let len = self.0.get(..8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")));
        len.and_then(|len| usize::try_from(len).ok()).is_some_and(|len| self.skip(8) && self.skip(len))
    }

    /// A map of strings to strings: a u32 byte length, then the pairs.
    fn string_map(&mut self) -> bool {
        let Some(len) = self.len32() else { return false };
        let Some(map) = self.0.get(..len) else { return false };
        let mut pairs = Fields(map);
        while !pairs.0.is_empty() {
            if !(pairs.string() && pairs.string()) {
                return false;
            }
        }
        self.skip(len)
    }
}

/// The summary reader's options for a file of `file_size` bytes.
pub fn summary_reader_options(file_size: u64) -> SummaryReaderOptions {
    SummaryReaderOptions::default().with_file_size(file_size).with_record_length_limit(MAX_RECORD_BYTES)
}

/// Checks that every chunk and metadata record the summary points at lies
/// inside a file of `file_size` bytes, within [`MAX_RECORD_BYTES`], and
/// that an uncompressed chunk's compressed and uncompressed sizes agree.
pub fn check_summary(summary: &Summary, file_size: u64) -> Result<(), FileError> {
    for chunk in &summary.chunk_indexes {
        let problem = |problem: String| FileError::Chunk { offset: chunk.chunk_start_offset, problem };
        let end = chunk.chunk_start_offset.checked_add(chunk.chunk_length);
        if end.is_none_or(|end| end > file_size) {
            return Err(problem(format!(
                "{} bytes long, past the end of the file ({file_size} bytes)",
                chunk.chunk_length
            )));
        }
        if chunk.compressed_size > chunk.chunk_length {
            return Err(problem(format!(
                "{} compressed bytes in a {}-byte record",
                chunk.compressed_size, chunk.chunk_length
            )));
        }
        if chunk.uncompressed_size > MAX_RECORD_BYTES as u64 {
            return Err(problem(format!("{} bytes uncompressed, over the limit", chunk.uncompressed_size)));
        }
        if chunk.compression.is_empty() && chunk.compressed_size != chunk.uncompressed_size {
            return Err(problem(format!(
                "uncompressed, yet {} bytes stored for {} bytes of records",
                chunk.compressed_size, chunk.uncompressed_size
            )));
        }
        if chunk.compressed_data_offset().is_err() {
            return Err(problem("its header is longer than the chunk".into()));
        }
    }
    for index in &summary.metadata_indexes {
        metadata_range(index, file_size)?;
    }
    Ok(())
}

/// The byte range `[start, end)` of a metadata record, checked against a
/// file of `file_size` bytes and [`MAX_RECORD_BYTES`].
pub fn metadata_range(index: &mcap::records::MetadataIndex, file_size: u64) -> Result<(u64, u64), FileError> {
    let problem = |problem: String| FileError::Metadata { name: index.name.clone(), offset: index.offset, problem };
    let end = index.offset.checked_add(index.length);
    match end {
        Some(end) if end <= file_size && index.length <= MAX_RECORD_BYTES as u64 => Ok((index.offset, end)),
        _ => {
            Err(problem(format!("{} bytes long, outside the file ({file_size} bytes) or over the limit", index.length)))
        }
    }
}

/// A metadata record's bytes (opcode, length, body), as [`metadata_range`]
/// located them, parsed.
pub fn parse_metadata(name: &str, offset: u64, record: &[u8]) -> Result<Metadata, FileError> {
    let problem = |problem: &str| FileError::Metadata { name: name.into(), offset, problem: problem.into() };
    let (&op, rest) = record.split_first().ok_or_else(|| problem("empty"))?;
    let body = rest.get(8..).ok_or_else(|| problem("truncated"))?;
    check_record(op, body)?;
    match mcap::parse_record(op, body)? {
        Record::Metadata(metadata) => Ok(metadata),
        _ => Err(problem("not a metadata record")),
    }
}

/// What [`MessageReader::next_event`] gives.
#[derive(Debug)]
pub enum ReadEvent {
    /// Feed about this many more bytes ([`MessageReader::insert`] then
    /// [`MessageReader::notify_read`]; a read of 0 bytes is the end).
    Need(usize),
    Message(Message<'static>),
}

/// Every message of a file in the order written, up to the first damaged
/// record, with bounded memory: a sans-I/O linear reader (the caller moves
/// the bytes) that wires channels and schemas to their messages.
pub struct MessageReader {
    reader: LinearReader,
    wiring: Wiring,
    /// Where the next record starts in the file (the reader gives the
    /// records after the start magic one after another, chunks whole).
    position: u64,
}

/// A chunk's records compressed with `compression` (`zstd` or `lz4`, the
/// codecs the MCAP spec names), unpacked into at most `size` bytes plus
/// one: a chunk that holds more is caught by its caller's size check, never
/// an allocation sized by the file. A zstd frame's window is bounded by
/// [`MAX_RECORD_BYTES`] too (a chunk never needs more). Pure Rust (ruzstd,
/// lz4_flex): the same code in the server and the browser.
pub fn decompress(compression: &str, data: &[u8], size: usize) -> Result<Vec<u8>, String> {
    decompress_with(compression, data, size)
}

/// How a reader unpacks a chunk's records: [`decompress`] in every build;
/// a native build may pass a faster one with the same bound (the server's
/// C zstd unpacks about six times as fast as ruzstd: an hour's `tandem
/// replay` is mostly unpacking).
pub type Decompress = fn(compression: &str, data: &[u8], size: usize) -> Result<Vec<u8>, String>;

fn decompress_with(compression: &str, data: &[u8], size: usize) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let limit = size as u64 + 1;
    let mut out = Vec::with_capacity(size.min(MAX_RECORD_BYTES));
    let read = match compression {
        "zstd" => {
            let window = MAX_RECORD_BYTES as u64;
            let decoder = ruzstd::decoding::StreamingDecoder::new_with_max_window_size(data, window)
                .map_err(|e| e.to_string())?;
            decoder.take(limit).read_to_end(&mut out)
        }
        "lz4" => lz4_flex::frame::FrameDecoder::new(data).take(limit).read_to_end(&mut out),
        other => return Err(format!("unknown compression '{other}'")),
    };
    read.map_err(|e| e.to_string())?;
    Ok(out)
}

/// The schemas and channels read so far, the messages of the current
/// chunk not yet given, and whether the data ended.
#[derive(Default)]
struct Wiring {
    schemas: HashMap<u16, Arc<Schema<'static>>>,
    channels: HashMap<u16, Arc<Channel<'static>>>,
    unpacked: std::collections::VecDeque<Message<'static>>,
    decompress: Option<Decompress>,
    ended: bool,
}

impl Default for MessageReader {
    fn default() -> Self {
        Self::new()
    }
}

impl MessageReader {
    /// A reader that unpacks chunks with [`decompress`].
    pub fn new() -> Self {
        Self::with_decompress(decompress)
    }

    /// A reader that unpacks chunks with `decompress`.
    pub fn with_decompress(decompress: Decompress) -> Self {
        let options = LinearReaderOptions::default()
            // A file still being written, or cut short, has no end magic.
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(MAX_RECORD_BYTES);
        MessageReader {
            reader: LinearReader::new_with_options(options),
            wiring: Wiring { decompress: Some(decompress), ..Wiring::default() },
            position: mcap::MAGIC.len() as u64,
        }
    }

    /// Room for `n` more bytes of the file.
    pub fn insert(&mut self, n: usize) -> &mut [u8] {
        self.reader.insert(n)
    }

    /// `n` bytes were written into [`MessageReader::insert`]'s buffer.
    pub fn notify_read(&mut self, n: usize) {
        self.reader.notify_read(n)
    }

    /// The next step; `None` at the end of the messages. An error ends the
    /// reading: what came before it stands.
    pub fn next_event(&mut self) -> Option<Result<ReadEvent, FileError>> {
        let MessageReader { reader, wiring, position } = self;
        if let Some(message) = wiring.unpacked.pop_front() {
            return Some(Ok(ReadEvent::Message(message)));
        }
        while !wiring.ended {
            let at = *position;
            let record = match reader.next_event()? {
                Ok(LinearReadEvent::ReadRequest(n)) => return Some(Ok(ReadEvent::Need(n))),
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    *position += 1 + 8 + data.len() as u64;
                    check_record(opcode, data).map(|()| mcap::parse_record(opcode, data))
                }
                Err(e) => Err(e.into()),
            };
            let taken = match record {
                Ok(Ok(Record::Chunk { header, data })) => wiring.unpack(&header, &data, at).map(|()| None),
                Ok(record) => wiring.take(record).map_err(FileError::from),
                Err(e) => Err(e),
            };
            match taken {
                Ok(Some(message)) => return Some(Ok(ReadEvent::Message(message))),
                Ok(None) => {
                    if let Some(message) = wiring.unpacked.pop_front() {
                        return Some(Ok(ReadEvent::Message(message)));
                    }
                }
                Err(e) => {
                    wiring.ended = true;
                    return Some(Err(e));
                }
            }
        }
        None
    }
}

impl Wiring {
    /// A chunk's records, its sizes and CRC checked: its messages wait in
    /// `unpacked`.
    fn unpack(&mut self, header: &mcap::records::ChunkHeader, data: &[u8], offset: u64) -> Result<(), FileError> {
        let problem = |problem: String| FileError::Chunk { offset, problem };
        let size = usize::try_from(header.uncompressed_size)
            .ok()
            .filter(|size| *size <= MAX_RECORD_BYTES)
            .ok_or_else(|| problem(format!("{} bytes uncompressed, over the limit", header.uncompressed_size)))?;
        let unpacked;
        let records: &[u8] = match header.compression.as_str() {
            "" => data,
            compression => {
                let decompress = self.decompress.unwrap_or(decompress);
                unpacked = decompress(compression, data, size).map_err(|e| problem(format!("{compression}: {e}")))?;
                &unpacked
            }
        };
        if records.len() != size {
            return Err(problem(format!("{} bytes of records where the header says {size}", records.len())));
        }
        if header.uncompressed_crc != 0 && crc32fast::hash(records) != header.uncompressed_crc {
            return Err(problem("its records do not match their CRC".into()));
        }
        let mut rest = records;
        while !rest.is_empty() {
            let (opcode, body, after) =
                split_record(rest).ok_or_else(|| problem("a record runs past the end of the chunk".into()))?;
            check_record(opcode, body)?;
            if let Some(message) = self.take(mcap::parse_record(opcode, body))? {
                self.unpacked.push_back(message);
            }
            rest = after;
        }
        Ok(())
    }

    /// A parsed record: a message to give, or a schema or channel to keep.
    fn take(&mut self, record: Result<Record<'_>, McapError>) -> Result<Option<Message<'static>>, McapError> {
        match record? {
            Record::Schema { header, data } => {
                let schema = Schema {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: data.into_owned().into(),
                };
                self.schemas.insert(header.id, Arc::new(schema));
            }
            Record::Channel(channel) => {
                let schema = match channel.schema_id {
                    0 => None,
                    id => Some(
                        self.schemas.get(&id).cloned().ok_or(McapError::UnknownSchema(channel.topic.clone(), id))?,
                    ),
                };
                let channel = Channel {
                    id: channel.id,
                    topic: channel.topic,
                    schema,
                    message_encoding: channel.message_encoding,
                    metadata: channel.metadata,
                };
                self.channels.insert(channel.id, Arc::new(channel));
            }
            Record::Message { header, data } => {
                let channel = self
                    .channels
                    .get(&header.channel_id)
                    .cloned()
                    .ok_or(McapError::UnknownChannel(header.sequence, header.channel_id))?;
                return Ok(Some(Message {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data: data.into_owned().into(),
                }));
            }
            Record::DataEnd(_) | Record::Footer(_) => self.ended = true,
            _ => {}
        }
        Ok(None)
    }
}

/// The chunks of `summary` that may hold messages logged in
/// `[start_ns, end_ns)` (log times), in file order: each is read at its
/// index's `chunk_start_offset`, `chunk_length` bytes, and given to
/// [`chunk_messages`].
pub fn chunks_in_window(summary: &Summary, start_ns: u64, end_ns: u64) -> Vec<&ChunkIndex> {
    let mut chunks: Vec<&ChunkIndex> = summary
        .chunk_indexes
        .iter()
        .filter(|c| c.message_start_time < end_ns && c.message_end_time >= start_ns)
        .collect();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    chunks
}

/// The chunks of [`chunks_in_window`] that may hold messages of
/// `topic_names`: a chunk's message indexes name the channels it holds (a
/// Tandem session keeps its flow inputs in chunks of their own), and a
/// chunk written without them may hold any.
pub fn chunks_of_topics<'s>(
    summary: &'s Summary,
    topic_names: &[&str],
    start_ns: u64,
    end_ns: u64,
) -> Vec<&'s ChunkIndex> {
    let wanted: Vec<u16> =
        summary.channels.values().filter(|c| topic_names.contains(&c.topic.as_str())).map(|c| c.id).collect();
    let holds = |c: &ChunkIndex| {
        c.message_index_offsets.is_empty() || wanted.iter().any(|id| c.message_index_offsets.contains_key(id))
    };
    chunks_in_window(summary, start_ns, end_ns).into_iter().filter(|c| holds(c)).collect()
}

/// The messages of one chunk record (opcode, length and body, as read
/// where `index` says: `chunk_length` bytes at `chunk_start_offset`), in
/// the order written, wired to the summary's channels (and to any the
/// chunk itself declares). The summary has been checked
/// ([`summary_from`]); the chunk is checked here: that it is the chunk its
/// index describes (the same compression and sizes), its CRC, every record
/// inside it.
pub fn chunk_messages(
    summary: &Summary,
    index: &ChunkIndex,
    record: &[u8],
) -> Result<Vec<Message<'static>>, FileError> {
    let offset = index.chunk_start_offset;
    let problem = |problem: String| FileError::Chunk { offset, problem };
    let (op, body, _) = split_record(record).ok_or_else(|| problem("its record runs past its end".into()))?;
    check_record(op, body)?;
    let Record::Chunk { header, data } = mcap::parse_record(op, body)? else {
        return Err(problem("the chunk index points at another record".into()));
    };
    let said = |compression: &str, stored: u64, unpacked: u64| {
        let compression = if compression.is_empty() { "uncompressed" } else { compression };
        format!("{compression}, {stored} bytes stored, {unpacked} unpacked")
    };
    let described = said(&index.compression, index.compressed_size, index.uncompressed_size);
    let found = said(&header.compression, header.compressed_size, header.uncompressed_size);
    if described != found {
        return Err(problem(format!("its index says {described}; the chunk says {found}")));
    }
    let mut wiring =
        Wiring { schemas: summary.schemas.clone(), channels: summary.channels.clone(), ..Wiring::default() };
    wiring.unpack(&header, &data, offset)?;
    Ok(wiring.unpacked.into())
}

/// The messages of a file held in memory, up to the first damaged record,
/// and that damage (if any).
pub fn messages_in(bytes: &[u8]) -> (Vec<Message<'static>>, Option<FileError>) {
    let mut reader = MessageReader::new();
    let (mut messages, mut rest) = (Vec::new(), bytes);
    while let Some(event) = reader.next_event() {
        match event {
            Ok(ReadEvent::Need(n)) => {
                let n = n.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            Ok(ReadEvent::Message(message)) => messages.push(message),
            Err(e) => return (messages, Some(e)),
        }
    }
    (messages, None)
}
