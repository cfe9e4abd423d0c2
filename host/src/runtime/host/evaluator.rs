//! `evaluator`: fine-grained feedback on a step (the paper's VLM or human judge), from the
//! backend; no opinion when it has none or the context is too long.
use super::{HostState, current, v0_1};
use wasmtime::component::{HasSelf, Linker};

/// The host side of `evaluator`, one body for both WIT versions (`$v`: a version's generated
/// `lightplanner::skill` module; their types have the same shapes).
macro_rules! evaluator_host {
    ($v:ident) => {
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
    };
}

evaluator_host!(current);
evaluator_host!(v0_1);

/// Put `evaluator` of every served WIT version into `linker` (only when the robot grants it).
pub(super) fn add_to_linker(linker: &mut Linker<HostState>) -> wasmtime::Result<()> {
    current::evaluator::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)?;
    v0_1::evaluator::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)
}
