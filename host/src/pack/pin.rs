//! `lightplanner pin`: write the sha256 of a pack's component and schema files into its
//! `[pins]`, so that a later change to either refuses the load until someone re-pins it
//! (docs/reliability.md row 9: a changed tool description is a prompt-injection vector).

use super::current_pins;
use crate::catalog::Location;
use crate::diagnostic::Diagnostic;
use std::path::Path;

/// The line written above `[pins]` (and recognised when re-pinning).
const PINS_COMMENT: &str = "# sha256 of what the LLM's tool descriptions and the code come from: `lightplanner pin`.";

/// What to do with the component's pin.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Pin {
    /// Pin the component as it is now.
    Now,
    /// Leave it as it was (`check --bless` re-pins only the schema files it rewrote).
    Keep(Option<String>),
    /// No component pin (a component rebuilt from source on each machine, whose bytes vary
    /// with the toolchain).
    Off,
}

/// Pin the pack whose manifest is `manifest`: every schema file, and the component as
/// `component` says. Replaces any `[pins]` already there; the rest of the file is kept.
pub fn pin(manifest: &Path, component: Pin) -> Result<String, Diagnostic> {
    let location = Location::Disk(manifest.to_path_buf());
    let (component_sha, schemas) = current_pins(&location)?;
    let text =
        std::fs::read_to_string(manifest).map_err(|e| Diagnostic::new(&location, "-", format!("cannot read: {e}")))?;
    let mut kept = String::new();
    let mut in_pins = false;
    for line in text.lines() {
        let header = line.trim_start();
        if header.starts_with('[') {
            in_pins = header.starts_with("[pins]") || header.starts_with("[pins.");
        }
        if !in_pins && line != PINS_COMMENT {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    let mut out = kept.trim_end().to_string();
    out.push_str(&format!("\n\n{PINS_COMMENT}\n[pins]\n"));
    match component {
        Pin::Now => out.push_str(&format!("component = \"{component_sha}\"\n")),
        Pin::Keep(Some(sha)) => out.push_str(&format!("component = \"{sha}\"\n")),
        Pin::Keep(None) | Pin::Off => {}
    }
    out.push_str("\n[pins.schemas]\n");
    for (skill, sha) in &schemas {
        out.push_str(&format!("{skill:?} = \"{sha}\"\n"));
    }
    std::fs::write(manifest, &out).map_err(|e| Diagnostic::new(&location, "-", format!("cannot write: {e}")))?;
    Ok(out)
}
