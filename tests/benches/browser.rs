//! Benchmark of the operator UI in headless Chromium (the Performance API):
//! the bytes a page load transfers, the time to the first state on screen
//! after load, the live view's frame time at 30 Hz, and the tree lab on a
//! 1-hour trajectory (108,000 samples, IT tree). Targets: first state < 1 s,
//! frame time < 8 ms, lab run < 1 s.
//!
//! Run: `cargo bench -p tandem-server --bench browser` (needs the UI bundle
//! and chromium-driver: scripts/setup.sh).

#[path = "../support/mod.rs"]
mod support;

use std::fmt::Write as _;
use std::time::Duration;

use fantoccini::Locator;
use support::browser::{Driver, by_test_id, wait_for_script};
use support::server::Server;

const LOADS: usize = 5;
const FRAME_WINDOW: Duration = Duration::from_secs(10);

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

/// An hour at 30 Hz: a wrist wandering between the regions, the tool still.
fn one_hour_csv() -> String {
    let mut csv = String::from("t,wrist_x,wrist_y,wrist_z,ee_x,ee_y,ee_z\n");
    for k in 0..108_000u32 {
        let t = k as f64 / 30.0;
        let (x, y) = (0.55 + 0.12 * (t / 7.0).sin(), 0.1 * (t / 3.0).cos() - 0.1);
        let _ = writeln!(csv, "{t:.6},{x:.6},{y:.6},0.08,0.3,0.1,0.3");
    }
    csv
}

async fn run() {
    let server = Server::start();
    let driver = Driver::start();
    let mut firsts = Vec::new();
    let mut transferred = None;
    for _ in 0..LOADS {
        let browser = driver.browser().await;
        browser.goto(&format!("http://{}/", server.address)).await.unwrap();
        let first = wait_for_script(&browser, "return window.__tandem && window.__tandem.first_state_ms", 30).await;
        firsts.push(first.as_f64().unwrap());
        // What the page's files cost on the wire (a fresh profile: no cache).
        let sizes = "return performance.getEntriesByType('resource').concat(performance.getEntriesByType('navigation')) \
            .reduce((s, e) => [s[0] + e.transferSize, s[1] + e.decodedBodySize], [0, 0])";
        transferred.get_or_insert(browser.execute(sizes, vec![]).await.unwrap());
        browser.close().await.unwrap();
    }
    let transferred = transferred.unwrap();
    println!(
        "page load: {:.0} KiB transferred for {:.0} KiB of files (HTML, CSS, JS, wasm, favicon)",
        transferred[0].as_f64().unwrap() / 1024.0,
        transferred[1].as_f64().unwrap() / 1024.0
    );
    firsts.sort_by(f64::total_cmp);
    println!(
        "first state on screen after load: median {:.0} ms, worst {:.0} ms (over {LOADS} fresh loads)",
        percentile(&firsts, 0.5),
        firsts.last().unwrap()
    );

    let browser = driver.browser().await;
    browser.goto(&format!("http://{}/", server.address)).await.unwrap();
    wait_for_script(&browser, "return window.__tandem && window.__tandem.first_state_ms", 30).await;
    tokio::time::sleep(FRAME_WINDOW).await;
    let frames = browser.execute("return window.__tandem.frame_ms", vec![]).await.unwrap();
    let mut frames: Vec<f64> = frames.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    frames.sort_by(f64::total_cmp);
    println!(
        "live view frame time (receipt to DOM updated): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (last {} frames)",
        percentile(&frames, 0.5),
        percentile(&frames, 0.99),
        frames.last().unwrap(),
        frames.len()
    );

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("one_hour.csv");
    std::fs::write(&path, one_hour_csv()).unwrap();
    browser.goto(&format!("http://{}/#/lab", server.address)).await.unwrap();
    let input = browser.find(Locator::Css(&by_test_id("csv-file"))).await.unwrap();
    input.send_keys(path.to_str().unwrap()).await.unwrap();
    wait_for_script(&browser, "return document.querySelector(\"[data-testid='source-csv']\").checked", 30).await;
    browser.find(Locator::Css(&by_test_id("run"))).await.unwrap().click().await.unwrap();
    let samples = wait_for_script(&browser, "return window.__tandem.lab_samples", 60).await;
    let figures =
        browser.execute("return [window.__tandem.lab_read_ms, window.__tandem.lab_run_ms]", vec![]).await.unwrap();
    println!(
        "tree lab, IT tree over {} samples (1 h at 30 Hz): tracker run {:.0} ms (CSV parse before it {:.0} ms)",
        samples,
        figures[1].as_f64().unwrap(),
        figures[0].as_f64().unwrap()
    );
    browser.close().await.unwrap();
}

fn main() {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap().block_on(run());
}
