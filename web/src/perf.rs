//! Measurements the browser tests read: time to the first state on screen,
//! and how long each frame takes from receipt to a finished DOM update.
//!
//! They are published on `window.__tandem` (`first_state_ms`, `frame_ms`,
//! the last 300 frame times), so that a test can read them with one script.
//!
//! "Finished" is measured by a task queued behind the reactive updates a
//! frame triggers: Leptos runs its effects as queued tasks, so ours runs
//! after them.

use std::cell::RefCell;

use wasm_bindgen::JsValue;

/// Frame times kept for the tests.
const KEPT: usize = 300;

thread_local! {
    static FRAME_MS: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
    static FIRST_STATE_MS: RefCell<Option<f64>> = const { RefCell::new(None) };
}

/// Milliseconds since the page started loading.
pub fn now_ms() -> f64 {
    web_sys::window().and_then(|w| w.performance()).map_or(0.0, |p| p.now())
}

/// Called when a state frame has been taken in at `received_ms`.
pub fn frame_handled(received_ms: f64) {
    leptos::task::spawn_local(async move {
        let done = now_ms();
        FRAME_MS.with(|f| {
            let mut f = f.borrow_mut();
            f.push(done - received_ms);
            let excess = f.len().saturating_sub(KEPT);
            f.drain(..excess);
        });
        FIRST_STATE_MS.with(|first| {
            first.borrow_mut().get_or_insert(done);
        });
        publish();
    });
}

/// Records a named figure (e.g. the tree lab's run time) on `window.__tandem`.
pub fn record(name: &str, value: f64) {
    set(name, &JsValue::from_f64(value));
}

/// Adds one to a named counter on `window.__tandem` (so a test can wait
/// for the next occurrence of something).
pub fn count(name: &str) {
    thread_local! {
        static COUNTS: RefCell<std::collections::BTreeMap<String, f64>> = const { RefCell::new(std::collections::BTreeMap::new()) };
    }
    let n = COUNTS.with(|c| {
        let mut c = c.borrow_mut();
        let n = c.entry(name.to_owned()).or_insert(0.0);
        *n += 1.0;
        *n
    });
    record(name, n);
}

fn publish() {
    let frames = FRAME_MS.with(|f| f.borrow().iter().map(|&v| JsValue::from_f64(v)).collect::<js_sys::Array>());
    set("frame_ms", &frames);
    if let Some(first) = FIRST_STATE_MS.with(|f| *f.borrow()) {
        set("first_state_ms", &JsValue::from_f64(first));
    }
}

fn set(name: &str, value: &JsValue) {
    let Some(window) = web_sys::window() else { return };
    let key = JsValue::from_str("__tandem");
    let mut bag = js_sys::Reflect::get(&window, &key).unwrap_or(JsValue::UNDEFINED);
    if !bag.is_object() {
        bag = js_sys::Object::new().into();
        let _ = js_sys::Reflect::set(&window, &key, &bag);
    }
    let _ = js_sys::Reflect::set(&bag, &JsValue::from_str(name), value);
}
