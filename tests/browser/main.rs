//! The operator UI in real headless Chromium against a real `tandem serve`:
//! the live page, operator sign-in and thresholds, e-stop, and the tree lab
//! against `tandem track`.
//!
//! Needs chromium and chromium-driver (scripts/setup.sh installs them) and
//! the UI bundle (scripts/build-web.sh).

#[path = "../support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use fantoccini::{Client, Locator};
use serde_json::Value;
use support::browser::{Driver, by_test_id, text_of, wait_for_script};
use support::server::Server;
use support::{NewStudy, example, new_study, tandem};

async fn open(server: &Server, driver: &Driver, page: &str) -> Client {
    let browser = driver.browser().await;
    browser.goto(&format!("http://{}/{page}", server.address)).await.unwrap();
    wait_for_script(
        &browser,
        "return document.querySelector(\"[data-testid='connection']\")?.textContent === 'connected'",
        30,
    )
    .await;
    browser
}

/// Keeps a picture of the page in target/screenshots, for people to look at.
async fn screenshot(browser: &Client, name: &str) {
    let folder = support::repo().join("target/screenshots");
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join(format!("{name}.png")), browser.screenshot().await.unwrap()).unwrap();
}

async fn sim_time(browser: &Client) -> f64 {
    let script = "return document.querySelector(\"[data-testid='sim-time']\")?.textContent";
    wait_for_script(browser, script, 20).await.as_str().unwrap().parse().unwrap()
}

async fn thresholds(server: &Server) -> Value {
    let (status, body) = server.http("GET", "/api/thresholds", &[], "").await;
    assert_eq!(status, 200);
    serde_json::from_str(&body).unwrap()
}

#[tokio::test]
async fn the_live_page_mounts_and_its_numbers_change_as_frames_arrive() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    let first = sim_time(&browser).await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let later = sim_time(&browser).await;
    assert!(later > first + 0.5, "the clock moved from {first} to {later}");
    let nodes = browser.find_all(Locator::Css(".tree-box .node .value")).await.unwrap();
    assert_eq!(nodes.len(), 8, "every IT node but the root");
    let posterior: f64 = nodes[0].text().await.unwrap().parse().unwrap();
    assert!((0.0..=1.0).contains(&posterior));
    let regions = browser.find_all(Locator::Css("svg.cell .region rect")).await.unwrap();
    assert_eq!(regions.len(), 10, "four regions and prep, in two views");
    // One colour per intention: each ribbon's legend has colours of its
    // own, and a region is drawn in the cell in its legend's colour.
    let colours = "const legends = {}; \
        for (const p of document.querySelectorAll(\"[data-testid='ribbon-legends'] [data-layer]\")) \
            legends[p.dataset.layer] = [...p.querySelectorAll('.swatch')].map(s => [s.nextElementSibling.textContent, getComputedStyle(s).backgroundColor]); \
        const cell = [...document.querySelectorAll('svg.cell .region')].map(g => [g.querySelector('text').textContent, getComputedStyle(g.querySelector('rect')).fill]); \
        return [legends, cell]";
    let found = browser.execute(colours, vec![]).await.unwrap();
    let legends = found[0].as_object().unwrap();
    assert_eq!(legends.len(), 3, "a legend per ribbon: {found}");
    let task: std::collections::HashMap<&str, &str> =
        legends["task"].as_array().unwrap().iter().map(|e| (e[0].as_str().unwrap(), e[1].as_str().unwrap())).collect();
    assert_eq!(task.len(), 6, "four regions, prep and failure recovery: {found}");
    for (layer, keys) in legends {
        let mut distinct: Vec<&str> = keys.as_array().unwrap().iter().map(|e| e[1].as_str().unwrap()).collect();
        let n = distinct.len();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), n, "the {layer} ribbon repeats a colour: {keys}");
    }
    for region in found[1].as_array().unwrap() {
        let name = region[0].as_str().unwrap();
        assert_eq!(Some(&region[1].as_str().unwrap()), task.get(name), "region {name} in the cell and in the legend");
    }
    screenshot(&browser, "live").await;
    browser.close().await.unwrap();
}

#[tokio::test]
async fn the_operator_signs_in_and_moves_a_threshold() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    // On a laptop's screen, the thresholds sit beside the cell: both whole
    // in view, without scrolling.
    resize(&browser, 1280, 800).await;
    let in_view = "const r = document.querySelector(SELECTOR).getBoundingClientRect(); \
        return r.width > 0 && r.top >= 0 && r.left >= 0 && r.bottom <= innerHeight && r.right <= innerWidth";
    for selector in ["[data-testid='workcell']", ".thresholds-panel"] {
        let script = in_view.replace("SELECTOR", &format!("{selector:?}"));
        assert_eq!(
            browser.execute(&script, vec![]).await.unwrap(),
            true,
            "{selector} is not whole in view at 1280×800"
        );
    }
    let mark = "return parseFloat(document.querySelector(\"[data-timer='alignment'] .mark\").style.left) === SHARE";
    wait_for_script(&browser, &mark.replace("SHARE", "40"), 10).await; // 2 s on the timer's 5 s scale
    browser.find(Locator::Css(&by_test_id("token"))).await.unwrap().send_keys(&server.token).await.unwrap();
    browser.find(Locator::Css(&by_test_id("sign-in"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, "return document.querySelector(\"[data-testid='role']\").textContent === 'operator'", 10)
        .await;

    let field = browser.find(Locator::Css("[data-field='align_dwell_s'] input.number")).await.unwrap();
    field.clear().await.unwrap();
    field.send_keys("3.5\u{E004}").await.unwrap(); // typed, then Tab: the change event
    browser.find(Locator::Css(&by_test_id("apply"))).await.unwrap().click().await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while thresholds(&server).await["align_dwell_s"] != 3.5 {
        assert!(Instant::now() < deadline, "the server never took the new value");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let log = wait_for_script(
        &browser,
        "return document.querySelector(\"[data-testid='threshold-changes']\").textContent",
        10,
    )
    .await;
    assert!(log.as_str().unwrap().contains("align_dwell_s 2 → 3.5"), "{log}");
    // The dwell bar's mark moved with the threshold in force.
    wait_for_script(&browser, &mark.replace("SHARE", "70"), 10).await;
    browser.close().await.unwrap();
}

/// The system and the trial panel: the operator switches the system while
/// held, opens a trial, marks a failure with the key, and ends the trial as
/// invalid with its reason; the page offers each only when the server
/// would take it.
#[tokio::test]
async fn the_operator_sets_the_system_and_runs_a_trial_from_the_page() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    let text_is = |id: &str, text: &str| {
        format!("return document.querySelector(\"[data-testid='{id}']\")?.textContent === {text:?}")
    };
    let disabled = |id: &str| format!("return document.querySelector(\"[data-testid='{id}']\").disabled");
    wait_for_script(&browser, &text_is("system", "HIT-ITVT"), 10).await;
    browser.find(Locator::Css(&by_test_id("token"))).await.unwrap().send_keys(&server.token).await.unwrap();
    browser.find(Locator::Css(&by_test_id("sign-in"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, &text_is("role", "operator"), 10).await;
    assert_eq!(browser.execute(&disabled("set-system"), vec![]).await.unwrap(), true, "not while the robot runs");
    browser.find(Locator::Css(&by_test_id("estop"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, &format!("return !{}", disabled("set-system").trim_start_matches("return ")), 10).await;
    let choose = "const s = document.querySelector(\"[data-testid='system-choice']\"); \
                  s.value = 'cooperation'; s.dispatchEvent(new Event('change'));";
    browser.execute(choose, vec![]).await.unwrap();
    browser.find(Locator::Css(&by_test_id("set-system"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, &text_is("system", "Cooperation"), 10).await;
    browser.find(Locator::Css(&by_test_id("trial-start"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, &text_is("trial-state", "trial open"), 10).await;
    assert_eq!(browser.execute(&disabled("set-system"), vec![]).await.unwrap(), true, "not while a trial is open");
    browser.find(Locator::Css("body")).await.unwrap().send_keys("f").await.unwrap();
    let logged = |words: &str| {
        format!(
            "return [...document.querySelectorAll(\"[data-testid='event-log'] .action\")].some(a => a.textContent.startsWith({words:?}))"
        )
    };
    wait_for_script(&browser, &logged("failure: a part left unassembled by operator@"), 10).await;
    assert_eq!(
        browser.execute(&disabled("trial-invalid"), vec![]).await.unwrap(),
        true,
        "an invalid trial needs a reason"
    );
    browser.find(Locator::Css(&by_test_id("trial-reason"))).await.unwrap().send_keys("sensor fell off").await.unwrap();
    browser.find(Locator::Css(&by_test_id("trial-invalid"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, &text_is("trial-state", "no trial open"), 10).await;
    wait_for_script(&browser, &logged("trial ended: invalid (sensor fell off) by operator@"), 10).await;
    browser.close().await.unwrap();
}

/// `tandem serve --study`: the page shows where the plan stands and its
/// one control begins the next planned trial, with the plan's system; the
/// line moves on when the trial ends.
#[tokio::test]
async fn the_study_page_line_shows_the_plan_and_its_control_starts_the_next_trial() {
    let study = tempfile::tempdir().unwrap();
    let dir = study.path().to_str().unwrap();
    let plan = NewStudy { id: "pilot", participants: 2, trials: 1, systems: "cooperation,hit-it", order: "fixed" };
    new_study(study.path(), plan);
    let server = Server::start_with(&["--study", dir]);
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    wait_for_text(&browser, "study-step", "next: P01 · 1st of 2 systems: Cooperation · trial 1 of 1").await;
    wait_for_text(&browser, "study-ended", "0 of 4 trials ended").await;
    wait_for_text(&browser, "system", "Cooperation").await;
    let disabled = "return document.querySelector(\"[data-testid='study-next']\").disabled";
    assert_eq!(browser.execute(disabled, vec![]).await.unwrap(), true, "an observer takes no step");
    sign_in(&browser, &server).await;
    browser.find(Locator::Css(&by_test_id("study-next"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, "study-step", "now: P01 · 1st of 2 systems: Cooperation · trial 1 of 1").await;
    wait_for_text(&browser, "trial-state", "trial open").await;
    assert_eq!(browser.execute(disabled, vec![]).await.unwrap(), true, "not while a trial is open");
    browser.find(Locator::Css(&by_test_id("trial-completed"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, "study-ended", "1 of 4 trials ended").await;
    wait_for_text(&browser, "study-step", "next: P01 · 2nd of 2 systems: HIT-IT · trial 1 of 1").await;
    // The next trial needs HIT-IT: the server sets it, once the robot is held.
    browser.find(Locator::Css(&by_test_id("estop"))).await.unwrap().click().await.unwrap();
    browser.find(Locator::Css(&by_test_id("study-next"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, "system", "HIT-IT").await;
    wait_for_text(&browser, "study-step", "now: P01 · 2nd of 2 systems: HIT-IT").await;
    browser.close().await.unwrap();
}

/// The Study page: the plan's progress, the report's tables (to operators
/// only) made again when a trial ends, and a point of a strip plot that
/// opens its trial's replay at its start.
#[tokio::test]
async fn the_study_page_fills_its_tables_when_a_trial_ends_and_a_point_opens_its_replay() {
    let study = tempfile::tempdir().unwrap();
    let plan = NewStudy { id: "pilot", participants: 2, trials: 1, systems: "cooperation,hit-it", order: "fixed" };
    new_study(study.path(), plan);
    let server = Server::start_with(&["--study", study.path().to_str().unwrap()]);
    let driver = Driver::start();
    let browser = open(&server, &driver, "#/study").await;
    wait_for_text(&browser, "study-ended", "0 of 4 trials ended").await;
    wait_for_text(&browser, "study-sign-in", "sign in as an operator").await;
    let tables = "return document.querySelectorAll(\"[data-testid='study-table']\").length";
    assert_eq!(browser.execute(tables, vec![]).await.unwrap(), 0, "an observer sees no tables");
    sign_in(&browser, &server).await;
    wait_for_text(&browser, "study-counts", "0 trials recorded, 0 valid").await;
    let plan = "return document.querySelector(\"[data-title='The plan'] tbody\").textContent";
    let plan = browser.execute(plan, vec![]).await.unwrap();
    let plan = plan.as_str().unwrap();
    assert!(plan.contains("P02") && plan.contains("Cooperation → HIT-IT"), "the plan's orders: {plan}");

    browser.find(Locator::Css(&by_test_id("study-next"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, "trial-state", "trial open").await;
    tokio::time::sleep(Duration::from_millis(1500)).await;
    browser.find(Locator::Css(&by_test_id("trial-completed"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, "study-counts", "1 trials recorded, 1 valid").await;
    wait_for_text(&browser, "study-ended", "1 of 4 trials ended").await;
    let head = "return document.querySelector(\"[data-title^='Table I:'] th:nth-child(2)\").textContent";
    assert_eq!(browser.execute(head, vec![]).await.unwrap(), "Cooperation (n = 1)");
    let update_ms = figure(&browser, "study_tables_after_trial_end_ms").await;
    eprintln!("the Study page's tables {update_ms:.0} ms after the trial's end mark");
    screenshot(&browser, "study-page").await;

    let points = "return [...document.querySelectorAll(\"[data-metric='completion_s'] [data-testid='strip-point']\")]
                  .map(p => [p.dataset.file, Number(p.dataset.start)])";
    let points = browser.execute(points, vec![]).await.unwrap();
    let [point] = points.as_array().unwrap().as_slice() else { panic!("one valid trial, one point: {points}") };
    let (file, start_s) = (point[0].as_str().unwrap().to_owned(), point[1].as_f64().unwrap());
    assert!(study.path().join(format!("{file}.mcap")).is_file(), "{file} is a session file of the study");
    let click = "document.querySelector(\"[data-metric='completion_s'] [data-testid='strip-point']\")
                 .dispatchEvent(new MouseEvent('click', {bubbles: true}))";
    browser.execute(click, vec![]).await.unwrap();
    let hash = wait_for_script(&browser, "return location.hash.startsWith('#/replay/') && location.hash", 10).await;
    assert_eq!(hash, format!("#/replay/{file}@{start_s:.3}"));
    wait_for_text(&browser, "replay-time", &format!("session {start_s:.2} s")).await;
    browser.close().await.unwrap();
}

#[tokio::test]
async fn a_questionnaire_link_from_the_page_opens_once_without_a_token_and_a_made_up_one_is_refused() {
    let study = tempfile::tempdir().unwrap();
    let plan = NewStudy { id: "pilot", participants: 1, trials: 1, systems: "cooperation,hit-it", order: "fixed" };
    new_study(study.path(), plan);
    let server = Server::start_with(&["--study", study.path().to_str().unwrap()]);
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    wait_for_text(&browser, "study-step", "next: P01").await;
    let due = "return document.querySelector(\"[data-testid='questionnaire-due']\") === null";
    assert_eq!(browser.execute(due, vec![]).await.unwrap(), true, "an observer is not told who owes answers");
    sign_in(&browser, &server).await;
    wait_for_text(&browser, "questionnaire-due", "P01 · Before the study").await;
    browser.find(Locator::Css(&by_test_id("questionnaire-link"))).await.unwrap().click().await.unwrap();
    let href = "return document.querySelector(\"[data-testid='questionnaire-url']\")?.href";
    let url = wait_for_script(&browser, href, 10).await.as_str().unwrap().to_owned();
    assert!(url.starts_with(&format!("http://{}/q/", server.address)), "{url}");
    screenshot(&browser, "questionnaire-due").await;

    // The participant's tablet: no token, only the link.
    let tablet = driver.browser().await;
    tablet.goto(&url).await.unwrap();
    for (item, value) in [("trust", 4), ("willingness", 2)] {
        let radio = format!("input[name='{item}'][value='{value}']");
        tablet.find(Locator::Css(&radio)).await.unwrap().click().await.unwrap();
    }
    screenshot(&tablet, "questionnaire").await;
    tablet.find(Locator::Css("button[type='submit']")).await.unwrap().click().await.unwrap();
    let message = "return document.querySelector('#message')?.textContent";
    let said = wait_for_script(&tablet, message, 10).await;
    assert!(said.as_str().unwrap().contains("2 answers recorded"), "{said}");
    tablet.goto(&url).await.unwrap();
    let said = wait_for_script(&tablet, message, 10).await;
    assert!(said.as_str().unwrap().contains("has been used"), "a second use: {said}");
    tablet.goto(&format!("http://{}/q/{}", server.address, "ab".repeat(16))).await.unwrap();
    let said = wait_for_script(&tablet, message, 10).await;
    assert!(said.as_str().unwrap().contains("no questionnaire link"), "a made-up link: {said}");
    tablet.close().await.unwrap();

    let answers = std::fs::read_to_string(study.path().join("answers.jsonl")).unwrap();
    let entries: Vec<Value> = answers.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let given: Vec<(&str, i64, &str)> = entries
        .iter()
        .map(|e| (e["item"].as_str().unwrap(), e["value"].as_i64().unwrap(), e["by"].as_str().unwrap()))
        .collect();
    assert_eq!(given, [("trust", 4, "participant (link)"), ("willingness", 2, "participant (link)")]);
    // Answered, it is no longer due.
    let gone = "return document.querySelector(\"[data-testid='questionnaire-due']\") === null";
    wait_for_script(&browser, gone, 10).await;
    browser.close().await.unwrap();
}

#[tokio::test]
async fn an_observer_cannot_change_thresholds() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    wait_for_script(&browser, "return document.querySelector(\"[data-field='align_dwell_s'] input.number\")", 10).await;
    let disabled = "return document.querySelector(\"[data-field='align_dwell_s'] input.number\").disabled \
                    && document.querySelector(\"[data-testid='apply']\").disabled";
    assert_eq!(browser.execute(disabled, vec![]).await.unwrap(), true, "read-only for observers");
    // Even a page tampered with gets a refusal from the server.
    let tamper = "const input = document.querySelector(\"[data-field='align_dwell_s'] input.number\");
                  input.disabled = false; input.value = '4'; input.dispatchEvent(new Event('change'));
                  const apply = document.querySelector(\"[data-testid='apply']\");
                  apply.disabled = false; apply.click();";
    browser.execute(tamper, vec![]).await.unwrap();
    let error =
        wait_for_script(&browser, "return document.querySelector(\"[data-testid='threshold-error']\").textContent", 10)
            .await;
    assert!(error.as_str().unwrap().contains("operator"), "{error}");
    assert_eq!(thresholds(&server).await["align_dwell_s"], 2.0);
    browser.close().await.unwrap();
}

#[tokio::test]
async fn e_stop_from_the_page_stops_the_robot() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    sim_time(&browser).await;
    browser.find(Locator::Css(&by_test_id("estop"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, "return document.querySelector(\"[data-testid='estopped']\")", 5).await;
    assert!(estopped(&server).await, "the server says the robot is stopped");
    // The event log says who stopped it, from where.
    let logged = "return [...document.querySelectorAll(\"[data-testid='event-log'] .action\")]\
        .some(a => a.textContent.startsWith('estop by observer@127.0.0.1:'))";
    wait_for_script(&browser, logged, 5).await;
    let mut client = server.connect().await;
    for _ in 0..5 {
        let state = client.next_of("state").await;
        assert_eq!(state["estopped"], true);
        assert!(state["joints"]["velocity"].as_array().unwrap().iter().all(|v| v == 0.0), "{state}");
    }
    browser.close().await.unwrap();
}

#[tokio::test]
async fn the_tree_lab_computes_what_tandem_track_prints() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "#/lab").await;
    let (tree, trajectory) = (example("it_tree.json"), example("trial.csv"));
    let upload = |id: &'static str, path: std::path::PathBuf| {
        let browser = browser.clone();
        async move {
            let input = browser.find(Locator::Css(&by_test_id(id))).await.unwrap();
            input.send_keys(path.to_str().unwrap()).await.unwrap();
        }
    };
    upload("tree-file", tree.clone()).await;
    upload("csv-file", trajectory.clone()).await;
    wait_for_script(&browser, "return document.querySelector(\"[data-testid='source-csv']\").checked", 10).await;
    browser.find(Locator::Css(&by_test_id("run"))).await.unwrap().click().await.unwrap();
    let lab_csv = wait_for_script(&browser, "return window.__tandem && window.__tandem.lab_csv", 20).await;

    let expected = tandem(&[&"track", &"--tree", &tree, &"--input", &trajectory]);
    assert_eq!(expected.code, 0, "{}", expected.stderr);
    let expected = expected.stdout;
    let (lab, cli): (Vec<&str>, Vec<&str>) = (lab_csv.as_str().unwrap().lines().collect(), expected.lines().collect());
    assert_eq!(lab[0], cli[0], "the same columns");
    assert_eq!(lab.len(), cli.len(), "the same samples");
    for (row, (a, b)) in lab.iter().zip(&cli).enumerate().skip(1) {
        for (x, y) in a.split(',').zip(b.split(',')) {
            let (x, y): (f64, f64) = (x.parse().unwrap(), y.parse().unwrap());
            assert!((x - y).abs() <= 1e-9, "row {row}: browser {x}, tandem track {y}");
        }
    }

    // Walking through the samples: jump to a time, then step.
    let jump = browser.find(Locator::Css(&by_test_id("jump"))).await.unwrap();
    jump.send_keys("2\u{E004}").await.unwrap();
    wait_for_script(&browser, "return document.querySelector(\"[data-testid='sample-t']\").textContent === '2.000'", 5)
        .await;
    let sample: u64 = text_of(&browser, "sample").await.parse().unwrap();
    browser.find(Locator::Css(&by_test_id("forward"))).await.unwrap().click().await.unwrap();
    let next: u64 = text_of(&browser, "sample").await.parse().unwrap();
    assert_eq!(next, sample + 1);
    let rows = browser.find_all(Locator::Css("[data-testid='node-table'] tbody tr")).await.unwrap();
    assert_eq!(rows.len(), 8, "prediction, likelihood, conditional and marginal of every node");
    screenshot(&browser, "lab").await;

    // A broken tree is refused inline.
    let broken = "const t = document.querySelector(\"[data-testid='tree-json']\");
                  t.value = '{\"name\": \"r\", \"children\": [}'; t.dispatchEvent(new Event('input'));";
    browser.execute(broken, vec![]).await.unwrap();
    let error =
        wait_for_script(&browser, "return document.querySelector(\"[data-testid='tree-error']\").textContent", 5).await;
    assert!(error.as_str().unwrap().contains("line 1"), "{error}");
    browser.close().await.unwrap();
}

#[tokio::test]
async fn the_page_says_when_the_server_is_gone_and_reconnects_when_it_returns() {
    let bind = format!("127.0.0.1:{}", support::browser::free_port());
    let server = Server::start_with(&["--bind", &bind]);
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    sim_time(&browser).await;
    drop(server);
    let banner =
        wait_for_script(&browser, "return document.querySelector(\"[data-testid='banner']\")?.textContent", 10).await;
    assert!(banner.as_str().unwrap().contains("unreachable"), "{banner}");
    assert_eq!(text_of(&browser, "connection").await, "disconnected");
    let _back = Server::start_with(&["--bind", &bind]);
    // Backoff tops out at 8 s: the page is back within that and a frame.
    wait_for_script(
        &browser,
        "return document.querySelector(\"[data-testid='connection']\").textContent === 'connected'",
        20,
    )
    .await;
    wait_for_script(&browser, "return !document.querySelector(\"[data-testid='banner']\")", 5).await;
    browser.close().await.unwrap();
}

#[tokio::test]
async fn the_page_greys_its_views_and_says_so_when_frames_stop() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    sim_time(&browser).await;
    // SIGSTOP: the socket stays open, nothing arrives (a stalled server).
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(server.child.id() as i32, libc::SIGSTOP) }, 0);
    let stopped = Instant::now();
    let banner =
        wait_for_script(&browser, "return document.querySelector(\"[data-testid='stale']\")?.textContent", 5).await;
    let shown_after = stopped.elapsed();
    assert!(banner.as_str().unwrap().contains("No data for"), "{banner}");
    assert!(shown_after < Duration::from_secs(1), "the banner took {shown_after:?}");
    let greyed = browser.execute("return document.querySelector('main').classList.contains('stale')", vec![]).await;
    assert_eq!(greyed.unwrap(), Value::Bool(true), "the views are greyed");
    screenshot(&browser, "live-stale").await;
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(server.child.id() as i32, libc::SIGCONT) }, 0);
    wait_for_script(&browser, "return !document.querySelector(\"[data-testid='stale']\")", 5).await;
    browser.close().await.unwrap();
}

/// The session time the replay page shows.
async fn replay_time(browser: &Client) -> f64 {
    let text = text_of(browser, "replay-time").await;
    text.trim_start_matches("session ").split(' ').next().unwrap().parse().unwrap()
}

async fn figure(browser: &Client, name: &str) -> f64 {
    let script = format!("return window.__tandem && window.__tandem.{name}");
    wait_for_script(browser, &script, 20).await.as_f64().unwrap()
}

/// Stops `recording` as Ctrl-C does (its session file then complete) and
/// returns the id of the one session in its folder.
fn stop_recording(mut recording: Server, folder: &std::path::Path) -> String {
    recording.signal("INT");
    recording.wait_for_exit(Duration::from_secs(15));
    drop(recording);
    let file = std::fs::read_dir(folder).unwrap().next().unwrap().unwrap().path();
    file.file_stem().unwrap().to_str().unwrap().to_owned()
}

#[tokio::test]
async fn a_recorded_session_replays_seeks_plays_at_2x_and_marks_what_if_differences() {
    // A minute of the workcell, recorded at ten times real time.
    let sessions = tempfile::tempdir().unwrap();
    let dir = sessions.path().to_str().unwrap();
    let recording = Server::start_with(&["--sessions", dir]);
    let _operator = recording.speed_up(10.0).await;
    tokio::time::sleep(Duration::from_secs(6)).await;
    let id = stop_recording(recording, sessions.path());

    let server = Server::start_with(&["--sessions", dir]);
    let driver = Driver::start();
    let browser = driver.browser().await;
    browser.goto(&format!("http://{}/#/replay", server.address)).await.unwrap();
    let open = by_test_id(&format!("open-{id}"));
    wait_for_script(&browser, &format!("return document.querySelector(\"{open}\")"), 20).await;
    browser.find(Locator::Css(&open)).await.unwrap().click().await.unwrap();
    figure(&browser, "replay_open_ms").await;
    let info = text_of(&browser, "replay-info").await;
    assert!(info.contains("1 trial(s)"), "{info}");
    let nodes = browser.find_all(Locator::Css(".tree-box .node .value")).await.unwrap();
    assert_eq!(nodes.len(), 8, "the live views draw the recorded frames");

    // Seek: jump to the fifth decision.
    let jumps = browser.find_all(Locator::Css(&by_test_id("event-jump"))).await.unwrap();
    assert!(jumps.len() >= 5, "a minute of work decides things: {} decisions", jumps.len());
    let label = jumps[4].text().await.unwrap();
    let event_s: f64 = label.split_whitespace().next().unwrap().parse().unwrap();
    jumps[4].click().await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while (replay_time(&browser).await - event_s).abs() > 0.01 {
        assert!(Instant::now() < deadline, "the cursor never reached {event_s} s");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // The frame shown is the one at the event (a trial's time is the session's in the first trial).
    let trial_time = "const t = document.querySelector(\"[data-testid='replay-time']\").textContent.split('trial time ')[1]; \
        return Math.abs(parseFloat(t) - EVENT) < 0.05";
    wait_for_script(&browser, &trial_time.replace("EVENT", &event_s.to_string()), 10).await;
    let seek_ms = figure(&browser, "replay_seek_ms").await;
    assert!(seek_ms > 0.0);
    // The event log shows who did what, from the session's index: the
    // operator's speed-up before the recording's first decision.
    let logged = "return [...document.querySelectorAll(\"[data-testid='event-log'] .action\")]\
        .some(a => a.textContent.startsWith('sim_control by operator@127.0.0.1:'))";
    wait_for_script(&browser, logged, 10).await;

    // Play at 2x: the session clock runs twice as fast as the wall clock.
    // Both are read in the page, half a second after play and two seconds
    // later: WebDriver's round trips (a second or more on a busy machine)
    // are in neither.
    let speed = browser.find(Locator::Css(&by_test_id("speed"))).await.unwrap();
    speed.select_by_value("2").await.unwrap();
    let play_for_2_s = "const done = arguments[arguments.length - 1]; \
        const session = () => parseFloat(document.querySelector(\"[data-testid='replay-time']\").textContent\
            .replace(/^session /, '').split(' ')[0]); \
        const play = document.querySelector(\"[data-testid='play']\"); \
        play.click(); \
        setTimeout(() => { \
            const [s0, w0] = [session(), performance.now()]; \
            setTimeout(() => { \
                const [s1, w1] = [session(), performance.now()]; \
                play.click(); \
                done([s1 - s0, (w1 - w0) / 1000]); \
            }, 2000); \
        }, 500);";
    let measured = browser.execute_async(play_for_2_s, vec![]).await.unwrap();
    let (advanced, wall) = (measured[0].as_f64().unwrap(), measured[1].as_f64().unwrap());
    assert!((advanced / wall - 2.0).abs() < 0.5, "2x: {advanced:.2} s of session in {wall:.2} s of wall time");
    browser.find(Locator::Css(&by_test_id("step"))).await.unwrap().click().await.unwrap();

    // What-if: unchanged, the re-run of the whole session makes every
    // recorded decision exactly.
    browser.find(Locator::Css(&by_test_id("whatif-run"))).await.unwrap().click().await.unwrap();
    let summary =
        wait_for_script(&browser, "return document.querySelector(\"[data-testid='whatif-summary']\")?.textContent", 30)
            .await;
    let exactly = format!("1 trial(s): the re-run makes the recorded decisions exactly ({} of them)", jumps.len());
    assert!(summary.as_str().unwrap().starts_with(&exactly), "{summary}, not {exactly}");
    // A longer alignment dwell changes them, and the differences are marked.
    let field = browser.find(Locator::Css(&by_test_id("whatif-align_dwell_s"))).await.unwrap();
    field.clear().await.unwrap();
    field.send_keys("4.5\u{E004}").await.unwrap();
    browser.find(Locator::Css(&by_test_id("whatif-run"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, "return document.querySelectorAll(\"[data-testid='difference-mark']\").length > 0", 30)
        .await;
    let listed = browser.find_all(Locator::Css(&by_test_id("difference"))).await.unwrap();
    assert!(!listed.is_empty());
    let first = listed[0].text().await.unwrap();
    assert!(["gained", "lost", "earlier", "later", "caught", "missed"].iter().any(|w| first.contains(w)), "{first}");
    screenshot(&browser, "replay").await;

    // The same session from a local file: read by Blob slices, no server.
    let local = sessions.path().join(format!("{id}.mcap"));
    let input = browser.find(Locator::Css(&by_test_id("open-file"))).await.unwrap();
    input.send_keys(local.to_str().unwrap()).await.unwrap();
    let script = format!(
        "return document.querySelector(\"[data-testid='replay-info']\")?.textContent.startsWith('{id}.mcap: ')"
    );
    wait_for_script(&browser, &script, 20).await;
    let info = text_of(&browser, "replay-info").await;
    assert!(info.contains("1 trial(s)"), "{info}");
    browser.close().await.unwrap();
}

#[tokio::test]
async fn a_session_in_parts_lists_together_and_a_later_part_opens_on_the_session_clock_and_reruns_exactly() {
    // A minute of the workcell at ten times real time, a part every 20 s.
    let sessions = tempfile::tempdir().unwrap();
    let dir = sessions.path().to_str().unwrap();
    let mut recording = Server::start_with(&["--sessions", dir, "--session-part-s", "20"]);
    let _operator = recording.speed_up(10.0).await;
    tokio::time::sleep(Duration::from_secs(6)).await;
    recording.signal("INT");
    recording.wait_for_exit(Duration::from_secs(15));
    drop(recording);

    let server = Server::start_with(&["--sessions", dir]);
    let (_, listed) = server.http("GET", "/api/sessions", &[], "").await;
    let listed: Vec<Value> = serde_json::from_str(&listed).unwrap();
    // The later part with the most decisions.
    let later = listed.iter().filter(|s| s["part"]["number"].as_u64().unwrap_or(0) > 1);
    let part = later.max_by_key(|s| s["indexed_decisions"].as_u64()).expect("a session of several parts");
    let (id, session) = (part["id"].as_str().unwrap(), part["part"]["session"].as_str().unwrap());
    let from_s = part["part"]["from_s"].as_f64().unwrap();
    let decisions = part["indexed_decisions"].as_u64().unwrap();
    assert!(decisions >= 1 && from_s >= 19.9, "{part}");

    let driver = Driver::start();
    let browser = driver.browser().await;
    browser.goto(&format!("http://{}/#/replay", server.address)).await.unwrap();
    let group = by_test_id(&format!("session-{session}"));
    let heading =
        wait_for_script(&browser, &format!("return document.querySelector(\"{group}\")?.textContent"), 20).await;
    // (The server that shows them records a session of its own beside them.)
    let parts = listed.iter().filter(|s| s["part"]["session"] == session).count();
    assert!(parts >= 3, "{listed:?}");
    assert!(heading.as_str().unwrap().starts_with(&format!("{session}: {parts} parts")), "{heading}");
    let open = by_test_id(&format!("open-{id}"));
    browser.find(Locator::Css(&open)).await.unwrap().click().await.unwrap();
    figure(&browser, "replay_open_ms").await;
    // It opens at its own start, on the session's clock (its first frame,
    // shown), with its decisions.
    let at = replay_time(&browser).await;
    assert!(at > from_s && at < from_s + 0.1, "opens at {at} s, its part from {from_s} s");
    let mode = "const t = document.querySelector('.workcell-panel')?.textContent; \
        return t && t.includes('mode: ') && !t.includes('mode: –')";
    wait_for_script(&browser, mode, 10).await;
    let time = text_of(&browser, "replay-time").await;
    let trial_s = time.split("trial time ").nth(1).map(|t| t.trim_end_matches(" s").parse::<f64>());
    assert!(matches!(trial_s, Some(Ok(_))), "a frame's trial time: {time}");
    let jumps = browser.find_all(Locator::Css(&by_test_id("event-jump"))).await.unwrap();
    assert_eq!(jumps.len() as u64, decisions);
    // What-if re-runs the session from its first part: this part's
    // decisions come out exactly.
    browser.find(Locator::Css(&by_test_id("whatif-run"))).await.unwrap().click().await.unwrap();
    let summary =
        wait_for_script(&browser, "return document.querySelector(\"[data-testid='whatif-summary']\")?.textContent", 30)
            .await;
    let exactly = format!("the re-run makes the recorded decisions exactly ({decisions} of them)");
    assert!(summary.as_str().unwrap().contains(&exactly), "{summary}, not {exactly}");
    screenshot(&browser, "replay-part").await;
    // The session's study is corrected as one: every part's.
    browser.goto(&format!("http://{}/#/", server.address)).await.unwrap();
    sign_in(&browser, &server).await;
    browser.goto(&format!("http://{}/#/replay", server.address)).await.unwrap();
    let edit = by_test_id(&format!("edit-session-study-{session}"));
    wait_for_script(&browser, &format!("return document.querySelector(\"{edit}\")"), 20).await;
    browser.find(Locator::Css(&edit)).await.unwrap().click().await.unwrap();
    browser.find(Locator::Css(&by_test_id("edit-participant"))).await.unwrap().send_keys("P11").await.unwrap();
    browser.find(Locator::Css(&by_test_id("save-study"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, &format!("session-study-{session}"), "P11").await;
    let (_, listed) = server.http("GET", "/api/sessions", &[], "").await;
    let listed: Vec<Value> = serde_json::from_str(&listed).unwrap();
    let studies: Vec<&Value> =
        listed.iter().filter(|s| s["part"]["session"] == session).map(|s| &s["study"]["participant"]).collect();
    assert!(studies.len() == parts && studies.iter().all(|p| *p == "P11"), "{studies:?}");
    browser.close().await.unwrap();
}

/// The replay page of the session `server` is recording, opened `after`
/// it began: the browser (and the driver it lives in) and the session's id.
/// The id of the session (or part) `server` is recording now.
async fn session_being_recorded(server: &Server) -> String {
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    let health: Value = serde_json::from_str(&health).unwrap();
    health["recording"]["session"].as_str().expect("a session is being recorded").to_owned()
}

async fn open_the_session_being_recorded(server: &Server, after: Duration) -> (Driver, Client, String) {
    let id = session_being_recorded(server).await;
    tokio::time::sleep(after).await;
    let driver = Driver::start();
    let browser = driver.browser().await;
    browser.goto(&format!("http://{}/#/replay/{id}", server.address)).await.unwrap();
    figure(&browser, "replay_open_ms").await;
    (driver, browser, id)
}

#[tokio::test]
async fn the_session_being_recorded_opens_follows_live_and_seeks_back() {
    let server = Server::start();
    let (_driver, browser, id) = open_the_session_being_recorded(&server, Duration::from_secs(3)).await;
    let info = text_of(&browser, "replay-info").await;
    assert!(info.starts_with(&format!("{id}: ")) && !info.contains("read whole"), "opened by its summary: {info}");
    assert!(replay_time(&browser).await < 0.5, "it opens at the start");

    // Follow live: the cursor goes to the end, and stays there as it grows.
    let follow = browser.find(Locator::Css(&by_test_id("follow-live"))).await.expect("offered for a live session");
    follow.click().await.unwrap();
    assert_eq!(follow.prop("checked").await.unwrap().as_deref(), Some("true"));
    let started = Instant::now();
    let first = wait_until(&browser, |t| t > 2.0, "the cursor reaches the live end").await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let later = replay_time(&browser).await;
    let wall = started.elapsed().as_secs_f64();
    assert!(later > first + 1.5, "following: {first:.2} s, then {later:.2} s after {wall:.1} s of wall time");
    let grown = text_of(&browser, "replay-info").await;
    assert_ne!(grown, info, "the session's length grows on the page");

    // Back: a click on the timeline's first tenth, and the cursor stays.
    let click = format!(
        "const svg = document.querySelector(\"{}\"); const r = svg.getBoundingClientRect(); \
         svg.dispatchEvent(new MouseEvent('click', {{ clientX: r.left + r.width * 0.05, clientY: r.top + 5, bubbles: true }}));",
        by_test_id("timeline")
    );
    browser.execute(&click, vec![]).await.unwrap();
    let back = wait_until(&browser, |t| t < first, "the cursor goes back").await;
    let follow = browser.find(Locator::Css(&by_test_id("follow-live"))).await.unwrap();
    assert_eq!(follow.prop("checked").await.unwrap().as_deref(), Some("false"), "a seek stops following");
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!((replay_time(&browser).await - back).abs() < 1e-6, "the cursor stays where it was put");
    browser.close().await.unwrap();
}

#[tokio::test]
async fn following_a_session_that_rolls_over_goes_on_into_its_next_part() {
    // Parts of 8 s: an open that is still reading when its part ends is
    // refused (the file it pinned is gone), and opening takes seconds on a
    // busy machine.
    let server = Server::start_with(&["--session-part-s", "8"]);
    let (_driver, browser, id) = open_the_session_being_recorded(&server, Duration::from_millis(1500)).await;
    browser.find(Locator::Css(&by_test_id("follow-live"))).await.unwrap().click().await.unwrap();
    // The first part ends about 8 s in; the page opens the second, and follows it.
    let second = format!(
        "return document.querySelector(\"[data-testid='replay-info']\")?.textContent.startsWith('{id}-part2: ')"
    );
    wait_for_script(&browser, &second, 20).await;
    let follow = browser.find(Locator::Css(&by_test_id("follow-live"))).await.unwrap();
    assert_eq!(follow.prop("checked").await.unwrap().as_deref(), Some("true"), "still following");
    let first = wait_until(&browser, |t| t > 8.0, "the cursor goes on past the first part").await;
    // It keeps following: a second on, within part 2 (however loaded the machine).
    let later = wait_until(&browser, |t| t > first + 1.0, "the cursor follows part 2").await;
    assert!(later < 16.5, "following part 2: {first:.2} s, then {later:.2} s");
    browser.close().await.unwrap();
}

#[tokio::test]
async fn an_open_whose_part_ends_while_it_reads_opens_again_by_itself() {
    // Parts of 12 s: the page is loaded and the open held well before the
    // first part ends, even on a busy machine.
    let server = Server::start_with(&["--session-part-s", "12"]);
    let id = session_being_recorded(&server).await;
    let driver = Driver::start();
    let browser = driver.browser().await;
    browser.goto(&format!("http://{}/#/replay", server.address)).await.unwrap();
    let open = by_test_id(&format!("open-{id}"));
    wait_for_script(&browser, &format!("return document.querySelector(\"{open}\")"), 20).await;
    // Hold the open's reads of the view it pinned (`?size=`) until its part
    // has ended: the view is then a complete file of another size (412).
    let hold = "window.__held = []; window.__file_statuses = []; const real = window.fetch.bind(window); \
        window.fetch = (request, init) => { \
          const url = typeof request === 'string' ? request : request.url; \
          const go = () => real(request, init).then(r => { \
            if (url.includes('/file')) window.__file_statuses.push(r.status); return r; }); \
          if (url.includes('?size=') && !window.__released) \
            return new Promise(resolve => window.__held.push(() => resolve(go()))); \
          return go(); }; \
        window.__release = () => { window.__released = true; window.__held.splice(0).forEach(f => f()); };";
    browser.execute(hold, vec![]).await.unwrap();
    browser.find(Locator::Css(&open)).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, "return window.__held.length > 0", 20).await;
    let still = session_being_recorded(&server).await;
    assert_eq!(still, id, "the open was held while its part was still being recorded");
    let deadline = Instant::now() + Duration::from_secs(30);
    while session_being_recorded(&server).await == id {
        assert!(Instant::now() < deadline, "the first part never ended");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    browser.execute("window.__release()", vec![]).await.unwrap();
    figure(&browser, "replay_open_ms").await;
    let statuses = browser.execute("return window.__file_statuses", vec![]).await.unwrap();
    assert!(statuses.as_array().unwrap().contains(&Value::from(412)), "the pinned read was refused: {statuses}");
    let info = text_of(&browser, "replay-info").await;
    assert!(info.starts_with(&format!("{id}: ")), "the ended part opened: {info}");
    let error = browser.execute("return document.querySelector(\"[data-testid='replay-error']\")?.textContent", vec![]);
    assert_eq!(error.await.unwrap(), Value::Null, "no error is shown");
    browser.close().await.unwrap();
}

/// The replay cursor's session time once `wanted` holds of it (10 s at most).
async fn wait_until(browser: &Client, wanted: impl Fn(f64) -> bool, what: &str) -> f64 {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let t = replay_time(browser).await;
        if wanted(t) {
            return t;
        }
        assert!(Instant::now() < deadline, "{what}: still {t:.2} s");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The first chunk index of a session's summary that indexes messages (the
/// first chunk holds only the schemas and channels) made to say that its
/// chunk unpacks to 100 bytes more than the compressed bytes it stores: the
/// chunk then disagrees with its index. (On an uncompressed chunk, mcap's
/// indexed reader panicked on it, trapping the whole wasm app.)
fn with_lying_chunk_index(mut bytes: Vec<u8>) -> Vec<u8> {
    let u32_at = |b: &[u8], at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize;
    let u64_at = |b: &[u8], at: usize| u64::from_le_bytes(b[at..at + 8].try_into().unwrap());
    // Chunk index: start and end times, chunk offset and length, the message
    // index offsets (a map), their length, compression, then the two sizes.
    let mut at = 8;
    while bytes[at] != 0x08 || u32_at(&bytes, at + 9 + 32) == 0 {
        at += 9 + u64_at(&bytes, at + 1) as usize;
    }
    let mut field = at + 9 + 32;
    field += 4 + u32_at(&bytes, field) + 8;
    field += 4 + u32_at(&bytes, field);
    let compressed = u64_at(&bytes, field);
    bytes[field + 8..field + 16].copy_from_slice(&(compressed + 100).to_le_bytes());
    bytes
}

#[tokio::test]
async fn corrupted_sessions_show_an_error_and_the_live_page_still_stops_the_robot() {
    let sessions = tempfile::tempdir().unwrap();
    let dir = sessions.path().to_str().unwrap();
    let recording = Server::start_with(&["--sessions", dir]);
    tokio::time::sleep(Duration::from_secs(3)).await;
    let good = sessions.path().join(format!("{}.mcap", stop_recording(recording, sessions.path())));
    let bytes = std::fs::read(&good).unwrap();
    std::fs::remove_file(&good).unwrap();
    let mut cut = bytes[..bytes.len() * 2 / 3].to_vec();
    // A file cut short whose last whole record claims to be 2^40 bytes long.
    let claim = cut.len() - 4096;
    cut[claim..claim + 8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    let corrupted = [
        ("session-lying-index", with_lying_chunk_index(bytes.clone())),
        ("session-cut-short", cut),
        ("session-garbage", (0..20_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect()),
    ];
    for (id, bytes) in &corrupted {
        std::fs::write(sessions.path().join(format!("{id}.mcap")), bytes).unwrap();
    }

    let server = Server::start_with(&["--sessions", dir]);
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    sim_time(&browser).await;
    browser.goto(&format!("http://{}/#/replay", server.address)).await.unwrap();
    let mut said = std::collections::BTreeMap::new();
    for (id, _) in &corrupted {
        let open = by_test_id(&format!("open-{id}"));
        let listed = format!("return document.querySelector(\"{open}\")");
        if !wait_for_script_or_none(&browser, &listed, 30).await {
            continue; // not listed at all: also no harm done
        }
        browser.find(Locator::Css(&open)).await.unwrap().click().await.unwrap();
        // An error, or this file's own info line (the last file's may still show).
        let shown = "const e = document.querySelector(\"[data-testid='replay-error']\"); \
            const info = document.querySelector(\"[data-testid='replay-info']\"); \
            return (e && 'error: ' + e.textContent) || (info && info.textContent.startsWith('ID:') && info.textContent)";
        let text = wait_for_script(&browser, &shown.replace("ID", id), 30).await.as_str().unwrap().to_owned();
        println!("{id}: {text}");
        said.insert(*id, text);
    }
    let lying = &said["session-lying-index"];
    assert!(lying.starts_with("error: ") && lying.contains("chunk"), "the lying index is reported: {lying}");
    // A file cut short is read up to its damage (the record that claims 2^40 bytes).
    let cut = &said["session-cut-short"];
    assert!(cut.starts_with("session-cut-short: ") && cut.contains("read whole"), "the file cut short opens: {cut}");
    assert!(said.get("session-garbage").is_none_or(|s| s.starts_with("error: ")), "{said:?}");

    // The same wasm instance still runs the live page, and its e-stop works.
    browser.find(Locator::Css("a[href='#/']")).await.unwrap().click().await.unwrap();
    sim_time(&browser).await;
    browser.find(Locator::Css(&by_test_id("estop"))).await.unwrap().click().await.unwrap();
    wait_for_script(&browser, "return document.querySelector(\"[data-testid='estopped']\")", 5).await;
    assert!(estopped(&server).await, "the server says the robot is stopped");
    browser.close().await.unwrap();
}

/// Whether `script` returns something truthy within `seconds` (a session
/// that does not inspect may not be listed at all, which is also right).
async fn wait_for_script_or_none(browser: &Client, script: &str, seconds: u64) -> bool {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    while Instant::now() < deadline {
        let value = browser.execute(script, vec![]).await.unwrap();
        if !value.is_null() && value != Value::Bool(false) {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    false
}

// ------------------------------------------------------------- page quality

/// The window sizes every page must fit (issue 18): laptops to 1440p.
const WINDOW_SIZES: [(u32, u32); 4] = [(1280, 800), (1440, 900), (1920, 1080), (2560, 1440)];

/// What does not fit on the page now: horizontal overflow of the document,
/// any element of the main panels whose content is wider than its box, and
/// any text of a diagram outside the diagram. Empty when everything fits.
const WHAT_DOES_NOT_FIT: &str = r#"
    const bad = [];
    const name = el => el.tagName.toLowerCase() + (el.className && el.className.baseVal === undefined && el.className
        ? '.' + el.className.split(' ').join('.') : '') + (el.dataset && el.dataset.testid ? `[${el.dataset.testid}]` : '');
    const root = document.documentElement;
    if (root.scrollWidth > window.innerWidth) bad.push(`the page is ${root.scrollWidth} px wide in ${window.innerWidth}`);
    for (const el of document.querySelectorAll('main .panel, main .panel *')) {
        if (el instanceof SVGElement && !(el instanceof SVGSVGElement)) continue;
        if (getComputedStyle(el).display === 'inline' || el.clientWidth === 0) continue;
        if (el.scrollWidth > el.clientWidth + 1) bad.push(`${name(el)}: content ${el.scrollWidth} px in ${el.clientWidth}`);
    }
    for (const svg of document.querySelectorAll('main svg')) {
        const box = svg.getBoundingClientRect();
        for (const text of svg.querySelectorAll('text')) {
            const r = text.getBoundingClientRect();
            if (r.width === 0) continue;
            if (r.left < box.left - 1 || r.right > box.right + 1 || r.top < box.top - 1 || r.bottom > box.bottom + 1)
                bad.push(`${name(svg)}: "${text.textContent}" outside the diagram`);
        }
    }
    return bad;
"#;

/// Every page, as (name, URL hash, a selector that shows it is drawn), the
/// replay opened on `session`.
fn every_page(session: &str) -> Vec<(&'static str, String, &'static str)> {
    vec![
        ("live", String::new(), "[data-testid='sim-time']"),
        ("lab", "#/lab".to_owned(), ".lab-tree"),
        ("replay", format!("#/replay/{session}"), ".tree-box .node"),
    ]
}

/// Goes to the page at `hash` and waits until `ready` matches.
async fn show_page(browser: &Client, server: &Server, hash: &str, ready: &str) {
    browser.goto(&format!("http://{}/{hash}", server.address)).await.unwrap();
    wait_for_script(browser, &format!("return document.querySelector({ready:?})"), 30).await;
}

/// Sets the browser's viewport to `width` × `height` CSS pixels.
async fn resize(browser: &Client, width: u32, height: u32) {
    let inner = "return [window.innerWidth, window.innerHeight]";
    let mut size = (width, height);
    let mut got = (0, 0);
    // The window has decorations even headless: grow it by what they take.
    // A busy machine may report the old viewport for a moment: a few tries.
    for _ in 0..5 {
        browser.set_window_size(size.0, size.1).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let viewport = browser.execute(inner, vec![]).await.unwrap();
        got = (viewport[0].as_u64().unwrap() as u32, viewport[1].as_u64().unwrap() as u32);
        if got == (width, height) {
            return;
        }
        size = (size.0 + width - got.0, size.1 + height - got.1);
    }
    panic!(
        "the viewport never became {width}×{height}: it is {}×{} in a window of {}×{}",
        got.0, got.1, size.0, size.1
    );
}

#[tokio::test]
async fn every_page_fits_its_window_at_four_sizes() {
    let sessions = tempfile::tempdir().unwrap();
    let server = Server::start_with(&["--sessions", sessions.path().to_str().unwrap()]);
    let (_driver, browser, id) = open_the_session_being_recorded(&server, Duration::from_secs(3)).await;
    let mut failures = Vec::new();
    for (page, hash, ready) in every_page(&id) {
        show_page(&browser, &server, &hash, ready).await;
        for (width, height) in WINDOW_SIZES {
            resize(&browser, width, height).await;
            // Two frames for the layout to settle after the resize.
            tokio::time::sleep(Duration::from_millis(400)).await;
            let bad = browser.execute(WHAT_DOES_NOT_FIT, vec![]).await.unwrap();
            for what in bad.as_array().unwrap() {
                failures.push(format!("{page} at {width}×{height}: {}", what.as_str().unwrap()));
            }
            if page == "live" {
                screenshot(&browser, &format!("fit-{page}-{width}x{height}")).await;
            }
        }
    }
    assert!(failures.is_empty(), "{} things do not fit:\n{}", failures.len(), failures.join("\n"));
    browser.close().await.unwrap();
}

async fn estopped(server: &Server) -> bool {
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    serde_json::from_str::<Value>(&health).unwrap()["estopped"].as_bool().unwrap()
}

#[tokio::test]
async fn the_estop_key_stops_the_robot_from_every_page_even_inside_a_text_field() {
    let sessions = tempfile::tempdir().unwrap();
    let server = Server::start_with(&["--sessions", sessions.path().to_str().unwrap()]);
    let mut operator = server.speed_up(1.0).await;
    let (_driver, browser, id) = open_the_session_being_recorded(&server, Duration::from_secs(2)).await;
    // Typed into a text field where the page has one: the lab's tree, the
    // live page's operator token.
    let pages = [
        ("replay", format!("#/replay/{id}"), "body"),
        ("lab", "#/lab".to_owned(), "[data-testid='tree-json']"),
        ("live", String::new(), "[data-testid='token']"),
    ];
    for (n, (page, hash, target)) in pages.iter().enumerate() {
        browser.goto(&format!("http://{}/{hash}", server.address)).await.unwrap();
        wait_for_script(
            &browser,
            "return document.querySelector(\"[data-testid='connection']\")?.textContent === 'connected'",
            30,
        )
        .await;
        assert!(!estopped(&server).await, "running before the key on the {page} page");
        let target = browser.find(Locator::Css(target)).await.unwrap();
        target.send_keys(&char::from(fantoccini::key::Key::Escape).to_string()).await.unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        while !estopped(&server).await {
            assert!(Instant::now() < deadline, "Esc did not stop the robot from the {page} page");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let reply = operator.command(serde_json::json!({"type": "resume", "id": 10 + n})).await;
        assert_eq!(reply["ok"], true, "{reply}");
    }
    browser.close().await.unwrap();
}

#[tokio::test]
async fn the_page_loads_with_a_favicon_and_a_compressed_bundle() {
    let server = Server::start();
    let driver = Driver::start();
    let browser = open(&server, &driver, "").await;
    // Every request the page made succeeded (the favicon's too), and the
    // bundle came compressed: fewer bytes on the wire than in the file.
    let entries = "return performance.getEntriesByType('resource').map(e => \
        [e.name, e.responseStatus, e.transferSize, e.encodedBodySize, e.decodedBodySize])";
    let entries = wait_for_script(&browser, entries, 10).await;
    let mut wasm = None;
    for entry in entries.as_array().unwrap() {
        let (name, status) = (entry[0].as_str().unwrap(), entry[1].as_u64().unwrap());
        assert!(status == 200 || status == 101, "{name} answered {status}");
        if name.ends_with(".wasm") {
            wasm = Some((entry[3].as_f64().unwrap(), entry[4].as_f64().unwrap()));
        }
    }
    let (encoded, decoded) = wasm.expect("the page loaded the wasm bundle");
    assert!(encoded < decoded / 2.0, "the bundle came as {encoded} bytes of {decoded}");
    let favicon = "return document.querySelector('link[rel=icon]')?.href";
    let href = wait_for_script(&browser, favicon, 5).await;
    let path = href.as_str().unwrap().split(&server.address).nth(1).unwrap().to_owned();
    let (status, head, body) = server.http_bytes("GET", &path, &[], "").await;
    assert_eq!(status, 200, "{path}");
    assert!(head.to_ascii_lowercase().contains("content-type: image/svg+xml"), "{head}");
    assert!(String::from_utf8(body).unwrap().contains("<svg"));
    // Brotli where the client takes it, gzip else, as files built beside
    // the bundle; the type is the bundle's own.
    for (accepts, sent) in [("br, gzip", "br"), ("gzip", "gzip")] {
        let headers = [("Accept-Encoding", accepts)];
        let (status, head, body) = server.http_bytes("GET", "/pkg/tandem_web_bg.wasm", &headers, "").await;
        let head = head.to_ascii_lowercase();
        assert_eq!(status, 200);
        assert!(head.contains(&format!("content-encoding: {sent}")), "{head}");
        assert!(head.contains("content-type: application/wasm"), "{head}");
        assert!((body.len() as f64) < decoded / 2.0, "{sent}: {} bytes", body.len());
    }
    // A file the UI does not have is 404, not "the UI is not built".
    assert_eq!(server.http("GET", "/favicon.ico", &[], "").await.0, 404);
    browser.close().await.unwrap();
}

/// axe-core's serious and critical violations on the page shown now, one
/// line each: the rule, what it says, and where.
async fn accessibility_violations(browser: &Client) -> Vec<String> {
    let axe = support::repo().join("target/npm/node_modules/axe-core/axe.min.js");
    let axe = std::fs::read_to_string(&axe).expect("axe-core is installed (scripts/setup.sh: target/npm)");
    browser.execute(&axe, vec![]).await.unwrap();
    let run = "const done = arguments[arguments.length - 1]; \
        axe.run(document, { resultTypes: ['violations'] }).then(r => done(r.violations \
            .filter(v => v.impact === 'serious' || v.impact === 'critical') \
            .map(v => `${v.impact} ${v.id}: ${v.help} at ${v.nodes.map(n => n.target.join(' ')).slice(0, 5).join(', ')}`)), \
            e => done([`axe failed: ${e}`]))";
    let found = browser.execute_async(run, vec![]).await.unwrap();
    found.as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_owned()).collect()
}

#[tokio::test]
async fn every_page_passes_axe_core_with_no_serious_violation() {
    let sessions = tempfile::tempdir().unwrap();
    let server = Server::start_with(&["--sessions", sessions.path().to_str().unwrap()]);
    let (_driver, browser, id) = open_the_session_being_recorded(&server, Duration::from_secs(3)).await;
    let mut pages = every_page(&id);
    pages.insert(2, ("replay list", "#/replay".to_owned(), "table.sessions"));
    let mut failures = Vec::new();
    for (page, hash, ready) in pages {
        show_page(&browser, &server, &hash, ready).await;
        failures.extend(accessibility_violations(&browser).await.into_iter().map(|v| format!("{page}: {v}")));
    }
    assert!(failures.is_empty(), "{} violations:\n{}", failures.len(), failures.join("\n"));
    browser.close().await.unwrap();
}

/// Signs the page in as the operator (on the live page).
async fn sign_in(browser: &Client, server: &Server) {
    browser.find(Locator::Css(&by_test_id("token"))).await.unwrap().send_keys(&server.token).await.unwrap();
    browser.find(Locator::Css(&by_test_id("sign-in"))).await.unwrap().click().await.unwrap();
    wait_for_script(browser, "return document.querySelector(\"[data-testid='role']\").textContent === 'operator'", 10)
        .await;
}

/// Waits until the element `test_id` says `wanted` (within 20 s).
async fn wait_for_text(browser: &Client, test_id: &str, wanted: &str) {
    let script = format!("return document.querySelector({:?})?.textContent.includes({wanted:?})", by_test_id(test_id));
    if !wait_for_script_or_none(browser, &script, 20).await {
        panic!("{test_id} never said {wanted:?}: it says {:?}", text_of(browser, test_id).await);
    }
}

#[tokio::test]
async fn the_study_and_a_note_made_with_its_key_survive_a_restart_and_the_note_is_a_mark_to_jump_to() {
    use fantoccini::actions::{InputSource, KeyAction, KeyActions};
    let sessions = tempfile::tempdir().unwrap();
    let dir = sessions.path().to_str().unwrap();
    let recording = Server::start_with(&["--sessions", dir]);
    let driver = Driver::start();
    let browser = open(&recording, &driver, "").await;
    sign_in(&browser, &recording).await;
    for (field, value) in [("study-participant", "P07"), ("study-condition", "hit_itvt"), ("study-trial", "3")] {
        browser.find(Locator::Css(&by_test_id(field))).await.unwrap().send_keys(value).await.unwrap();
    }
    browser.find(Locator::Css(&by_test_id("set-study"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, "study-in-force", "P07 · hit_itvt · trial 3").await;
    while sim_time(&browser).await < 2.0 {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // The note key, pressed on the page (not in a field), takes the moment
    // on screen and puts the cursor in the note field.
    browser.execute("document.activeElement.blur()", vec![]).await.unwrap();
    let key =
        KeyActions::new("keyboard".into()).then(KeyAction::Down { value: 'n' }).then(KeyAction::Up { value: 'n' });
    browser.perform_actions(key).await.unwrap();
    wait_for_text(&browser, "note-moment", "at ").await;
    let moment = text_of(&browser, "note-moment").await;
    let at: f64 = moment.trim_start_matches("at ").trim_end_matches(" s").parse().unwrap();
    assert!(at >= 2.0, "{moment}");
    let focused = browser.execute("return document.activeElement.dataset.testid", vec![]).await.unwrap();
    assert_eq!(focused, "note-text");
    // Typing takes a while; the note keeps the moment of the key.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let typed = browser.find(Locator::Css(&by_test_id("note-text"))).await.unwrap();
    typed.send_keys("part dropped\u{E007}").await.unwrap(); // then Enter
    wait_for_text(&browser, "event-log", &format!("{at:.2} s note: part dropped (operator@")).await;
    browser.close().await.unwrap();
    tokio::time::sleep(Duration::from_millis(1200)).await;
    let id = stop_recording(recording, sessions.path());

    // Another server on the same folder: the list shows the study, an
    // operator corrects it, and the note is a mark on the timeline.
    let server = Server::start_with(&["--sessions", dir]);
    let browser = open(&server, &driver, "").await;
    sign_in(&browser, &server).await;
    browser.goto(&format!("http://{}/#/replay", server.address)).await.unwrap();
    wait_for_text(&browser, &format!("study-{id}"), "P07 · hit_itvt · trial 3").await;
    browser.find(Locator::Css(&by_test_id(&format!("edit-study-{id}")))).await.unwrap().click().await.unwrap();
    let participant = browser.find(Locator::Css(&by_test_id("edit-participant"))).await.unwrap();
    participant.clear().await.unwrap();
    participant.send_keys("P08").await.unwrap();
    browser.find(Locator::Css(&by_test_id("save-study"))).await.unwrap().click().await.unwrap();
    wait_for_text(&browser, &format!("study-{id}"), "P08 · hit_itvt · trial 3").await;
    let (_, listed) = server.http("GET", &format!("/api/sessions/{id}"), &[], "").await;
    assert_eq!(serde_json::from_str::<Value>(&listed).unwrap()["study"]["participant"], "P08", "{listed}");

    browser.find(Locator::Css(&by_test_id(&format!("open-{id}")))).await.unwrap().click().await.unwrap();
    figure(&browser, "replay_open_ms").await;
    let marks = browser.find_all(Locator::Css(&by_test_id("note-mark"))).await.unwrap();
    assert_eq!(marks.len(), 1, "one note, one mark");
    // Away first, then to the note by its mark.
    browser.find(Locator::Css(&by_test_id("play"))).await.unwrap().click().await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    browser.find(Locator::Css(&by_test_id("play"))).await.unwrap().click().await.unwrap();
    marks[0].click().await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while (replay_time(&browser).await - at).abs() > 0.01 {
        assert!(Instant::now() < deadline, "the mark did not jump to {at} s: at {}", replay_time(&browser).await);
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    wait_for_text(&browser, "event-log", "note: part dropped").await;
    wait_for_text(&browser, "notes", &format!("{at:.2} s  note: part dropped")).await;
    screenshot(&browser, "replay-note").await;
    browser.close().await.unwrap();
}
