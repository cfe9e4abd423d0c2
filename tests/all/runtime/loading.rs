//! Bad component files and inconsistent packs are errors with reasons, never panics
//! (docs/reliability.md row 13), and the compiled-code cache makes a second load fast.

use crate::runtime::common::{FixtureRepo, MISBEHAVE_SKILLS, quick_limits};
use lightplanner::Robot;
use lightplanner::capability::mock::MockBackend;
use lightplanner::catalog::Location;
use lightplanner::robot::LoadError;

fn load(repo: &FixtureRepo) -> Result<Robot, LoadError> {
    Robot::load(&Location::Disk(repo.profile()), Box::new(MockBackend::new()))
}

fn set_component(repo: &FixtureRepo, bytes: &[u8]) {
    std::fs::write(repo.path().join("plugins/misbehave/broken.wasm"), bytes).unwrap();
    let manifest = std::fs::read_to_string(repo.manifest()).unwrap();
    let start = manifest.find("path = ").unwrap();
    let end = start + manifest[start..].find('\n').unwrap();
    let manifest = format!("{}path = \"broken.wasm\"{}", &manifest[..start], &manifest[end..]);
    std::fs::write(repo.manifest(), manifest).unwrap();
}

#[test]
fn a_truncated_component_is_an_error() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    let bytes = std::fs::read(crate::runtime::common::MISBEHAVE_WASM).unwrap();
    set_component(&repo, &bytes[..bytes.len() / 2]);
    let err = load(&repo).err().expect("a truncated component must not load");
    assert!(err.to_string().contains("not a loadable WebAssembly component"), "{err}");
}

#[test]
fn a_file_that_is_not_wasm_is_an_error() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    set_component(&repo, b"#!/bin/sh\necho not wasm\n");
    let err = load(&repo).err().expect("a non-wasm file must not load");
    assert!(err.to_string().contains("not a loadable WebAssembly component"), "{err}");
}

#[test]
fn a_listed_skill_the_component_does_not_export_is_an_error() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    let manifest = std::fs::read_to_string(repo.manifest()).unwrap();
    let look = std::fs::read_to_string(repo.path().join("plugins/misbehave/schemas/look.json")).unwrap();
    std::fs::write(repo.path().join("plugins/misbehave/schemas/ghost.json"), look.replace("\"look\"", "\"ghost\""))
        .unwrap();
    std::fs::write(repo.manifest(), format!("{manifest}ghost = \"schemas/ghost.json\"\n")).unwrap();
    let err = load(&repo).err().expect("must not load");
    let message = err.to_string();
    assert!(message.contains("skills.ghost: listed in pack.toml but the component does not export it"), "{message}");
}

#[test]
fn an_exported_skill_without_a_schema_is_an_error() {
    let repo = FixtureRepo::new(&["look", "move"], &["perception", "arm", "log"], quick_limits());
    let err = load(&repo).err().expect("must not load");
    assert!(err.to_string().contains("the component exports 'trap' but pack.toml gives it no schema file"), "{err}");
}

#[test]
fn a_schema_that_drifted_from_the_code_is_an_error() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    let path = repo.path().join("plugins/misbehave/schemas/huge.json");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, text.replace("\"integer\"", "\"number\"")).unwrap();
    let err = load(&repo).err().expect("must not load");
    assert!(err.to_string().contains("differs from the schema the component derives from its code"), "{err}");
}

#[test]
fn a_malformed_manifest_names_the_file_and_field() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    let manifest = std::fs::read_to_string(repo.manifest()).unwrap();
    std::fs::write(repo.manifest(), manifest.replace("version = \"0.1.0\"", "version = \"one\"\ncolour = 3")).unwrap();
    let err = load(&repo).err().expect("must not load");
    let message = err.to_string();
    assert!(message.contains("pack.toml"), "{message}");
    assert!(message.contains("version") || message.contains("colour"), "{message}");
}

/// A component whose world imports `import` (an interface of package `package`, defined here
/// with one function) and exports the skill interface: a dummy body, enough to load-check.
fn component_importing(package: &str, interface: &str) -> Vec<u8> {
    use wit_bindgen_core::wit_parser::{LiftLowerAbi, ManglingAndAbi, Resolve};
    use wit_component::{ComponentEncoder, StringEncoding, dummy_module, embed_component_metadata};
    let mut resolve = Resolve::default();
    let wit = concat!(env!("CARGO_MANIFEST_DIR"), "/../wit/since_v0.2.0/skill.wit");
    resolve.push_file(wit).unwrap();
    resolve
        .push_str("dep.wit", &format!("package {package};\ninterface {interface} {{\n  call: func();\n}}\n"))
        .unwrap();
    let (name, version) = package.split_once('@').unwrap();
    let world = resolve
        .push_str(
            "world.wit",
            &format!(
                "package test:importer;\nworld w {{\n  import {name}/{interface}@{version};\n  export lightplanner:skill/skill@0.2.0;\n}}\n"
            ),
        )
        .unwrap();
    let world = resolve.select_world(&[world], Some("w")).unwrap();
    let mut module = dummy_module(&resolve, world, ManglingAndAbi::Legacy(LiftLowerAbi::Sync));
    embed_component_metadata(&mut module, &resolve, world, StringEncoding::UTF8).unwrap();
    ComponentEncoder::default().module(&module).unwrap().validate(true).encode().unwrap()
}

#[test]
fn a_wasi_interface_the_host_does_not_link_is_refused_by_name() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    set_component(&repo, &component_importing("wasi:http@0.2.0", "outgoing-handler"));
    let err = load(&repo).err().expect("an unlinked WASI import must not load");
    let message = err.to_string();
    assert!(
        message.contains("imports 'wasi:http/outgoing-handler@0.2.0', which this host does not provide"),
        "{message}"
    );
}

#[test]
fn an_interface_of_another_package_is_refused_by_name() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    set_component(&repo, &component_importing("acme:robot@1.0.0", "laser"));
    let err = load(&repo).err().expect("an unknown import must not load");
    assert!(err.to_string().contains("imports 'acme:robot/laser@1.0.0', which this host does not provide"), "{err}");
}

#[test]
fn a_pinned_component_that_changed_is_refused_and_a_fresh_pin_loads() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    lightplanner::pack::pin::pin(&repo.manifest(), lightplanner::pack::pin::Pin::Now).expect("pin");
    load(&repo).expect("a freshly pinned pack loads");
    let manifest = std::fs::read_to_string(repo.manifest()).unwrap();
    let start = manifest.find("component = \"").unwrap() + "component = \"".len();
    let mut changed = manifest.clone();
    changed.replace_range(start..start + 64, &"f".repeat(64));
    std::fs::write(repo.manifest(), changed).unwrap();
    let err = load(&repo).err().expect("a component that differs from its pin must not load");
    assert!(err.to_string().contains("pins.component: the component has sha256"), "{err}");
}

#[test]
fn a_build_section_may_not_reach_outside_its_pack() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = dir.path().join("pack.toml");
    let base = "name = \"p\"\nversion = \"0.1.0\"\n[component]\npath = \"build/p.wasm\"\n[skills]\np = \"p.json\"\n";
    for (build, expected) in [
        ("[build]\nlang = \"c\"\nsources = [\"../../etc/x.c\"]\n", "must be a relative path inside the pack folder"),
        ("[build]\nlang = \"c\"\nsources = [\"-fplugin=x.so\"]\n", "must be a relative path inside the pack folder"),
        (
            "[build]\nlang = \"c\"\nworld = \"everything\"\nsources = [\"p.c\"]\n",
            "is not a world of wit/since_v0.2.0/skill.wit",
        ),
    ] {
        std::fs::write(&manifest, format!("{base}{build}")).unwrap();
        let err = lightplanner::pack::manifest::PackManifest::load(&Location::Disk(manifest.clone())).unwrap_err();
        assert!(err.to_string().contains(expected), "{err}");
    }
}
