//! `lightplanner build`: make a pack's component from its sources, whatever the language.
//!
//! Every language starts from the same WIT contract (the copy embedded in this binary, written
//! to `<pack>/build/wit/`), so a pack builds the same inside or outside a checkout:
//! - C: bindings from wit-bindgen's C generator (as a library), clang + wasi-libc compile a
//!   WASI preview-1 reactor module, and wit-component turns it into a component through the
//!   preview-1 adapter of the wasmtime release this host links;
//! - Python: componentize-py, WASI stubbed out (`--stub-wasi`);
//! - JavaScript: jco componentize, every WASI feature disabled (`-d all`);
//! - Rust: cargo for wasm32-wasip2 on the pack folder's own crate.
//!
//! The toolchains are pinned and installed by `bash sdk/toolchains.sh`; a missing one is an
//! error naming the tool and the command that installs it.

use super::manifest::{BuildSpec, Lang, PackManifest};
use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Why a pack did not build.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The manifest or a source file is wrong: file, field, reason.
    #[error(transparent)]
    Input(#[from] Diagnostic),
    /// A file could not be read or written.
    #[error("{what}: {source}")]
    Io {
        /// What was being done ("cannot write build/core.wasm").
        what: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// A toolchain is missing, or a tool failed (its output included).
    #[error("{0}")]
    Tool(String),
}

type Result<T, E = BuildError> = std::result::Result<T, E>;

/// `what` as the context of an I/O error.
fn io<T>(result: std::io::Result<T>, what: impl FnOnce() -> String) -> Result<T> {
    result.map_err(|source| BuildError::Io { what: what(), source })
}

/// What one build produced.
#[derive(Debug, serde::Serialize)]
pub struct Built {
    /// The pack's name.
    pub pack: String,
    /// Its language.
    pub lang: Lang,
    /// The component written.
    pub component: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// Wall time of the build, seconds.
    pub seconds: f64,
}

/// Build the pack whose manifest is `manifest_path` into its `component.path`.
pub fn build(manifest_path: &Path) -> Result<Built> {
    let location = Location::Disk(manifest_path.to_path_buf());
    let manifest = PackManifest::load(&location)?;
    let spec = manifest.build.clone().ok_or_else(|| {
        Diagnostic::new(&location, "build", "the pack has no [build] section (a built-in pack builds with cargo)")
    })?;
    // Absolute, so no path handed to a tool can read as one of its options.
    let dir = absolute(manifest_path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")))?;
    let out = dir.join(manifest.component.path.as_deref().unwrap_or_default());
    let work = dir.join("build");
    io(std::fs::create_dir_all(&work), || format!("cannot create {}", work.display()))?;
    if let Some(parent) = out.parent() {
        io(std::fs::create_dir_all(parent), || format!("cannot create {}", parent.display()))?;
    }
    let wit = write_wit(&work)?;
    let started = Instant::now();
    let tmp = out.with_extension("wasm.partial");
    match spec.lang {
        Lang::C => build_c(&dir, &work, &wit, &spec, &tmp)?,
        Lang::Python => build_python(&dir, &wit, &spec, &tmp)?,
        Lang::Js => build_js(&dir, &wit, &spec, &tmp)?,
        Lang::Rust => build_rust(&dir, &work, &tmp)?,
    }
    // Only a finished component replaces the previous one.
    io(std::fs::rename(&tmp, &out), || format!("cannot write {}", out.display()))?;
    let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or_default();
    Ok(Built { pack: manifest.name, lang: spec.lang, component: out, bytes, seconds: started.elapsed().as_secs_f64() })
}

/// Every `plugins/*/pack.toml` under `root` that has a `[build]` section.
pub fn buildable_packs(root: &Path) -> Vec<PathBuf> {
    catalog::plugin_manifests(root)
        .unwrap_or_default()
        .into_iter()
        .filter(|p| PackManifest::load(&Location::Disk(p.clone())).is_ok_and(|m| m.build.is_some()))
        .collect()
}

/// The embedded WIT contract, written to `<work>/wit/skill.wit`; returns the folder.
pub fn write_wit(work: &Path) -> Result<PathBuf> {
    let dir = work.join("wit");
    io(std::fs::create_dir_all(&dir), || format!("cannot create {}", dir.display()))?;
    io(std::fs::write(dir.join("skill.wit"), wit_text()), || format!("cannot write {}", dir.display()))?;
    Ok(dir)
}

/// The newest WIT version, the one `lightplanner build` and the SDK target.
pub const CURRENT_WIT: &str = "wit/since_v0.2.0/skill.wit";

/// The WIT contract this host serves.
pub fn wit_text() -> &'static [u8] {
    catalog::builtin_file(CURRENT_WIT).expect("the build step embeds the WIT folders")
}

fn sources(dir: &Path, spec: &BuildSpec) -> Result<Vec<PathBuf>> {
    spec.sources
        .iter()
        .map(|s| {
            let path = dir.join(s);
            if path.is_file() {
                Ok(path)
            } else {
                Err(Diagnostic::new(dir.join("pack.toml").display(), "build.sources", format!("{s}: no such file"))
                    .into())
            }
        })
        .collect()
}

/// Run `cmd`; on failure the error carries its output.
fn run(mut cmd: Command, what: &str) -> Result<()> {
    let shown = format!("{cmd:?}");
    let output = cmd.output().map_err(|e| BuildError::Tool(format!("{what}: cannot run {shown}: {e}")))?;
    if !output.status.success() {
        return Err(BuildError::Tool(format!(
            "{what} failed ({}):\n{shown}\n{}{}",
            output.status,
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        )));
    }
    Ok(())
}

/// Where `sdk/toolchains.sh` installs the Python and JavaScript tools.
pub fn toolchains_dir() -> PathBuf {
    std::env::var_os("LIGHTPLANNER_TOOLCHAINS")
        .map(PathBuf::from)
        .unwrap_or_else(|| crate::shared::cache_dir().join("toolchains"))
}

/// `name` from the toolchains folder (`sub`), else from PATH; the error says how to install it.
fn find_tool(name: &str, sub: &str, lang: Lang) -> Result<PathBuf> {
    let installed = toolchains_dir().join(sub).join(name);
    if installed.is_file() {
        return Ok(installed);
    }
    let on_path = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join(name))
        .find(|p| p.is_file());
    on_path.ok_or_else(|| {
        BuildError::Tool(format!(
            "{name} not found (looked in {} and PATH): {lang} packs need it. Install the pinned toolchain with \
             `bash sdk/toolchains.sh {lang}`",
            installed.display()
        ))
    })
}

fn build_c(dir: &Path, work: &Path, wit: &Path, spec: &BuildSpec, out: &Path) -> Result<()> {
    use wit_bindgen_core::wit_parser::Resolve;
    let mut resolve = Resolve::default();
    let package = resolve.push_dir(wit).map(|(p, _)| p).map_err(failed("reading the WIT contract"))?;
    let world = resolve.select_world(&[package], Some(&spec.world)).map_err(failed("build.world"))?;
    let mut files = wit_bindgen_core::Files::default();
    wit_bindgen_c::Opts::default().build().generate(&mut resolve, world, &mut files).map_err(failed("C bindings"))?;
    let bindings = work.join("bindings");
    io(std::fs::create_dir_all(&bindings), || format!("cannot create {}", bindings.display()))?;
    let mut generated = Vec::new();
    for (name, bytes) in files.iter() {
        let path = bindings.join(name);
        io(std::fs::write(&path, bytes), || format!("cannot write {}", path.display()))?;
        if name.ends_with(".c") || name.ends_with(".o") {
            generated.push(path);
        }
    }
    let clang = std::env::var_os("LIGHTPLANNER_CLANG").map(PathBuf::from).unwrap_or_else(|| "clang".into());
    let core = work.join("core.wasm");
    let mut cmd = Command::new(&clang);
    cmd.args(["--target=wasm32-wasi", "-mexec-model=reactor", "-O2", "-Wall", "-Wextra", "-Werror", "-std=c17"]);
    if let Some(sysroot) = std::env::var_os("WASI_SYSROOT") {
        cmd.arg("--sysroot").arg(sysroot);
    }
    cmd.arg("-I").arg(&bindings).args(sources(dir, spec)?).args(&generated).arg("-lm").arg("-o").arg(&core);
    // clang itself missing is the common case: say what to install.
    if Command::new(&clang).arg("--version").output().is_err() {
        return Err(BuildError::Tool(
            "clang not found: C packs need clang, lld and wasi-libc. Install them with `bash sdk/toolchains.sh c` \
             (Debian: apt-get install clang lld wasi-libc libclang-rt-14-dev-wasm32), or set LIGHTPLANNER_CLANG \
             and WASI_SYSROOT to a wasi-sdk"
                .into(),
        ));
    }
    run(cmd, "compiling the C pack (clang --target=wasm32-wasi; needs lld and wasi-libc, see sdk/toolchains.sh)")?;
    let module = io(std::fs::read(&core), || format!("cannot read {}", core.display()))?;
    let component = wit_component::ComponentEncoder::default()
        .validate(true)
        .module(&module)
        .map_err(failed("the C module's component type section"))?
        .adapter(
            "wasi_snapshot_preview1",
            wasi_preview1_component_adapter_provider::WASI_SNAPSHOT_PREVIEW1_REACTOR_ADAPTER,
        )
        .map_err(failed("the WASI preview-1 adapter"))?
        .encode()
        .map_err(failed("making the C module a component"))?;
    io(std::fs::write(out, component), || format!("cannot write {}", out.display()))
}

fn build_python(dir: &Path, wit: &Path, spec: &BuildSpec, out: &Path) -> Result<()> {
    let tool = find_tool("componentize-py", "py/bin", Lang::Python)?;
    let [source] =
        sources(dir, spec)?.try_into().map_err(|_| one_source(dir, "a Python pack names one module file"))?;
    let module = source.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_string();
    let module_dir = source.parent().unwrap_or(dir).to_path_buf();
    let mut cmd = Command::new(tool);
    cmd.arg("-d").arg(wit).args(["-w", &spec.world, "componentize", &module, "--stub-wasi", "-p"]);
    cmd.arg(&module_dir).arg("-o").arg(absolute(out)?);
    run(cmd, "componentize-py")
}

fn build_js(dir: &Path, wit: &Path, spec: &BuildSpec, out: &Path) -> Result<()> {
    let tool = find_tool("jco", "js/node_modules/.bin", Lang::Js)?;
    let [source] =
        sources(dir, spec)?.try_into().map_err(|_| one_source(dir, "a JavaScript pack names one entry file"))?;
    let mut cmd = Command::new(tool);
    cmd.arg("componentize").arg(&source).arg("--wit").arg(wit).args(["--world-name", &spec.world, "-d", "all", "-o"]);
    cmd.arg(absolute(out)?);
    run(cmd, "jco componentize")
}

fn build_rust(dir: &Path, work: &Path, out: &Path) -> Result<()> {
    let cargo_toml = dir.join("Cargo.toml");
    let parsed: toml::Table = Location::Disk(cargo_toml.clone()).read_toml()?;
    let name = parsed
        .get("package")
        .and_then(|p| p.get("name"))
        .and_then(|n| n.as_str())
        .ok_or_else(|| Diagnostic::new(cargo_toml.display(), "package.name", "missing"))?;
    let target = work.join("target");
    let mut cmd = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()));
    cmd.args(["build", "--release", "--target", "wasm32-wasip2", "--manifest-path"]).arg(&cargo_toml);
    cmd.arg("--target-dir").arg(&target);
    for var in ["RUSTFLAGS", "CARGO_ENCODED_RUSTFLAGS", "CARGO_TARGET_DIR"] {
        cmd.env_remove(var);
    }
    run(cmd, "cargo build --target wasm32-wasip2 (if the target is missing: rustup target add wasm32-wasip2)")?;
    let artifact = target.join("wasm32-wasip2/release").join(format!("{}.wasm", name.replace('-', "_")));
    io(std::fs::copy(&artifact, out), || format!("cannot copy {}", artifact.display()))?;
    Ok(())
}

fn absolute(path: &Path) -> Result<PathBuf> {
    io(std::path::absolute(path), || format!("{}", path.display()))
}

/// A failure of a library the build calls (wit-parser and wit-component return `anyhow` errors).
fn failed(what: &str) -> impl FnOnce(anyhow::Error) -> BuildError + '_ {
    move |e| BuildError::Tool(format!("{what}: {e:#}"))
}

fn one_source(dir: &Path, reason: &str) -> BuildError {
    Diagnostic::new(dir.join("pack.toml").display(), "build.sources", reason).into()
}
