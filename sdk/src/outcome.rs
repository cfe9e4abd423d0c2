//! The paper's outcome envelope, as a skill author builds it.

use crate::bindings::lightplanner::skill::types as wit;
use serde::Serialize;

/// What a skill returns: success or failure, an optional JSON result (e.g. a box list) and
/// optional feedback text the planner reads at the execution-feedback level.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Whether the skill achieved what it was asked.
    pub success: bool,
    /// Machine-readable result, serialized to JSON when it crosses to the host.
    pub result: Option<serde_json::Value>,
    /// Text for the planner.
    pub feedback: Option<String>,
}

impl Outcome {
    /// Success with no result and no feedback.
    pub fn success() -> Self {
        Self { success: true, result: None, feedback: None }
    }

    /// Success carrying a result (anything serializable).
    pub fn success_with(result: impl Serialize) -> Self {
        match serde_json::to_value(result) {
            Ok(value) => Self { success: true, result: Some(value), feedback: None },
            Err(err) => Self::failed(format!("the skill's result could not be serialized: {err}")),
        }
    }

    /// Failure with feedback the planner can act on.
    pub fn failed(feedback: impl Into<String>) -> Self {
        Self { success: false, result: None, feedback: Some(feedback.into()) }
    }

    /// Attach (or replace) feedback text.
    pub fn with_feedback(mut self, feedback: impl Into<String>) -> Self {
        self.feedback = Some(feedback.into());
        self
    }

    /// Test hook: a result that is not JSON, to prove the host rejects malformed output.
    #[doc(hidden)]
    pub fn with_raw_result(self, raw: &str) -> RawOutcome {
        RawOutcome { outcome: self, raw: raw.to_string() }
    }

    #[doc(hidden)]
    pub fn into_wit(self) -> wit::Outcome {
        wit::Outcome {
            status: if self.success { wit::Status::Success } else { wit::Status::Failed },
            result: self.result.map(|value| match value.get(RAW_MARKER).and_then(|v| v.as_str()) {
                Some(raw) => raw.to_string(),
                None => value.to_string(),
            }),
            feedback: self.feedback,
        }
    }
}

/// An outcome whose result text bypasses serialization (test packs only).
#[doc(hidden)]
pub struct RawOutcome {
    outcome: Outcome,
    raw: String,
}

impl From<RawOutcome> for Outcome {
    fn from(raw: RawOutcome) -> Self {
        // Smuggle the raw text through a JSON string marker the SDK unwraps in `into_wit`.
        let mut outcome = raw.outcome;
        outcome.result = Some(serde_json::json!({ RAW_MARKER: raw.raw }));
        outcome
    }
}

const RAW_MARKER: &str = "__lightplanner_raw_result";
