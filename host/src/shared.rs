//! The two helpers every layer needs and none owns: where lightplanner keeps its caches, and
//! the digest that names files in them, pins packs and keys traces.

use sha2::{Digest, Sha256};
use std::path::PathBuf;

/// The folder for caches (compiled components, models): `$LIGHTPLANNER_CACHE_DIR`, else the
/// user cache folder's `lightplanner/`.
pub fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("LIGHTPLANNER_CACHE_DIR") {
        return PathBuf::from(dir);
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("lightplanner")
}

/// The sha256 of `bytes`, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}
