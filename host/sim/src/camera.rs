//! The eye-in-hand camera at the home pose: pinhole model, projection, deprojection, rays.
//!
//! The camera centre is 5 cm behind the tool (along -x) at the tool's height, optical axis
//! straight down. Image up (small v) is +x (far side of the table), image right (large u) is
//! -y. Pixel coordinates are continuous, OpenCV style: integer (u, v) is the centre of a pixel;
//! the valid range is [0, 640) x [0, 480).

use serde::{Deserialize, Serialize};

use crate::arm::HOME;
use crate::geometry::V3;

/// Image width in pixels.
pub const WIDTH: u32 = 640;
/// Image height in pixels.
pub const HEIGHT: u32 = 480;
/// Focal length in pixels (both axes).
pub const FOCAL: f64 = 615.0;
/// Camera centre offset behind the tool along -x, metres.
pub const CAMERA_BEHIND_TOOL: f64 = 0.05;

/// Intrinsics and placement of the camera, as perception skills need them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Optical centre in the robot frame at the home pose (metres), for deprojection by hand.
    pub position: [f64; 3],
}

impl CameraInfo {
    /// The fixed D435-like camera at the home pose.
    pub fn home() -> CameraInfo {
        CameraInfo {
            width: WIDTH,
            height: HEIGHT,
            fx: FOCAL,
            fy: FOCAL,
            cx: 320.0,
            cy: 240.0,
            position: [HOME.x - CAMERA_BEHIND_TOOL, HOME.y, HOME.z],
        }
    }

    /// Projects a robot-frame point to pixel (u, v) and its depth; `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<(f64, f64, f64)> {
        let c = self.position;
        let z = c[2] - p[2];
        if z <= 1e-6 {
            return None;
        }
        let u = self.cx + self.fx * (c[1] - p[1]) / z;
        let v = self.cy + self.fy * (c[0] - p[0]) / z;
        Some((u, v, z))
    }

    /// The viewing ray through pixel (u, v): origin and a direction whose vertical component is
    /// -1, so the ray parameter equals depth along the optical axis.
    pub fn ray(&self, u: f64, v: f64) -> (V3, V3) {
        let xc = (u - self.cx) / self.fx;
        let yc = (v - self.cy) / self.fy;
        (self.position, [-yc, -xc, -1.0])
    }

    /// Robot-frame point at pixel (u, v) and depth `z` (metres along the optical axis).
    pub fn deproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        let (o, d) = self.ray(u, v);
        [o[0] + z * d[0], o[1] + z * d[1], o[2] + z * d[2]]
    }

    /// Whether (u, v) lies in the image.
    pub fn in_image(&self, u: f64, v: f64) -> bool {
        (0.0..self.width as f64).contains(&u) && (0.0..self.height as f64).contains(&v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conventions() {
        let c = CameraInfo::home();
        let (u, v, z) = c.project([0.20, 0.0, 0.0]).unwrap();
        assert_eq!((u, v, z), (320.0, 240.0, 0.4));
        let (_, v_far, _) = c.project([0.30, 0.0, 0.0]).unwrap();
        assert!(v_far < 240.0, "far side is image up");
        let (u_left, _, _) = c.project([0.20, 0.1, 0.0]).unwrap();
        assert!(u_left < 320.0, "robot's left is image left");
        let p = c.deproject(100.0, 50.0, 0.3);
        let (u2, v2, z2) = c.project(p).unwrap();
        assert!((u2 - 100.0).abs() < 1e-9 && (v2 - 50.0).abs() < 1e-9 && (z2 - 0.3).abs() < 1e-12);
    }
}
