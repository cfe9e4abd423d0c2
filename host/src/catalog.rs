//! Where packs, profiles, schemas and tasks come from: the catalog embedded in the binary at
//! build time, or files on disk. A name finds the built-in; a path always overrides.

use crate::diagnostic::Diagnostic;
use std::fmt;
use std::path::{Component, Path, PathBuf};

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/builtin.rs"));
}

/// A file's location: inside the embedded catalog (path relative to the repository root) or
/// on disk. Relative references inside a file (a pack's schema paths) resolve against it.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Location {
    /// A file of the embedded catalog, e.g. `robots/ur3-tabletop.toml`.
    Builtin(String),
    /// A file on disk.
    Disk(PathBuf),
}

impl Location {
    /// The location of `rel` taken relative to this file's folder.
    pub fn sibling(&self, rel: &str) -> Location {
        match self {
            Location::Builtin(path) => {
                let parent = Path::new(path).parent().unwrap_or(Path::new(""));
                Location::Builtin(normalize(&parent.join(rel)))
            }
            Location::Disk(path) => {
                let parent = path.parent().unwrap_or(Path::new("."));
                Location::Disk(lexical(&parent.join(rel)))
            }
        }
    }

    /// The file's bytes (a component): a regular file of at most [`MAX_COMPONENT_BYTES`].
    pub fn read(&self) -> Result<Vec<u8>, std::io::Error> {
        self.read_capped(MAX_COMPONENT_BYTES)
    }

    /// The file's bytes when it is a regular file of at most `cap` bytes (a FIFO would block,
    /// `/dev/zero` never ends: both are refused before anything is read).
    pub fn read_capped(&self, cap: u64) -> Result<Vec<u8>, std::io::Error> {
        match self {
            Location::Builtin(path) => builtin_file(path)
                .map(<[u8]>::to_vec)
                .ok_or_else(|| std::io::Error::new(std::io::ErrorKind::NotFound, format!("no built-in file {path}"))),
            Location::Disk(path) => read_regular(path, cap),
        }
    }

    /// The file's text (a manifest, profile, schema, task or scene): at most [`MAX_TEXT_BYTES`].
    pub fn read_text(&self) -> Result<String, std::io::Error> {
        String::from_utf8(self.read_capped(MAX_TEXT_BYTES)?)
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
    }

    /// The file parsed as TOML into `T` (strict types reject unknown fields); a fault names the
    /// line and what serde says about it.
    pub fn read_toml<T: serde::de::DeserializeOwned>(&self) -> Result<T, Diagnostic> {
        let text = self.read_text().map_err(|e| Diagnostic::file(self, format!("cannot read: {e}")))?;
        toml::from_str(&text).map_err(|e| {
            let line = e.span().map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            Diagnostic::new(self, line.map(|l| format!("line {l}")).unwrap_or_default(), e.message())
        })
    }

    /// The file parsed as JSON.
    pub fn read_json(&self) -> Result<serde_json::Value, Diagnostic> {
        let text = self.read_text().map_err(|e| Diagnostic::file(self, format!("cannot read: {e}")))?;
        serde_json::from_str(&text).map_err(|e| Diagnostic::file(self, format!("not valid JSON: {e}")))
    }

    /// The file name without folders, for messages.
    pub fn file_name(&self) -> String {
        match self {
            Location::Builtin(path) => path.rsplit('/').next().unwrap_or(path).to_string(),
            Location::Disk(path) => path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        }
    }
}

impl Location {
    /// The inverse of `Display`: `<built-in>/path` is the catalog's, anything else a disk path
    /// (how traces record where their task and scene came from).
    pub fn from_display(text: &str) -> Location {
        match text.strip_prefix("<built-in>/") {
            Some(path) => Location::Builtin(path.to_string()),
            None => Location::Disk(PathBuf::from(text)),
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Builtin(path) => write!(f, "<built-in>/{path}"),
            Location::Disk(path) => write!(f, "{}", path.display()),
        }
    }
}

/// Largest component file read (a shipped component is a few MiB).
pub const MAX_COMPONENT_BYTES: u64 = 128 << 20;
/// Largest text file read: manifests, profiles, schemas, tasks, scenes.
pub const MAX_TEXT_BYTES: u64 = 4 << 20;

/// The bytes of `path` when it is a regular file (after following symlinks) of at most `cap`
/// bytes; anything else is an error saying why, and nothing past the cap is read.
pub fn read_regular(path: &Path, cap: u64) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind, Read};
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(Error::new(ErrorKind::InvalidInput, "not a regular file"));
    }
    let too_big = || Error::new(ErrorKind::InvalidData, format!("larger than the limit of {cap} bytes"));
    if meta.len() > cap {
        return Err(too_big());
    }
    let file = std::fs::File::open(path)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > cap {
        return Err(too_big());
    }
    Ok(bytes)
}

/// Resolve `a/b/../c` to `a/c` without touching the disk (embedded paths have no disk).
fn normalize(path: &Path) -> String {
    let mut parts: Vec<String> = Vec::new();
    for component in path.components() {
        match component {
            Component::ParentDir => {
                parts.pop();
            }
            Component::Normal(part) => parts.push(part.to_string_lossy().into_owned()),
            _ => {}
        }
    }
    parts.join("/")
}

/// `a/./b/../c` -> `a/c` on disk paths, keeping leading `..` (no symlink resolution: the
/// path is for reading and for messages).
fn lexical(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for component in path.components() {
        match component {
            Component::CurDir => {}
            Component::ParentDir => {
                if matches!(out.components().next_back(), Some(Component::Normal(_))) {
                    out.pop();
                } else {
                    out.push("..");
                }
            }
            other => out.push(other),
        }
    }
    if out.as_os_str().is_empty() { PathBuf::from(".") } else { out }
}

/// An embedded catalog file by its repository-relative path.
pub fn builtin_file(path: &str) -> Option<&'static [u8]> {
    embedded::FILES.iter().find(|(p, _)| *p == path).map(|(_, bytes)| *bytes)
}

/// Every embedded catalog path under `prefix`.
pub fn builtin_files(prefix: &str) -> impl Iterator<Item = &'static str> + '_ {
    embedded::FILES.iter().map(|(p, _)| *p).filter(move |p| p.starts_with(prefix))
}

/// The component built from guest crate `name` by the build step.
pub fn builtin_component(name: &str) -> Option<&'static [u8]> {
    embedded::COMPONENTS.iter().find(|(n, _)| *n == name).map(|(_, bytes)| *bytes)
}

/// A component file a built-in pack names (`plugins/push/build/push.wasm`): components built
/// by `lightplanner build` are not embedded, so it is read from the checkout this binary was
/// built from — never from the current folder, where anyone's file of that name could sit
/// (docs/reliability.md row 21). A pack on disk (a profile file, `--robot PATH`) names its own.
pub fn built_component_file(rel: &str) -> Location {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap_or(Path::new("/"));
    Location::Disk(root.join(rel))
}

/// Every `plugins/*/pack.toml` under `root`, sorted: the packs of a checkout.
pub fn plugin_manifests(root: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(root.join("plugins"))?
        .flatten()
        .map(|e| e.path().join("pack.toml"))
        .filter(|p| p.is_file())
        .collect();
    found.sort();
    Ok(found)
}

/// The manifests the user named (a pack folder means its `pack.toml`), or, when none, every
/// pack of the checkout in the current folder.
pub fn named_or_plugin_manifests(named: &[PathBuf]) -> Result<Vec<PathBuf>, String> {
    if named.is_empty() {
        return plugin_manifests(Path::new("."))
            .map_err(|e| format!("plugins/: {e} (run from a checkout, or name the packs)"));
    }
    Ok(named.iter().map(|p| if p.is_dir() { p.join("pack.toml") } else { p.clone() }).collect())
}

/// Whether `reference` names a file rather than a built-in entry: it has a folder separator
/// or a file extension, or exists on disk.
pub fn is_path(reference: &str) -> bool {
    reference.contains('/') || reference.contains('\\') || reference.ends_with(".toml") || reference.ends_with(".json")
}

/// A robot profile by name (`ur3-tabletop`, from the catalog) or by path.
pub fn robot(reference: &str) -> Option<Location> {
    if is_path(reference) {
        return Some(Location::Disk(PathBuf::from(reference)));
    }
    let path = format!("robots/{reference}.toml");
    builtin_file(&path).map(|_| Location::Builtin(path))
}

/// A pack manifest by built-in name (`tabletop`) or by path (a folder or its `pack.toml`),
/// relative references resolved against `base` (the file that names the pack).
pub fn pack(reference: &str, base: &Location) -> Option<Location> {
    if is_path(reference) {
        let location = base.sibling(reference);
        return Some(match location {
            Location::Disk(path) if path.is_dir() => Location::Disk(path.join("pack.toml")),
            Location::Builtin(path) if !path.ends_with(".toml") => Location::Builtin(format!("{path}/pack.toml")),
            other => other,
        });
    }
    // Inside a checkout, the repository's own copy of a pack wins over the built-in one.
    if let Location::Disk(file) = base {
        let local =
            lexical(&file.parent().unwrap_or(Path::new(".")).join("../plugins").join(reference).join("pack.toml"));
        if local.is_file() {
            return Some(Location::Disk(local));
        }
    }
    let path = format!("plugins/{reference}/pack.toml");
    builtin_file(&path).map(|_| Location::Builtin(path))
}

/// A scene by built-in name (`blocks-basic`, from `tasks/scenes/`) or by path.
pub fn scene(reference: &str) -> Option<Location> {
    if is_path(reference) {
        return Some(Location::Disk(PathBuf::from(reference)));
    }
    let path = format!("tasks/scenes/{reference}.json");
    builtin_file(&path).map(|_| Location::Builtin(path))
}

/// Names of the built-in scenes.
pub fn builtin_scenes() -> Vec<String> {
    builtin_files("tasks/scenes/")
        .filter_map(|p| p.strip_prefix("tasks/scenes/")?.strip_suffix(".json").map(str::to_string))
        .collect()
}

/// Names of the built-in robot profiles.
pub fn builtin_robots() -> Vec<String> {
    builtin_files("robots/")
        .filter_map(|p| p.strip_prefix("robots/")?.strip_suffix(".toml").map(str::to_string))
        .collect()
}
