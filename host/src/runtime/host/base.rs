//! `base` (WIT 0.2.0 on): sites, navigation, approaching a point, following a person. Every
//! drive counts as motion, so a fault halts the robot.

use super::{HostState, current};
use wasmtime::component::{HasSelf, Linker};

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

/// Put `base` into `linker` (WIT 0.2 only: 0.1 has no such interface).
pub(super) fn add_to_linker(linker: &mut Linker<HostState>) -> wasmtime::Result<()> {
    current::base::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)
}
