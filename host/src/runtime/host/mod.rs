//! Per-call host state and the host side of the WIT interfaces, one file per interface
//! (`perception`, `arm`, `evaluator`, `log`, `base`, `faces`), each implementing it once for
//! every WIT version that has it and registering it in a linker. Every capability call is
//! traced, checked (safety envelope) and forwarded to the backend worker with a timeout.
//! Faults the skill might swallow (a denial, a hung backend) are recorded here so the host
//! decides the outcome, not the guest.

mod arm;
mod base;
mod evaluator;
mod faces;
mod log;
mod perception;

use crate::capability::Capability;
use crate::capability::backend::{self as be, BackendError, BackendWorker, WorkerError};
use crate::capability::mock::MockBackend;
use crate::capability::safety::SafetyEnvelope;
use crate::outcome::Cause;
use std::collections::BTreeSet;
use std::sync::{Arc, OnceLock};
use std::time::Duration;
use wasmtime::ResourceLimiter;
use wasmtime::component::{HasSelf, Linker};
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
    /// The emergency stop: while pressed, every capability call is refused.
    pub estop: crate::capability::estop::EStop,
}

impl Capabilities {
    /// Capabilities over a backend that refuses every command, with an empty envelope: for
    /// listing a component's skills without letting it touch anything.
    pub fn inert() -> Arc<Capabilities> {
        static INERT: OnceLock<Arc<Capabilities>> = OnceLock::new();
        INERT
            .get_or_init(|| {
                let envelope =
                    SafetyEnvelope { reach: 0.0, x: [0.0, 0.0], y: [0.0, 0.0], z: [0.0, 0.0], max_speed: 0.0 };
                let worker = BackendWorker::spawn(Box::new(MockBackend::new()), Duration::from_millis(100));
                let estop = crate::capability::estop::EStop::new(Arc::new(|| {}));
                Arc::new(Capabilities { worker, envelope, estop })
            })
            .clone()
    }
}

/// A linker offering WASI (with an empty sandbox: no files, network or environment) and the
/// granted host interfaces only, each in every WIT version that has it.
pub fn linker(granted: &BTreeSet<Capability>) -> wasmtime::Result<Linker<HostState>> {
    let mut linker = Linker::new(super::engine());
    wasmtime_wasi::p2::add_to_linker_sync(&mut linker)?;
    current::types::add_to_linker::<HostState, HasSelf<HostState>>(&mut linker, |s| s)?;
    v0_1::types::add_to_linker::<HostState, HasSelf<HostState>>(&mut linker, |s| s)?;
    for &capability in granted {
        let add_to_linker = match capability {
            Capability::Perception => perception::add_to_linker,
            Capability::Arm => arm::add_to_linker,
            Capability::Evaluator => evaluator::add_to_linker,
            Capability::Log => log::add_to_linker,
            Capability::Base => base::add_to_linker,
            Capability::Faces => faces::add_to_linker,
        };
        add_to_linker(&mut linker)?;
    }
    Ok(linker)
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

    /// Whether the emergency stop was pressed (a call cut off by it is `interrupted`).
    pub fn estopped(&self) -> bool {
        self.caps.estop.is_pressed()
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
        if self.caps.estop.is_pressed() {
            let why = "the emergency stop is pressed: nothing moves until it is released";
            self.fault(Cause::Interrupted, why);
            return Err(CapError::Denied(why.into()));
        }
        let answer = self.caps.worker.call(f);
        if self.caps.estop.is_pressed() {
            // Pressed while the command ran: the backend halted it partway.
            self.fault(Cause::Interrupted, "the emergency stop halted the arm partway");
        }
        match answer {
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

/// What both WIT versions share beyond the interfaces: the error variant and `types`.
macro_rules! shared_types {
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

shared_types!(current);
shared_types!(v0_1);
