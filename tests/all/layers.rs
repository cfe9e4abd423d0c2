//! The library's modules stay in layers, and no file imports in a circle.
//!
//! Every `crate::`, `super::` and `self::` path of `host/src` (use lines and paths written
//! inline alike, comments and strings left out, `#[cfg(test)]` modules skipped) is resolved
//! to the file of the module it names. Two rules:
//! - a path from one top-level module of the library into another must go to a lower layer
//!   of [`LAYERS`] (a new module must be given a layer here);
//! - the file graph has no cycle, leaving out a module's own uses of the modules inside it (a
//!   folder's `mod.rs` is the facade of its children: declarations, re-exports, dispatch).
//!
//! The commands (`main.rs`, `commands/`) are a crate of their own above the whole library;
//! only the cycle rule applies among them. docs/architecture.md explains the layers.

use crate::support::repo_root;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The library's top-level modules, lowest layer first. A module may use only modules of
/// layers below its own.
const LAYERS: &[&[&str]] = &[
    &["shared", "diagnostic", "outcome", "annotation", "stacked"],
    &["catalog"],
    &["schema", "goal", "action", "examples"],
    &["memory"],
    &["progress"],
    &["reasoning", "plan"],
    &["queries", "targets"],
    &["capability"],
    &["runtime"],
    &["pack"],
    &["robot"],
    &["task"],
    &["oracle", "llm"],
    &["trace"],
    &["model"],
    &["planner"],
    &["eval", "serve", "check", "conformance"],
    &["generate", "serve_llm", "mcp"],
    &["finetune"],
];

/// A module path inside one crate: `["planner", "grammar"]`; the crate root is empty.
type ModPath = Vec<String>;

/// Source files by module path, for one crate rooted at `root_file` (lib.rs or main.rs).
fn crate_files(src: &Path, root_file: &str, only: impl Fn(&ModPath) -> bool) -> BTreeMap<ModPath, PathBuf> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let rel = path.strip_prefix(src).unwrap().with_extension("");
            let mut parts: ModPath = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            if parts.last().is_some_and(|p| p == "mod") {
                parts.pop();
            }
            if parts == [root_file] {
                parts.clear();
            } else if parts.len() == 1 && (parts[0] == "lib" || parts[0] == "main") {
                continue;
            }
            if only(&parts) {
                out.insert(parts, path);
            }
        }
    }
    out
}

/// The text of a Rust file with comments and string and char literals blanked out.
fn code_only(text: &str) -> String {
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < chars.len() && chars[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < chars.len() {
                if chars[i] == '/' && chars.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            out.push(' ');
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && !ident_char(chars.get(i.wrapping_sub(1))) {
            // A raw string: r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while chars.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if chars.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= chars.len() {
                    break;
                }
                if chars[j] == '"' && (0..hashes).all(|k| chars.get(j + 1 + k) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            out.push_str("\"\"");
            i = j;
        } else if c == '"' {
            i += 1;
            while i < chars.len() && chars[i] != '"' {
                i += if chars[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
            out.push_str("\"\"");
        } else if c == '\'' && (chars.get(i + 2) == Some(&'\'') || next == Some('\\')) {
            // A char literal ('x', '\n', '\''), not a lifetime.
            i += 1;
            if chars.get(i) == Some(&'\\') {
                i += 2;
            }
            while i < chars.len() && chars[i] != '\'' {
                i += 1;
            }
            i += 1;
            out.push_str("' '");
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn ident_char(c: Option<&char>) -> bool {
    c.is_some_and(|c| c.is_alphanumeric() || *c == '_')
}

/// `code` without its `#[cfg(test)]` items (test modules may reach anywhere).
fn without_tests(code: &str) -> String {
    let mut out = code.to_string();
    while let Some(start) = out.find("#[cfg(test)]") {
        let Some(open) = out[start..].find('{').map(|o| start + o) else { break };
        let mut depth = 0;
        let mut end = out.len();
        for (k, ch) in out[open..].char_indices() {
            match ch {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = open + k + 1;
                        break;
                    }
                }
                _ => {}
            }
        }
        out.replace_range(start..end, "");
    }
    out
}

/// The paths of a use tree starting at `text` (`a::b::{c, d::{e, f}}`, `a::b`, `a::*`), each
/// as its segments.
fn use_tree(text: &str) -> (Vec<Vec<String>>, usize) {
    let bytes = text.as_bytes();
    let mut i = 0;
    let mut segments: Vec<String> = Vec::new();
    let skip_ws = |i: &mut usize| {
        while *i < bytes.len() && (bytes[*i] as char).is_whitespace() {
            *i += 1;
        }
    };
    loop {
        skip_ws(&mut i);
        if i < bytes.len() && bytes[i] == b'{' {
            i += 1;
            let mut paths = Vec::new();
            loop {
                skip_ws(&mut i);
                if i < bytes.len() && bytes[i] == b'}' {
                    i += 1;
                    break;
                }
                let (inner, used) = use_tree(&text[i..]);
                i += used;
                paths.extend(inner.into_iter().map(|p| [segments.clone(), p].concat()));
                skip_ws(&mut i);
                if i < bytes.len() && bytes[i] == b',' {
                    i += 1;
                } else if i < bytes.len() && bytes[i] == b'}' {
                    i += 1;
                    break;
                } else {
                    break;
                }
            }
            return (paths, i);
        }
        let start = i;
        while i < bytes.len() && (bytes[i].is_ascii_alphanumeric() || bytes[i] == b'_' || bytes[i] == b'*') {
            i += 1;
        }
        if i == start {
            break;
        }
        let word = &text[start..i];
        if word != "*" {
            segments.push(word.to_string());
        }
        if text[i..].starts_with("::") {
            i += 2;
        } else {
            break;
        }
    }
    (vec![segments], i)
}

/// Every module path the code of `module` names, resolved against its crate (a file `x.rs` is
/// module `x`, whose `super` is its folder's module; a `mod.rs` is its folder's module).
fn references(code: &str, module: &ModPath) -> Vec<ModPath> {
    let mut out = Vec::new();
    let bytes = code.as_bytes();
    for keyword in ["crate::", "super::", "self::"] {
        let mut from = 0;
        while let Some(pos) = code[from..].find(keyword).map(|p| p + from) {
            from = pos + keyword.len();
            let before = pos.checked_sub(1).map(|p| bytes[p] as char);
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let (paths, _) = use_tree(&code[pos..]);
            for path in paths {
                let mut segments = path.into_iter();
                let first = segments.next().unwrap_or_default();
                // The module a path starts from: a file `x.rs` is module `x`, whose `super`
                // is its folder's module; `mod.rs` is its folder's module itself.
                let mut base: ModPath = match first.as_str() {
                    "crate" => Vec::new(),
                    "self" => module.clone(),
                    _ => {
                        let mut up = module.clone();
                        up.pop();
                        up
                    }
                };
                let mut rest: Vec<String> = segments.collect();
                while rest.first().is_some_and(|s| s == "super") {
                    base.pop();
                    rest.remove(0);
                }
                base.extend(rest);
                out.push(base);
            }
        }
    }
    out
}

/// The file-level graph of one crate: module -> the modules (with files) it uses.
fn graph(files: &BTreeMap<ModPath, PathBuf>) -> BTreeMap<ModPath, BTreeSet<ModPath>> {
    let mut edges = BTreeMap::new();
    for (module, path) in files {
        let text = std::fs::read_to_string(path).unwrap();
        let code = without_tests(&code_only(&text));
        let mut targets = BTreeSet::new();
        for reference in references(&code, module) {
            let target = (0..=reference.len())
                .rev()
                .map(|k| reference[..k].to_vec())
                .find(|prefix| files.contains_key(prefix))
                .unwrap_or_default();
            if &target != module {
                targets.insert(target);
            }
        }
        edges.insert(module.clone(), targets);
    }
    edges
}

/// A cycle of the graph, if it has one, leaving out each module's edges into its own subtree.
fn cycle(edges: &BTreeMap<ModPath, BTreeSet<ModPath>>) -> Option<Vec<ModPath>> {
    fn visit(
        node: &ModPath,
        edges: &BTreeMap<ModPath, BTreeSet<ModPath>>,
        state: &mut BTreeMap<ModPath, u8>,
        stack: &mut Vec<ModPath>,
    ) -> Option<Vec<ModPath>> {
        state.insert(node.clone(), 1);
        stack.push(node.clone());
        for next in edges.get(node).into_iter().flatten() {
            if next.starts_with(node) {
                continue;
            }
            match state.get(next).copied().unwrap_or(0) {
                1 => {
                    let at = stack.iter().position(|m| m == next).unwrap();
                    let mut found = stack[at..].to_vec();
                    found.push(next.clone());
                    return Some(found);
                }
                0 => {
                    if let Some(found) = visit(next, edges, state, stack) {
                        return Some(found);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(node.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for node in edges.keys() {
        if state.get(node).copied().unwrap_or(0) == 0
            && let Some(found) = visit(node, edges, &mut state, &mut Vec::new())
        {
            return Some(found);
        }
    }
    None
}

fn show(path: &ModPath) -> String {
    if path.is_empty() { "(crate root)".into() } else { path.join("::") }
}

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&module))
}

fn src() -> PathBuf {
    repo_root().join("host/src")
}

fn library() -> BTreeMap<ModPath, PathBuf> {
    crate_files(&src(), "lib", |m| m.first().is_none_or(|first| first != "commands"))
}

#[test]
fn every_library_module_uses_only_the_layers_below_it() {
    let files = library();
    let mut wrong = Vec::new();
    for (module, targets) in graph(&files) {
        let Some(top) = module.first() else { continue };
        let Some(own) = layer_of(top) else {
            wrong.push(format!("{}: module '{top}' has no layer in tests/all/layers.rs", show(&module)));
            continue;
        };
        for target in targets {
            let Some(other) = target.first() else { continue };
            if other == top {
                continue;
            }
            match layer_of(other) {
                Some(layer) if layer < own => {}
                Some(layer) => wrong.push(format!(
                    "{} (layer {own}) uses {} (layer {layer}): a module may use only lower layers",
                    show(&module),
                    show(&target)
                )),
                None => wrong.push(format!("{}: module '{other}' has no layer", show(&target))),
            }
        }
    }
    assert!(wrong.is_empty(), "layer order broken:\n{}", wrong.join("\n"));
}

#[test]
fn no_file_imports_in_a_circle() {
    let library = library();
    if let Some(found) = cycle(&graph(&library)) {
        panic!("import circle in the library: {}", found.iter().map(show).collect::<Vec<_>>().join(" -> "));
    }
    let commands = crate_files(&src(), "main", |m| m.is_empty() || m[0] == "commands");
    assert!(commands.len() > 5, "the commands were not found: {commands:?}");
    if let Some(found) = cycle(&graph(&commands)) {
        panic!("import circle in the commands: {}", found.iter().map(show).collect::<Vec<_>>().join(" -> "));
    }
}

#[test]
fn the_layer_check_sees_an_upward_import_and_a_circle() {
    // The rules on a made-up crate, so they cannot pass by finding nothing.
    let dir = tempfile::tempdir().unwrap();
    let write = |rel: &str, text: &str| {
        let path = dir.path().join(rel);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    };
    write("lib.rs", "pub mod shared;\npub mod planner;\n");
    write("shared.rs", "// crate::planner in a comment is no import\nuse crate::planner::Planner;\n");
    write("planner/mod.rs", "pub mod a;\npub mod b;\nuse crate::planner::{a::f, b};\n");
    write("planner/a.rs", "use super::b::{g, h::{i}};\nfn f() { let s = \"crate::shared\"; }\n");
    write("planner/b.rs", "pub fn g() { super::a::f() }\n");
    let files = crate_files(dir.path(), "lib", |_| true);
    let edges = graph(&files);
    let module = |s: &str| s.split("::").map(str::to_string).collect::<ModPath>();
    assert_eq!(edges[&module("shared")], BTreeSet::from([module("planner")]), "the upward import is seen");
    assert_eq!(edges[&module("planner::a")], BTreeSet::from([module("planner::b")]), "strings are no imports");
    assert!(layer_of("planner") > layer_of("shared"), "so shared -> planner breaks the order");
    let found = cycle(&edges).expect("planner::a and planner::b import each other");
    assert!(found.contains(&module("planner::a")) && found.contains(&module("planner::b")), "{found:?}");
}
