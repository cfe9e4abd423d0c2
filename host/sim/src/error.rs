//! The one error type of the simulated world.

/// Why the simulated world refused a request.
///
/// Every variant carries a full sentence naming the reason, because the message is shown to the
/// planner (an LLM) and to people reading a trace; it must say what was wrong, not just that
/// something was.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimError {
    /// The target lies outside the arm's workspace (horizontal reach, 3-D reach or ceiling).
    #[error("{0}")]
    Unreachable(String),
    /// The target puts the tool tip below the table plane (z < 0).
    #[error("{0}")]
    BelowTable(String),
    /// The requested speed exceeds the arm's TCP speed limit.
    #[error("{0}")]
    TooFast(String),
    /// A move ran into an obstacle sideways; the arm stopped at the contact point.
    #[error("{0}")]
    Collision(String),
    /// The scene file or value is malformed or physically inconsistent.
    #[error("{0}")]
    InvalidScene(String),
    /// A pixel coordinate lies outside the 640x480 image.
    #[error("{0}")]
    OutOfImage(String),
    /// A number handed to the world is NaN or infinite.
    #[error("{0}")]
    NotFinite(String),
    /// An argument is finite but meaningless (for example a zero or negative speed).
    #[error("{0}")]
    InvalidArgument(String),
}
