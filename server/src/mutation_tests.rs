//! Hostile files: a real session and a real rosbag2 file, mutated (bits
//! flipped, lengths and summary fields replaced by hostile values, cut
//! short, extended), through everything that reads them: `inspect`,
//! `repair`, `replay`, `import`, and the browser's reading path (summary
//! check, chunks by their index; the linear reader for a file without a
//! summary). The session's chunks are zstd (as the recorder writes them),
//! so the mutants reach the pure-Rust decoder too.
//! Every case must end in a result or an error, never a panic, inside a
//! memory cap: the cases run in a child process under `ulimit -v`, so an
//! allocation sized by the file aborts the test.
//!
//! `TANDEM_MUTATION_CASES` (default 2000) and `TANDEM_MUTATION_SEED`
//! (default 1) choose the cases; `scripts/fuzz-sessions.sh` runs many more.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tandem_shared::Thresholds;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::session::file::{
    FOOTER_TAIL, chunk_messages, chunks_in_window, messages_in, summary_from, summary_start,
};

use crate::record::{OnCollision, inspect, repair};
use crate::ros::Topics;
use crate::ros::msgs::{Header, JointState, PointStamped, Time, Wrench, WrenchStamped, Xyz, to_cdr};

/// The child's address space (KiB): the binary's own mappings and a few
/// readers' buffers fit; an allocation of a length read from a file (up to
/// 2^64) does not.
const MEMORY_CAP_KIB: u64 = 3 << 20;
const CHILD: &str = "TANDEM_MUTATION_CHILD";

#[test]
fn mutated_sessions_and_bags_give_errors_never_panics_within_a_memory_cap() {
    if std::env::var_os(CHILD).is_some() {
        return run_cases();
    }
    let exe = std::env::current_exe().unwrap();
    // This test's own path, so that the child runs it alone.
    let name = concat!(module_path!(), "::mutated_sessions_and_bags_give_errors_never_panics_within_a_memory_cap");
    let name = name.split_once("::").map_or(name, |(_crate, path)| path);
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {MEMORY_CAP_KIB} && exec \"$0\" \"$@\""))
        .arg(exe)
        .args([name, "--exact", "--nocapture", "--test-threads", "1"])
        .env(CHILD, "1")
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{stdout}");
    assert!(out.status.success(), "the cases failed or aborted ({}):\n{stdout}\n{stderr}", out.status);
    assert!(stdout.contains("mutation cases:"), "the child ran no cases:\n{stdout}");
}

/// One way of reading a mutant.
type Reader = Box<dyn Fn() -> anyhow::Result<()>>;

/// A file and the offsets of the numbers in it that say how long
/// something is or where it is.
struct Target {
    bytes: Vec<u8>,
    lengths: Vec<usize>,
    summary_start: usize,
}

fn run_cases() {
    let cases: usize = std::env::var("TANDEM_MUTATION_CASES").ok().and_then(|n| n.parse().ok()).unwrap_or(2000);
    let seed: u64 = std::env::var("TANDEM_MUTATION_SEED").ok().and_then(|n| n.parse().ok()).unwrap_or(1);
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag.mcap");
    std::fs::write(&bag, rosbag()).unwrap();
    let session = dir.path().join("session.mcap");
    import(&bag, &session).expect("the unmutated bag imports");
    let targets = [target(std::fs::read(&session).unwrap()), target(std::fs::read(&bag).unwrap())];
    assert!(targets.iter().all(|t| t.lengths.len() > 10 && t.summary_start > 0), "found the records");

    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut errors, mut panics) = (0usize, Vec::new());
    for case in 0..cases {
        // Three session cases for each bag case: the session has four readers.
        let is_bag = case % 4 == 3;
        let target = &targets[usize::from(is_bag)];
        let (mutant, what) = mutate(target, &mut rng);
        let file = dir.path().join(format!("case-{case}.mcap"));
        std::fs::write(&file, &mutant).unwrap();
        let readers: Vec<(&str, Reader)> = if is_bag {
            let out = dir.path().join(format!("case-{case}-imported.mcap"));
            vec![("import", Box::new(move || import(&file, &out).map(drop)))]
        } else {
            let (repaired, file) = (dir.path().join(format!("case-{case}-repaired.mcap")), file.clone());
            let bytes = mutant.clone();
            vec![
                (
                    "inspect",
                    Box::new({
                        let file = file.clone();
                        move || inspect(&file).map(drop)
                    }),
                ),
                (
                    "repair",
                    Box::new({
                        let file = file.clone();
                        move || repair(&file, &repaired).map(drop)
                    }),
                ),
                (
                    "replay",
                    Box::new({
                        let file = file.clone();
                        move || replay(&file)
                    }),
                ),
                ("browser", Box::new(move || read_like_the_browser(&bytes))),
            ]
        };
        for (reader, read) in readers {
            if std::env::var_os("TANDEM_MUTATION_VERBOSE").is_some() {
                eprintln!("case {case} ({what}): {reader}");
            }
            match catch_unwind(AssertUnwindSafe(read)) {
                Ok(Ok(())) => {}
                Ok(Err(_)) => errors += 1,
                Err(_) => panics.push(format!("case {case} ({what}): {reader} panicked")),
            }
        }
        for leftover in std::fs::read_dir(dir.path()).unwrap().filter_map(Result::ok) {
            if leftover.file_name().to_string_lossy().starts_with("case-") {
                let _ = std::fs::remove_file(leftover.path());
            }
        }
    }
    println!("mutation cases: {cases} (seed {seed}), {errors} reads ended in an error, {} panics", panics.len());
    assert!(panics.is_empty(), "{} panics:\n{}", panics.len(), panics.join("\n"));
    assert!(errors > cases / 4, "most mutations must be noticed: only {errors} errors in {cases} cases");
}

/// One mutant of `target`, and what was done (for the failure message).
fn mutate(target: &Target, rng: &mut ChaCha8Rng) -> (Vec<u8>, String) {
    let mut bytes = target.bytes.clone();
    let len = bytes.len();
    let hostile = |rng: &mut ChaCha8Rng, old: u64| match rng.random_range(0..8) {
        0 => 0,
        1 => u64::MAX,
        2 => 1 << 40,
        3 => (64 << 20) + 1,
        4 => len as u64,
        5 => old.wrapping_add(1),
        6 => old.wrapping_sub(1),
        _ => old.wrapping_mul(2),
    };
    match rng.random_range(0..5) {
        0 => {
            let at = rng.random_range(0..len);
            bytes[at] ^= 1 << rng.random_range(0..8);
            (bytes, format!("bit flipped at {at}"))
        }
        1 => {
            let at = target.lengths[rng.random_range(0..target.lengths.len())];
            let value = hostile(rng, u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()));
            bytes[at..at + 8].copy_from_slice(&value.to_le_bytes());
            (bytes, format!("length at {at} set to {value}"))
        }
        2 => {
            let at = rng.random_range(target.summary_start..len - 8);
            let value = hostile(rng, u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()));
            bytes[at..at + 8].copy_from_slice(&value.to_le_bytes());
            (bytes, format!("summary bytes at {at} set to {value}"))
        }
        3 => {
            let at = rng.random_range(0..len);
            bytes.truncate(at);
            (bytes, format!("cut at {at}"))
        }
        _ => {
            let extra = rng.random_range(1..4096);
            let from = rng.random_range(0..len);
            let tail: Vec<u8> = bytes[from..].iter().copied().take(extra).collect();
            bytes.extend(tail);
            (bytes, format!("extended by bytes from {from}"))
        }
    }
}

/// The offsets of every record length, chunk size and the footer's
/// offsets, found by walking the records (and an uncompressed chunk's).
fn target(bytes: Vec<u8>) -> Target {
    let u64_at = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
    let (mut lengths, mut at, mut summary_start) = (Vec::new(), 8, 0);
    while at + 9 <= bytes.len() {
        let (op, len) = (bytes[at], u64_at(at + 1) as usize);
        lengths.push(at + 1);
        let body = at + 9;
        if op == 0x06 {
            // Chunk: start, end, uncompressed size, crc, compression, compressed size, records.
            lengths.push(body + 16);
            let compression_len = u32::from_le_bytes(bytes[body + 28..body + 32].try_into().unwrap()) as usize;
            let sizes = body + 32 + compression_len;
            lengths.push(sizes);
            if compression_len == 0 {
                let (mut inner, end) = (sizes + 8, sizes + 8 + u64_at(sizes) as usize);
                while inner + 9 <= end {
                    lengths.push(inner + 1);
                    inner += 9 + u64_at(inner + 1) as usize;
                }
            }
        }
        if op == 0x02 {
            lengths.extend([body, body + 8]);
            summary_start = u64_at(body) as usize;
        }
        at = body + len;
    }
    Target { bytes, lengths, summary_start }
}

pub(super) fn import(bag: &Path, out: &Path) -> anyhow::Result<crate::import::Imported> {
    let (cell, topics) = (Workcell::default(), Topics::default());
    crate::import::import(bag, out, OnCollision::Refuse, &cell, &topics, Thresholds::default(), 60.0)
}

fn replay(file: &Path) -> anyhow::Result<()> {
    let args =
        crate::commands::replay::ReplayArgs { file: PathBuf::from(file), thresholds: None, flow: None, kappa: None };
    crate::commands::replay::run(&args, &mut std::io::sink())
}

/// What `web/src/recording.rs` does with a file: its summary, checked,
/// then every chunk it indexes, unpacked; without a summary, the linear
/// reader.
fn read_like_the_browser(bytes: &[u8]) -> anyhow::Result<()> {
    let size = bytes.len() as u64;
    let start = summary_start(&bytes[bytes.len().saturating_sub(FOOTER_TAIL as usize)..], size)?;
    let summary = match start {
        Some(start) => summary_from(&bytes[start as usize..], start, size)?,
        None => None,
    };
    let Some(summary) = summary else {
        let (_, damage) = messages_in(bytes);
        return damage.map_or(Ok(()), |e| Err(e.into()));
    };
    for chunk in chunks_in_window(&summary, 0, u64::MAX) {
        let (offset, end) =
            (chunk.chunk_start_offset as usize, (chunk.chunk_start_offset + chunk.chunk_length) as usize);
        let record = bytes.get(offset..end).ok_or(anyhow::anyhow!("past the end"))?;
        chunk_messages(&summary, chunk, record)?;
    }
    // The linear reader on a file that has a summary too.
    if let (_, Some(damage)) = messages_in(bytes) {
        return Err(damage.into());
    }
    Ok(())
}

/// Two seconds of a UR5e bag, as `ros2 bag record` writes one (CDR,
/// zstd-compressed chunks): joint states, wrench and one camera's wrist.
pub(super) fn rosbag() -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    let options = mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd)).chunk_size(Some(16 << 10));
    let mut writer = options.create(&mut out).unwrap();
    let channel = |writer: &mut mcap::Writer<_>, topic: &str, schema: &str| {
        let schema = writer.add_schema(schema, "ros2msg", b"").unwrap();
        writer.add_channel(schema, topic, "cdr", &Default::default()).unwrap()
    };
    let joints = channel(&mut writer, "/joint_states", "sensor_msgs/msg/JointState");
    let wrench = channel(&mut writer, "/force_torque_sensor_broadcaster/wrench", "geometry_msgs/msg/WrenchStamped");
    let wrist = channel(&mut writer, "/camera_top/wrist", "geometry_msgs/msg/PointStamped");
    let names: Vec<String> = crate::ros::UR_JOINTS.iter().map(|j| j.to_string()).collect();
    for k in 0..1000u32 {
        let ns = 1_700_000_000_000_000_000 + u64::from(k) * 2_000_000;
        let header = Header {
            stamp: Time { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 },
            frame_id: "base".into(),
        };
        let mut write = |channel_id, data: Vec<u8>| {
            let header = mcap::records::MessageHeader { channel_id, sequence: k, log_time: ns, publish_time: ns };
            writer.write_to_known_channel(&header, &data).unwrap();
        };
        if k % 5 == 0 {
            let position = vec![std::f64::consts::PI, -1.4, 1.6, -1.77, -1.57, 0.0];
            let m = JointState { header: header.clone(), name: names.clone(), position, ..Default::default() };
            write(joints, to_cdr(&m).unwrap());
        }
        let force = Xyz { x: 0.2, y: -0.1, z: 1.0 };
        let m = WrenchStamped { header: header.clone(), wrench: Wrench { force, torque: Xyz::default() } };
        write(wrench, to_cdr(&m).unwrap());
        if k % 17 == 0 {
            let m = PointStamped { header, point: Xyz { x: 0.6, y: -0.1 + f64::from(k) * 1e-4, z: 0.3 } };
            write(wrist, to_cdr(&m).unwrap());
        }
    }
    writer.finish().unwrap();
    drop(writer);
    out.into_inner()
}
