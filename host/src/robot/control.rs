//! One controller of a robot at a time. A planner task in `serve` and a motion call from an
//! MCP client must never drive the same arm at once. Within a process the exclusion is a lock
//! per robot name; for a backend that moves something real (anything but the simulator, whose
//! world each process has to itself) it is also an advisory lock on a file named after the
//! robot in the cache folder, since `serve` and `mcp` may be two processes. The kernel drops
//! a file lock when its holder dies, so a killed server never leaves the robot locked.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, LazyLock, Mutex};

/// Whether each robot of this process is held, by name.
type Local = Arc<(Mutex<bool>, Condvar)>;
static LOCAL: LazyLock<Mutex<HashMap<String, Local>>> = LazyLock::new(Mutex::default);

/// The control lock of one robot.
#[derive(Debug)]
pub struct ControlLock {
    local: Local,
    file: Option<File>,
    /// The lock file, for a robot with a physical backend.
    pub path: Option<PathBuf>,
}

/// The lock, held until dropped.
#[derive(Debug)]
pub struct Held<'a>(&'a ControlLock);

impl Drop for Held<'_> {
    fn drop(&mut self) {
        if let Some(file) = &self.0.file {
            let _ = file.unlock();
        }
        let (busy, freed) = &*self.0.local;
        *busy.lock().unwrap_or_else(|e| e.into_inner()) = false;
        freed.notify_one();
    }
}

impl ControlLock {
    /// The lock of the robot named `robot`; `physical` (a backend other than the simulator)
    /// makes it hold across processes too.
    pub fn open(robot: &str, physical: bool) -> io::Result<Self> {
        let local = LOCAL.lock().unwrap_or_else(|e| e.into_inner()).entry(robot.to_string()).or_default().clone();
        if !physical {
            return Ok(Self { local, file: None, path: None });
        }
        let dir = crate::shared::cache_dir().join("locks");
        std::fs::create_dir_all(&dir)?;
        let safe: String =
            robot.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect();
        let path = dir.join(format!("robot-{safe}.lock"));
        let file = OpenOptions::new().create(true).truncate(false).write(true).open(&path)?;
        Ok(Self { local, file: Some(file), path: Some(path) })
    }

    /// Who holds the lock, in words, for a refusal.
    pub fn holder(&self) -> String {
        match &self.path {
            Some(path) => format!("a planner task in `serve`, here or in another process ({})", path.display()),
            None => "a planner task in this process".into(),
        }
    }

    /// Take the lock, waiting for its holder to let go.
    pub fn hold(&self) -> io::Result<Held<'_>> {
        let (busy, freed) = &*self.local;
        let mut taken = busy.lock().unwrap_or_else(|e| e.into_inner());
        while *taken {
            taken = freed.wait(taken).unwrap_or_else(|e| e.into_inner());
        }
        *taken = true;
        drop(taken);
        let held = Held(self);
        if let Some(file) = &self.file {
            file.lock()?;
        }
        Ok(held)
    }

    /// Take the lock if nobody holds it; `Ok(None)` when somebody does.
    pub fn try_hold(&self) -> io::Result<Option<Held<'_>>> {
        let (busy, _) = &*self.local;
        let mut taken = busy.lock().unwrap_or_else(|e| e.into_inner());
        if *taken {
            return Ok(None);
        }
        *taken = true;
        drop(taken);
        let held = Held(self);
        if let Some(file) = &self.file {
            match file.try_lock() {
                Ok(()) => {}
                // Dropping `held` gives back the local half (unlocking a file lock not taken is
                // harmless).
                Err(std::fs::TryLockError::WouldBlock) => return Ok(None),
                Err(std::fs::TryLockError::Error(e)) => return Err(e),
            }
        }
        Ok(Some(held))
    }
}
