//! The `skill` export of a component, whichever WIT version it was built against: the host
//! calls `list-skills` and `invoke` the same way on a 0.1.0 and a 0.2.0 pack.

use super::host::HostState;
use super::{SkillPackPre, v0_1};
use wasmtime::Store;
use wasmtime::component::InstancePre;

/// A skill as `list-skills` returns it.
pub struct RawSkillInfo {
    /// Name.
    pub name: String,
    /// Description.
    pub description: String,
    /// Parameters schema, JSON text.
    pub parameters: String,
}

/// What `invoke` returned, before the host's verdict.
pub struct RawOutcome {
    /// Whether the skill reported success.
    pub success: bool,
    /// Result document, JSON text.
    pub result: Option<String>,
    /// Feedback text.
    pub feedback: Option<String>,
}

/// A skill's `status`, in whichever version's generated enum it came.
trait Succeeded {
    fn succeeded(&self) -> bool;
}

impl Succeeded for super::lightplanner::skill::types::Status {
    fn succeeded(&self) -> bool {
        matches!(self, Self::Success)
    }
}

impl Succeeded for super::v0_1::lightplanner::skill::types::Status {
    fn succeeded(&self) -> bool {
        matches!(self, Self::Success)
    }
}

/// The same code over either version's generated types (they differ only in their paths).
macro_rules! each_version {
    ($pre:expr, $p:ident => $body:expr) => {
        match $pre {
            AnySkillPre::Current($p) => $body,
            AnySkillPre::V0_1($p) => $body,
        }
    };
}

/// A pre-instantiated pack of either WIT version.
pub enum AnySkillPre {
    /// Built against the current WIT (0.2.x).
    Current(SkillPackPre<HostState>),
    /// Built against WIT 0.1.x.
    V0_1(v0_1::SkillPackPre<HostState>),
}

impl AnySkillPre {
    /// Find the `skill` export of either version; the error is the current version's.
    pub fn new(pre: InstancePre<HostState>) -> wasmtime::Result<Self> {
        match SkillPackPre::new(pre.clone()) {
            Ok(current) => Ok(Self::Current(current)),
            Err(err) => v0_1::SkillPackPre::new(pre).map(Self::V0_1).map_err(|_| err),
        }
    }

    /// The WIT version the component speaks (`0.1` or `0.2`), for traces and messages.
    pub fn wit_version(&self) -> &'static str {
        match self {
            Self::Current(_) => "0.2",
            Self::V0_1(_) => "0.1",
        }
    }

    /// `list-skills` in a fresh instance.
    pub fn list_skills(&self, store: &mut Store<HostState>) -> wasmtime::Result<Vec<RawSkillInfo>> {
        Ok(each_version!(self, pre => pre
            .instantiate(&mut *store)?
            .lightplanner_skill_skill()
            .call_list_skills(store)?
            .into_iter()
            .map(|i| RawSkillInfo { name: i.name, description: i.description, parameters: i.parameters })
            .collect()))
    }

    /// `invoke(name, args)` in a fresh instance.
    pub fn invoke(&self, store: &mut Store<HostState>, name: &str, args: &str) -> wasmtime::Result<RawOutcome> {
        Ok(each_version!(self, pre => {
            let o = pre.instantiate(&mut *store)?.lightplanner_skill_skill().call_invoke(store, name, args)?;
            RawOutcome { success: o.status.succeeded(), result: o.result, feedback: o.feedback }
        }))
    }
}
