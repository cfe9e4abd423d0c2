//! The conformance suite (`lightplanner::conformance`) on every pack of `plugins/`, whatever
//! its language, and on a pack scaffolded by `lightplanner new skill` in each language.
//!
//! The C, Python and JavaScript components must have been built (`lightplanner build`, which
//! `.ci/run` runs after `bash sdk/toolchains.sh`): a missing one fails here with the command
//! that builds it. Nothing is skipped.

use lightplanner::conformance::{self, Check};
use lightplanner::manifest::Lang;
use lightplanner::{check, pack_build, scaffold};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn failures(checks: &[Check]) -> String {
    checks.iter().filter(|c| !c.passed).map(|c| format!("  {}: {}\n", c.name, c.detail)).collect()
}

#[test]
fn every_pack_in_plugins_passes_the_suite() {
    let packs = lightplanner::catalog::plugin_manifests(&repo()).unwrap();
    let names: Vec<String> =
        packs.iter().map(|p| p.parent().unwrap().file_name().unwrap().to_string_lossy().into()).collect();
    for expected in ["tabletop", "push", "measure", "point-at"] {
        assert!(names.iter().any(|n| n == expected), "plugins/{expected} is missing: {names:?}");
    }
    let mut report = String::new();
    for pack in &packs {
        let checks = conformance::run(pack).unwrap_or_else(|e| panic!("{}: {e:#}", pack.display()));
        assert!(checks.len() > 3, "{}: only {} checks", pack.display(), checks.len());
        let failed = failures(&checks);
        if !failed.is_empty() {
            report.push_str(&format!("{}:\n{failed}", pack.display()));
        }
    }
    assert!(report.is_empty(), "conformance failures:\n{report}");
}

#[test]
fn the_extended_robot_offers_the_other_languages_skills() {
    use lightplanner::capability::create_backend;
    use lightplanner::catalog::Location;
    use lightplanner::manifest::RobotProfile;
    let location = Location::Disk(repo().join("robots/ur3-extended.toml"));
    let profile = RobotProfile::load(&location).unwrap();
    let robot = lightplanner::Robot::load(&location, create_backend(&profile, None, 0).unwrap())
        .unwrap_or_else(|e| panic!("ur3-extended does not load (are the packs built?): {e}"));
    let names = robot.skill_names();
    for skill in ["2dDetection", "pick", "put", "push", "measure", "pointAt"] {
        assert!(names.iter().any(|n| n == skill), "{skill} missing from {names:?}");
    }
}

/// Scaffold `lang`, build it, check it and run the suite on it, all unchanged.
fn scaffolded_pack_passes(lang: Lang) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("plugins").join("count-things");
    let sdk = repo().join("sdk");
    scaffold::skill(&scaffold::Request { name: "countThings", lang, dir: &dir, sdk: Some(&sdk) }).unwrap();
    let built = pack_build::build(&dir.join("pack.toml")).unwrap_or_else(|e| panic!("{lang} scaffold build: {e:#}"));
    assert!(built.bytes > 1000, "{built:?}");
    let report = check::check(std::slice::from_ref(&dir), false);
    assert!(report.ok(), "{lang} scaffold fails check: {:?}", report.problems);
    let checks = conformance::run(&dir.join("pack.toml")).unwrap();
    let failed = failures(&checks);
    assert!(failed.is_empty(), "{lang} scaffold fails the suite:\n{failed}");
}

#[test]
fn a_c_scaffold_builds_and_passes() {
    scaffolded_pack_passes(Lang::C);
}

#[test]
fn a_python_scaffold_builds_and_passes() {
    scaffolded_pack_passes(Lang::Python);
}

#[test]
fn a_js_scaffold_builds_and_passes() {
    scaffolded_pack_passes(Lang::Js);
}

#[test]
fn a_rust_scaffold_builds_and_passes() {
    scaffolded_pack_passes(Lang::Rust);
}
