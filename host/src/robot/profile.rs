//! A robot profile (`robots/NAME.toml`): the packs a robot runs, what it grants them, the
//! backend serving the capabilities, and the limits the host enforces. Strict: an unknown field
//! is an error, and every error names the file and the field.

use crate::annotation::{Annotated, KindMap};
use crate::capability::Capability;
use crate::capability::safety::SafetyEnvelope;
use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use crate::runtime::Limits;
use serde::Deserialize;

/// A robot profile (`robots/NAME.toml`): the packs a robot runs, what it grants them, the
/// backend serving the capabilities, and the limits the host enforces.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotProfile {
    /// Profile name.
    pub name: String,
    /// One line for humans.
    #[serde(default)]
    pub description: String,
    /// Which backend serves perception and arm: `sim` (the built-in simulator) or `mock`.
    #[serde(default = "default_backend")]
    pub backend: String,
    /// The default scene for the simulator backend.
    #[serde(default)]
    pub scene: Option<String>,
    /// Packs by built-in name or path (relative to the profile).
    pub packs: Vec<String>,
    /// Capabilities granted to the packs. Deny by default.
    #[serde(default)]
    pub grants: Vec<Capability>,
    /// Per-call sandbox limits.
    #[serde(default)]
    pub limits: Limits,
    /// The arm's safety envelope, enforced by the host on every command.
    pub safety: SafetyEnvelope,
    /// The detector's label words and the kinds of object they name (what a skill's
    /// `acts_on` is checked against); empty: every label passes.
    #[serde(default)]
    pub kinds: KindMap,
}

/// `schemas/robot.schema.json`, compiled once.
fn profile_schema() -> &'static jsonschema::Validator {
    static SCHEMA: std::sync::OnceLock<jsonschema::Validator> = std::sync::OnceLock::new();
    SCHEMA.get_or_init(|| {
        let text = catalog::builtin_file("schemas/robot.schema.json").expect("the profile schema is embedded");
        let schema = serde_json::from_slice(text).expect("the embedded profile schema is JSON");
        crate::schema::compile(&schema).expect("the embedded profile schema compiles")
    })
}

fn default_backend() -> String {
    "sim".into()
}

impl RobotProfile {
    /// Read and check a robot profile.
    ///
    /// Every load applies the same rules as `check` (docs/reliability.md row 20): the file
    /// against `schemas/robot.schema.json` (its bounds on limits, ranges of exactly two numbers),
    /// then what a schema cannot say. `call` and `run` cannot run on limits `check` refuses.
    pub fn load(location: &Location) -> Result<Self, Diagnostic> {
        let value: serde_json::Value = location.read_toml()?;
        if let Some(v) = crate::schema::violations(profile_schema(), &value).into_iter().next() {
            return Err(Diagnostic::new(location, if v.pointer.is_empty() { "-".into() } else { v.pointer }, v.reason));
        }
        let profile: RobotProfile = location.read_toml()?;
        let s = &profile.safety;
        let finite =
            [s.reach, s.x[0], s.x[1], s.y[0], s.y[1], s.z[0], s.z[1], s.max_speed].iter().all(|v| v.is_finite());
        if !finite || s.x[0] >= s.x[1] || s.y[0] >= s.y[1] || s.z[0] >= s.z[1] || s.reach <= 0.0 || s.max_speed <= 0.0 {
            return Err(Diagnostic::new(location, "safety", "ranges must be finite, non-empty [low, high] pairs"));
        }
        let widest = [s.x[0], s.x[1], s.y[0], s.y[1]].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if widest > s.reach {
            return Err(Diagnostic::new(
                location,
                "safety",
                format!("the workspace box reaches {widest} m from the base, past the arm's reach of {} m", s.reach),
            ));
        }
        if !["sim", "mock"].contains(&profile.backend.as_str()) {
            return Err(Diagnostic::new(
                location,
                "backend",
                format!("unknown backend '{}' (expected sim or mock)", profile.backend),
            ));
        }
        Ok(profile)
    }
}

impl RobotProfile {
    /// The annotations of every skill of this profile's packs, read from their manifests alone
    /// (no component is loaded): what a task file's plan is checked against. `location` is where
    /// the profile was read, for relative pack paths.
    pub fn annotated(&self, location: &Location) -> Result<Annotated, Diagnostic> {
        let mut out = Annotated::default();
        for reference in &self.packs {
            let pack = catalog::pack(reference, location).ok_or_else(|| {
                Diagnostic::new(location, "packs", format!("unknown pack '{reference}': not built in and not a path"))
            })?;
            let manifest = crate::pack::manifest::PackManifest::load(&pack)?;
            out.0.extend(manifest.annotations().map(|(name, a)| (name.to_string(), a.clone())));
        }
        Ok(out)
    }
}
