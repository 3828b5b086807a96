//! The session being recorded, as a complete MCAP file that any reader
//! opens: the file's own bytes up to its last closed chunk, then a tail
//! made from the recorder's account of them ([`LiveView`]).
//!
//! At each chunk close the recorder scans the bytes it has just written
//! (in the page cache: a chunk's worth a second) into chunk and metadata
//! indexes ([`Ledger`]); the tail is then the session index as it stands
//! (`tandem.index`), a data-end record, and a summary section (schemas,
//! channels, statistics, chunk and metadata indexes) with its footer. The
//! file is never touched: the view is the prefix the disk already holds
//! plus bytes in memory, so a reader sees every message up to the last
//! closed chunk, indexed, as in a finished file.
//!
//! A view is named by its size, which grows with every chunk: a reader
//! that pins the size it first saw reads one consistent file across its
//! requests ([`Views`] keeps the last few).
//!
//! The records are MCAP's own types, serialized by `binrw` as the `mcap`
//! crate does; only the framing (opcode and length) is written here. The
//! CRCs that the spec makes optional (data section, summary) are 0: not
//! computed. Every chunk keeps its own CRC.

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use binrw::BinWrite;
use mcap::records::{
    Channel, ChunkIndex, DataEnd, Footer, Metadata, MetadataIndex, Record, SchemaHeader, Statistics, op,
};
use tandem_shared::session::file::split_record;

/// One schema as the writer registered it.
#[derive(Debug, Clone)]
pub struct SchemaRecord {
    pub header: SchemaHeader,
    pub data: Vec<u8>,
}

/// What the recorder knows of the bytes it wrote: where each closed chunk
/// and metadata record lies, up to `scanned_to`.
#[derive(Debug, Default)]
pub struct Ledger {
    /// Where the next unscanned record starts (after the start magic).
    scanned_to: u64,
    chunks: Vec<ChunkIndex>,
    metadata: Vec<MetadataIndex>,
}

/// A consistent view of the session being recorded: the file's bytes
/// `[0, data_len)`, then `tail`.
#[derive(Debug)]
pub struct LiveView {
    pub data_len: u64,
    pub tail: Vec<u8>,
}

impl LiveView {
    /// The view's size (bytes): what a reader sees as the file's length.
    pub fn size(&self) -> u64 {
        self.data_len + self.tail.len() as u64
    }

    /// Bytes `[start, end)` of the view: from `file` below `data_len`,
    /// from the tail above it.
    pub fn read(&self, file: &File, start: u64, end: u64) -> Result<Vec<u8>> {
        use std::os::unix::fs::FileExt;
        if start > end || end > self.size() {
            bail!("bytes {start}..{end} of a {}-byte view", self.size());
        }
        let mut bytes = vec![0u8; usize::try_from(end - start)?];
        let from_file = end.min(self.data_len).saturating_sub(start);
        file.read_exact_at(&mut bytes[..from_file as usize], start)?;
        let tail_from = start.max(self.data_len) - self.data_len;
        let tail_to = end.saturating_sub(self.data_len);
        if tail_to > tail_from {
            bytes[from_file as usize..].copy_from_slice(&self.tail[tail_from as usize..tail_to as usize]);
        }
        Ok(bytes)
    }
}

/// The last few views, newest last: a reader that opened one a few
/// seconds ago still reads it.
#[derive(Debug, Clone, Default)]
pub struct Views(VecDeque<Arc<LiveView>>);

/// How many views are kept (one per chunk close: about this many seconds).
pub const VIEWS_KEPT: usize = 16;

impl Views {
    pub fn push(&mut self, view: Arc<LiveView>) {
        if self.0.len() == VIEWS_KEPT {
            self.0.pop_front();
        }
        self.0.push_back(view);
    }

    pub fn latest(&self) -> Option<&Arc<LiveView>> {
        self.0.back()
    }

    /// The view of exactly `size` bytes, if it is still kept.
    pub fn of_size(&self, size: u64) -> Option<&Arc<LiveView>> {
        self.0.iter().find(|v| v.size() == size)
    }
}

/// What the tail says besides the indexes: the schemas and channels, the
/// messages written (per channel id) and their span, and the session
/// index as it stands.
pub struct Account<'a> {
    pub schemas: &'a [SchemaRecord],
    pub channels: &'a [Channel],
    pub counts: BTreeMap<u16, u64>,
    pub span_ns: Option<(u64, u64)>,
    pub index: Metadata,
}

impl Ledger {
    /// Indexes the records in `file` from where the last scan stopped up
    /// to `len` (the file's length after a chunk close). A record cut by
    /// `len` is left for the next scan.
    pub fn scan(&mut self, file: &File, len: u64) -> Result<()> {
        use std::os::unix::fs::FileExt;
        if self.scanned_to == 0 {
            self.scanned_to = mcap::MAGIC.len() as u64;
        }
        let from = self.scanned_to;
        if len <= from {
            return Ok(());
        }
        let mut bytes = vec![0u8; usize::try_from(len - from)?];
        file.read_exact_at(&mut bytes, from).context("cannot read back the chunks just written")?;
        let mut at = 0usize;
        while let Some((op, body, _)) = split_record(&bytes[at..]) {
            let offset = from + at as u64;
            let length = 9 + body.len() as u64;
            match op {
                op::CHUNK => {
                    let Record::Chunk { header, .. } = mcap::parse_record(op, body)? else { unreachable!() };
                    self.chunks.push(ChunkIndex {
                        message_start_time: header.message_start_time,
                        message_end_time: header.message_end_time,
                        chunk_start_offset: offset,
                        chunk_length: length,
                        message_index_offsets: BTreeMap::new(),
                        message_index_length: 0,
                        compression: header.compression,
                        compressed_size: header.compressed_size,
                        uncompressed_size: header.uncompressed_size,
                    });
                }
                op::MESSAGE_INDEX => {
                    let chunk = self.chunks.last_mut().context("a message index before any chunk")?;
                    let channel = u16::from_le_bytes(body.get(..2).context("a short message index")?.try_into()?);
                    chunk.message_index_offsets.insert(channel, offset);
                    chunk.message_index_length += length;
                }
                op::METADATA => {
                    let Record::Metadata(metadata) = mcap::parse_record(op, body)? else { unreachable!() };
                    self.metadata.push(MetadataIndex { offset, length, name: metadata.name });
                }
                _ => {} // the header; nothing else is written outside chunks
            }
            at += length as usize;
        }
        self.scanned_to = from + at as u64;
        Ok(())
    }

    /// The view of the file as scanned so far, with `account`'s tail.
    pub fn view(&self, account: &Account) -> Result<LiveView> {
        let data_len = self.scanned_to.max(mcap::MAGIC.len() as u64);
        let mut tail = Vec::new();
        let index_at = data_len;
        put(&mut tail, op::METADATA, &account.index)?;
        let index_length = tail.len() as u64;
        put(&mut tail, op::DATA_END, &DataEnd { data_section_crc: 0 })?;

        let summary_start = data_len + tail.len() as u64;
        for schema in account.schemas {
            let mut body = Vec::new();
            schema.header.write_le(&mut std::io::Cursor::new(&mut body))?;
            body.extend_from_slice(&u32::try_from(schema.data.len())?.to_le_bytes());
            body.extend_from_slice(&schema.data);
            frame(&mut tail, op::SCHEMA, &body);
        }
        for channel in account.channels {
            put(&mut tail, op::CHANNEL, channel)?;
        }
        let mut metadata = self.metadata.clone();
        metadata.push(MetadataIndex { offset: index_at, length: index_length, name: account.index.name.clone() });
        let (start, end) = account.span_ns.unwrap_or((0, 0));
        let statistics = Statistics {
            message_count: account.counts.values().sum(),
            schema_count: u16::try_from(account.schemas.len())?,
            channel_count: u32::try_from(account.channels.len())?,
            attachment_count: 0,
            metadata_count: u32::try_from(metadata.len())?,
            chunk_count: u32::try_from(self.chunks.len())?,
            message_start_time: start,
            message_end_time: end,
            channel_message_counts: account.counts.clone(),
        };
        put(&mut tail, op::STATISTICS, &statistics)?;
        for chunk in &self.chunks {
            put(&mut tail, op::CHUNK_INDEX, chunk)?;
        }
        for index in &metadata {
            put(&mut tail, op::METADATA_INDEX, index)?;
        }
        let footer = Footer { summary_start, summary_offset_start: 0, summary_crc: 0 };
        put(&mut tail, op::FOOTER, &footer)?;
        tail.extend_from_slice(mcap::MAGIC);
        Ok(LiveView { data_len, tail })
    }
}

/// A record: its opcode, its length and its body.
fn frame(out: &mut Vec<u8>, op: u8, body: &[u8]) {
    out.push(op);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
}

/// A record whose body is one of MCAP's record types.
fn put<T>(out: &mut Vec<u8>, op: u8, record: &T) -> Result<()>
where
    T: for<'a> BinWrite<Args<'a> = ()>,
{
    let mut body = Vec::new();
    record.write_le(&mut std::io::Cursor::new(&mut body))?;
    frame(out, op, &body);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_reads_the_file_below_its_data_length_and_the_tail_above_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f");
        // The file has grown past the view's data length since: ignored.
        std::fs::write(&path, b"0123456789abcdef").unwrap();
        let file = File::open(&path).unwrap();
        let view = LiveView { data_len: 10, tail: b"TAIL".to_vec() };
        assert_eq!(view.size(), 14);
        assert_eq!(view.read(&file, 0, 14).unwrap(), b"0123456789TAIL");
        assert_eq!(view.read(&file, 8, 12).unwrap(), b"89TA");
        assert_eq!(view.read(&file, 11, 14).unwrap(), b"AIL");
        assert_eq!(view.read(&file, 3, 5).unwrap(), b"34");
        assert!(view.read(&file, 12, 15).is_err(), "past the view's end");
        assert!(view.read(&file, 5, 4).is_err());
    }

    #[test]
    fn a_record_cut_by_the_length_scanned_waits_for_the_next_scan() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f");
        let mut bytes = mcap::MAGIC.to_vec();
        let metadata = Metadata { name: "session".into(), metadata: BTreeMap::new() };
        put(&mut bytes, op::METADATA, &metadata).unwrap();
        let whole = bytes.len() as u64;
        put(&mut bytes, op::METADATA, &Metadata { name: "second".into(), ..metadata }).unwrap();
        std::fs::write(&path, &bytes).unwrap();
        let file = File::open(&path).unwrap();
        let mut ledger = Ledger::default();
        ledger.scan(&file, bytes.len() as u64 - 3).unwrap();
        assert_eq!(ledger.scanned_to, whole, "the second record is not whole yet");
        assert_eq!(ledger.metadata.len(), 1);
        ledger.scan(&file, bytes.len() as u64).unwrap();
        assert_eq!(ledger.scanned_to, bytes.len() as u64);
        let names: Vec<_> = ledger.metadata.iter().map(|m| (m.name.as_str(), m.offset)).collect();
        assert_eq!(names, [("session", 8), ("second", whole)]);
    }
}
