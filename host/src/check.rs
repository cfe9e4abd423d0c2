//! `lightplanner check`: schemas valid against their meta-schemas, every pack's manifest,
//! component exports and schema files consistent, SDK-derived schemas equal to the files,
//! profiles granting what their packs need. What users run in their own CI.

use crate::capability::Capability;
use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use crate::pack::{self, Grant};
use crate::robot::inspect_robot;
use crate::runtime::{linker, root_message};
use crate::schema::{self, SkillSchema};
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// What a check found.
#[derive(Debug, Default, serde::Serialize)]
pub struct Report {
    /// Every file looked at.
    pub checked: Vec<String>,
    /// Everything wrong, as `file: field: reason`.
    pub problems: Vec<Diagnostic>,
    /// Schema files rewritten by `--bless`.
    pub blessed: Vec<String>,
    /// JSON files a folder walk found that are no format `check` knows (a worked-example
    /// bank), listed so nothing is passed over in silence.
    pub skipped: Vec<String>,
}

impl Report {
    /// Whether nothing is wrong.
    pub fn ok(&self) -> bool {
        self.problems.is_empty()
    }
}

/// Check each path: a repository (or any folder with `schemas/`, `plugins/`, `robots/`), a
/// `pack.toml`, a robot profile `.toml`, or a `.json` schema. With `bless`, schema files that
/// drifted from their component are rewritten from it first.
pub fn check(paths: &[PathBuf], bless: bool) -> Report {
    let mut report = Report::default();
    for path in paths {
        if path.is_dir() {
            check_dir(path, bless, &mut report);
        } else if path.is_file() {
            check_file(path, bless, &mut report);
        } else {
            report.problems.push(Diagnostic::new(path.display(), "-", "no such file or folder"));
        }
    }
    // A pack's problem is found again through each profile that uses it: report it once.
    let mut seen = BTreeSet::new();
    report.problems.retain(|p| seen.insert(p.to_string()));
    report
}

fn check_dir(dir: &Path, bless: bool, report: &mut Report) {
    let before = report.checked.len();
    let plugins = files(&dir.join("plugins"), "pack.toml", 2);
    if bless {
        for manifest in &plugins {
            bless_pack(manifest, report);
        }
    }
    for file in files(&dir.join("schemas"), ".json", 4) {
        check_schema_file(&file, report);
    }
    for manifest in plugins {
        check_pack(&manifest, report);
    }
    for profile in files(&dir.join("robots"), ".toml", 1) {
        check_profile(&profile, report);
    }
    for file in files(&dir.join("tasks"), ".json", 3) {
        check_data_file(&file, true, report);
    }
    if report.checked.len() == before {
        // A pack folder itself, or a folder of tasks and scenes.
        let manifest = dir.join("pack.toml");
        if manifest.is_file() {
            check_file(&manifest, bless, report);
            return;
        }
        for file in files(dir, ".json", 3) {
            check_data_file(&file, true, report);
        }
        if report.checked.len() == before {
            report.problems.push(Diagnostic::new(
                dir.display(),
                "-",
                "nothing to check here (no schemas/, plugins/, robots/, tasks/, pack.toml, task or scene files)",
            ));
        }
    }
}

fn check_file(path: &Path, bless: bool, report: &mut Report) {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if name == "pack.toml" {
        if bless {
            bless_pack(path, report);
        }
        check_pack(path, report);
    } else if name.ends_with(".toml") {
        check_profile(path, report);
    } else if name.ends_with(".json") {
        check_data_file(path, false, report);
    } else {
        report.problems.push(Diagnostic::new(
            path.display(),
            "-",
            "not a pack.toml, robot profile, task, scene or JSON schema",
        ));
    }
}

/// What a JSON file holds, by its `$schema` or, without one, by its fields.
#[derive(Debug, PartialEq)]
enum JsonKind {
    Task,
    Scene,
    Schema,
    Other,
}

fn json_kind(value: &Value) -> JsonKind {
    let declared = value.get("$schema").and_then(Value::as_str).unwrap_or_default();
    if declared.ends_with("task.schema.json") || value.get("instruction").is_some() {
        JsonKind::Task
    } else if declared.ends_with("scene.schema.json") || value.get("objects").is_some() {
        JsonKind::Scene
    } else if value.get("$schema").is_some() || value.get("parameters").is_some() || value.get("name").is_some() {
        JsonKind::Schema
    } else {
        JsonKind::Other
    }
}

/// A JSON file: a task (the task schema, then the Rust rules: its scene, objects that exist,
/// every acted-on object detected first, a plan ending with the finishing skill), a scene (the
/// scene schema and the simulator's rules), or a skill or JSON schema. In a folder walk a file
/// that is none of them is listed as skipped; named alone, it is a problem.
fn check_data_file(path: &Path, walking: bool, report: &mut Report) {
    let location = Location::Disk(path.to_path_buf());
    let value = match schema::read_json(&location) {
        Ok(v) => v,
        Err(e) => {
            report.checked.push(location.to_string());
            return report.problems.push(e);
        }
    };
    match json_kind(&value) {
        JsonKind::Task => {
            report.checked.push(location.to_string());
            if against_shipped_schema(&location, "task.schema.json", &value, report)
                && let Err(e) = crate::task::Task::load_from(&location)
            {
                report.problems.push(e);
            }
        }
        JsonKind::Scene => {
            report.checked.push(location.to_string());
            if against_shipped_schema(&location, "scene.schema.json", &value, report)
                && let Err(e) = crate::capability::sim::load_scene(&location)
            {
                report.problems.push(e);
            }
        }
        JsonKind::Other if walking => report.skipped.push(location.to_string()),
        JsonKind::Schema | JsonKind::Other => check_schema_file(path, report),
    }
}

/// `value` (read from `location`) against the shipped schema `name`; whether it passed.
fn against_shipped_schema(location: &Location, name: &str, value: &Value, report: &mut Report) -> bool {
    let Some(bytes) = crate::catalog::builtin_file(&format!("schemas/{name}")) else { return true };
    let Ok(schema) = serde_json::from_slice::<Value>(bytes) else { return true };
    let Ok(validator) = schema::compile(&schema) else { return true };
    let violations = schema::violations(&validator, value);
    let ok = violations.is_empty();
    for v in violations {
        let field = if v.pointer.is_empty() { "-".into() } else { v.pointer };
        report.problems.push(Diagnostic::new(location, field, v.reason));
    }
    ok
}

/// Files under `dir` (to `depth` levels) whose name ends with `suffix`, sorted.
fn files(dir: &Path, suffix: &str, depth: usize) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else { return out };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            if depth > 1 && path.file_name().is_some_and(|n| n != "target" && n != "src") {
                out.extend(files(&path, suffix, depth - 1));
            }
        } else if path.file_name().is_some_and(|n| n.to_string_lossy().ends_with(suffix)) {
            out.push(path);
        }
    }
    out.sort();
    out
}

/// A JSON file in `schemas/`: a JSON Schema (has `$schema`) is checked against the 2020-12
/// meta-schema; a skill function object is checked against `function.schema.json`.
fn check_schema_file(path: &Path, report: &mut Report) {
    let location = Location::Disk(path.to_path_buf());
    report.checked.push(location.to_string());
    let value = match schema::read_json(&location) {
        Ok(v) => v,
        Err(e) => return report.problems.push(e),
    };
    let result = if value.get("$schema").is_some() {
        schema::check_meta(&location, "", &value)
    } else {
        let name = value.get("name").and_then(Value::as_str).unwrap_or_default().to_string();
        SkillSchema::from_value(&location, &name, value).map(|_| ())
    };
    if let Err(e) = result {
        report.problems.push(e);
    }
}

/// Validate a TOML file against one of our JSON Schemas (the same rules editors can use).
fn check_against_schema(location: &Location, schema_name: &str, report: &mut Report) -> bool {
    let text = match location.read_text() {
        Ok(t) => t,
        Err(e) => {
            report.problems.push(Diagnostic::new(location, "-", format!("cannot read: {e}")));
            return false;
        }
    };
    let value: Value = match toml::from_str(&text) {
        Ok(v) => v,
        Err(e) => {
            report.problems.push(Diagnostic::new(location, "-", e.message().to_string()));
            return false;
        }
    };
    against_shipped_schema(location, schema_name, &value, report)
}

fn all_capabilities() -> BTreeSet<Capability> {
    Capability::ALL.into_iter().collect()
}

fn check_pack(path: &Path, report: &mut Report) {
    let location = Location::Disk(path.to_path_buf());
    report.checked.push(location.to_string());
    if !check_against_schema(&location, "pack.schema.json", report) {
        return;
    }
    let granted = all_capabilities();
    let linker = match linker(&granted) {
        Ok(l) => l,
        Err(e) => return report.problems.push(Diagnostic::new(&location, "-", root_message(&e))),
    };
    // Grants are a profile's business; here only the pack's own consistency is checked.
    let grant = Grant { granted: &granted, profile: "(all capabilities)", linker: &linker };
    let (_, mut problems) = pack::inspect(&location, &grant);
    report.problems.append(&mut problems);
}

fn check_profile(path: &Path, report: &mut Report) {
    let location = Location::Disk(path.to_path_buf());
    report.checked.push(location.to_string());
    if !check_against_schema(&location, "robot.schema.json", report) {
        return;
    }
    let (_, problems) = inspect_robot(&location);
    for problem in problems {
        if !report.problems.contains(&problem) {
            report.problems.push(problem);
        }
    }
}

fn bless_pack(path: &Path, report: &mut Report) {
    let location = Location::Disk(path.to_path_buf());
    let linker = match linker(&all_capabilities()) {
        Ok(l) => l,
        Err(e) => return report.problems.push(Diagnostic::new(&location, "-", root_message(&e))),
    };
    let functions = match pack::derived_functions(&location, &linker) {
        Ok(f) => f,
        Err(p) => return report.problems.push(p),
    };
    let mut rewrote = false;
    for (file, function) in functions {
        let Location::Disk(file_path) = &file else { continue };
        let current = std::fs::read_to_string(file_path).ok().and_then(|t| serde_json::from_str::<Value>(&t).ok());
        if current.as_ref() == Some(&function) {
            continue;
        }
        let text = serde_json::to_string_pretty(&function).unwrap_or_default() + "\n";
        match std::fs::write(file_path, text) {
            Ok(()) => {
                rewrote = true;
                report.blessed.push(file.to_string());
            }
            Err(e) => report.problems.push(Diagnostic::new(&file, "-", format!("cannot write: {e}"))),
        }
    }
    // Blessing is a reviewed change of the schema files: re-pin them (the component's pin stays
    // as it was) so the check that follows sees the new files as the pinned ones.
    if rewrote
        && let Ok(manifest) = crate::pack::manifest::PackManifest::load(&location)
        && let Some(pins) = manifest.pins
        && let Err(p) = crate::pack::pin::pin(path, crate::pack::pin::Pin::Keep(pins.component))
    {
        report.problems.push(p);
    }
}
