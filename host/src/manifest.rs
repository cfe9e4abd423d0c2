//! The two configuration files of the runtime: a pack's `pack.toml` and a robot profile.
//! Both are strict (unknown fields are errors) and their errors name the file and the field.

use crate::capability::Capability;
use crate::catalog::Location;
use indexmap::IndexMap;
use serde::Deserialize;

/// A configuration file that could not be read or understood.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {reason}")]
pub struct ManifestError {
    /// The offending file.
    pub file: String,
    /// What is wrong, naming the field where there is one.
    pub reason: String,
}

impl ManifestError {
    /// An error about `file`.
    pub fn new(file: &Location, reason: impl Into<String>) -> Self {
        Self { file: file.to_string(), reason: reason.into() }
    }
}

/// `pack.toml`: what a skill pack is, which component implements it, which schema file is
/// each skill's LLM signature, and which capabilities it needs.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PackManifest {
    /// Pack name, unique per robot.
    pub name: String,
    /// Semantic version of the pack.
    pub version: semver::Version,
    /// One line for humans.
    #[serde(default)]
    pub description: String,
    /// The WebAssembly component.
    pub component: ComponentSource,
    /// Skill name -> schema file (relative to this manifest), in the order the LLM sees them.
    pub skills: IndexMap<String, String>,
    /// Host interfaces the component may import; the robot profile must grant each.
    #[serde(default)]
    pub capabilities: Vec<Capability>,
    /// How `lightplanner build` makes the component from sources (packs not built into the
    /// binary: other languages, or Rust outside this workspace).
    #[serde(default)]
    pub build: Option<BuildSpec>,
    /// sha256 pins: a component or schema file that no longer matches refuses the load (a
    /// changed tool description is a prompt-injection vector). Written by `lightplanner pin`.
    #[serde(default)]
    pub pins: Option<Pins>,
}

/// `[pins]` of `pack.toml`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pins {
    /// sha256 of the component bytes.
    #[serde(default)]
    pub component: Option<String>,
    /// Skill name -> sha256 of its schema file's bytes; every skill must have one.
    #[serde(default)]
    pub schemas: IndexMap<String, String>,
}

/// The language a pack is written in, which picks its toolchain.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Lang {
    /// Rust with wit-bindgen and the SDK (cargo, wasm32-wasip2).
    Rust,
    /// C with wit-bindgen's C generator, clang and wasi-libc, adapted from WASI preview 1.
    C,
    /// Python with componentize-py.
    Python,
    /// JavaScript with jco / componentize-js.
    Js,
}

impl std::fmt::Display for Lang {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Lang::Rust => "rust",
            Lang::C => "c",
            Lang::Python => "python",
            Lang::Js => "js",
        })
    }
}

/// `[build]` of `pack.toml`: what `lightplanner build` compiles into `component.path`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildSpec {
    /// The pack's language.
    pub lang: Lang,
    /// The world of `wit/skill.wit` the component targets: `skill-pack` (every interface),
    /// `motion-pack` (perception, arm, log) or `perception-pack` (perception, log).
    #[serde(default = "default_world")]
    pub world: String,
    /// Source files, relative to the manifest: the `.c` files, the Python module's file, the
    /// JavaScript entry file. Rust packs build their folder's `Cargo.toml` and list none.
    #[serde(default)]
    pub sources: Vec<String>,
}

/// The worlds of `wit/skill.wit` a pack may target.
pub const WORLDS: &[&str] = &["skill-pack", "motion-pack", "perception-pack", "mobile-pack"];

/// A path a build may write or read: relative, below the manifest's folder, not an option.
fn inside_pack(path: &str) -> bool {
    let p = std::path::Path::new(path);
    !path.starts_with('-')
        && p.is_relative()
        && p.components().all(|c| matches!(c, std::path::Component::Normal(_) | std::path::Component::CurDir))
}

fn default_world() -> String {
    "skill-pack".into()
}

/// Where a pack's component comes from.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComponentSource {
    /// A `.wasm` component file, relative to the manifest.
    pub path: Option<String>,
    /// A guest crate of this repository, built by the host's build step and embedded.
    #[serde(rename = "crate")]
    pub crate_name: Option<String>,
}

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
}

fn default_backend() -> String {
    "sim".into()
}

/// Sandbox limits of one skill call.
#[derive(Debug, Clone, Copy, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Fuel (roughly, WebAssembly instructions) one call may spend: deterministic.
    pub fuel: u64,
    /// Wall-clock deadline of one call, host calls included (milliseconds).
    pub timeout_ms: u64,
    /// Linear memory a call may grow to (MiB).
    pub memory_mib: u64,
    /// How long one capability call may take before the host gives up on the backend (ms).
    pub backend_timeout_ms: u64,
    /// Largest result or feedback a skill may return (bytes).
    pub max_output_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            fuel: 2_000_000_000,
            timeout_ms: 10_000,
            memory_mib: 64,
            backend_timeout_ms: 2_000,
            max_output_bytes: 1 << 20,
        }
    }
}

/// Where the tool may go and how fast, in the robot frame (metres, m/s).
#[derive(Debug, Clone, Copy, Deserialize, serde::Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SafetyEnvelope {
    /// Largest horizontal distance of the tool from the base.
    pub reach: f64,
    /// Workspace box, x range.
    pub x: [f64; 2],
    /// Workspace box, y range.
    pub y: [f64; 2],
    /// Workspace box, z range; the lower bound is the table plane.
    pub z: [f64; 2],
    /// Largest tool speed.
    pub max_speed: f64,
}

fn parse_toml<T: serde::de::DeserializeOwned>(location: &Location) -> Result<T, ManifestError> {
    let text = location.read_text().map_err(|e| ManifestError::new(location, format!("cannot read: {e}")))?;
    toml::from_str(&text).map_err(|e| {
        let span = e.span().map(|s| line_of(&text, s.start)).map(|l| format!("line {l}: ")).unwrap_or_default();
        ManifestError::new(location, format!("{span}{}", e.message()))
    })
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

impl PackManifest {
    /// Read and check a `pack.toml`.
    pub fn load(location: &Location) -> Result<Self, ManifestError> {
        let manifest: PackManifest = parse_toml(location)?;
        match (&manifest.component.path, &manifest.component.crate_name) {
            (Some(_), None) | (None, Some(_)) => {}
            _ => return Err(ManifestError::new(location, "component: give exactly one of `path` or `crate`")),
        }
        if let Some(build) = &manifest.build {
            if manifest.component.path.is_none() {
                return Err(ManifestError::new(location, "build: a built pack names its output in `component.path`"));
            }
            if build.lang != Lang::Rust && build.sources.is_empty() {
                return Err(ManifestError::new(
                    location,
                    format!("build.sources: a {} pack lists its source files", build.lang),
                ));
            }
            if !WORLDS.contains(&build.world.as_str()) {
                return Err(ManifestError::new(
                    location,
                    format!("build.world: '{}' is not a world of wit/skill.wit ({})", build.world, WORLDS.join(", ")),
                ));
            }
            let paths = build.sources.iter().chain(manifest.component.path.iter());
            if let Some(bad) = paths.into_iter().find(|p| !inside_pack(p)) {
                return Err(ManifestError::new(
                    location,
                    format!("build: '{bad}' must be a relative path inside the pack folder (no '..', not absolute)"),
                ));
            }
        }
        if manifest.skills.is_empty() {
            return Err(ManifestError::new(location, "skills: a pack needs at least one skill"));
        }
        if !valid_name(&manifest.name) {
            return Err(ManifestError::new(location, "name: use lowercase letters, digits and '-'"));
        }
        Ok(manifest)
    }
}

impl RobotProfile {
    /// Read and check a robot profile.
    pub fn load(location: &Location) -> Result<Self, ManifestError> {
        let profile: RobotProfile = parse_toml(location)?;
        let s = &profile.safety;
        let finite =
            [s.reach, s.x[0], s.x[1], s.y[0], s.y[1], s.z[0], s.z[1], s.max_speed].iter().all(|v| v.is_finite());
        if !finite || s.x[0] >= s.x[1] || s.y[0] >= s.y[1] || s.z[0] >= s.z[1] || s.reach <= 0.0 || s.max_speed <= 0.0 {
            return Err(ManifestError::new(location, "safety: ranges must be finite, non-empty [low, high] pairs"));
        }
        if !["sim", "mock"].contains(&profile.backend.as_str()) {
            return Err(ManifestError::new(
                location,
                format!("backend: unknown backend '{}' (expected sim or mock)", profile.backend),
            ));
        }
        Ok(profile)
    }
}

fn valid_name(name: &str) -> bool {
    !name.is_empty() && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
}
