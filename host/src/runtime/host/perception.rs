//! `perception`: detection, pixel to 3-D point, depth, the camera model. Queries are bounded in
//! length; every call goes to the backend worker with its timeout.

use super::{HostState, current, v0_1};
use crate::capability::backend as be;
use wasmtime::component::{HasSelf, Linker};

/// The host side of `perception`, one body for both WIT versions (`$v`: a version's generated
/// `lightplanner::skill` module; their types have the same shapes).
macro_rules! perception_host {
    ($v:ident) => {
        impl $v::perception::Host for HostState {
            fn detect(&mut self, query: String) -> Result<Vec<$v::types::Detection>, $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "perception.detect").entered();
                if let Some(err) = self.text_too_long("the detection query", &query) {
                    return Err(err.into());
                }
                let found = self.backend(move |b| b.detect(&query))?;
                Ok(found
                    .into_iter()
                    .map(|d| $v::types::Detection {
                        label: d.label,
                        score: d.score,
                        bbox: $v::types::PixelBox { x0: d.bbox[0], y0: d.bbox[1], x1: d.bbox[2], y1: d.bbox[3] },
                    })
                    .collect())
            }

            fn pixel_to_point(&mut self, u: f64, v: f64) -> Result<$v::types::Vec3, $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "perception.pixel-to-point").entered();
                if !u.is_finite() || !v.is_finite() {
                    return Err(self.deny(format!("pixel ({u}, {v}) is not finite")).into());
                }
                let p = self.backend(move |b| b.pixel_to_point(u, v))?;
                Ok($v::types::Vec3 { x: p.x, y: p.y, z: p.z })
            }

            fn depth_at(&mut self, u: f64, v: f64) -> Result<f64, $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "perception.depth-at").entered();
                Ok(self.backend(move |b| b.depth_at(u, v))?)
            }

            fn camera(&mut self) -> $v::types::CameraInfo {
                let _span = tracing::debug_span!("host_call", call = "perception.camera").entered();
                let c = self.backend(|b| Ok(b.camera())).unwrap_or(be::CameraInfo {
                    width: 640,
                    height: 480,
                    fx: 615.0,
                    fy: 615.0,
                    cx: 320.0,
                    cy: 240.0,
                });
                $v::types::CameraInfo { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy }
            }
        }
    };
}

perception_host!(current);
perception_host!(v0_1);

/// Put `perception` of every served WIT version into `linker` (only when the robot grants it).
pub(super) fn add_to_linker(linker: &mut Linker<HostState>) -> wasmtime::Result<()> {
    current::perception::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)?;
    v0_1::perception::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)
}
