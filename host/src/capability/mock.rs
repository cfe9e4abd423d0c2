//! A minimal deterministic backend: a flat table seen by a pinhole camera, a fixed list of
//! detections, a gripper that holds something when closed below 5 cm, and a log of every
//! command. Tests use it to prove what reached (or never reached) the arm, and to inject
//! backend faults (errors, hangs).

use super::backend::{Backend, BackendError, CameraInfo, Detection, GripperState, Pose, Vec3, Verdict};
use std::any::Any;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// The home pose of the mock (and the simulator): above the table centre, tool down.
pub const HOME: Pose = Pose { x: 0.25, y: 0.0, z: 0.40, roll: std::f64::consts::PI, pitch: 0.0, yaw: 0.0 };

/// Which command the mock misbehaves on, and how.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fault {
    /// Answer every command normally.
    None,
    /// Never answer `move_linear` (a driver that hung).
    HangOnMove,
    /// Fail every `move_linear` (a driver error).
    FailOnMove,
}

/// The mock backend; clone the `commands` handle to read what reached it.
pub struct MockBackend {
    /// Every command received, in order, as text ("move_linear 0.300 0.000 0.100").
    pub commands: Arc<Mutex<Vec<String>>>,
    /// Set by the protective stop.
    pub halted: Arc<AtomicBool>,
    detections: Vec<Detection>,
    fault: Fault,
    pose: Pose,
    gripper: GripperState,
}

impl MockBackend {
    /// A table with two blocks side by side and a bowl.
    pub fn new() -> Self {
        let detection = |label: &str, bbox: [f64; 4]| Detection { label: label.into(), score: 0.9, bbox };
        Self {
            commands: Arc::default(),
            halted: Arc::default(),
            detections: vec![
                detection("red block", [200.0, 200.0, 240.0, 240.0]),
                detection("blue block", [300.0, 210.0, 330.0, 240.0]),
                detection("bowl", [400.0, 300.0, 480.0, 380.0]),
            ],
            fault: Fault::None,
            pose: HOME,
            gripper: GripperState { closed: false, holding: false },
        }
    }

    /// The same mock misbehaving as `fault` says.
    pub fn with_fault(mut self, fault: Fault) -> Self {
        self.fault = fault;
        self
    }

    fn record(&self, command: String) {
        self.commands.lock().unwrap().push(command);
    }
}

impl Default for MockBackend {
    fn default() -> Self {
        Self::new()
    }
}

impl Backend for MockBackend {
    fn detect(&mut self, query: &str) -> Result<Vec<Detection>, BackendError> {
        self.record(format!("detect {query}"));
        let query = query.to_lowercase();
        Ok(self.detections.iter().filter(|d| d.label.contains(query.trim())).cloned().collect())
    }

    fn pixel_to_point(&mut self, u: f64, v: f64) -> Result<Vec3, BackendError> {
        let cam = self.camera();
        if !(0.0..cam.width as f64).contains(&u) || !(0.0..cam.height as f64).contains(&v) {
            return Err(BackendError::Refused(format!("pixel ({u:.0}, {v:.0}) is outside the image")));
        }
        let depth = HOME.z;
        Ok(Vec3 { x: HOME.x - (v - cam.cy) * depth / cam.fy, y: -(u - cam.cx) * depth / cam.fx, z: 0.0 })
    }

    fn depth_at(&mut self, _u: f64, _v: f64) -> Result<f64, BackendError> {
        Ok(HOME.z)
    }

    fn camera(&mut self) -> CameraInfo {
        CameraInfo { width: 640, height: 480, fx: 615.0, fy: 615.0, cx: 320.0, cy: 240.0 }
    }

    fn move_linear(&mut self, target: Pose, speed: f64) -> Result<(), BackendError> {
        self.record(format!("move_linear {:.3} {:.3} {:.3} @{speed:.2}", target.x, target.y, target.z));
        match self.fault {
            Fault::HangOnMove => loop {
                std::thread::park();
            },
            Fault::FailOnMove => Err(BackendError::Failed("driver error: connection reset".into())),
            Fault::None => {
                self.pose = target;
                Ok(())
            }
        }
    }

    fn open_gripper(&mut self) -> Result<GripperState, BackendError> {
        self.record("open_gripper".into());
        self.gripper = GripperState { closed: false, holding: false };
        Ok(self.gripper)
    }

    fn close_gripper(&mut self) -> Result<GripperState, BackendError> {
        self.record("close_gripper".into());
        self.gripper = GripperState { closed: true, holding: self.pose.z < 0.05 };
        Ok(self.gripper)
    }

    fn gripper(&mut self) -> Result<GripperState, BackendError> {
        Ok(self.gripper)
    }

    fn home(&mut self) -> Result<(), BackendError> {
        self.record("home".into());
        self.pose = HOME;
        Ok(())
    }

    fn pose(&mut self) -> Result<Pose, BackendError> {
        Ok(self.pose)
    }

    fn assess(&mut self, _context: &str) -> Option<Verdict> {
        None
    }

    fn stopper(&self) -> Arc<dyn Fn() + Send + Sync> {
        let halted = self.halted.clone();
        Arc::new(move || halted.store(true, Ordering::Release))
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

/// Whether any command in `commands` moved the arm or the gripper.
pub fn arm_moved(commands: &[String]) -> bool {
    commands.iter().any(|c| c.starts_with("move_linear") || c.contains("gripper") || c == "home")
}
