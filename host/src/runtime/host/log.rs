//! `log`: guest diagnostics into the host's tracing, bounded in size and count per call.
use super::{HostState, MAX_LOG_LINES, MAX_TEXT, current, v0_1};
use wasmtime::component::{HasSelf, Linker};

/// The host side of `log`, one body for both WIT versions (`$v`: a version's generated
/// `lightplanner::skill` module; their types have the same shapes).
macro_rules! log_host {
    ($v:ident) => {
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

log_host!(current);
log_host!(v0_1);

/// Put `log` of every served WIT version into `linker` (only when the robot grants it).
pub(super) fn add_to_linker(linker: &mut Linker<HostState>) -> wasmtime::Result<()> {
    current::log::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)?;
    v0_1::log::add_to_linker::<HostState, HasSelf<HostState>>(linker, |s| s)
}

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
