//! No import circles: in every crate of the workspace (`shared`, `server`,
//! `web`), the modules below one parent use each other one way only. A
//! circle between two files of one folder, or between two folders, is a
//! boundary that does not hold: neither side can be read, tested or moved
//! without the other. The layer test (`layers.rs`) orders the shared
//! crate's layers; this one keeps every folder of every crate acyclic.
//!
//! How it reads the code: each file is a module (`mod.rs`, `lib.rs` and
//! `main.rs` are their folder's); every `crate::`, `super::` and `self::`
//! path in code (not in comments) names the deepest module it reaches,
//! following a parent's `pub use child::…` re-exports into the child. An
//! inline module (`mod tests { … }`) is its file's. Paths through another
//! crate (`tandem_shared::…`) are the crate graph's business, which Cargo
//! keeps acyclic.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

mod source_tree;
use source_tree::rust_files;

type Module = Vec<String>;

/// A file's module path below its crate's root (`record/mod.rs` → `record`).
fn module_of(root: &Path, file: &Path) -> Module {
    let relative = file.strip_prefix(root).unwrap().with_extension("");
    let mut parts: Module = relative.components().map(|c| c.as_os_str().to_str().unwrap().to_owned()).collect();
    if matches!(parts.last().map(String::as_str), Some("mod" | "lib" | "main")) {
        parts.pop();
    }
    parts
}

/// A file's code: comments, string literals (raw ones too, across lines)
/// and char literals blanked out, the lines kept, so that what is left of
/// braces and `::` is code.
fn strip(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut code = String::with_capacity(text.len());
    let mut i = 0;
    // Keeps the newlines of what is skipped.
    let skip = |code: &mut String, from: usize, to: usize| {
        code.extend(chars[from..to.min(chars.len())].iter().filter(|c| **c == '\n'));
    };
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        let ident_before = i > 0 && is_ident(chars[i - 1]);
        if c == '/' && next == Some('/') {
            let end = chars[i..].iter().position(|c| *c == '\n').map_or(chars.len(), |p| i + p);
            i = end;
        } else if c == '/' && next == Some('*') {
            let end = (i + 2..chars.len())
                .find(|j| chars[*j] == '*' && chars.get(j + 1) == Some(&'/'))
                .map_or(chars.len(), |j| j + 2);
            skip(&mut code, i, end);
            i = end;
        } else if !ident_before && (c == 'r' || (c == 'b' && next == Some('r'))) && {
            let start = if c == 'b' { i + 2 } else { i + 1 };
            let hashes = chars[start..].iter().take_while(|c| **c == '#').count();
            chars.get(start + hashes) == Some(&'"')
        } {
            let start = if c == 'b' { i + 2 } else { i + 1 };
            let hashes = chars[start..].iter().take_while(|c| **c == '#').count();
            let body = start + hashes + 1;
            let closing: Vec<char> = std::iter::once('"').chain(std::iter::repeat_n('#', hashes)).collect();
            let end = (body..chars.len())
                .find(|j| chars[*j..].starts_with(&closing))
                .map_or(chars.len(), |j| j + closing.len());
            skip(&mut code, i, end);
            code.push_str("\"\"");
            i = end;
        } else if c == '"' {
            let mut j = i + 1;
            while j < chars.len() && chars[j] != '"' {
                j += if chars[j] == '\\' { 2 } else { 1 };
            }
            skip(&mut code, i, j + 1);
            code.push_str("\"\"");
            i = j + 1;
        } else if c == '\'' && (next == Some('\\') || chars.get(i + 2) == Some(&'\'')) {
            // A char literal ('x', '\n', '{'), not a lifetime ('a).
            let mut j = i + 1;
            if chars[j] == '\\' {
                j += 2;
            }
            while j < chars.len() && chars[j] != '\'' {
                j += 1;
            }
            code.push_str("' '");
            i = j + 1;
        } else {
            code.push(c);
            i += 1;
        }
    }
    code
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Every path a line of code starts with `crate`, `super` or `self`, as
/// its segments; a `{…}` group gives one path per member.
fn paths_in(code: &str) -> Vec<Vec<String>> {
    let mut found = Vec::new();
    let bytes: Vec<char> = code.chars().collect();
    let mut i = 0;
    while i < bytes.len() {
        let starts = |word: &str| {
            code_at(&bytes, i).starts_with(word)
                && (i == 0 || !is_ident(bytes[i - 1]))
                && bytes.get(i + word.len()).is_some_and(|c| *c == ':')
        };
        if !(starts("crate") || starts("super") || starts("self")) {
            i += 1;
            continue;
        }
        let mut segments = Vec::new();
        let mut j = i;
        loop {
            let word: String = bytes[j..].iter().take_while(|c| is_ident(**c)).collect();
            j += word.len();
            segments.push(word);
            if bytes[j..].starts_with(&[':', ':']) {
                j += 2;
                if bytes.get(j) == Some(&'{') {
                    let close = bytes[j..].iter().position(|c| *c == '}').map_or(bytes.len(), |p| j + p);
                    let group: String = bytes[j + 1..close].iter().collect();
                    for member in group.split(',') {
                        let member = member.split(" as ").next().unwrap().trim();
                        if !member.is_empty() {
                            let mut path = segments.clone();
                            path.extend(member.split("::").map(|s| s.trim().to_owned()));
                            found.push(path);
                        }
                    }
                    j = close;
                    segments.clear();
                    break;
                }
                continue;
            }
            break;
        }
        if !segments.is_empty() {
            found.push(segments);
        }
        i = j.max(i + 1);
    }
    found
}

fn code_at(chars: &[char], i: usize) -> String {
    chars[i..chars.len().min(i + 6)].iter().collect()
}

/// The modules of one crate and what each file names.
struct Crate {
    modules: BTreeSet<Module>,
    /// Per module, its code lines with the inline-module depth of each.
    code: BTreeMap<Module, Vec<(usize, String)>>,
}

impl Crate {
    fn read(root: &Path) -> Crate {
        let mut files = Vec::new();
        rust_files(root, &mut files);
        let mut modules = BTreeSet::new();
        let mut code = BTreeMap::new();
        for file in files {
            let module = module_of(root, &file);
            let text = std::fs::read_to_string(&file).unwrap();
            modules.insert(module.clone());
            code.insert(module, inline_depths(&text));
        }
        Crate { modules, code }
    }

    /// The names a module re-exports from a child: `pub use child::*;`
    /// (every public name of the child), `pub use child::{A, B};`,
    /// `pub use child::A;`.
    fn reexport_child(&self, parent: &Module, name: &str) -> Option<Module> {
        if self.defines(parent, name) {
            return None;
        }
        for (_, line) in self.code.get(parent)? {
            let Some(rest) =
                line.trim().strip_prefix("pub use ").or_else(|| line.trim().strip_prefix("pub(crate) use "))
            else {
                continue;
            };
            let Some((child, names)) = rest.trim_end_matches(';').split_once("::") else { continue };
            let mut module = parent.clone();
            module.push(child.to_owned());
            if !self.modules.contains(&module) {
                continue;
            }
            let names = names.trim_matches(|c| c == '{' || c == '}');
            let listed = names.split(',').any(|n| n.trim().rsplit(" as ").next() == Some(name));
            if listed || (names == "*" && self.defines(&module, name)) {
                return Some(module);
            }
        }
        None
    }

    /// Whether `module` declares a public item `name` itself.
    fn defines(&self, module: &Module, name: &str) -> bool {
        let kinds = ["fn ", "struct ", "enum ", "const ", "static ", "type ", "trait ", "mod "];
        self.code[module].iter().any(|(_, line)| {
            let line = line.trim_start();
            line.starts_with("pub")
                && kinds.iter().any(|k| {
                    line.match_indices(&format!("{k}{name}")).any(|(i, m)| !line[i + m.len()..].starts_with(is_ident))
                })
        })
    }

    /// The deepest module a path from `from` (at inline depth `depth`) reaches.
    fn resolve(&self, from: &Module, depth: usize, path: &[String]) -> Module {
        let mut module = match path[0].as_str() {
            "crate" => Vec::new(),
            _ => from.clone(),
        };
        let mut inline = depth;
        let mut rest = &path[1..];
        if path[0] == "super" {
            // `super` first leaves the inline modules, then the file's.
            if inline > 0 {
                inline -= 1;
            } else {
                module.pop();
            }
            while rest.first().is_some_and(|s| s == "super") {
                if inline > 0 {
                    inline -= 1;
                } else {
                    module.pop();
                }
                rest = &rest[1..];
            }
        }
        for segment in rest {
            let mut deeper = module.clone();
            deeper.push(segment.clone());
            if self.modules.contains(&deeper) {
                module = deeper;
            } else {
                if let Some(child) = self.reexport_child(&module, segment) {
                    module = child;
                }
                break;
            }
        }
        module
    }

    /// Every use of a module by another: (user, used).
    fn uses(&self) -> BTreeSet<(Module, Module)> {
        let mut uses = BTreeSet::new();
        for (module, lines) in &self.code {
            for (depth, line) in lines {
                for path in paths_in(line) {
                    let used = self.resolve(module, *depth, &path);
                    if used != *module {
                        uses.insert((module.clone(), used));
                    }
                }
            }
        }
        uses
    }
}

/// Each code line with how many inline modules (`mod x {`) it is inside.
fn inline_depths(text: &str) -> Vec<(usize, String)> {
    let mut lines = Vec::new();
    let mut braces = 0usize;
    let mut opened: Vec<usize> = Vec::new();
    for code in strip(text).lines() {
        let code = code.to_owned();
        lines.push((opened.len(), code.clone()));
        let trimmed = code.trim_start();
        let opens_module =
            (trimmed.starts_with("mod ") || trimmed.contains(" mod ") || trimmed.starts_with("pub mod "))
                && trimmed.trim_end().ends_with('{');
        for c in code.chars() {
            match c {
                '{' => {
                    braces += 1;
                }
                '}' => {
                    if opened.last() == Some(&braces) {
                        opened.pop();
                    }
                    braces = braces.saturating_sub(1);
                }
                _ => {}
            }
        }
        if opens_module {
            opened.push(braces);
        }
    }
    lines
}

/// The circles among the children of each parent, as readable lines.
fn circles(root: &Path) -> Vec<String> {
    let krate = Crate::read(root);
    let uses = krate.uses();
    let mut found = Vec::new();
    let parents: BTreeSet<Module> =
        krate.modules.iter().filter(|m| !m.is_empty()).map(|m| m[..m.len() - 1].to_vec()).collect();
    for parent in parents {
        let n = parent.len();
        let child = |m: &Module| (m.len() > n && m[..n] == parent[..]).then(|| m[n].clone());
        let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        let mut why: BTreeMap<(String, String), String> = BTreeMap::new();
        for (user, used) in &uses {
            if let (Some(a), Some(b)) = (child(user), child(used))
                && a != b
            {
                edges.entry(a.clone()).or_default().insert(b.clone());
                why.entry((a, b)).or_insert_with(|| format!("{} uses {}", user.join("::"), used.join("::")));
            }
        }
        for (a, targets) in &edges {
            for b in targets {
                if a < b && reaches(&edges, b, a) {
                    let back = path_between(&edges, b, a);
                    let mut steps = vec![why[&(a.clone(), b.clone())].clone()];
                    steps.extend(back.windows(2).map(|w| why[&(w[0].clone(), w[1].clone())].clone()));
                    found.push(format!("{}: {a} <-> {b}: {}", root.display(), steps.join("; ")));
                }
            }
        }
    }
    found
}

fn reaches(edges: &BTreeMap<String, BTreeSet<String>>, from: &str, to: &str) -> bool {
    !path_between(edges, from, to).is_empty()
}

/// A shortest path of children from `from` to `to`, both included; empty if none.
fn path_between(edges: &BTreeMap<String, BTreeSet<String>>, from: &str, to: &str) -> Vec<String> {
    let mut came_from: BTreeMap<String, String> = BTreeMap::new();
    let mut frontier = vec![from.to_owned()];
    let mut seen = BTreeSet::from([from.to_owned()]);
    while !frontier.is_empty() {
        let mut next = Vec::new();
        for node in frontier {
            if node == to {
                let mut path = vec![node.clone()];
                while let Some(previous) = came_from.get(path.last().unwrap()) {
                    path.push(previous.clone());
                }
                path.reverse();
                return path;
            }
            for target in edges.get(&node).into_iter().flatten() {
                if seen.insert(target.clone()) {
                    came_from.insert(target.clone(), node.clone());
                    next.push(target.clone());
                }
            }
        }
        frontier = next;
    }
    Vec::new()
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_owned()
}

#[test]
fn no_crate_has_a_circle_between_its_modules() {
    let mut found = Vec::new();
    for krate in ["shared", "server", "web"] {
        found.extend(circles(&workspace().join(krate).join("src")));
    }
    assert!(found.is_empty(), "import circles ({}):\n{}", found.len(), found.join("\n"));
}

#[test]
fn the_check_sees_a_circle_and_reads_paths_as_rust_does() {
    let dir = std::env::temp_dir().join(format!("tandem-circles-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("a")).unwrap();
    std::fs::write(dir.join("lib.rs"), "mod a;\nmod b;\n").unwrap();
    std::fs::write(dir.join("a/mod.rs"), "mod x;\nmod y;\npub use x::*;\n").unwrap();
    std::fs::write(dir.join("a/x.rs"), "pub struct Thing;\nuse super::y::Other; // crate::b in a comment\n").unwrap();
    std::fs::write(dir.join("a/y.rs"), "pub struct Other;\nfn f() -> super::Thing { todo!() }\n").unwrap();
    std::fs::write(
        dir.join("b.rs"),
        "#[cfg(test)]\nmod tests {\n    use super::*;\n    const R: &str = r#\"\n{ crate::a\"#;\n    const C: char = '{';\n}\n\
         const S: &str = \"crate::a\";\nfn g() -> super::a::Thing { todo!() }\n",
    )
    .unwrap();
    let found = circles(&dir);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(found[0].contains("x <-> y") && found[0].contains("a::y uses a::x"), "{}", found[0]);
    let krate = Crate::read(&dir);
    let uses = krate.uses();
    let b = vec!["b".to_owned()];
    let into = |m: &[&str]| uses.contains(&(b.clone(), m.iter().map(|s| s.to_string()).collect()));
    assert!(into(&["a", "x"]), "`super` after `mod tests {{}}` is the crate, and the re-export leads into x: {uses:?}");
    assert!(!into(&["a"]), "nothing in a string or a comment counts: {uses:?}");
    assert!(!uses.iter().any(|(user, used)| *user == b && used.is_empty()), "`super` in `mod tests` is b: {uses:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
