//! The conformance suite every skill pack passes, whatever its language: the same checks,
//! driven by the pack's manifest, its schemas and its `conformance.json`, so adding a pack
//! adds it to the suite without new test code.
//!
//! For each pack, in a simulator robot granting exactly what the pack declares:
//! 1. consistency — manifest, component imports/exports and schema files agree (the rules of
//!    `lightplanner check`);
//! 2. behaviour — each case of `conformance.json` (setup calls, one call, expectations on the
//!    outcome, the event log and object positions) in a fresh world;
//! 3. invalid calls — for each skill, variants of its first valid case that break the schema
//!    one way each (a required argument missing, an unknown one, a wrong type, a number out of
//!    range, a string too long, not an object) are refused as `invalid-args` with the world
//!    untouched: nothing entered the component;
//! 4. fault containment — the first valid case without setup, on a fuel budget too small to
//!    finish, is stopped with cause `fuel`, and then succeeds on a normal budget: the host
//!    lives on.

use crate::capability::Capability;
use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use crate::outcome::{Cause, Status};
use crate::pack::manifest::PackManifest;
use crate::robot::{Backing, Robot, inspect_robot};
use crate::robot::{LoadError, UnknownSkill, WorldError};
use indexmap::IndexMap;
use serde::Deserialize;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why a check failed, or why the suite could not start, in words.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ConformanceError(String);

/// Every error a check meets becomes its reason.
macro_rules! reason_of {
    ($($error:ty),*) => {
        $(impl From<$error> for ConformanceError {
            fn from(e: $error) -> Self {
                Self(e.to_string())
            }
        })*
    };
}
reason_of!(Diagnostic, LoadError, UnknownSkill, WorldError, serde_json::Error, std::io::Error);

/// Fail the check with a formatted reason.
macro_rules! fail {
    ($($arg:tt)*) => {
        return Err(ConformanceError(format!($($arg)*)))
    };
}

type Result<T, E = ConformanceError> = std::result::Result<T, E>;

/// `conformance.json` of a pack.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Editors' note; ignored.
    #[serde(rename = "$comment", default)]
    pub comment: Option<String>,
    /// The simulator scene every case starts from (seed 0: no noise).
    pub scene: String,
    /// The behaviour cases.
    pub cases: Vec<Case>,
}

/// One behaviour case.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    /// What it shows, for the report.
    pub name: String,
    /// Calls made first, each of which must succeed: `[skill, args]`.
    #[serde(default)]
    pub setup: Vec<(String, Value)>,
    /// The call under test: `[skill, args]`.
    pub call: (String, Value),
    /// What must hold afterwards.
    pub expect: Expect,
}

/// Expectations on one call.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    /// The outcome's status.
    pub status: Status,
    /// A piece of text the feedback must contain.
    #[serde(default)]
    pub feedback_contains: Option<String>,
    /// A JSON value the result must include (objects: these keys, recursively; others: equal).
    #[serde(default)]
    pub result_includes: Option<Value>,
    /// How many events of each kind the call logs (`pushed`, `collision`, ...).
    #[serde(default)]
    pub events: BTreeMap<String, usize>,
    /// Object id -> [least, most] horizontal displacement in metres during the call.
    #[serde(default)]
    pub moved: BTreeMap<String, [f64; 2]>,
}

/// The verdict on one check.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Check {
    /// Which check: `consistency`, `case: NAME`, `invalid: SKILL: HOW`, `fuel`, `recovery`.
    pub name: String,
    /// Whether it passed.
    pub passed: bool,
    /// Why not (or what was seen).
    pub detail: String,
}

impl Check {
    fn new(name: impl Into<String>, result: Result<String>) -> Self {
        match result {
            Ok(detail) => Check { name: name.into(), passed: true, detail },
            Err(err) => Check { name: name.into(), passed: false, detail: err.to_string() },
        }
    }
}

/// A throwaway robot profile granting a pack what it declares, in a folder of its own, with
/// the pack's conformance cases: what the suite and `bench packs` run the pack in.
pub struct Harness {
    dir: PathBuf,
    pack_dir: PathBuf,
    /// The pack's manifest.
    pub manifest: PackManifest,
    /// Its `conformance.json`.
    pub spec: Spec,
}

impl Drop for Harness {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Harness {
    /// The harness of the pack whose manifest is `manifest_path`.
    pub fn new(manifest_path: &Path) -> Result<Self> {
        let manifest = PackManifest::load(&Location::Disk(manifest_path.to_path_buf()))?;
        let pack_dir = std::path::absolute(manifest_path.parent().unwrap_or(Path::new(".")))?;
        let spec_path = pack_dir.join("conformance.json");
        let text = Location::Disk(spec_path.clone()).read_text().map_err(|e| {
            ConformanceError(format!(
                "{}: {e}: every pack has one (the cases of the conformance suite)",
                spec_path.display()
            ))
        })?;
        let spec: Spec =
            serde_json::from_str(&text).map_err(|e| ConformanceError(format!("{}: {e}", spec_path.display())))?;
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("lightplanner-conformance-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        Ok(Harness { dir, pack_dir, manifest, spec })
    }

    /// The profile with `fuel` as the per-call budget.
    fn profile(&self, fuel: u64) -> Result<Location> {
        let mut grants: Vec<Capability> = self.manifest.capabilities.clone();
        if !grants.contains(&Capability::Log) {
            grants.push(Capability::Log);
        }
        let grants: Vec<String> = grants.iter().map(|c| format!("{:?}", c.to_string())).collect();
        let text = format!(
            "name = \"conformance-{pack}\"\nbackend = \"sim\"\nscene = {scene:?}\npacks = [{dir:?}]\n\
             grants = [{grants}]\n\n[limits]\nfuel = {fuel}\n\n[safety]\nreach = 0.50\nx = [0.05, 0.50]\n\
             y = [-0.40, 0.40]\nz = [0.0, 0.60]\nmax_speed = 0.25\n",
            pack = self.manifest.name,
            scene = self.spec.scene,
            dir = self.pack_dir.display().to_string(),
            grants = grants.join(", "),
        );
        let path = self.dir.join(format!("robot-{fuel}.toml"));
        std::fs::write(&path, text)?;
        Ok(Location::Disk(path))
    }

    /// A robot running only this pack, in a fresh world of the spec's scene, `fuel` per call.
    pub fn robot(&self, fuel: u64) -> Result<Robot> {
        let location = self.profile(fuel)?;
        Ok(Robot::open(&location.to_string(), Backing::default())?)
    }
}

impl Harness {
    /// The first successful case without setup: a call that does the skill's real work.
    pub fn sample_case(&self) -> Option<&Case> {
        self.spec.cases.iter().find(|c| c.expect.status == Status::Success && c.setup.is_empty())
    }
}

/// Run the whole suite on the pack whose manifest is `manifest_path`. `Err` only when the
/// suite cannot start (no manifest, no conformance.json); every failed check is a `Check`.
pub fn run(manifest_path: &Path) -> Result<Vec<Check>> {
    let harness = Harness::new(manifest_path)?;
    let default_fuel = crate::runtime::Limits::default().fuel;
    let mut checks = Vec::new();
    let location = harness.profile(default_fuel)?;
    let (_, problems) = inspect_robot(&location);
    let consistent = problems.is_empty();
    checks.push(Check::new(
        "consistency",
        if consistent {
            Ok(format!("{} skills", harness.manifest.skills.len()))
        } else {
            Err(ConformanceError(problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("\n")))
        },
    ));
    if !consistent {
        return Ok(checks);
    }
    for case in &harness.spec.cases {
        checks.push(Check::new(format!("case: {}", case.name), run_case(&harness, case, default_fuel)));
    }
    let mut valid: IndexMap<&str, &Case> = IndexMap::new();
    for case in harness.spec.cases.iter().filter(|c| c.expect.status == Status::Success) {
        valid.entry(case.call.0.as_str()).or_insert(case);
    }
    let robot = harness.robot(default_fuel)?;
    for skill in harness.manifest.skills.keys() {
        let Some(case) = valid.get(skill.as_str()) else {
            checks.push(Check::new(
                format!("invalid: {skill}"),
                Err(ConformanceError(format!(
                    "conformance.json has no successful case calling '{skill}' to derive invalid calls from"
                ))),
            ));
            continue;
        };
        let schema = robot.pack_of(skill).map(|p| p.schemas[skill].parameters().clone()).unwrap_or_default();
        for (how, args) in invalid_variants(&schema, &case.call.1) {
            checks.push(Check::new(format!("invalid: {skill}: {how}"), refused_untouched(&robot, skill, &args)));
        }
    }
    if let Some(case) = harness.sample_case() {
        checks.push(Check::new("fuel", starved(&harness, case)));
        checks.push(Check::new("recovery", run_case(&harness, case, default_fuel)));
    }
    Ok(checks)
}

fn run_case(harness: &Harness, case: &Case, fuel: u64) -> Result<String> {
    let robot = harness.robot(fuel)?;
    for (skill, args) in &case.setup {
        let outcome = robot.call(skill, args)?;
        if !outcome.is_success() {
            fail!("setup call {skill} failed: {}", outcome.feedback.unwrap_or_default());
        }
    }
    let before = robot.world_state()?;
    let (skill, args) = &case.call;
    let outcome = robot.call(skill, args)?;
    let after = robot.world_state()?;
    let expect = &case.expect;
    let shown = serde_json::to_string(&outcome)?;
    if outcome.status != expect.status {
        fail!("expected status {:?}, got {shown}", expect.status);
    }
    if let Some(text) = &expect.feedback_contains
        && !outcome.feedback.as_deref().unwrap_or_default().contains(text.as_str())
    {
        fail!("the feedback does not contain {text:?}: {shown}");
    }
    if let Some(want) = &expect.result_includes
        && !includes(outcome.result.as_ref().unwrap_or(&Value::Null), want)
    {
        fail!("the result does not include {want}: {shown}");
    }
    for (kind, count) in &expect.events {
        let got = after.count_events(kind).saturating_sub(before.count_events(kind));
        if got != *count {
            fail!("expected {count} '{kind}' events, the call logged {got}: {shown}");
        }
    }
    for (id, [least, most]) in &expect.moved {
        let position = |s: &lightplanner_sim::SceneState| {
            s.object(id).map(|o| o.position).ok_or_else(|| ConformanceError(format!("the scene has no object '{id}'")))
        };
        let (a, b) = (position(&before)?, position(&after)?);
        let moved = (b[0] - a[0]).hypot(b[1] - a[1]);
        if moved < least - 1e-9 || moved > most + 1e-9 {
            fail!("'{id}' moved {moved:.3} m, expected {least}..={most}: {shown}");
        }
    }
    Ok(outcome.feedback.unwrap_or_default())
}

/// `sub` is included in `value`: every key of an object (recursively), else equality.
fn includes(value: &Value, sub: &Value) -> bool {
    match (value, sub) {
        (Value::Object(v), Value::Object(s)) => s.iter().all(|(k, sv)| v.get(k).is_some_and(|vv| includes(vv, sv))),
        _ => value == sub,
    }
}

/// One schema-breaking variant of `valid` per way to break it.
fn invalid_variants(schema: &Value, valid: &Value) -> Vec<(String, Value)> {
    let mut out = vec![("not an object".to_string(), json!([valid.clone()]))];
    let Some(base) = valid.as_object() else { return out };
    for key in schema["required"].as_array().into_iter().flatten().filter_map(Value::as_str) {
        let mut args = base.clone();
        args.remove(key);
        out.push((format!("missing '{key}'"), Value::Object(args)));
    }
    if schema["additionalProperties"] == json!(false) {
        let mut args = base.clone();
        args.insert("unexpected".into(), json!(1));
        out.push(("unknown argument 'unexpected'".into(), Value::Object(args)));
    }
    for (key, property) in schema["properties"].as_object().into_iter().flatten() {
        let wrong = match property["type"].as_str() {
            Some("string") => json!(7),
            Some("number" | "integer") => json!("7"),
            Some("array") => json!("[1, 2]"),
            Some("boolean") => json!("yes"),
            Some("object") => json!(1),
            _ => continue,
        };
        let mut args = base.clone();
        args.insert(key.clone(), wrong);
        out.push((format!("'{key}' of the wrong type"), Value::Object(args)));
        if let Some(max) = property["maximum"].as_f64() {
            let mut args = base.clone();
            args.insert(key.clone(), json!(max + 1.0));
            out.push((format!("'{key}' above its maximum"), Value::Object(args)));
        }
        if let Some(min) = property["minimum"].as_f64() {
            let mut args = base.clone();
            args.insert(key.clone(), json!(min - 1.0));
            out.push((format!("'{key}' below its minimum"), Value::Object(args)));
        }
        if let Some(max) = property["maxLength"].as_u64() {
            let mut args = base.clone();
            args.insert(key.clone(), json!("x".repeat(max as usize + 1)));
            out.push((format!("'{key}' longer than {max}"), Value::Object(args)));
        }
        if property["type"] == "array"
            && let Some(n) = property["minItems"].as_u64().filter(|&n| n > 0)
        {
            let mut args = base.clone();
            args.insert(key.clone(), json!(vec![0; n as usize - 1]));
            out.push((format!("'{key}' with too few items"), Value::Object(args)));
        }
    }
    out
}

/// The call is refused as invalid arguments and the world did not change.
fn refused_untouched(robot: &Robot, skill: &str, args: &Value) -> Result<String> {
    let before = serde_json::to_value(robot.world_state()?)?;
    let outcome = robot.call(skill, args)?;
    let after = serde_json::to_value(robot.world_state()?)?;
    if outcome.cause != Some(Cause::InvalidArgs) {
        fail!("not refused as invalid-args: {}", serde_json::to_string(&outcome)?);
    }
    if before != after {
        fail!("refused, but the world changed");
    }
    Ok(outcome.feedback.unwrap_or_default())
}

/// The valid case on a budget of 1,000 fuel units is stopped with cause `fuel`.
fn starved(harness: &Harness, case: &Case) -> Result<String> {
    let robot = harness.robot(1_000)?;
    let outcome = robot.call(&case.call.0, &case.call.1)?;
    if outcome.cause != Some(Cause::Fuel) {
        fail!("expected a contained fuel fault, got {}", serde_json::to_string(&outcome)?);
    }
    Ok(outcome.feedback.unwrap_or_default())
}
