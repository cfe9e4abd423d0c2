//! A skill pack: its manifest (`pack.toml`), its pins, how non-Rust packs are built and new ones
//! scaffolded, and loading one: manifest, component (compiled, cached), its imports checked against
//! the manifest and the robot's grants, its exports against the manifest and the schema files,
//! and a pre-instantiated component ready for a fresh instance per call.
//!
//! Inspection collects every problem rather than stopping at the first, so `check` can list
//! them all; loading refuses a pack with any problem.

pub mod build;
pub mod manifest;
pub mod pin;
pub mod scaffold;

use crate::annotation::Role;
use crate::capability::Capability;
use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use crate::runtime::guest::{AnySkillPre, RawOutcome};
use crate::runtime::host::{Capabilities, HostState};
use crate::runtime::{Limits, SERVED_VERSIONS, WIT_PACKAGE, WIT_VERSION, compile_cached, engine, root_message, ticks};
use crate::schema::SkillSchema;
use crate::shared::sha256_hex;
use indexmap::IndexMap;
use manifest::PackManifest;
use serde_json::Value;
use std::collections::BTreeSet;
use std::fmt;
use wasmtime::Store;
use wasmtime::component::{Component, Linker};

/// The WASI 0.2 packages the linker serves (`wasmtime_wasi::p2::add_to_linker_sync`): what
/// guest runtimes such as wasi-libc's adapter import. Anything else under `wasi:` is refused
/// at load, naming the import.
const WASI_PROVIDED: &[&str] =
    &["wasi:cli/", "wasi:clocks/", "wasi:filesystem/", "wasi:io/", "wasi:random/", "wasi:sockets/"];

/// A skill as the component itself describes it (`list-skills`).
#[derive(Debug, Clone, PartialEq)]
pub struct ExportedSkill {
    /// Skill name.
    pub name: String,
    /// Description the SDK put in.
    pub description: String,
    /// Parameters schema derived from the code.
    pub parameters: Value,
}

/// A pack ready to run: every call instantiates `pre` afresh.
pub struct LoadedPack {
    /// Where its manifest is.
    pub location: Location,
    /// The manifest.
    pub manifest: PackManifest,
    /// sha256 of the component bytes, for traces and provenance.
    pub component_sha256: String,
    /// Capabilities the component imports.
    pub imports: BTreeSet<Capability>,
    /// Skill name -> its schema file, compiled.
    pub schemas: IndexMap<String, SkillSchema>,
    /// What the component says it exports.
    pub exported: Vec<ExportedSkill>,
    pre: AnySkillPre,
}

impl fmt::Debug for LoadedPack {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LoadedPack").field("name", &self.manifest.name).field("location", &self.location).finish()
    }
}

impl LoadedPack {
    /// Run skill `name` with `args` in a fresh instance of the component in `store`.
    pub fn invoke(&self, store: &mut Store<HostState>, name: &str, args: &str) -> wasmtime::Result<RawOutcome> {
        self.pre.invoke(store, name, args)
    }

    /// The WIT version the component was built against (`0.1`, `0.2`).
    pub fn wit_version(&self) -> &'static str {
        self.pre.wit_version()
    }
}

/// Who grants capabilities to the pack being inspected.
pub struct Grant<'a> {
    /// The granted capabilities.
    pub granted: &'a BTreeSet<Capability>,
    /// The profile granting them, for messages.
    pub profile: &'a str,
    /// The linker offering exactly those.
    pub linker: &'a Linker<HostState>,
}

/// Inspect (and, when there is no problem, load) the pack whose manifest is at `location`.
pub fn inspect(location: &Location, grant: &Grant<'_>) -> (Option<LoadedPack>, Vec<Diagnostic>) {
    let mut problems = Vec::new();
    let manifest = match PackManifest::load(location) {
        Ok(m) => m,
        Err(e) => return (None, vec![e]),
    };
    let (bytes, component_file) = match component_bytes(location, &manifest) {
        Ok(found) => found,
        Err(p) => return (None, vec![p]),
    };
    let component = match compile_cached(&bytes) {
        Ok(c) => c,
        Err(e) => {
            let reason = format!("not a loadable WebAssembly component: {}", root_message(&e));
            return (None, vec![Diagnostic::new(&component_file, "-", reason)]);
        }
    };
    let imports = check_interfaces(&component, &component_file, &mut problems);
    check_pins(location, &manifest, &bytes, &mut problems);
    for capability in &imports {
        if !manifest.capabilities.contains(capability) {
            problems.push(Diagnostic::new(
                location,
                "capabilities",
                format!("the component imports '{capability}' but pack.toml does not declare it"),
            ));
        }
        if !grant.granted.contains(capability) {
            problems.push(Diagnostic::new(
                location,
                "capabilities",
                format!(
                    "pack '{}' requires capability '{capability}', which is not granted by robot profile '{}'",
                    manifest.name, grant.profile
                ),
            ));
        }
    }
    let mut schemas = IndexMap::new();
    for (skill, entry) in &manifest.skills {
        match SkillSchema::load(&location.sibling(&entry.schema), skill) {
            Ok(schema) => {
                schemas.insert(skill.clone(), schema);
            }
            Err(e) => problems.push(e),
        }
    }
    // Keep going past schema and grant problems so `check` reports the export mismatches too;
    // without every import in the linker the component cannot be instantiated at all.
    let pre = match grant.linker.instantiate_pre(&component).and_then(AnySkillPre::new) {
        Ok(pre) => pre,
        Err(e) => {
            if problems.is_empty() {
                problems.push(Diagnostic::new(&component_file, "-", root_message(&e)));
            }
            return (None, problems);
        }
    };
    let exported = match list_skills(&pre) {
        Ok(list) => list,
        Err(reason) => {
            problems.push(Diagnostic::new(&component_file, "list-skills", reason));
            return (None, problems);
        }
    };
    compare_exports(location, &manifest, &schemas, &exported, &mut problems);
    check_annotations(location, &manifest, &schemas, &mut problems);
    if !problems.is_empty() {
        return (None, problems);
    }
    let pack = LoadedPack {
        location: location.clone(),
        component_sha256: sha256_hex(&bytes),
        manifest,
        imports,
        schemas,
        exported,
        pre,
    };
    (Some(pack), problems)
}

/// The bytes of the pack's component (a file, or a component built into the binary) and how
/// to name it in messages.
pub fn component_bytes(location: &Location, manifest: &PackManifest) -> Result<(Vec<u8>, String), Diagnostic> {
    if let Some(path) = &manifest.component.path {
        let file = match location.sibling(path) {
            Location::Builtin(rel) => catalog::built_component_file(&rel),
            disk => disk,
        };
        return file.read().map(|b| (b, file.to_string())).map_err(|e| {
            let hint = match &manifest.build {
                Some(build) => format!(
                    "; build it with `lightplanner build {}` (toolchain: `bash sdk/toolchains.sh {}`)",
                    location_dir(&file, path),
                    build.lang
                ),
                None => String::new(),
            };
            Diagnostic::new(location, "component.path", format!("cannot read {file}: {e}{hint}"))
        });
    }
    let name = manifest.component.crate_name.as_deref().unwrap_or_default();
    catalog::builtin_component(name).map(|b| (b.to_vec(), format!("<built-in component {name}>"))).ok_or_else(|| {
        Diagnostic::new(location, "component.crate", format!("'{name}' is not a guest crate built into this binary"))
    })
}

/// The component and every schema file must match their `[pins]`, when the pack has them.
fn check_pins(location: &Location, manifest: &PackManifest, component: &[u8], problems: &mut Vec<Diagnostic>) {
    let Some(pins) = &manifest.pins else { return };
    let changed = |what: &str, now: &str, pinned: &str| {
        format!(
            "{what} has sha256 {now}, pack.toml pins {pinned}: it changed since it was pinned (if the change is \
             yours, review it and run `lightplanner pin`)"
        )
    };
    if let Some(pinned) = &pins.component {
        let now = sha256_hex(component);
        if &now != pinned {
            problems.push(Diagnostic::new(location, "pins.component", changed("the component", &now, pinned)));
        }
    }
    for (skill, entry) in &manifest.skills {
        let field = format!("pins.schemas.{skill}");
        let Some(pinned) = pins.schemas.get(skill) else {
            problems.push(Diagnostic::new(location, field, "the pack pins its files but not this skill's schema"));
            continue;
        };
        let schema = location.sibling(&entry.schema);
        if let Ok(bytes) = schema.read() {
            let now = sha256_hex(&bytes);
            if &now != pinned {
                problems.push(Diagnostic::new(location, field, changed(&schema.to_string(), &now, pinned)));
            }
        }
    }
}

/// The pins of the pack at `location` as they are now: (component sha256, skill -> schema sha256).
pub fn current_pins(location: &Location) -> Result<(String, IndexMap<String, String>), Diagnostic> {
    let manifest = PackManifest::load(location)?;
    let (bytes, _) = component_bytes(location, &manifest)?;
    let mut schemas = IndexMap::new();
    for (skill, entry) in &manifest.skills {
        let schema = location.sibling(&entry.schema);
        let bytes = schema.read().map_err(|e| Diagnostic::new(&schema, "-", format!("cannot read: {e}")))?;
        schemas.insert(skill.clone(), sha256_hex(&bytes));
    }
    Ok((sha256_hex(&bytes), schemas))
}

/// The pack folder of component `file` whose manifest names it `rel`, for the build hint.
fn location_dir(file: &Location, rel: &str) -> String {
    let shown = file.to_string();
    let depth = rel.split('/').count();
    let mut parts: Vec<&str> = shown.split('/').collect();
    parts.truncate(parts.len().saturating_sub(depth));
    if parts.is_empty() { ".".into() } else { parts.join("/") }
}

/// Classify the component's imports and exports; returns the capabilities it imports.
fn check_interfaces(component: &Component, file: &str, problems: &mut Vec<Diagnostic>) -> BTreeSet<Capability> {
    let engine = engine();
    let ty = component.component_type();
    let mut imports = BTreeSet::new();
    for (name, _) in ty.imports(engine) {
        if name.starts_with("wasi:") {
            if !WASI_PROVIDED.iter().any(|p| name.starts_with(p)) {
                problems.push(Diagnostic::new(
                    file,
                    "imports",
                    format!(
                        "imports '{name}', which this host does not provide (it links WASI 0.2 {}, with an empty \
                         sandbox)",
                        WASI_PROVIDED.iter().map(|p| p.trim_end_matches('/')).collect::<Vec<_>>().join(", ")
                    ),
                ));
            }
            continue;
        }
        match split_interface(name) {
            Some((package, interface, version)) if package == WIT_PACKAGE => {
                if !compatible(&version) {
                    problems.push(Diagnostic::new(file, "imports", version_reason(name, &version)));
                } else if let Some(capability) = Capability::from_interface(interface)
                    && (version.minor >= 2 || !matches!(capability, Capability::Base | Capability::Faces))
                {
                    imports.insert(capability);
                } else if interface != "types" {
                    problems.push(Diagnostic::new(
                        file,
                        "imports",
                        format!("imports '{name}', which this host does not provide"),
                    ));
                }
            }
            _ => problems.push(Diagnostic::new(
                file,
                "imports",
                format!("imports '{name}', which this host does not provide"),
            )),
        }
    }
    let mut exports_skill = false;
    for (name, _) in ty.exports(engine) {
        if let Some((package, "skill", version)) = split_interface(name)
            && package == WIT_PACKAGE
        {
            if compatible(&version) {
                exports_skill = true;
            } else {
                problems.push(Diagnostic::new(file, "exports", version_reason(name, &version)));
                return imports;
            }
        }
    }
    if !exports_skill {
        problems.push(Diagnostic::new(
            file,
            "exports",
            format!("the component does not export '{WIT_PACKAGE}/skill@{WIT_VERSION}': it is not a skill pack"),
        ));
    }
    imports
}

fn version_reason(name: &str, version: &semver::Version) -> String {
    let served: Vec<String> = SERVED_VERSIONS.iter().map(|(major, minor)| format!("{major}.{minor}.x")).collect();
    format!("'{name}' is WIT version {version}; this host serves {WIT_PACKAGE}@{}", served.join(" and "))
}

fn compatible(version: &semver::Version) -> bool {
    SERVED_VERSIONS.contains(&(version.major, version.minor))
}

/// `pkg:name/interface@1.2.3` -> (`pkg:name`, `interface`, 1.2.3).
fn split_interface(name: &str) -> Option<(&str, &str, semver::Version)> {
    let (path, version) = name.split_once('@')?;
    let (package, interface) = path.split_once('/')?;
    Some((package, interface, semver::Version::parse(version).ok()?))
}

/// Call `list-skills` in a throwaway instance with a small budget.
fn list_skills(pre: &AnySkillPre) -> Result<Vec<ExportedSkill>, String> {
    let limits = Limits::default();
    let caps = Capabilities::inert();
    let mut store = Store::new(engine(), HostState::new(caps, (limits.memory_mib as usize) << 20));
    store.limiter(|s| &mut s.memory);
    store.set_fuel(200_000_000).map_err(|e| e.to_string())?;
    store.set_epoch_deadline(ticks(limits.timeout_ms));
    let infos = pre.list_skills(&mut store).map_err(|e| root_message(&e))?;
    infos
        .into_iter()
        .map(|info| {
            let parameters = serde_json::from_str(&info.parameters)
                .map_err(|e| format!("skill '{}' exports a parameters schema that is not JSON: {e}", info.name))?;
            Ok(ExportedSkill { name: info.name, description: info.description, parameters })
        })
        .collect()
}

/// Manifest, component exports and schema files must tell the same story.
fn compare_exports(
    location: &Location,
    manifest: &PackManifest,
    schemas: &IndexMap<String, SkillSchema>,
    exported: &[ExportedSkill],
    problems: &mut Vec<Diagnostic>,
) {
    for skill in manifest.skills.keys() {
        if !exported.iter().any(|e| &e.name == skill) {
            problems.push(Diagnostic::new(
                location,
                format!("skills.{skill}"),
                "listed in pack.toml but the component does not export it",
            ));
        }
    }
    for export in exported {
        let Some(schema) = schemas.get(&export.name) else {
            problems.push(Diagnostic::new(
                location,
                "skills",
                format!("the component exports '{}' but pack.toml gives it no schema file", export.name),
            ));
            continue;
        };
        if schema.parameters() != &export.parameters {
            problems.push(Diagnostic::new(
                &schema.location,
                "/parameters",
                format!("differs from the schema the component derives from its code: expected {}", export.parameters),
            ));
        }
        if schema.function["description"].as_str() != Some(export.description.as_str()) {
            problems.push(Diagnostic::new(
                &schema.location,
                "/description",
                format!("differs from the component's description: expected {:?}", export.description),
            ));
        }
    }
}

/// What a skill declares must fit what its schema says it takes and what the host can track: a
/// finishing skill takes no required argument, a detection takes a text query, `acts_on` needs
/// a box from a detection (`x-lightplanner-source`) to read the kind from, and a precondition
/// or effect on the gripper or a drawer needs the arm, the only capability that tracks them.
fn check_annotations(
    location: &Location,
    manifest: &PackManifest,
    schemas: &IndexMap<String, SkillSchema>,
    problems: &mut Vec<Diagnostic>,
) {
    for (skill, annotations) in manifest.annotations() {
        let Some(schema) = schemas.get(skill) else { continue };
        let parameters = schema.parameters();
        let required: Vec<&str> =
            parameters["required"].as_array().into_iter().flatten().filter_map(serde_json::Value::as_str).collect();
        let text_argument =
            parameters["properties"].as_object().is_some_and(|p| p.values().any(|v| v["type"] == "string"));
        let field = format!("skills.{skill}.role");
        let wrong = |why: String| Diagnostic::new(location, field.clone(), why);
        match annotations.role {
            Role::Finish if !required.is_empty() => problems.push(wrong(format!(
                "a finishing skill takes no required argument, but '{skill}' requires {}",
                required.join(", ")
            ))),
            Role::Detection if !text_argument => {
                problems.push(wrong(format!("a detection takes a text query, but '{skill}' has no string argument")))
            }
            _ => {}
        }
        if !annotations.acts_on.is_empty() && schema.detection_sources().is_empty() {
            problems.push(Diagnostic::new(
                location,
                format!("skills.{skill}.acts_on"),
                format!(
                    "'{skill}' takes no box from a detection (x-lightplanner-source), so no kind can be read for it"
                ),
            ));
        }
        let tracked =
            annotations.requires.iter().map(|c| c.as_str()).chain(annotations.effects.iter().map(|e| e.as_str()));
        if !manifest.capabilities.contains(&Capability::Arm)
            && let Some(what) = tracked.into_iter().next()
        {
            problems.push(Diagnostic::new(
                location,
                format!("skills.{skill}.requires"),
                format!(
                    "'{what}' is state of the gripper or a drawer, which only the arm capability tracks, and the pack does not declare arm"
                ),
            ));
        }
    }
}

/// The function objects a pack's component derives from its code, paired with the schema
/// file each belongs to (from the manifest; `<skill>.json` beside the others when unlisted).
/// What `check --bless` writes.
pub fn derived_functions(
    location: &Location,
    linker: &Linker<HostState>,
) -> Result<Vec<(Location, Value)>, Diagnostic> {
    let manifest = PackManifest::load(location)?;
    let (bytes, file) = component_bytes(location, &manifest)?;
    let component = compile_cached(&bytes).map_err(|e| Diagnostic::new(&file, "-", root_message(&e)))?;
    let pre = linker
        .instantiate_pre(&component)
        .and_then(AnySkillPre::new)
        .map_err(|e| Diagnostic::new(&file, "-", root_message(&e)))?;
    let exported = list_skills(&pre).map_err(|reason| Diagnostic::new(&file, "list-skills", reason))?;
    let fallback_dir = manifest.skills.values().next().map_or_else(|| "x.json".into(), |e| e.schema.clone());
    exported
        .into_iter()
        .map(|skill| {
            let rel = manifest.skills.get(&skill.name).map(|e| e.schema.clone()).unwrap_or_else(|| {
                let dir = fallback_dir.rsplit_once('/').map(|(d, _)| format!("{d}/")).unwrap_or_default();
                format!("{dir}{}.json", skill.name)
            });
            // A skill name the component made up goes through the same rule as the manifest's
            // paths before `--bless` writes there.
            manifest::contained(location, &rel).map_err(|why| {
                Diagnostic::new(location, format!("skills.{}.schema", skill.name), format!("not blessed: {why}"))
            })?;
            let function = serde_json::json!({
                "name": skill.name,
                "description": skill.description,
                "parameters": skill.parameters,
            });
            Ok((location.sibling(&rel), function))
        })
        .collect()
}
