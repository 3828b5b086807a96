//! Benchmark of replay in headless Chromium on a generated 1-hour session:
//! time from navigation to the first frame on screen, and the time from a
//! seek anywhere (a click on the timeline) to its frame on screen, plus a
//! what-if re-run of the whole session. Targets: first frame < 2 s, seek
//! < 100 ms, what-if < 2 s.
//!
//! The hour is recorded by a real `tandem serve` running the simulated
//! workcell at 50 times real time (about 75 s), through the same recorder
//! as a live session. It prints the file's size against the same chunks
//! uncompressed (every chunk's records stored as they are) and against the
//! format before zstd, the packed call log and the batched force samples
//! (also the flow inputs as JSON, and a wrench message a sample), and the recorder thread's CPU time for the hour.
//!
//! Run: `cargo bench -p tandem-server --bench replay` (needs the UI bundle
//! and chromium-driver: scripts/setup.sh).

#[path = "../support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use support::browser::{Driver, by_test_id, wait_for_script};
use support::server::Server;
use support::tandem;

const SESSION_S: f64 = 3600.0;
/// At 100 times real time this 2-core machine's recorder thread falls
/// behind (the control thread simulating at that pace takes a core) and
/// loses messages, before Foxglove's channels as after; at 50 it keeps up.
/// Every figure is per hour of session, whatever the pace.
const SPEED: f64 = 50.0;
const LOADS: usize = 3;
const SEEKS: usize = 60;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

/// Records an hour of the simulated workcell into `dir`; returns its id.
async fn record_one_hour(dir: &str) -> String {
    let started = Instant::now();
    // One file: a little over an hour would otherwise roll over into a second part.
    let mut server = Server::start_with(&["--sessions", dir, "--session-part-s", "0"]);
    let _operator = server.speed_up(SPEED).await;
    tokio::time::sleep(Duration::from_secs_f64(SESSION_S / SPEED + 3.0)).await;
    let recorder_cpu_s = server.thread_cpu_s("tandem-recorder");
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    let health: serde_json::Value = serde_json::from_str(&health).unwrap();
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(120));
    let file = std::fs::read_dir(dir).unwrap().next().unwrap().unwrap().path();
    let session_s: f64 = serde_json::from_str::<serde_json::Value>(&tandem(&[&"sessions", &"show", &file]).stdout)
        .unwrap()["duration_s"]
        .as_f64()
        .unwrap();
    let per_hour = 3600.0 / session_s;
    println!(
        "recorder thread CPU: {:.2} s per hour of session ({:.2} % of a core at real time); lost at {SPEED}x: {} by the recorder, {} by the control thread's outbox",
        recorder_cpu_s * per_hour,
        recorder_cpu_s * per_hour / 36.0,
        health["recording"]["lost"],
        health["outbox_lost"],
    );
    describe(&file, started.elapsed());
    file.file_stem().unwrap().to_str().unwrap().to_owned()
}

/// Prints a session's length, its size against uncompressed chunks, and
/// how long `tandem replay` takes over it; returns hours per session hour
/// (to scale figures to an hour).
fn describe(file: &std::path::Path, recorded_in: Duration) -> f64 {
    let show = tandem(&[&"sessions", &"show", &file]);
    let info: serde_json::Value = serde_json::from_str(&show.stdout).unwrap();
    let duration_s = info["duration_s"].as_f64().unwrap();
    println!(
        "generated session: {duration_s:.0} s of session time, {} decisions, recorded in {:.0} s",
        info["indexed_decisions"],
        recorded_in.as_secs_f64()
    );
    let (size, uncompressed, before) = sizes(&std::fs::read(file).unwrap());
    let per_hour = 3600.0 / duration_s;
    println!(
        "size: {:.1} MB per hour zstd, against {:.1} MB per hour with the same chunks uncompressed ({:.1}x smaller) \
         and {:.1} MB per hour in the format before (uncompressed, the flow inputs as JSON, a wrench message a sample: {:.1}x smaller)",
        size as f64 / 1e6 * per_hour,
        uncompressed as f64 / 1e6 * per_hour,
        uncompressed as f64 / size as f64,
        before as f64 / 1e6 * per_hour,
        before as f64 / size as f64
    );
    let replaying = Instant::now();
    let replay = tandem(&[&"replay", &file]);
    assert_eq!(replay.code, 0, "{}", replay.stderr);
    println!("tandem replay of the whole file (every chunk unpacked): {:.2} s", replaying.elapsed().as_secs_f64());
    per_hour
}

/// A session file's size; what it would be with every chunk's records
/// stored uncompressed (the chunk header names no compression: 4 bytes
/// less per zstd chunk); and what it would be in the format before
/// compression, the packed call log and the batched force samples:
/// uncompressed, the flow inputs as JSON (each message as long as its
/// batch in JSON), and a `/tandem/wrench` message per sample (each
/// sample's JSON, its message record's 31 bytes of header and its 16 bytes
/// of message index, for the batch's).
fn sizes(bytes: &[u8]) -> (u64, u64, u64) {
    use tandem_shared::flow::calls::packed;
    use tandem_shared::session::file::{FOOTER_TAIL, chunk_messages, chunks_of_topics, summary_from, summary_start};
    use tandem_shared::session::topics::{FLOW_INPUTS, WRENCH, Wrench};
    const PER_MESSAGE: u64 = 31 + 16;
    let size = bytes.len() as u64;
    let start = summary_start(&bytes[bytes.len() - FOOTER_TAIL as usize..], size).unwrap().unwrap();
    let summary = summary_from(&bytes[start as usize..], start, size).unwrap().unwrap();
    let uncompressed = summary
        .chunk_indexes
        .iter()
        .fold(size, |total, c| total - c.compressed_size - c.compression.len() as u64 + c.uncompressed_size);
    let mut as_json = uncompressed;
    for chunk in chunks_of_topics(&summary, &[FLOW_INPUTS, WRENCH], 0, u64::MAX) {
        let at = chunk.chunk_start_offset as usize;
        for m in chunk_messages(&summary, chunk, &bytes[at..at + chunk.chunk_length as usize]).unwrap() {
            if m.channel.topic == FLOW_INPUTS && m.channel.message_encoding == "protobuf" {
                let batch = packed::decode("protobuf", &m.data).unwrap().unpack().unwrap();
                as_json = as_json + serde_json::to_vec(&batch).unwrap().len() as u64 - m.data.len() as u64;
            } else if m.channel.topic == WRENCH {
                let one_each: u64 = Wrench::samples_of(&m.data)
                    .unwrap()
                    .iter()
                    .map(|sample| PER_MESSAGE + serde_json::to_vec(sample).unwrap().len() as u64)
                    .sum();
                as_json = as_json + one_each - (PER_MESSAGE + m.data.len() as u64);
            }
        }
    }
    (size, uncompressed, as_json)
}

async fn figure(browser: &fantoccini::Client, name: &str) -> f64 {
    let script = format!("return window.__tandem && window.__tandem.{name}");
    wait_for_script(browser, &script, 60).await.as_f64().unwrap()
}

/// Clicks "re-run session" and waits for the result: its time (ms) and summary.
async fn what_if(browser: &fantoccini::Client) -> (f64, String) {
    browser.execute("window.__tandem.whatif_ms = undefined", vec![]).await.unwrap();
    browser.find(fantoccini::Locator::Css(&by_test_id("whatif-run"))).await.unwrap().click().await.unwrap();
    let ms = figure(browser, "whatif_ms").await;
    let summary = "return document.querySelector(\"[data-testid='whatif-summary']\")?.textContent";
    (ms, wait_for_script(browser, summary, 120).await.as_str().unwrap().to_owned())
}

async fn run() {
    // TANDEM_BENCH_SESSIONS=DIR replays the largest session already there
    // (TANDEM_BENCH_KEEP=DIR records the hour into DIR and keeps it).
    let sessions = tempfile::tempdir().unwrap();
    let given = std::env::var("TANDEM_BENCH_SESSIONS").ok();
    let keep = std::env::var("TANDEM_BENCH_KEEP").ok();
    let dir = given.as_deref().or(keep.as_deref()).unwrap_or(sessions.path().to_str().unwrap());
    let id = match &given {
        Some(dir) => {
            let files = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path());
            let largest = files.max_by_key(|f| f.metadata().unwrap().len()).unwrap();
            describe(&largest, Duration::ZERO);
            largest.file_stem().unwrap().to_str().unwrap().to_owned()
        }
        None => record_one_hour(dir).await,
    };
    let server = Server::start_with(&["--sessions", dir]);
    let driver = Driver::start();
    let url = format!("http://{}/#/replay/{id}", server.address);

    let (mut firsts, mut opens) = (Vec::new(), Vec::new());
    for _ in 0..LOADS {
        let browser = driver.browser().await;
        browser.goto(&url).await.unwrap();
        firsts.push(figure(&browser, "replay_first_frame_since_load_ms").await);
        opens.push(figure(&browser, "replay_open_ms").await);
        browser.close().await.unwrap();
    }
    firsts.sort_by(f64::total_cmp);
    println!(
        "first frame on screen after navigation: median {:.0} ms, worst {:.0} ms; of which opening the file {:.0} ms (over {LOADS} fresh loads)",
        percentile(&firsts, 0.5),
        firsts.last().unwrap(),
        percentile(&opens, 0.5)
    );

    let browser = driver.browser().await;
    browser.goto(&url).await.unwrap();
    let open = figure(&browser, "replay_open_ms").await;
    let fetched_at_open = figure(&browser, "replay_fetched_bytes").await;
    println!(
        "opening: {open:.0} ms, of which the summary's read {:.0} ms and parse {:.0} ms, the session index {:.0} ms",
        figure(&browser, "replay_summary_read_ms").await,
        figure(&browser, "replay_summary_parse_ms").await,
        figure(&browser, "replay_index_ms").await
    );
    let (mut seeks, mut reads, mut shows) = (Vec::new(), Vec::new(), Vec::new());
    let mut position = 0.37_f64;
    for k in 1..=SEEKS {
        // Spread over the hour, in no order (a golden-ratio walk).
        position = (position + 0.618_034) % 1.0;
        let click = format!(
            "const svg = document.querySelector(\"{}\"); const r = svg.getBoundingClientRect(); \
             svg.dispatchEvent(new MouseEvent('click', {{ clientX: r.left + r.width * {position}, clientY: r.top + 5, bubbles: true }}));",
            by_test_id("timeline")
        );
        browser.execute(&click, vec![]).await.unwrap();
        // One more than the seeks so far (the open's own seek is the first).
        wait_for_script(&browser, &format!("return window.__tandem.replay_seeks >= {}", k + 1), 30).await;
        seeks.push(figure(&browser, "replay_seek_ms").await);
        reads.push(figure(&browser, "replay_seek_read_ms").await);
        shows.push(figure(&browser, "replay_seek_show_ms").await);
    }
    let fetched = figure(&browser, "replay_fetched_bytes").await;
    let timings = browser
        .execute(
            "return performance.getEntriesByType('resource').filter(e => e.name.includes('/file')) \
             .map(e => [e.duration, e.responseStart - e.requestStart, e.encodedBodySize])",
            vec![],
        )
        .await
        .unwrap();
    let mut durations: Vec<f64> = timings.as_array().unwrap().iter().map(|t| t[0].as_f64().unwrap()).collect();
    durations.sort_by(f64::total_cmp);
    println!(
        "range requests: {}, duration p50 {:.1} ms, max {:.1} ms",
        durations.len(),
        percentile(&durations, 0.5),
        durations.last().unwrap()
    );
    for figures in [&mut seeks, &mut reads, &mut shows] {
        figures.sort_by(f64::total_cmp);
    }
    println!(
        "seek anywhere to its frame on screen: p50 {:.0} ms, p95 {:.0} ms, max {:.0} ms (over {SEEKS} seeks); \
         of which reading the frame p50 {:.0} ms, p95 {:.0} ms, and showing it p50 {:.0} ms, p95 {:.0} ms",
        percentile(&seeks, 0.5),
        percentile(&seeks, 0.95),
        seeks.last().unwrap(),
        percentile(&reads, 0.5),
        percentile(&reads, 0.95),
        percentile(&shows, 0.5),
        percentile(&shows, 0.95)
    );
    println!(
        "bytes read: {:.2} MB to open, {:.1} MB after the seeks (each also reads the 30 s of history behind it)",
        fetched_at_open / 1e6,
        fetched / 1e6
    );

    // What-if over the whole hour: the first run reads and packs the flow
    // inputs, a second one (other thresholds) re-runs them only.
    let (whatif, summary) = what_if(&browser).await;
    let (read, calls) = (figure(&browser, "whatif_read_ms").await, figure(&browser, "whatif_calls").await);
    let (fetch, decode) = (figure(&browser, "whatif_fetch_ms").await, figure(&browser, "whatif_decode_ms").await);
    let fetched = figure(&browser, "replay_fetched_bytes").await;
    println!(
        "what-if of the whole session: {whatif:.0} ms, of which reading and packing {calls:.0} calls {read:.0} ms \
         (fetching {fetch:.0} ms, decoding and packing {decode:.0} ms, unpacking chunks the rest), \
         re-running {:.0} ms ({summary}); {:.1} MB read in all",
        figure(&browser, "whatif_rerun_ms").await,
        fetched / 1e6
    );
    let field = browser.find(fantoccini::Locator::Css(&by_test_id("whatif-align_dwell_s"))).await.unwrap();
    field.clear().await.unwrap();
    field.send_keys("4.5\u{E004}").await.unwrap();
    let (again, summary) = what_if(&browser).await;
    println!("a second what-if (align_dwell_s 4.5): {again:.0} ms ({summary})");
    browser.close().await.unwrap();
}

fn main() {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap().block_on(run());
}
