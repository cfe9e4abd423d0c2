//! A backend that injects one fault on demand into the backend it wraps: an empty detection, a
//! grasp that closes on nothing, a drawer handle that slips out of the fingers. The world stays
//! consistent (the fault is made by what the arm really does, not by a lie about the state), so
//! whatever reads the world afterwards — the oracle, the goal checker, the next skill — sees
//! what a robot would. The dataset uses it to teach recovery from feedback; tests use it to
//! exercise the failure paths of skills and planner.

use super::backend::{Backend, BackendError, CameraInfo, Detection, Face, GripperState, Pose, Site, Vec3, Verdict};
use std::any::Any;
use std::sync::{Arc, Mutex};

/// A fault the wrapper can inject at the next matching backend call.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Fault {
    /// The next detection returns nothing (a perception dropout).
    EmptyDetection,
    /// The next gripper close happens 8 cm above where the skill put the tool: it closes on
    /// nothing (a missed grasp of an object, or of a drawer handle).
    MissedGrasp,
    /// The next move after a gripper close that holds is sideways, across a drawer's sliding
    /// direction: the handle slips out of the fingers.
    HandleSlip,
}

impl Fault {
    /// Every fault, in a fixed order.
    pub const ALL: [Fault; 3] = [Fault::EmptyDetection, Fault::MissedGrasp, Fault::HandleSlip];
}

/// Height the tool rises before an injected missed grasp (metres).
const MISS_RISE: f64 = 0.08;
/// Sideways move of an injected handle slip (metres).
const SLIP_SIDEWAYS: f64 = 0.05;

/// The switch a caller arms a fault with (shared with the backend, which lives on its worker
/// thread); a fault no longer armed after the call it was meant for was injected.
#[derive(Debug, Clone, Default)]
pub struct FaultSwitch(Arc<Mutex<SwitchState>>);

#[derive(Debug, Default)]
struct SwitchState {
    armed: Option<Fault>,
    /// A handle slip waits for a close that holds.
    slip_ready: bool,
}

impl FaultSwitch {
    /// Inject `fault` at the next backend call it applies to (replacing one still armed).
    pub fn arm(&self, fault: Fault) {
        let mut s = self.lock();
        s.armed = Some(fault);
        s.slip_ready = false;
    }

    /// Drop a fault that found no call to apply to.
    pub fn disarm(&self) -> Option<Fault> {
        let mut s = self.lock();
        s.slip_ready = false;
        s.armed.take()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SwitchState> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Take the armed fault if it is `fault`.
    fn take(&self, fault: Fault) -> bool {
        let mut s = self.lock();
        if s.armed == Some(fault) {
            s.armed = None;
            s.slip_ready = false;
            true
        } else {
            false
        }
    }
}

/// `inner` with faults injected when its [`FaultSwitch`] is armed.
pub struct FaultyBackend {
    inner: Box<dyn Backend>,
    switch: FaultSwitch,
}

impl FaultyBackend {
    /// Wrap `inner`; arm faults through `switch`.
    pub fn new(inner: Box<dyn Backend>, switch: FaultSwitch) -> Self {
        Self { inner, switch }
    }
}

impl Backend for FaultyBackend {
    fn detect(&mut self, query: &str) -> Result<Vec<Detection>, BackendError> {
        if self.switch.take(Fault::EmptyDetection) {
            return Ok(Vec::new());
        }
        self.inner.detect(query)
    }

    fn pixel_to_point(&mut self, u: f64, v: f64) -> Result<Vec3, BackendError> {
        self.inner.pixel_to_point(u, v)
    }

    fn depth_at(&mut self, u: f64, v: f64) -> Result<f64, BackendError> {
        self.inner.depth_at(u, v)
    }

    fn camera(&mut self) -> CameraInfo {
        self.inner.camera()
    }

    fn move_linear(&mut self, target: Pose, speed: f64) -> Result<(), BackendError> {
        let slip = self.switch.lock().slip_ready;
        if slip && self.switch.take(Fault::HandleSlip) {
            let now = self.inner.pose()?;
            return self.inner.move_linear(Pose { y: now.y + SLIP_SIDEWAYS, ..now }, speed);
        }
        self.inner.move_linear(target, speed)
    }

    fn open_gripper(&mut self) -> Result<GripperState, BackendError> {
        self.inner.open_gripper()
    }

    fn close_gripper(&mut self) -> Result<GripperState, BackendError> {
        if self.switch.take(Fault::MissedGrasp) {
            let now = self.inner.pose()?;
            self.inner.move_linear(Pose { z: now.z + MISS_RISE, ..now }, 0.1)?;
        }
        let state = self.inner.close_gripper()?;
        if state.holding {
            let mut s = self.switch.lock();
            s.slip_ready = s.armed == Some(Fault::HandleSlip);
        }
        Ok(state)
    }

    fn gripper(&mut self) -> Result<GripperState, BackendError> {
        self.inner.gripper()
    }

    fn home(&mut self) -> Result<(), BackendError> {
        self.inner.home()
    }

    fn pose(&mut self) -> Result<Pose, BackendError> {
        self.inner.pose()
    }

    fn assess(&mut self, context: &str) -> Option<Verdict> {
        self.inner.assess(context)
    }

    fn sites(&mut self) -> Result<Vec<Site>, BackendError> {
        self.inner.sites()
    }

    fn current_site(&mut self) -> Result<Option<String>, BackendError> {
        self.inner.current_site()
    }

    fn navigate(&mut self, site: &str) -> Result<(), BackendError> {
        self.inner.navigate(site)
    }

    fn approach(&mut self, target: Vec3) -> Result<(), BackendError> {
        self.inner.approach(target)
    }

    fn follow(&mut self, target: Vec3) -> Result<String, BackendError> {
        self.inner.follow(target)
    }

    fn faces(&mut self) -> Result<Vec<Face>, BackendError> {
        self.inner.faces()
    }

    fn stopper(&self) -> Arc<dyn Fn() + Send + Sync> {
        self.inner.stopper()
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self.inner.as_any_mut()
    }
}
