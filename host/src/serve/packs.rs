//! Live pack reload for `serve`: the robot's packs as versions kept in memory, a watcher that
//! notices a changed pack on disk and loads it with the same rules as `lightplanner check`,
//! and the selection the next step of a run (and every later task) is given.
//!
//! A changed pack that fails its check is refused with the problems and the running version
//! stays. A swap never lands inside a step: the planner asks for the current set between
//! steps ([`crate::planner::Observer::before_step`]), so a step in flight finishes on the
//! version it started with. Every loaded version is kept, so `use` and `rollback` need no
//! rebuild.

use crate::capability::Capability;
use crate::catalog::{self, Location};
use crate::pack::manifest::PackManifest;
use crate::pack::{self, Grant, LoadedPack};
use crate::robot::profile::RobotProfile;
use serde_json::{Value, json};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

/// The files of a pack with their sizes and modification times: what the watcher compares.
type Fingerprint = Vec<(PathBuf, u64, Option<SystemTime>)>;

/// One pack of the profile: every version loaded so far and which one is in use.
struct Slot {
    location: Location,
    versions: Vec<Arc<LoadedPack>>,
    selected: usize,
    /// Earlier selections, for `rollback`.
    before: Vec<usize>,
    fingerprint: Fingerprint,
}

struct State {
    /// The profile as last loaded: grants and limits for new tasks and later reloads.
    profile: RobotProfile,
    granted: BTreeSet<Capability>,
    /// The profile file, for noticing an edit.
    profile_fingerprint: Fingerprint,
    slots: Vec<Slot>,
    generation: u64,
    log: Vec<Value>,
}

/// Same component and same schema files: a reload that changes nothing.
fn same_pack(a: &LoadedPack, b: &LoadedPack) -> bool {
    a.component_sha256 == b.component_sha256
        && a.manifest.version == b.manifest.version
        && a.schemas.len() == b.schemas.len()
        && a.schemas.iter().zip(&b.schemas).all(|((na, sa), (nb, sb))| na == nb && sa.function == sb.function)
}

impl State {
    /// Whether `pack` may take slot `i`: the same pack name, and no skill another pack has
    /// (the robot-level rule of `check`).
    fn fits(&self, i: usize, pack: &LoadedPack) -> Result<(), Vec<String>> {
        let name = &self.slots[i].versions[0].manifest.name;
        if &pack.manifest.name != name {
            return Err(vec![format!("the pack in slot '{name}' renamed itself '{}'", pack.manifest.name)]);
        }
        let mut problems = Vec::new();
        for (j, other) in self.slots.iter().enumerate().filter(|(j, _)| *j != i) {
            let other = &other.versions[other.selected];
            for skill in pack.schemas.keys().filter(|k| other.schemas.contains_key(*k)) {
                problems.push(format!("skill '{skill}' is also in '{}' (pack {j})", other.manifest.name));
            }
        }
        if problems.is_empty() { Ok(()) } else { Err(problems) }
    }

    /// The slot of pack `name`.
    fn slot(&mut self, name: &str) -> Result<&mut Slot, super::ServeError> {
        self.slots
            .iter_mut()
            .find(|s| s.versions[0].manifest.name == name)
            .ok_or_else(|| super::ServeError::Refused(format!("the robot has no pack '{name}'")))
    }
}

/// The packs of a served robot, versioned.
pub struct PackRegistry {
    /// Where the robot's profile is.
    pub location: Location,
    state: Mutex<State>,
}

/// Size and modification time of one file (none when it is not on disk).
fn file_fingerprint(location: &Location) -> Fingerprint {
    disk(location.clone())
        .map(|f| {
            let meta = std::fs::metadata(&f).ok();
            let (len, mtime) = meta.map_or((0, None), |m| (m.len(), m.modified().ok()));
            vec![(f, len, mtime)]
        })
        .unwrap_or_default()
}

/// The files a pack is made of, with their sizes and modification times (on disk only: a
/// built-in pack cannot change).
fn fingerprint(location: &Location) -> Fingerprint {
    let mut files = vec![location.clone()];
    if let Ok(m) = PackManifest::load(location) {
        files.extend(m.component.path.iter().map(|p| location.sibling(p)));
        files.extend(m.skills.values().map(|e| location.sibling(&e.schema)));
    }
    files.iter().flat_map(file_fingerprint).collect()
}

fn disk(location: Location) -> Option<PathBuf> {
    match location {
        Location::Disk(p) => Some(p),
        Location::Builtin(_) => None,
    }
}

fn describe(pack: &LoadedPack) -> Value {
    json!({
        "version": pack.manifest.version.to_string(),
        "component_sha256": pack.component_sha256,
        "skills": pack.schemas.keys().collect::<Vec<_>>(),
    })
}

impl PackRegistry {
    /// Load the robot at `location` (every pack must pass its check).
    pub fn load(location: &Location) -> Result<Self, super::ServeError> {
        let (profile, packs) = Self::inspect(location).map_err(|p| super::ServeError::Refused(p.join("\n")))?;
        let granted = profile.grants.iter().copied().collect();
        let profile_fingerprint = file_fingerprint(location);
        let mut state =
            State { profile, granted, profile_fingerprint, slots: Vec::new(), generation: 0, log: Vec::new() };
        state.slots = Self::slots(location, &state.profile, packs, Vec::new());
        Ok(Self { location: location.clone(), state: Mutex::new(state) })
    }

    /// The profile at `location` with its packs, checked as `check` would.
    fn inspect(location: &Location) -> Result<(RobotProfile, Vec<LoadedPack>), Vec<String>> {
        match crate::robot::inspect_robot(location) {
            (Some(loaded), _) => Ok(loaded),
            (None, problems) => Err(problems.iter().map(ToString::to_string).collect()),
        }
    }

    /// Slots for `packs` (in `profile` order), keeping the versions of the `old` slots whose
    /// pack is still there; a pack that changed gets a new version.
    fn slots(location: &Location, profile: &RobotProfile, packs: Vec<LoadedPack>, mut old: Vec<Slot>) -> Vec<Slot> {
        let mut slots = Vec::new();
        for (reference, pack) in profile.packs.iter().zip(packs) {
            let pack_location = catalog::pack(reference, location).expect("inspect_robot resolved it");
            let fingerprint = fingerprint(&pack_location);
            match old.iter().position(|s| s.location == pack_location) {
                Some(i) => {
                    let mut slot = old.swap_remove(i);
                    if !same_pack(&slot.versions[slot.selected], &pack) {
                        slot.versions.push(Arc::new(pack));
                        slot.before.push(slot.selected);
                        slot.selected = slot.versions.len() - 1;
                    }
                    slot.fingerprint = fingerprint;
                    slots.push(slot);
                }
                None => slots.push(Slot {
                    location: pack_location,
                    versions: vec![Arc::new(pack)],
                    selected: 0,
                    before: Vec::new(),
                    fingerprint,
                }),
            }
        }
        slots
    }

    /// The profile as last loaded.
    pub fn profile(&self) -> RobotProfile {
        self.state().profile.clone()
    }

    /// Reload the whole profile when its file changed (packs added, removed or reordered,
    /// grants changed): all of it passes `check`'s rules or none of it is taken.
    fn poll_profile(&self) -> bool {
        let now = file_fingerprint(&self.location);
        if now == self.state().profile_fingerprint {
            return false;
        }
        let inspected = Self::inspect(&self.location);
        let mut state = self.state();
        state.profile_fingerprint = now;
        match inspected {
            Ok((profile, packs)) => {
                let old = std::mem::take(&mut state.slots);
                state.slots = Self::slots(&self.location, &profile, packs, old);
                state.granted = profile.grants.iter().copied().collect();
                let names: Vec<String> =
                    state.slots.iter().map(|s| s.versions[s.selected].manifest.name.clone()).collect();
                state.profile = profile;
                state.generation += 1;
                state.log.push(json!({"profile": self.location.to_string(), "status": "reloaded", "packs": names}));
                true
            }
            Err(problems) => {
                state
                    .log
                    .push(json!({"profile": self.location.to_string(), "status": "refused", "problems": problems}));
                false
            }
        }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The selected version of every pack, in profile order, and the generation it is (a
    /// number that changes with every swap).
    pub fn current(&self) -> (u64, Vec<Arc<LoadedPack>>) {
        let state = self.state();
        (state.generation, state.slots.iter().map(|s| s.versions[s.selected].clone()).collect())
    }

    /// Every pack with its selected version, every version kept, and the reload log.
    pub fn list(&self) -> Value {
        let state = self.state();
        let packs: Vec<Value> = state
            .slots
            .iter()
            .map(|s| {
                let current = &s.versions[s.selected];
                json!({
                    "name": current.manifest.name,
                    "location": s.location.to_string(),
                    "current": describe(current),
                    "versions": s.versions.iter().map(|v| describe(v)).collect::<Vec<_>>(),
                })
            })
            .collect();
        json!({"generation": state.generation, "packs": packs, "log": state.log})
    }

    /// Look for changed packs on disk and load each; returns how many were swapped in.
    pub fn poll(&self) -> usize {
        if self.poll_profile() {
            return 1;
        }
        let locations: Vec<(Location, Fingerprint)> =
            self.state().slots.iter().map(|s| (s.location.clone(), s.fingerprint.clone())).collect();
        // Read the disk without the lock: `current()` runs before every step.
        let changed: Vec<(usize, Fingerprint)> = locations
            .iter()
            .enumerate()
            .filter_map(|(i, (location, before))| {
                let now = fingerprint(location);
                (&now != before).then_some((i, now))
            })
            .collect();
        let mut swapped = 0;
        for (i, now) in changed {
            let location = locations[i].0.clone();
            let started = Instant::now();
            let (granted, profile_name) = {
                let state = self.state();
                (state.granted.clone(), state.profile.name.clone())
            };
            let loaded = crate::runtime::linker(&granted).map_err(|e| vec![crate::runtime::root_message(&e)]).and_then(
                |linker| {
                    let grant = Grant { granted: &granted, profile: &profile_name, linker: &linker };
                    match pack::inspect(&location, &grant) {
                        (Some(pack), _) => Ok(pack),
                        (None, problems) => Err(problems.iter().map(ToString::to_string).collect()),
                    }
                },
            );
            let ms = started.elapsed().as_secs_f64() * 1e3;
            let mut state = self.state();
            if state.slots.get(i).is_none_or(|slot| slot.location != location) {
                continue; // the profile was reloaded meanwhile
            }
            state.slots[i].fingerprint = now;
            let checked = loaded.and_then(|pack| state.fits(i, &pack).map(|()| pack));
            match checked {
                Ok(pack) => {
                    let slot = &mut state.slots[i];
                    if same_pack(&slot.versions[slot.selected], &pack) {
                        continue; // touched, not changed
                    }
                    let entry = json!({
                        "pack": pack.manifest.name, "status": "swapped", "load_ms": (ms * 10.0).round() / 10.0,
                        "version": pack.manifest.version.to_string(), "component_sha256": pack.component_sha256,
                    });
                    slot.versions.push(Arc::new(pack));
                    let newest = slot.versions.len() - 1;
                    slot.before.push(slot.selected);
                    slot.selected = newest;
                    state.generation += 1;
                    state.log.push(entry);
                    swapped += 1;
                }
                Err(reasons) => {
                    tracing::warn!(pack = %location, "reload refused: {}", reasons.join("; "));
                    state.log.push(json!({"pack": location.to_string(), "status": "refused", "problems": reasons}));
                }
            }
        }
        swapped
    }

    /// The current packs into `robot` when they changed since `generation` (which is updated);
    /// returns the new set's `name@version (sha)` list. What a run calls between steps.
    pub fn refresh(&self, robot: &crate::robot::Robot, generation: &mut u64) -> Option<Vec<String>> {
        let (now, packs) = self.current();
        if now == *generation {
            return None;
        }
        let names = packs
            .iter()
            .map(|p| format!("{}@{} ({:.12})", p.manifest.name, p.manifest.version, p.component_sha256))
            .collect();
        robot.swap_packs(packs);
        *generation = now;
        Some(names)
    }

    /// Select version `version` (a semantic version, or a component sha256 prefix) of pack
    /// `name`, among the versions kept.
    pub fn select(&self, name: &str, version: &str) -> Result<Value, super::ServeError> {
        let mut state = self.state();
        let slot = state.slot(name)?;
        let matches: Vec<usize> = (0..slot.versions.len())
            .filter(|&k| {
                let v = &slot.versions[k];
                v.manifest.version.to_string() == version
                    || (version.len() >= 7 && v.component_sha256.starts_with(version))
            })
            .collect();
        // A version loaded twice (the same number, other bytes) means its latest load.
        let found = *matches.last().ok_or_else(|| {
            super::ServeError::Refused(format!(
                "no kept version '{version}' of '{name}' (a version, or 7+ characters of a component sha256; see GET /packs)"
            ))
        })?;
        if found != slot.selected {
            slot.before.push(slot.selected);
            slot.selected = found;
        }
        let chosen = describe(&slot.versions[found]);
        state.generation += 1;
        state.log.push(json!({"pack": name, "status": "selected", "version": chosen["version"]}));
        Ok(chosen)
    }

    /// Go back to the version of pack `name` in use before the last swap or selection.
    pub fn rollback(&self, name: &str) -> Result<Value, super::ServeError> {
        let mut state = self.state();
        let slot = state.slot(name)?;
        let previous = slot
            .before
            .pop()
            .ok_or_else(|| super::ServeError::Refused(format!("'{name}' has no earlier version to roll back to")))?;
        slot.selected = previous;
        let chosen = describe(&slot.versions[previous]);
        state.generation += 1;
        state.log.push(json!({"pack": name, "status": "rolled-back", "version": chosen["version"]}));
        Ok(chosen)
    }

    /// Poll every `interval` on a thread of its own while the registry lives.
    pub fn watch(self: &Arc<Self>, interval: Duration) {
        let weak = Arc::downgrade(self);
        let spawned = std::thread::Builder::new().name("lightplanner-reload".into()).spawn(move || {
            while let Some(registry) = weak.upgrade() {
                registry.poll();
                drop(registry);
                std::thread::sleep(interval);
            }
        });
        if let Err(e) = spawned {
            tracing::warn!(%e, "no pack watcher: live reload is off");
        }
    }
}
