//! `faces` (WIT 0.2.0 on): the faces in view with the identity each was recognised as.

use super::{HostState, current};
use wasmtime::component::{HasSelf, Linker};

/// Face identification (WIT 0.2.0 on).
impl current::faces::Host for HostState {
    fn recognize(&mut self) -> Result<Vec<current::types::Face>, current::types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "faces.recognize").entered();
        let faces = self.backend(|b| b.faces())?;
        Ok(faces
            .into_iter()
            .map(|f| current::types::Face {
                id: f.id,
                score: f.score,
                bbox: current::types::PixelBox { x0: f.bbox[0], y0: f.bbox[1], x1: f.bbox[2], y1: f.bbox[3] },
            })
            .collect())
    }
}

/// Put `faces` into `linker` (WIT 0.2 only: 0.1 has no such interface).
pub(super) fn add_to_linker(linker: &mut Linker<HostState>) -> wasmtime::Result<()> {
    current::faces::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)
}
