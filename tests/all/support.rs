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
