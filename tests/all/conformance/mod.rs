//! The conformance suite (`lightplanner::conformance`) on every pack of `plugins/`, whatever
//! its language, and on a pack scaffolded by `lightplanner new skill` in each language.
//!
//! The C, Python and JavaScript components must have been built (`lightplanner build`, which
//! `.ci/run` runs after `bash sdk/toolchains.sh`): a missing one fails here with the command
//! that builds it. Nothing is skipped.

use lightplanner::check;
use lightplanner::conformance::{self, Check};
use lightplanner::pack::manifest::Lang;
use lightplanner::pack::{build as pack_build, scaffold};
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
    for expected in ["tabletop", "push", "measure", "point-at", "mobile"] {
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
    let location = repo().join("robots/ur3-extended.toml").display().to_string();
    let robot = lightplanner::Robot::open(&location, lightplanner::robot::Backing::default())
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

/// The tabletop component as built against WIT 0.1.0 before 0.2.0 existed (committed bytes,
/// pinned by sha256): it imports and exports the 0.1.0 interfaces only, passes the whole
/// tabletop suite on this host, and runs beside a 0.2.0 pack in one robot.
#[test]
fn a_pack_built_against_wit_0_1_loads_unchanged_beside_0_2_packs() {
    let fixture = repo().join("tests/fixtures/wit-0.1.0/tabletop");
    let bytes = std::fs::read(fixture.join("tabletop.wasm")).unwrap();
    let has = |needle: &str| bytes.windows(needle.len()).any(|w| w == needle.as_bytes());
    assert!(has("lightplanner:skill/skill@0.1.0") && has("lightplanner:skill/perception@0.1.0"));
    assert!(!has("lightplanner:skill/skill@0.2"), "the fixture must be a 0.1.0 component");

    let checks = conformance::run(&fixture.join("pack.toml")).unwrap();
    assert!(checks.len() > 50, "only {} checks", checks.len());
    assert_eq!(failures(&checks), "", "the 0.1.0 component fails the suite");

    let tmp = tempfile::tempdir().unwrap();
    let profile = tmp.path().join("both.toml");
    std::fs::write(
        &profile,
        format!(
            "name = \"both-versions\"\nbackend = \"sim\"\nscene = \"apartment\"\npacks = [{:?}, \"mobile\"]\n\
             grants = [\"perception\", \"arm\", \"evaluator\", \"log\", \"base\", \"faces\"]\n\n[safety]\n\
             reach = 0.45\nx = [0.05, 0.45]\ny = [-0.12, 0.12]\nz = [0.0, 0.60]\nmax_speed = 0.25\n",
            fixture.display().to_string()
        ),
    )
    .unwrap();
    let robot =
        lightplanner::Robot::open(&profile.display().to_string(), lightplanner::robot::Backing::default()).unwrap();
    let versions: Vec<(String, &str)> =
        robot.pack_set().packs.iter().map(|p| (p.manifest.name.clone(), p.wit_version())).collect();
    assert!(versions.contains(&("tabletop-wit-0-1".into(), "0.1")), "{versions:?}");
    assert!(versions.contains(&("mobile".into(), "0.2")), "{versions:?}");
    let drive = robot.call("navigation", &serde_json::json!({ "site": "kitchen" })).unwrap();
    assert!(drive.is_success(), "{drive:?}");
    let seen = robot.call("2dDetection", &serde_json::json!({ "object": "cup" })).unwrap();
    assert!(seen.is_success(), "the 0.1.0 pack sees the kitchen the 0.2.0 pack drove to: {seen:?}");
    assert_eq!(seen.result.as_ref().and_then(|r| r.as_array()).map(Vec::len), Some(2), "{seen:?}");
}
