//! Builds the guest skill components (wasm32-wasip2) and embeds the built-in packs, robot
//! profiles, schemas and tasks, so the binary works from any directory.
//!
//! The guests are built by a nested `cargo build` with its own target directory: sharing the
//! outer build's directory would deadlock on its lock.

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Guest crates the host embeds: (crate name, artifact stem).
const BUILTIN_GUESTS: &[(&str, &str)] = &[
    ("lightplanner-pack-tabletop", "lightplanner_pack_tabletop"),
    ("lightplanner-pack-mobile", "lightplanner_pack_mobile"),
];
/// Guest crates only the tests use: (crate name, artifact stem, env var carrying its path).
const FIXTURE_GUESTS: &[(&str, &str, &str)] =
    &[("lightplanner-pack-misbehave", "lightplanner_pack_misbehave", "LIGHTPLANNER_FIXTURE_MISBEHAVE_WASM")];
/// Top-level folders whose files are embedded as the built-in catalog.
const EMBEDDED_DIRS: &[&str] = &["robots", "schemas", "plugins", "tasks", "wit"];

fn main() {
    let manifest_dir = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap());
    let root = manifest_dir.parent().unwrap().to_path_buf();
    let out_dir = PathBuf::from(env::var("OUT_DIR").unwrap());

    // Relative to the package root, so cargo checks the checkout it is building: a second
    // checkout sharing this target directory (CI's fresh clone) has the same fingerprints, and
    // with absolute paths it would reuse the components and catalog embedded from the first.
    for dir in ["sdk", "wit", "tests/fixtures/packs", "robots", "schemas", "tasks"] {
        println!("cargo:rerun-if-changed=../{dir}");
    }
    // Under plugins/, only what is embedded or compiled here: a pack's `build/` folder (what
    // `lightplanner build` writes) changing must not rebuild the host.
    for pack in fs::read_dir(root.join("plugins")).into_iter().flatten().flatten() {
        let name = pack.file_name().to_string_lossy().into_owned();
        for entry in ["pack.toml", "Cargo.toml", "src"] {
            if pack.path().join(entry).exists() {
                println!("cargo:rerun-if-changed=../plugins/{name}/{entry}");
            }
        }
    }
    println!("cargo:rerun-if-env-changed=LIGHTPLANNER_GUEST_PROFILE");

    let wasm_dir = build_guests(&root, &out_dir);

    let mut generated = String::new();
    generated.push_str("/// Components of the built-in packs, by crate name.\n");
    generated.push_str("pub static COMPONENTS: &[(&str, &[u8])] = &[\n");
    for (name, stem) in BUILTIN_GUESTS {
        let path = wasm_dir.join(format!("{stem}.wasm"));
        writeln!(generated, "    ({name:?}, include_bytes!({:?})),", path.display().to_string()).unwrap();
    }
    generated.push_str("];\n\n/// Embedded catalog files, by path relative to the repository root.\n");
    generated.push_str("pub static FILES: &[(&str, &[u8])] = &[\n");
    let mut files = Vec::new();
    for dir in EMBEDDED_DIRS {
        collect(&root.join(dir), &mut files);
    }
    files.sort();
    for path in files {
        let rel = path.strip_prefix(&root).unwrap().to_string_lossy().replace('\\', "/");
        if !embeddable(&rel) {
            continue;
        }
        // Resolved when the host compiles, against the checkout being compiled: this file may
        // have been written by a build of another checkout sharing the target directory (the
        // script reruns only when the files here are newer than its last run).
        let from_manifest = format!("/../{rel}");
        writeln!(generated, "    ({rel:?}, include_bytes!(concat!(env!(\"CARGO_MANIFEST_DIR\"), {from_manifest:?}))),")
            .unwrap();
    }
    generated.push_str("];\n");
    fs::write(out_dir.join("builtin.rs"), generated).unwrap();

    for (_, stem, var) in FIXTURE_GUESTS {
        println!("cargo:rustc-env={var}={}", wasm_dir.join(format!("{stem}.wasm")).display());
    }
}

/// Only catalog files belong in the binary: manifests, profiles, schemas, scenes, tasks and
/// the WIT contract (which `lightplanner build` and `new skill` write out for guests).
fn embeddable(rel: &str) -> bool {
    if rel.starts_with("plugins/") {
        return rel.ends_with("/pack.toml");
    }
    rel.ends_with(".toml") || rel.ends_with(".json") || rel.ends_with(".wit")
}

fn collect(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            if path.file_name().is_some_and(|n| n == "target" || n == "src") {
                continue;
            }
            collect(&path, out);
        } else {
            out.push(path);
        }
    }
}

/// Run the nested cargo build of every guest crate; returns the folder holding the `.wasm` files.
fn build_guests(root: &Path, out_dir: &Path) -> PathBuf {
    let target_dir = guest_target_dir(out_dir);
    let profile = env::var("LIGHTPLANNER_GUEST_PROFILE").unwrap_or_else(|_| "guest".into());
    let cargo = env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(root)
        .args(["build", "--target", "wasm32-wasip2", "--profile", &profile, "--target-dir"])
        .arg(&target_dir);
    for (name, _) in BUILTIN_GUESTS {
        cmd.args(["-p", name]);
    }
    for (name, _, _) in FIXTURE_GUESTS {
        cmd.args(["-p", name]);
    }
    if env::var_os("CARGO_NET_OFFLINE").is_some() {
        cmd.arg("--offline");
    }
    // The outer build's flags are for the host target (e.g. +avx2); they must not reach wasm32.
    for var in ["RUSTFLAGS", "CARGO_ENCODED_RUSTFLAGS", "CARGO_BUILD_RUSTFLAGS", "RUSTC_WORKSPACE_WRAPPER"] {
        cmd.env_remove(var);
    }
    cmd.env_remove("CARGO_TARGET_DIR");
    let status = cmd.status().unwrap_or_else(|err| panic!("could not run cargo to build the skill components: {err}"));
    if !status.success() {
        panic!(
            "building the skill components for wasm32-wasip2 failed (see above). \
             If the target is missing, run: rustup target add wasm32-wasip2"
        );
    }
    target_dir.join("wasm32-wasip2").join(&profile)
}

/// `<target>/guests`, next to the outer build's profile folders (found from OUT_DIR, which is
/// `<target>/<profile>/build/<pkg>-<hash>/out`).
fn guest_target_dir(out_dir: &Path) -> PathBuf {
    let mut dir = out_dir.to_path_buf();
    for _ in 0..4 {
        dir.pop();
    }
    dir.join("guests")
}
