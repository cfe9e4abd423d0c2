//! Fixtures: the built-in robot over the mock backend, and throwaway repos holding the
//! misbehaving test pack with a profile whose limits each test chooses.

use lightplanner::capability::mock::{Fault, MockBackend};
use lightplanner::catalog::Location;
use lightplanner::pack;
use lightplanner::robot::{self, Robot};
use lightplanner::runtime::Limits;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

/// The misbehaving pack's component, built by the host's build step.
pub const MISBEHAVE_WASM: &str = env!("LIGHTPLANNER_FIXTURE_MISBEHAVE_WASM");

/// Every skill of the misbehaving pack.
pub const MISBEHAVE_SKILLS: &[&str] =
    &["trap", "spin", "bomb", "huge", "notJson", "nanPose", "hideDenial", "move", "look"];

/// What reached the mock backend, and whether it was stopped.
pub struct Probe {
    pub commands: Arc<Mutex<Vec<String>>>,
    pub halted: Arc<AtomicBool>,
}

impl Probe {
    pub fn commands(&self) -> Vec<String> {
        self.commands.lock().unwrap().clone()
    }

    pub fn halted(&self) -> bool {
        self.halted.load(std::sync::atomic::Ordering::Acquire)
    }
}

fn mock(fault: Fault) -> (Box<MockBackend>, Probe) {
    let mock = MockBackend::new().with_fault(fault);
    let probe = Probe { commands: mock.commands.clone(), halted: mock.halted.clone() };
    (Box::new(mock), probe)
}

/// The built-in `ur3-tabletop` profile, served by the mock.
pub fn tabletop() -> (Robot, Probe) {
    let location = robot::resolve_robot("ur3-tabletop").unwrap();
    let (backend, probe) = mock(Fault::None);
    (Robot::load(&location, backend).unwrap(), probe)
}

/// A temporary repo with the misbehaving pack (schemas blessed from its component) and a
/// profile granting `grants` under `limits`.
pub struct FixtureRepo {
    pub dir: tempfile::TempDir,
}

impl FixtureRepo {
    pub fn new(skills: &[&str], grants: &[&str], limits: Limits) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let pack_dir = dir.path().join("plugins/misbehave");
        std::fs::create_dir_all(pack_dir.join("schemas")).unwrap();
        std::fs::create_dir_all(dir.path().join("robots")).unwrap();
        let skill_lines: String = skills.iter().map(|s| format!("{s} = \"schemas/{s}.json\"\n")).collect();
        // A pack names its component inside its folder (docs/reliability.md row 19).
        std::fs::copy(MISBEHAVE_WASM, pack_dir.join("misbehave.wasm")).unwrap();
        let manifest = format!(
            "name = \"misbehave\"\nversion = \"0.1.0\"\ncapabilities = [\"perception\", \"arm\"]\n\n\
             [component]\npath = \"misbehave.wasm\"\n\n[skills]\n{skill_lines}"
        );
        std::fs::write(pack_dir.join("pack.toml"), manifest).unwrap();
        let all: BTreeSet<_> = lightplanner::capability::Capability::ALL.into_iter().collect();
        let linker = lightplanner::runtime::linker(&all).unwrap();
        for (file, function) in pack::derived_functions(&Location::Disk(pack_dir.join("pack.toml")), &linker).unwrap() {
            let Location::Disk(path) = file else { unreachable!() };
            if skills.contains(&function["name"].as_str().unwrap()) {
                std::fs::write(path, serde_json::to_string_pretty(&function).unwrap()).unwrap();
            }
        }
        let repo = Self { dir };
        repo.write_profile(grants, limits);
        repo
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    pub fn profile(&self) -> PathBuf {
        self.path().join("robots/test-bot.toml")
    }

    pub fn manifest(&self) -> PathBuf {
        self.path().join("plugins/misbehave/pack.toml")
    }

    pub fn write_profile(&self, grants: &[&str], limits: Limits) {
        let grants: Vec<String> = grants.iter().map(|g| format!("{g:?}")).collect();
        let profile = format!(
            "name = \"test-bot\"\nbackend = \"mock\"\npacks = [\"misbehave\"]\ngrants = [{}]\n\n[limits]\n{}\n\
             [safety]\nreach = 0.5\nx = [0.05, 0.5]\ny = [-0.4, 0.4]\nz = [0.0, 0.6]\nmax_speed = 0.25\n",
            grants.join(", "),
            toml::to_string(&limits).unwrap()
        );
        std::fs::write(self.profile(), profile).unwrap();
    }

    pub fn robot(&self, fault: Fault) -> (Robot, Probe) {
        let (backend, probe) = mock(fault);
        let robot = Robot::load(&Location::Disk(self.profile()), backend).unwrap_or_else(|e| panic!("{e}"));
        (robot, probe)
    }
}

/// Limits small enough that runaway skills stop quickly.
pub fn quick_limits() -> Limits {
    Limits { fuel: 50_000_000, timeout_ms: 2_000, memory_mib: 32, backend_timeout_ms: 300, max_output_bytes: 1 << 20 }
}
