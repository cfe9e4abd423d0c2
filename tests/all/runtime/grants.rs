//! Deny by default: a pack importing a capability the profile does not grant does not load,
//! and the message names the pack, the capability and the profile (docs/reliability.md row 7).

use crate::runtime::common::{FixtureRepo, MISBEHAVE_SKILLS, quick_limits};
use lightplanner::Robot;
use lightplanner::capability::mock::MockBackend;
use lightplanner::catalog::Location;

#[test]
fn an_ungranted_capability_refuses_the_load() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "log"], quick_limits());
    let err = Robot::load(&Location::Disk(repo.profile()), Box::new(MockBackend::new())).err().expect("load must fail");
    let message = err.to_string();
    assert!(
        message
            .contains("pack 'misbehave' requires capability 'arm', which is not granted by robot profile 'test-bot'"),
        "{message}"
    );
}

#[test]
fn the_builtin_pack_without_an_arm_grant_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let profile = dir.path().join("no-arm.toml");
    std::fs::write(
        &profile,
        "name = \"no-arm\"\nbackend = \"mock\"\npacks = [\"tabletop\"]\ngrants = [\"perception\", \"evaluator\"]\n\
         [safety]\nreach = 0.5\nx = [0.05, 0.5]\ny = [-0.4, 0.4]\nz = [0.0, 0.6]\nmax_speed = 0.25\n",
    )
    .unwrap();
    let err = Robot::load(&Location::Disk(profile), Box::new(MockBackend::new())).err().expect("load must fail");
    assert!(
        err.to_string().contains("requires capability 'arm', which is not granted by robot profile 'no-arm'"),
        "{err}"
    );
}

#[test]
fn a_capability_the_manifest_does_not_declare_refuses_the_load() {
    let repo = FixtureRepo::new(MISBEHAVE_SKILLS, &["perception", "arm", "log"], quick_limits());
    let manifest = std::fs::read_to_string(repo.manifest()).unwrap();
    std::fs::write(
        repo.manifest(),
        manifest.replace("capabilities = [\"perception\", \"arm\"]", "capabilities = [\"perception\"]"),
    )
    .unwrap();
    let err = Robot::load(&Location::Disk(repo.profile()), Box::new(MockBackend::new())).err().expect("load must fail");
    assert!(err.to_string().contains("imports 'arm' but pack.toml does not declare it"), "{err}");
}
