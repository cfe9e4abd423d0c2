//! What one skill call returns to the planner: the paper's envelope (status, result,
//! feedback) plus, when the host stepped in, a stable token saying why.

use serde::{Deserialize, Serialize};

/// Success or failure, as the paper's skills report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// The skill did what it was asked.
    Success,
    /// It did not; `feedback` says why.
    Failed,
}

/// Why the host turned a call into a failure. The tokens are stable: tests, traces and users'
/// CI match on them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cause {
    /// The arguments violate the skill's schema; nothing was executed.
    InvalidArgs,
    /// The skill trapped (a bug or a misbehaving guest); its instance was dropped.
    Trap,
    /// The call spent its fuel budget (deterministic: the same call stops at the same point).
    Fuel,
    /// The call or a backend command exceeded its wall-clock deadline; the arm was halted.
    Timeout,
    /// The call hit its memory cap.
    Oom,
    /// The host refused a capability command (safety envelope, ungranted interface).
    Denied,
    /// The skill returned something malformed or too large; it was not passed on.
    InvalidOutput,
    /// The backend failed or is unavailable; the arm was halted.
    Backend,
    /// The call is valid but cannot run now: a precondition of its skill does not hold (a
    /// `pick` while holding) or its box is of an object the skill does not act on (a `pick` of
    /// a button). Refused before anything moved; the feedback says what is feasible.
    Infeasible,
    /// The call was cut off while it ran: an emergency stop, or the host died during it (a
    /// resumed journal's action without an outcome). The arm holds where it stopped; what it
    /// did is known only from fresh perception.
    Interrupted,
}

impl Cause {
    /// The stable token, e.g. `fuel`.
    pub fn token(self) -> &'static str {
        match self {
            Cause::InvalidArgs => "invalid-args",
            Cause::Trap => "trap",
            Cause::Fuel => "fuel",
            Cause::Timeout => "timeout",
            Cause::Oom => "oom",
            Cause::Denied => "denied",
            Cause::InvalidOutput => "invalid-output",
            Cause::Backend => "backend",
            Cause::Infeasible => "infeasible",
            Cause::Interrupted => "interrupted",
        }
    }

    /// Whether the arm must be stopped after this fault.
    pub fn halts_arm(self) -> bool {
        !matches!(self, Cause::InvalidArgs | Cause::Denied | Cause::InvalidOutput | Cause::Infeasible)
    }
}

impl std::fmt::Display for Cause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.token())
    }
}

/// One schema violation: where in the arguments, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Violation {
    /// JSON pointer into the arguments (`/box`), empty for the whole object.
    pub pointer: String,
    /// What is wrong there.
    pub reason: String,
}

/// The outcome of one skill call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// The skill that was called.
    pub skill: String,
    /// Success or failure.
    pub status: Status,
    /// The skill's JSON result (a detection's box list), if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub result: Option<serde_json::Value>,
    /// Text for the planner's execution-feedback level.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedback: Option<String>,
    /// Set when the host, not the skill, decided the failure.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cause: Option<Cause>,
    /// Schema violations, for `invalid-args`.
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub violations: Vec<Violation>,
}

impl Outcome {
    /// A failure the host decided, with its cause and feedback.
    pub fn host_failure(skill: &str, cause: Cause, feedback: impl Into<String>) -> Self {
        Self {
            skill: skill.to_string(),
            status: Status::Failed,
            result: None,
            feedback: Some(feedback.into()),
            cause: Some(cause),
            violations: Vec::new(),
        }
    }

    /// A call refused for its arguments before anything ran, worded the same wherever the
    /// refusal comes from (the schema in `Robot::call`, the planner's box check).
    pub fn invalid_args(skill: &str, violations: Vec<Violation>) -> Self {
        let listed: Vec<String> = violations
            .iter()
            .map(|v| format!("{}: {}", if v.pointer.is_empty() { "(arguments)" } else { &v.pointer }, v.reason))
            .collect();
        let why = format!("Invalid arguments for {skill}: {}. Nothing was executed.", listed.join("; "));
        let mut outcome = Self::host_failure(skill, Cause::InvalidArgs, why);
        outcome.violations = violations;
        outcome
    }

    /// Whether nothing ran because the host refused the call before dispatch (invalid
    /// arguments, infeasible now).
    pub fn refused_before_dispatch(&self) -> bool {
        matches!(self.cause, Some(Cause::InvalidArgs | Cause::Infeasible))
    }

    /// Whether the call succeeded.
    pub fn is_success(&self) -> bool {
        self.status == Status::Success
    }
}
