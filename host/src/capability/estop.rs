//! The emergency stop: pressed from any thread (`serve`'s stop and estop requests, a second
//! Ctrl-C), it acts on the call that is running now rather than after the step. The backend's
//! out-of-band stop halts the arm's motion at once; the guest is cut off at its next epoch tick
//! (within 5 ms: `runtime::EPOCH_TICK`); every capability call made after the press is refused.
//! The arm holds where it stopped: an e-stop sends no homing motion. It stays pressed until
//! released, so nothing moves again until someone decides it may.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// One robot's emergency stop: cheap to clone, shared with whoever may press it.
#[derive(Clone)]
pub struct EStop {
    pressed: Arc<AtomicBool>,
    halt: Arc<dyn Fn() + Send + Sync>,
}

impl std::fmt::Debug for EStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EStop").field("pressed", &self.is_pressed()).finish()
    }
}

impl EStop {
    /// A stop that calls `halt` (the backend's protective stop) when pressed.
    pub fn new(halt: Arc<dyn Fn() + Send + Sync>) -> Self {
        Self { pressed: Arc::default(), halt }
    }

    /// Press it: the backend halts now, the running skill is cut off, nothing moves after.
    pub fn press(&self) {
        self.pressed.store(true, Ordering::SeqCst);
        (self.halt)();
    }

    /// Whether it is pressed.
    pub fn is_pressed(&self) -> bool {
        self.pressed.load(Ordering::SeqCst)
    }

    /// Release it: the robot may move again (the next run, or a resumed one).
    pub fn release(&self) {
        self.pressed.store(false, Ordering::SeqCst);
    }
}
