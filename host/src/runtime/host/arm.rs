//! `arm`: linear moves, the gripper, home, the pose. Every motion passes the robot's safety
//! envelope before the backend sees it, and marks the call as one that touched the arm (a
//! fault then halts it).

use super::{HostState, current, v0_1};
use crate::capability::backend as be;
use crate::capability::safety;
use wasmtime::component::{HasSelf, Linker};

/// The host side of `arm`, one body for both WIT versions (`$v`: a version's generated
/// `lightplanner::skill` module; their types have the same shapes).
macro_rules! arm_host {
    ($v:ident) => {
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
    };
}

arm_host!(current);
arm_host!(v0_1);

/// Put `arm` of every served WIT version into `linker` (only when the robot grants it).
pub(super) fn add_to_linker(linker: &mut Linker<HostState>) -> wasmtime::Result<()> {
    current::arm::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)?;
    v0_1::arm::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)
}
