//! The layers of `shared/src` run one way: each uses only the layers below
//! it (`lib.rs` lists them). This test reads every source file and fails on
//! a path into a layer above the file's own, or into a sibling folder that
//! is not below it, naming the file, the line and the rule.
//!
//! Comments are not code: a doc link may point anywhere.

use std::path::{Path, PathBuf};

mod source_tree;
use source_tree::rust_files;

/// Bottom up. A file may use its own layer and those before it.
const LAYERS: [&str; 7] = ["hit", "flow", "robot", "sim", "protocol", "session", "study"];
/// Helpers that use no layer, and that every layer may use.
const HELPERS: [&str; 4] = ["field_error", "format", "ordered_map", "xyz"];

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// The layer (or helper) a file belongs to: its folder, or its name at the top.
fn module_of(file: &Path) -> String {
    let relative = file.strip_prefix(src()).unwrap();
    let first = relative.components().next().unwrap().as_os_str().to_str().unwrap();
    first.trim_end_matches(".rs").to_owned()
}

/// The rank of a layer; helpers rank below every layer.
fn rank(module: &str) -> Option<i32> {
    if HELPERS.contains(&module) {
        return Some(-1);
    }
    LAYERS.iter().position(|l| *l == module).map(|i| i as i32)
}

/// The layer of each name `lib.rs` re-exports at the root (`pub use
/// flow::thresholds::Thresholds;` → `Thresholds` is `flow`'s).
fn root_exports() -> Vec<(String, String)> {
    let lib = std::fs::read_to_string(src().join("lib.rs")).unwrap();
    let mut exports = Vec::new();
    for line in lib.lines().filter_map(|l| l.strip_prefix("pub use ")) {
        let layer = line.split("::").next().unwrap().to_owned();
        let names = line.rsplit("::").next().unwrap().trim_end_matches(';');
        for name in names.trim_matches(|c| c == '{' || c == '}').split(',') {
            exports.push((name.trim().to_owned(), layer.clone()));
        }
    }
    exports
}

/// Every `crate::<module>` a line of code names (a root re-export by the
/// layer it comes from).
fn crate_paths(line: &str) -> Vec<String> {
    let code = line.split("//").next().unwrap();
    let mut found = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        let name: String = after.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        if !name.is_empty() && name.chars().next().unwrap().is_lowercase() {
            found.push(name);
        } else if let Some((_, layer)) = root_exports().into_iter().find(|(n, _)| *n == name) {
            found.push(layer);
        }
        rest = after;
    }
    found
}

/// Every import that breaks the rule, as `file:line: why`.
fn violations() -> Vec<String> {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    files.sort();
    let mut bad = Vec::new();
    for file in &files {
        let own = module_of(file);
        if own == "lib" {
            continue;
        }
        let own_rank =
            rank(&own).unwrap_or_else(|| panic!("{}: not in a layer; add it to LAYERS or HELPERS", file.display()));
        let text = std::fs::read_to_string(file).unwrap();
        for (n, line) in text.lines().enumerate() {
            for target in crate_paths(line) {
                let Some(target_rank) = rank(&target) else { continue }; // a re-export at the root
                if target_rank > own_rank {
                    bad.push(format!(
                        "{}:{}: {own} uses crate::{target}, a layer above it",
                        file.strip_prefix(src()).unwrap().display(),
                        n + 1
                    ));
                }
            }
        }
    }
    bad
}

#[test]
fn no_layer_uses_one_above_it() {
    let bad = violations();
    assert!(bad.is_empty(), "imports against the layers ({}):\n{}", bad.len(), bad.join("\n"));
}

#[test]
fn the_check_sees_an_upward_import() {
    assert_eq!(crate_paths("use crate::sim::world::World; // crate::protocol"), ["sim"]);
    assert_eq!(crate_paths("/// see [`crate::session`]"), Vec::<String>::new());
    assert_eq!(crate_paths("let x = crate::Thresholds::default();"), ["flow"]);
    assert!(rank("robot") < rank("sim") && rank("xyz") < rank("hit"));
}

#[test]
fn every_file_is_in_a_layer_or_a_helper() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    for file in files {
        let module = module_of(&file);
        assert!(module == "lib" || rank(&module).is_some(), "{} is in no layer", file.display());
    }
}
