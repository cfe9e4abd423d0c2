//! The hash chain that makes a trace tamper-evident. Each line carries `"chain": HEX`, the
//! SHA-256 of the previous line's chain value followed by this event's JSON exactly as written
//! (the line without its `chain` field), so editing, inserting, dropping or reordering any event
//! breaks every value after it. With a secret (`LIGHTPLANNER_TRACE_KEY`) the values are
//! HMAC-SHA256 instead, so a trace that leaves the machine cannot be edited and re-chained by
//! anyone without the secret.

use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};

/// The environment variable holding the secret traces are keyed with (none: plain SHA-256).
pub const KEY_VAR: &str = "LIGHTPLANNER_TRACE_KEY";

/// What a line ends with when it carries its chain value: `,"chain":"` + 64 hex digits + `"}`.
const SUFFIX_LEN: usize = 10 + 64 + 2;

/// The running value of a trace's chain.
#[derive(Clone)]
pub struct Chain {
    key: Option<Vec<u8>>,
    previous: String,
}

impl std::fmt::Debug for Chain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Chain").field("keyed", &self.key.is_some()).field("previous", &self.previous).finish()
    }
}

impl Chain {
    /// A chain keyed with `key` (none: plain SHA-256), before its first event.
    pub fn new(key: Option<&[u8]>) -> Self {
        Self { key: key.map(<[u8]>::to_vec), previous: "0".repeat(64) }
    }

    /// A chain keyed with the secret in [`KEY_VAR`], if it is set and not empty.
    pub fn from_env() -> Self {
        let key = std::env::var(KEY_VAR).ok().filter(|k| !k.is_empty());
        Self::new(key.as_deref().map(str::as_bytes))
    }

    /// Whether a secret keys it.
    pub fn keyed(&self) -> bool {
        self.key.is_some()
    }

    /// The value the next line carries for `event_json`, without moving on.
    pub fn value_for(&self, event_json: &str) -> String {
        let digest: Vec<u8> = match &self.key {
            Some(key) => {
                let mut mac = Hmac::<Sha256>::new_from_slice(key).expect("HMAC takes a key of any length");
                mac.update(self.previous.as_bytes());
                mac.update(event_json.as_bytes());
                mac.finalize().into_bytes().to_vec()
            }
            None => {
                let mut hash = Sha256::new();
                hash.update(self.previous.as_bytes());
                hash.update(event_json.as_bytes());
                hash.finalize().to_vec()
            }
        };
        digest.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Move on past a line that carried `value`.
    pub fn advance(&mut self, value: String) {
        self.previous = value;
    }
}

/// `event_json` (one serialized event, a JSON object) with its chain value as the last field.
pub fn seal(event_json: &str, value: &str) -> String {
    let open = event_json.strip_suffix('}').expect("an event is a JSON object");
    format!("{open},\"chain\":\"{value}\"}}")
}

/// A line split into the event as written and its chain value; the line itself and `None`
/// when it carries none (a trace of format version 1).
pub fn unseal(line: &str) -> (std::borrow::Cow<'_, str>, Option<&str>) {
    let Some(at) = line.len().checked_sub(SUFFIX_LEN) else { return (line.into(), None) };
    let (head, tail) = line.split_at_checked(at).unwrap_or((line, ""));
    let value = tail.strip_prefix(",\"chain\":\"").and_then(|t| t.strip_suffix("\"}"));
    match value {
        Some(v) if v.len() == 64 && v.bytes().all(|b| b.is_ascii_hexdigit()) => (format!("{head}}}").into(), Some(v)),
        _ => (line.into(), None),
    }
}
