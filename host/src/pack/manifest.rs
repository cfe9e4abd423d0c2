//! `pack.toml`: what a skill pack is, which component implements it, which schema file is each
//! skill's LLM signature, and which capabilities it needs. Strict: an unknown field is an error,
//! and every error names the file and the field.

use crate::annotation::{Annotations, Condition, Effect, Kind, Role};
use crate::capability::Capability;
use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use indexmap::IndexMap;
use serde::Deserialize;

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
    /// Skill name -> its schema file (relative to this manifest) and its annotations, in the
    /// order the LLM sees them. Written `pick = "schema.json"` or
    /// `pick = { schema = "schema.json", role = "motion" }`.
    pub skills: IndexMap<String, SkillEntry>,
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

/// One skill of `[skills]`: its schema file and what it declares about itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkillEntry {
    /// The schema file, relative to the manifest.
    pub schema: String,
    /// Its annotations (role, ...); the defaults when only a path is given.
    pub annotations: Annotations,
}

impl<'de> Deserialize<'de> for SkillEntry {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        /// The table form, strict.
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Table {
            schema: String,
            #[serde(default)]
            role: Role,
            #[serde(default)]
            acts_on: Vec<Kind>,
            #[serde(default)]
            requires: Vec<Condition>,
            #[serde(default)]
            effects: Vec<Effect>,
        }
        #[derive(Deserialize)]
        #[serde(
            untagged,
            expecting = "a schema path, or a table { schema = \"...\", role = \"...\", acts_on = [...], requires = [...], effects = [...] }"
        )]
        enum Form {
            Path(String),
            Table(Table),
        }
        Ok(match Form::deserialize(deserializer)? {
            Form::Path(schema) => SkillEntry { schema, annotations: Annotations::default() },
            Form::Table(t) => SkillEntry {
                schema: t.schema,
                annotations: Annotations { role: t.role, acts_on: t.acts_on, requires: t.requires, effects: t.effects },
            },
        })
    }
}

impl PackManifest {
    /// The annotations of every skill of the pack.
    pub fn annotations(&self) -> impl Iterator<Item = (&str, &Annotations)> {
        self.skills.iter().map(|(name, entry)| (name.as_str(), &entry.annotations))
    }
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
    /// The world of the newest WIT (`wit/since_v0.2.0/skill.wit`) the component targets: `skill-pack` (every interface),
    /// `motion-pack` (perception, arm, log) or `perception-pack` (perception, log).
    #[serde(default = "default_world")]
    pub world: String,
    /// Source files, relative to the manifest: the `.c` files, the Python module's file, the
    /// JavaScript entry file. Rust packs build their folder's `Cargo.toml` and list none.
    #[serde(default)]
    pub sources: Vec<String>,
}

/// The worlds of the newest WIT (`wit/since_v0.2.0/skill.wit`) a pack may target.
pub const WORLDS: &[&str] = &["skill-pack", "motion-pack", "perception-pack", "mobile-pack"];

/// A path a build may write or read: relative, below the manifest's folder, not an option.
fn inside_pack(path: &str) -> bool {
    let p = std::path::Path::new(path);
    !path.starts_with('-')
        && p.is_relative()
        && p.components().all(|c| matches!(c, std::path::Component::Normal(_) | std::path::Component::CurDir))
}

/// The one rule for every path a pack names (its component, its schema files; checked at load
/// and again before `check --bless` writes): relative, and — symlinks resolved — inside the pack
/// folder or inside the catalog root above it, the nearest folder holding `plugins/` and
/// `schemas/` (shipped packs name `../../schemas/skills/...`). Anything else could make `--bless` write,
/// or a load read, any file the user can reach (docs/reliability.md row 19).
pub fn contained(manifest: &Location, rel: &str) -> Result<(), String> {
    use std::path::{Component, Path, PathBuf};
    let path = Path::new(rel);
    if rel.is_empty() || path.has_root() || path.components().any(|c| matches!(c, Component::Prefix(_))) {
        return Err(format!("'{rel}' must be a path relative to the pack folder (absolute paths are refused)"));
    }
    let Location::Disk(file) = manifest else {
        // Embedded files are the binary's own: a `..` past the catalog root leads nowhere.
        return Ok(());
    };
    let outside =
        || format!("'{rel}' leads outside the pack folder and outside the catalog that holds plugins/ and schemas/");
    let folder = file.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let folder = folder.canonicalize().map_err(|e| format!("the pack folder {}: {e}", folder.display()))?;
    let mut allowed: Vec<PathBuf> = vec![folder.clone()];
    // The catalog: the nearest folder above the pack holding both plugins/ and schemas/ (a
    // checkout's root for its packs and its test fixtures alike).
    if let Some(root) = folder.ancestors().skip(1).find(|a| a.join("plugins").is_dir() && a.join("schemas").is_dir()) {
        allowed.push(root.to_path_buf());
    }
    // Resolve what exists of the path (symlinks included), then the rest by its names.
    let target = folder.join(path);
    let mut existing = target.as_path();
    let mut rest = Vec::new();
    let resolved = loop {
        match existing.canonicalize() {
            Ok(real) => break real,
            // A link to nowhere would be followed by a write: refused like one leading out.
            Err(_) if existing.symlink_metadata().is_ok() => return Err(outside()),
            Err(_) => {
                rest.push(existing.file_name().ok_or_else(outside)?.to_owned());
                existing = existing.parent().ok_or_else(outside)?;
            }
        }
    };
    let mut resolved = resolved;
    for name in rest.iter().rev() {
        if name == ".." {
            return Err(outside());
        }
        resolved.push(name);
    }
    if allowed.iter().any(|a| resolved.starts_with(a)) { Ok(()) } else { Err(outside()) }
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

impl PackManifest {
    /// Read and check a `pack.toml`.
    pub fn load(location: &Location) -> Result<Self, Diagnostic> {
        let manifest: PackManifest = location.read_toml()?;
        match (&manifest.component.path, &manifest.component.crate_name) {
            (Some(_), None) | (None, Some(_)) => {}
            _ => return Err(Diagnostic::new(location, "component", "give exactly one of `path` or `crate`")),
        }
        if let Some(build) = &manifest.build {
            if manifest.component.path.is_none() {
                return Err(Diagnostic::new(location, "build", "a built pack names its output in `component.path`"));
            }
            if build.lang != Lang::Rust && build.sources.is_empty() {
                return Err(Diagnostic::new(
                    location,
                    "build.sources",
                    format!("a {} pack lists its source files", build.lang),
                ));
            }
            if !WORLDS.contains(&build.world.as_str()) {
                return Err(Diagnostic::new(
                    location,
                    "build.world",
                    format!("'{}' is not a world of wit/since_v0.2.0/skill.wit ({})", build.world, WORLDS.join(", ")),
                ));
            }
            let paths = build.sources.iter().chain(manifest.component.path.iter());
            if let Some(bad) = paths.into_iter().find(|p| !inside_pack(p)) {
                return Err(Diagnostic::new(
                    location,
                    "build",
                    format!("'{bad}' must be a relative path inside the pack folder (no '..', not absolute)"),
                ));
            }
        }
        if manifest.skills.is_empty() {
            return Err(Diagnostic::new(location, "skills", "a pack needs at least one skill"));
        }
        if let Some(path) = &manifest.component.path {
            contained(location, path).map_err(|why| Diagnostic::new(location, "component.path", why))?;
        }
        for (skill, entry) in &manifest.skills {
            contained(location, &entry.schema)
                .map_err(|why| Diagnostic::new(location, format!("skills.{skill}.schema"), why))?;
        }
        if !valid_name(&manifest.name) {
            return Err(Diagnostic::new(location, "name", "use lowercase letters, digits and '-'"));
        }
        Ok(manifest)
    }
}

/// Whether `name` is a lowercase, digit and '-' name (packs, tasks sent inline to `serve`).
pub fn valid_name(name: &str) -> bool {
    !name.is_empty() && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
}
