//! Helpers every test area uses: where the checkout is, and the binary as a user runs it.

use std::path::PathBuf;
use std::process::Command;

/// The repository root (tests run from `host/`).
pub fn repo_root() -> PathBuf {
    // At run time (cargo sets it for the test process): a binary reused from a checkout elsewhere
    // sharing the target directory must still read this checkout.
    let manifest =
        std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    manifest.parent().unwrap().to_path_buf()
}

/// The `lightplanner` binary, with the log filter of the caller's environment removed.
pub fn bin() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightplanner"));
    cmd.env_remove("LIGHTPLANNER_LOG");
    cmd
}

/// A server started by a test, once it has said where it listens; killed when dropped.
pub struct Listening {
    /// The process.
    pub child: std::process::Child,
    /// What `listening` took from its announcement (its URL, say).
    pub found: String,
    /// Everything it has written to stderr so far (for a failure's message).
    pub log: std::sync::Arc<std::sync::Mutex<String>>,
}

impl Drop for Listening {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Start `cmd` with stderr piped and wait for the stderr line `listening` picks something out
/// of; the rest of stderr keeps going into the log. Panics, with the log, when the process ends
/// before it announces itself.
pub fn spawn_listening(mut cmd: Command, listening: impl Fn(&str) -> Option<String>) -> Listening {
    use std::io::{BufRead, BufReader};
    let mut child = cmd.stderr(std::process::Stdio::piped()).spawn().expect("the lightplanner binary starts");
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let found = loop {
        let Some(Ok(line)) = lines.next() else {
            let _ = child.kill();
            panic!("{cmd:?} exited before listening:\n{}", log.lock().unwrap());
        };
        log.lock().unwrap().push_str(&format!("{line}\n"));
        if let Some(found) = listening(&line) {
            break found;
        }
    };
    let sink = log.clone();
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            sink.lock().unwrap().push_str(&format!("{line}\n"));
        }
    });
    Listening { child, found, log }
}
