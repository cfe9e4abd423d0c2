//! Per-call host state and the host side of the WIT interfaces: every capability call is
//! traced, checked (safety envelope) and forwarded to the backend worker with a timeout.
//! Faults the skill might swallow (a denial, a hung backend) are recorded here so the host
//! decides the outcome, not the guest.

use super::lightplanner::skill::{arm, evaluator, log, perception, types};
use crate::capability::backend::{self as be, BackendError, BackendWorker, WorkerError};
use crate::capability::safety;
use crate::manifest::SafetyEnvelope;
use crate::outcome::Cause;
use std::sync::Arc;
use wasmtime::ResourceLimiter;
use wasmtime_wasi::{ResourceTable, WasiCtx, WasiCtxView, WasiView};

/// Longest text a guest may pass to a capability (a detection query, a log line).
const MAX_TEXT: usize = 4096;
/// Log lines kept per call.
const MAX_LOG_LINES: usize = 64;

/// What the capabilities of one robot share across calls: the backend and the envelope.
pub struct Capabilities {
    /// The backend, on its own thread.
    pub worker: BackendWorker,
    /// The envelope every arm command must stay in.
    pub envelope: SafetyEnvelope,
}

/// A fault a capability call hit, recorded for the host's verdict on the whole skill call.
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// The stable cause token.
    pub cause: Cause,
    /// The reason.
    pub message: String,
}

/// Caps linear memory; remembers that the cap was hit so the failure reads `oom`, not `trap`.
pub struct MemoryCap {
    /// Largest linear memory in bytes.
    pub max_bytes: usize,
    /// Set when a growth past the cap was refused.
    pub hit: bool,
}

impl ResourceLimiter for MemoryCap {
    fn memory_growing(&mut self, _current: usize, desired: usize, _max: Option<usize>) -> wasmtime::Result<bool> {
        if desired > self.max_bytes {
            self.hit = true;
            return Ok(false);
        }
        Ok(true)
    }

    fn table_growing(&mut self, _current: usize, desired: usize, _max: Option<usize>) -> wasmtime::Result<bool> {
        Ok(desired <= 100_000)
    }
}

/// The store data of one skill call.
pub struct HostState {
    wasi: WasiCtx,
    table: ResourceTable,
    /// The memory cap of this call.
    pub memory: MemoryCap,
    caps: Arc<Capabilities>,
    /// Faults hit by capability calls during this skill call.
    pub faults: Vec<Fault>,
    /// Whether the skill sent any arm command (so a fault must stop the arm).
    pub arm_touched: bool,
    /// Log lines from the guest.
    pub logs: Vec<String>,
}

impl HostState {
    /// Fresh state for one call: a WASI context with no files, no network, no environment.
    pub fn new(caps: Arc<Capabilities>, max_memory_bytes: usize) -> Self {
        Self {
            wasi: WasiCtx::builder().build(),
            table: ResourceTable::new(),
            memory: MemoryCap { max_bytes: max_memory_bytes, hit: false },
            caps,
            faults: Vec::new(),
            arm_touched: false,
            logs: Vec::new(),
        }
    }

    fn fault(&mut self, cause: Cause, message: &str) {
        tracing::warn!(cause = cause.token(), message, "capability fault");
        self.faults.push(Fault { cause, message: message.to_string() });
    }

    /// Forward a command to the backend; map its errors onto the WIT error variants.
    fn backend<R: Send + 'static>(
        &mut self,
        f: impl FnOnce(&mut dyn be::Backend) -> Result<R, BackendError> + Send + 'static,
    ) -> Result<R, types::CapabilityError> {
        match self.caps.worker.call(f) {
            Ok(Ok(value)) => Ok(value),
            Ok(Err(BackendError::Refused(why))) => Err(types::CapabilityError::Refused(why)),
            Ok(Err(BackendError::Failed(why))) => {
                self.fault(Cause::Backend, &why);
                self.caps.worker.halt();
                Err(types::CapabilityError::Unavailable(why))
            }
            Err(err @ WorkerError::Timeout(_)) => {
                self.fault(Cause::Timeout, &err.to_string());
                Err(types::CapabilityError::Timeout(err.to_string()))
            }
            Err(err @ WorkerError::Unavailable(_)) => {
                self.fault(Cause::Backend, &err.to_string());
                Err(types::CapabilityError::Unavailable(err.to_string()))
            }
        }
    }

    fn text_too_long(&mut self, what: &str, text: &str) -> Option<types::CapabilityError> {
        (text.len() > MAX_TEXT).then(|| {
            let why = format!("{what} is {} bytes; the limit is {MAX_TEXT}", text.len());
            self.fault(Cause::Denied, &why);
            types::CapabilityError::Denied(why)
        })
    }
}

impl WasiView for HostState {
    fn ctx(&mut self) -> WasiCtxView<'_> {
        WasiCtxView { ctx: &mut self.wasi, table: &mut self.table }
    }
}

fn pose_from(p: types::Pose) -> be::Pose {
    be::Pose { x: p.x, y: p.y, z: p.z, roll: p.roll, pitch: p.pitch, yaw: p.yaw }
}

fn pose_to(p: be::Pose) -> types::Pose {
    types::Pose { x: p.x, y: p.y, z: p.z, roll: p.roll, pitch: p.pitch, yaw: p.yaw }
}

fn gripper_to(g: be::GripperState) -> types::GripperState {
    types::GripperState { closed: g.closed, holding: g.holding }
}

impl types::Host for HostState {}

impl perception::Host for HostState {
    fn detect(&mut self, query: String) -> Result<Vec<types::Detection>, types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "perception.detect").entered();
        if let Some(err) = self.text_too_long("the detection query", &query) {
            return Err(err);
        }
        let found = self.backend(move |b| b.detect(&query))?;
        Ok(found
            .into_iter()
            .map(|d| types::Detection {
                label: d.label,
                score: d.score,
                bbox: types::PixelBox { x0: d.bbox[0], y0: d.bbox[1], x1: d.bbox[2], y1: d.bbox[3] },
            })
            .collect())
    }

    fn pixel_to_point(&mut self, u: f64, v: f64) -> Result<types::Vec3, types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "perception.pixel-to-point").entered();
        if !u.is_finite() || !v.is_finite() {
            let why = format!("pixel ({u}, {v}) is not finite");
            self.fault(Cause::Denied, &why);
            return Err(types::CapabilityError::Denied(why));
        }
        let p = self.backend(move |b| b.pixel_to_point(u, v))?;
        Ok(types::Vec3 { x: p.x, y: p.y, z: p.z })
    }

    fn depth_at(&mut self, u: f64, v: f64) -> Result<f64, types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "perception.depth-at").entered();
        self.backend(move |b| b.depth_at(u, v))
    }

    fn camera(&mut self) -> types::CameraInfo {
        let _span = tracing::debug_span!("host_call", call = "perception.camera").entered();
        let c = self.backend(|b| Ok(b.camera())).unwrap_or(be::CameraInfo {
            width: 640,
            height: 480,
            fx: 615.0,
            fy: 615.0,
            cx: 320.0,
            cy: 240.0,
        });
        types::CameraInfo { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy }
    }
}

impl arm::Host for HostState {
    fn move_linear(&mut self, target: types::Pose, speed: f64) -> Result<(), types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "arm.move-linear").entered();
        let target = pose_from(target);
        if let Err(why) = safety::check_move(&self.caps.envelope, &target, speed) {
            self.fault(Cause::Denied, &why);
            return Err(types::CapabilityError::Denied(why));
        }
        self.arm_touched = true;
        self.backend(move |b| b.move_linear(target, speed))
    }

    fn open_gripper(&mut self) -> Result<types::GripperState, types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "arm.open-gripper").entered();
        self.arm_touched = true;
        self.backend(|b| b.open_gripper()).map(gripper_to)
    }

    fn close_gripper(&mut self) -> Result<types::GripperState, types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "arm.close-gripper").entered();
        self.arm_touched = true;
        self.backend(|b| b.close_gripper()).map(gripper_to)
    }

    fn home(&mut self) -> Result<(), types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "arm.home").entered();
        self.arm_touched = true;
        self.backend(|b| b.home())
    }

    fn current_pose(&mut self) -> Result<types::Pose, types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "arm.current-pose").entered();
        self.backend(|b| b.pose()).map(pose_to)
    }

    fn gripper(&mut self) -> Result<types::GripperState, types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "arm.gripper").entered();
        self.backend(|b| b.gripper()).map(gripper_to)
    }
}

impl evaluator::Host for HostState {
    fn assess(&mut self, context: String) -> Option<types::Verdict> {
        let _span = tracing::debug_span!("host_call", call = "evaluator.assess").entered();
        if self.text_too_long("the evaluator context", &context).is_some() {
            return None;
        }
        let verdict = self.backend(move |b| Ok(b.assess(&context))).ok().flatten()?;
        Some(types::Verdict { success: verdict.success, feedback: verdict.feedback })
    }
}

impl log::Host for HostState {
    fn log(&mut self, level: types::Level, message: String) {
        let mut message = message;
        if message.len() > MAX_TEXT {
            message.truncate(message.floor_char_boundary(MAX_TEXT));
        }
        match level {
            types::Level::Debug => tracing::debug!(target: "skill", "{message}"),
            types::Level::Info => tracing::info!(target: "skill", "{message}"),
            types::Level::Warn => tracing::warn!(target: "skill", "{message}"),
            types::Level::Error => tracing::error!(target: "skill", "{message}"),
        }
        if self.logs.len() < MAX_LOG_LINES {
            self.logs.push(message);
        }
    }
}
