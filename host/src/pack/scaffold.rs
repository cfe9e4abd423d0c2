//! `lightplanner new skill`: a pack skeleton in any of the four languages that builds with
//! `lightplanner build` and passes `lightplanner check` and the conformance suite unchanged.
//!
//! Every language gets the same skill (count the visible objects matching a name, through the
//! perception capability), the same schema file and the same conformance cases, so the four
//! skeletons can be read side by side. The templates are real source files under
//! `sdk/templates/`, embedded here; `@NAME@` (the skill), `@PACK@` (the pack) and `@IDENT@`
//! (the skill as a C / Rust identifier) are filled in.

use super::manifest::Lang;
/// Why a pack could not be scaffolded.
#[derive(Debug, thiserror::Error)]
pub enum ScaffoldError {
    /// The skill name, the folder or the SDK location will not do.
    #[error("{0}")]
    Usage(String),
    /// A file could not be written.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
}

type Result<T, E = ScaffoldError> = std::result::Result<T, E>;

fn io<T>(result: std::io::Result<T>, what: impl FnOnce() -> String) -> Result<T> {
    result.map_err(|source| ScaffoldError::Io { what: what(), source })
}
use std::path::{Path, PathBuf};

/// What to scaffold.
#[derive(Debug)]
pub struct Request<'a> {
    /// The skill's name as the LLM calls it.
    pub name: &'a str,
    /// The pack's language.
    pub lang: Lang,
    /// The folder to create (must not exist or be empty).
    pub dir: &'a Path,
    /// The SDK crate for a Rust pack (default: found by walking up from `dir`).
    pub sdk: Option<&'a Path>,
}

/// The schema file every scaffold starts with; the code of each template describes the same.
const SCHEMA: &str = include_str!("../../../sdk/templates/skill.json");
/// Conformance cases for the scaffolded skill (see `tests/conformance`).
const CONFORMANCE: &str = include_str!("../../../sdk/templates/conformance.json");

/// Template files per language: (path in the pack, contents).
fn templates(lang: Lang) -> &'static [(&'static str, &'static str)] {
    match lang {
        Lang::Rust => &[
            ("Cargo.toml", include_str!("../../../sdk/templates/rust/Cargo.toml.in")),
            ("src/lib.rs", include_str!("../../../sdk/templates/rust/lib.rs")),
        ],
        Lang::C => &[("skill.c", include_str!("../../../sdk/templates/c/skill.c"))],
        Lang::Python => &[("app.py", include_str!("../../../sdk/templates/python/app.py"))],
        Lang::Js => &[("skill.js", include_str!("../../../sdk/templates/js/skill.js"))],
    }
}

/// The pack name for skill `name`: kebab-case (`countObjects` -> `count-objects`).
pub fn pack_name(name: &str) -> Result<String> {
    let valid = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
        && name.chars().all(|c| c.is_ascii_alphanumeric())
        && name.len() <= 48;
    if !valid {
        return Err(ScaffoldError::Usage(format!(
            "skill name '{name}': use letters and digits, starting with a letter (e.g. countObjects)"
        )));
    }
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push('-');
        }
        out.push(c.to_ascii_lowercase());
    }
    Ok(out)
}

/// `countObjects` -> `count_objects`.
fn ident(pack: &str) -> String {
    pack.replace('-', "_")
}

/// Write the pack; returns the files written.
pub fn skill(req: &Request<'_>) -> Result<Vec<PathBuf>> {
    let pack = pack_name(req.name)?;
    if req.dir.exists() && std::fs::read_dir(req.dir).map(|mut d| d.next().is_some()).unwrap_or(true) {
        return Err(ScaffoldError::Usage(format!(
            "{}: already exists and is not empty; choose another --dir",
            req.dir.display()
        )));
    }
    let fill = |text: &str| text.replace("@NAME@", req.name).replace("@PACK@", &pack).replace("@IDENT@", &ident(&pack));
    let mut files: Vec<(String, String)> = Vec::new();
    let (world, sources): (&str, Vec<&str>) = match req.lang {
        Lang::Rust => ("skill-pack", vec![]),
        Lang::C => ("perception-pack", vec!["skill.c"]),
        Lang::Python => ("perception-pack", vec!["app.py"]),
        Lang::Js => ("perception-pack", vec!["skill.js"]),
    };
    let sources = sources.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(", ");
    files.push((
        "pack.toml".into(),
        format!(
            "# Scaffolded by `lightplanner new skill --lang {lang}`. Build: lightplanner build .\n\
             name = \"{pack}\"\nversion = \"0.1.0\"\ndescription = \"Counts the visible objects matching a name.\"\n\
             capabilities = [\"perception\", \"log\"]\n\n[component]\npath = \"build/{pack}.wasm\"\n\n\
             [build]\nlang = \"{lang}\"\nworld = \"{world}\"\nsources = [{sources}]\n\n\
             # The skill's schema (its LLM signature) and its role: it only looks, so `sense`.\n\
             [skills]\n{name} = {{ schema = \"{name}.json\", role = \"sense\" }}\n",
            lang = req.lang,
            name = req.name,
        ),
    ));
    files.push((format!("{}.json", req.name), fill(SCHEMA)));
    files.push(("conformance.json".into(), fill(CONFORMANCE)));
    for (path, text) in templates(req.lang) {
        files.push((path.to_string(), fill(text)));
    }
    if req.lang == Lang::Rust {
        let sdk = match req.sdk {
            Some(sdk) => sdk.to_path_buf(),
            None => find_sdk(req.dir).ok_or_else(|| {
                ScaffoldError::Usage("no lightplanner SDK above the pack folder: pass --sdk PATH/TO/sdk".into())
            })?,
        };
        let sdk = io(std::path::absolute(&sdk), || format!("{}", sdk.display()))?;
        let cargo = files.iter_mut().find(|(p, _)| p == "Cargo.toml").expect("the Rust template has a Cargo.toml");
        cargo.1 = cargo.1.replace("@SDK@", &sdk.display().to_string());
        // The checkout's lock file pins the same dependency versions the built-in packs use.
        if let Some(lock) = sdk.parent().map(|root| root.join("Cargo.lock")).filter(|p| p.is_file()) {
            files.push((
                "Cargo.lock".into(),
                io(std::fs::read_to_string(&lock), || format!("cannot read {}", lock.display()))?,
            ));
        }
    }
    let mut written = Vec::new();
    for (rel, text) in files {
        let path = req.dir.join(&rel);
        if let Some(parent) = path.parent() {
            io(std::fs::create_dir_all(parent), || format!("cannot create {}", parent.display()))?;
        }
        io(std::fs::write(&path, text), || format!("cannot write {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// The `sdk/` folder of the checkout containing `dir` (or the current folder).
fn find_sdk(dir: &Path) -> Option<PathBuf> {
    let start = std::path::absolute(dir).ok()?;
    start.ancestors().map(|a| a.join("sdk")).find(|sdk| {
        std::fs::read_to_string(sdk.join("Cargo.toml")).is_ok_and(|t| t.contains("name = \"lightplanner-sdk\""))
    })
}
