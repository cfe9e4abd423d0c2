//! Per-call host state and the host side of the WIT interfaces: every capability call is
//! traced, checked (safety envelope) and forwarded to the backend worker with a timeout.
//! Faults the skill might swallow (a denial, a hung backend) are recorded here so the host
//! decides the outcome, not the guest.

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

/// A capability error before it is put in the WIT version the calling component speaks.
#[derive(Debug, Clone, PartialEq)]
pub enum CapError {
    /// Refused by the host.
    Denied(String),
    /// Refused by the world.
    Refused(String),
    /// The backend did not answer in time.
    Timeout(String),
    /// The backend failed.
    Unavailable(String),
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
    ) -> Result<R, CapError> {
        match self.caps.worker.call(f) {
            Ok(Ok(value)) => Ok(value),
            Ok(Err(BackendError::Refused(why))) => Err(CapError::Refused(why)),
            Ok(Err(BackendError::Failed(why))) => {
                self.fault(Cause::Backend, &why);
                self.caps.worker.halt();
                Err(CapError::Unavailable(why))
            }
            Err(err @ WorkerError::Timeout(_)) => {
                self.fault(Cause::Timeout, &err.to_string());
                Err(CapError::Timeout(err.to_string()))
            }
            Err(err @ WorkerError::Unavailable(_)) => {
                self.fault(Cause::Backend, &err.to_string());
                Err(CapError::Unavailable(err.to_string()))
            }
        }
    }

    /// A denial the host decided on (a bad argument, a text past the limit), recorded.
    fn deny(&mut self, why: String) -> CapError {
        self.fault(Cause::Denied, &why);
        CapError::Denied(why)
    }

    fn text_too_long(&mut self, what: &str, text: &str) -> Option<CapError> {
        (text.len() > MAX_TEXT).then(|| self.deny(format!("{what} is {} bytes; the limit is {MAX_TEXT}", text.len())))
    }

    fn point_from(&mut self, what: &str, [x, y, z]: [f64; 3]) -> Result<be::Vec3, CapError> {
        if [x, y, z].iter().all(|v| v.is_finite()) {
            Ok(be::Vec3 { x, y, z })
        } else {
            Err(self.deny(format!("{what} ({x}, {y}, {z}) is not finite")))
        }
    }
}

impl WasiView for HostState {
    fn ctx(&mut self) -> WasiCtxView<'_> {
        WasiCtxView { ctx: &mut self.wasi, table: &mut self.table }
    }
}

/// The host side of every interface both WIT versions share, written once: `$v` is a module
/// re-exporting one version's generated `lightplanner::skill` (their types have the same
/// shapes, so the same code builds either version's values).
macro_rules! shared_interfaces {
    ($v:ident) => {
        impl From<CapError> for $v::types::CapabilityError {
            fn from(err: CapError) -> Self {
                match err {
                    CapError::Denied(why) => Self::Denied(why),
                    CapError::Refused(why) => Self::Refused(why),
                    CapError::Timeout(why) => Self::Timeout(why),
                    CapError::Unavailable(why) => Self::Unavailable(why),
                }
            }
        }

        impl $v::types::Host for HostState {}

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

        impl $v::arm::Host for HostState {
            fn move_linear(&mut self, target: $v::types::Pose, speed: f64) -> Result<(), $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "arm.move-linear").entered();
                let p = target;
                let target = be::Pose { x: p.x, y: p.y, z: p.z, roll: p.roll, pitch: p.pitch, yaw: p.yaw };
                if let Err(why) = safety::check_move(&self.caps.envelope, &target, speed) {
                    return Err(self.deny(why).into());
                }
                self.arm_touched = true;
                Ok(self.backend(move |b| b.move_linear(target, speed))?)
            }

            fn open_gripper(&mut self) -> Result<$v::types::GripperState, $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "arm.open-gripper").entered();
                self.arm_touched = true;
                let g = self.backend(|b| b.open_gripper())?;
                Ok($v::types::GripperState { closed: g.closed, holding: g.holding })
            }

            fn close_gripper(&mut self) -> Result<$v::types::GripperState, $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "arm.close-gripper").entered();
                self.arm_touched = true;
                let g = self.backend(|b| b.close_gripper())?;
                Ok($v::types::GripperState { closed: g.closed, holding: g.holding })
            }

            fn home(&mut self) -> Result<(), $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "arm.home").entered();
                self.arm_touched = true;
                Ok(self.backend(|b| b.home())?)
            }

            fn current_pose(&mut self) -> Result<$v::types::Pose, $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "arm.current-pose").entered();
                let p = self.backend(|b| b.pose())?;
                Ok($v::types::Pose { x: p.x, y: p.y, z: p.z, roll: p.roll, pitch: p.pitch, yaw: p.yaw })
            }

            fn gripper(&mut self) -> Result<$v::types::GripperState, $v::types::CapabilityError> {
                let _span = tracing::debug_span!("host_call", call = "arm.gripper").entered();
                let g = self.backend(|b| b.gripper())?;
                Ok($v::types::GripperState { closed: g.closed, holding: g.holding })
            }
        }

        impl $v::evaluator::Host for HostState {
            fn assess(&mut self, context: String) -> Option<$v::types::Verdict> {
                let _span = tracing::debug_span!("host_call", call = "evaluator.assess").entered();
                if self.text_too_long("the evaluator context", &context).is_some() {
                    return None;
                }
                let verdict = self.backend(move |b| Ok(b.assess(&context))).ok().flatten()?;
                Some($v::types::Verdict { success: verdict.success, feedback: verdict.feedback })
            }
        }

        impl $v::log::Host for HostState {
            fn log(&mut self, level: $v::types::Level, message: String) {
                let level = match level {
                    $v::types::Level::Debug => tracing::Level::DEBUG,
                    $v::types::Level::Info => tracing::Level::INFO,
                    $v::types::Level::Warn => tracing::Level::WARN,
                    $v::types::Level::Error => tracing::Level::ERROR,
                };
                self.guest_log(level, message);
            }
        }
    };
}

/// The current WIT version's interfaces.
mod current {
    pub use crate::runtime::lightplanner::skill::*;
}

/// WIT 0.1.0's interfaces.
mod v0_1 {
    pub use crate::runtime::v0_1::lightplanner::skill::*;
}

shared_interfaces!(current);
shared_interfaces!(v0_1);

impl HostState {
    fn guest_log(&mut self, level: tracing::Level, mut message: String) {
        if message.len() > MAX_TEXT {
            message.truncate(message.floor_char_boundary(MAX_TEXT));
        }
        match level {
            tracing::Level::DEBUG | tracing::Level::TRACE => tracing::debug!(target: "skill", "{message}"),
            tracing::Level::INFO => tracing::info!(target: "skill", "{message}"),
            tracing::Level::WARN => tracing::warn!(target: "skill", "{message}"),
            tracing::Level::ERROR => tracing::error!(target: "skill", "{message}"),
        }
        if self.logs.len() < MAX_LOG_LINES {
            self.logs.push(message);
        }
    }
}

/// The mobile base (WIT 0.2.0 on): every drive counts as motion, so a fault halts the robot.
impl current::base::Host for HostState {
    fn sites(&mut self) -> Vec<current::types::Site> {
        let _span = tracing::debug_span!("host_call", call = "base.sites").entered();
        let sites = self.backend(|b| b.sites()).unwrap_or_default();
        sites
            .into_iter()
            .map(|s| current::types::Site { name: s.name, room: s.room, description: s.description })
            .collect()
    }

    fn current_site(&mut self) -> Option<String> {
        let _span = tracing::debug_span!("host_call", call = "base.current-site").entered();
        self.backend(|b| b.current_site()).ok().flatten()
    }

    fn navigate(&mut self, site: String) -> Result<(), current::types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "base.navigate").entered();
        if let Some(err) = self.text_too_long("the site name", &site) {
            return Err(err.into());
        }
        self.arm_touched = true;
        Ok(self.backend(move |b| b.navigate(&site))?)
    }

    fn approach(&mut self, target: current::types::Vec3) -> Result<(), current::types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "base.approach").entered();
        let target = self.point_from("the approach target", [target.x, target.y, target.z])?;
        self.arm_touched = true;
        Ok(self.backend(move |b| b.approach(target))?)
    }

    fn follow(&mut self, target: current::types::Vec3) -> Result<String, current::types::CapabilityError> {
        let _span = tracing::debug_span!("host_call", call = "base.follow").entered();
        let target = self.point_from("the person's position", [target.x, target.y, target.z])?;
        self.arm_touched = true;
        Ok(self.backend(move |b| b.follow(target))?)
    }
}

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
