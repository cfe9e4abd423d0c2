//! Models behind one trait, so the planner does not care where the next reply comes from:
//! `scripted` (the simulator's oracle), `replay:PATH` (a recorded trace's replies, for
//! byte-identical reruns), `openai:URL[#model]` (any OpenAI-compatible chat endpoint), and the
//! local candle models (`gguf:PATH` or a registry name, see [`crate::llm`]).

pub mod openai;
pub mod replay;
pub mod scripted;

use crate::planner::prompt::Message;
use serde_json::Value;

/// What a model is asked at one step.
pub struct Request<'a> {
    /// 1-based step.
    pub step: usize,
    /// The chat so far (system first).
    pub messages: &'a [Message],
    /// The functions, OpenAI tools format.
    pub tools: &'a [Value],
    /// The chat rendered through the chat template (what a local model tokenizes).
    pub rendered: &'a str,
    /// Every step so far, for models that read structure rather than text (`scripted`).
    pub history: &'a [crate::oracle::Turn],
    /// The step grammar (Lark, `planner::grammar`) the reply must follow, for models that
    /// [`Model::constrains`]; `None`: unconstrained.
    pub grammar: Option<&'a str>,
}

/// A model's reply.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reply {
    /// The full text.
    pub text: String,
    /// Tokens generated, when known.
    pub tokens: Option<usize>,
    /// Milliseconds spent on the prompt (local models).
    pub prefill_ms: f64,
    /// Milliseconds spent generating.
    pub decode_ms: f64,
    /// How constrained decoding went (local models given a grammar).
    pub constraint: Option<crate::llm::constrain::ConstraintStats>,
}

/// Why a model gave no reply.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The model has nothing more to say (a replay ran out, the oracle is stuck).
    #[error("the model gave up: {0}")]
    GaveUp(String),
    /// The model could not be reached or answered with an error.
    #[error("{0}")]
    Failed(String),
    /// The model spec is malformed.
    #[error("model spec '{spec}': {reason}")]
    Spec {
        /// The spec.
        spec: String,
        /// What is wrong.
        reason: String,
    },
}

/// A source of replies. `on_token` receives the text as it is generated (streaming).
pub trait Model {
    /// The spec it was made from, for traces.
    fn spec(&self) -> String;
    /// The next reply.
    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError>;
    /// Whether it decodes under [`Request::grammar`] (local models); the planner builds a
    /// grammar only for those.
    fn constrains(&self) -> bool {
        false
    }
    /// Whether it was trained on the reference dialect (`<think>` then `[action]`), so its
    /// grammar follows that instead of our reasoning headers.
    fn reference_dialect(&self) -> bool {
        false
    }
}

/// The parsed form of a `--model` spec.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSpec {
    /// The oracle.
    Scripted,
    /// Replies of a recorded trace.
    Replay(std::path::PathBuf),
    /// A local GGUF file.
    Gguf(std::path::PathBuf),
    /// A model of the registry (`models.toml`), pulled into the cache on first use.
    Registry(String),
    /// An OpenAI-compatible endpoint and an optional model name.
    OpenAi {
        /// Base URL, e.g. `http://127.0.0.1:8080/v1`.
        url: String,
        /// Model name sent in the request.
        model: Option<String>,
    },
}

impl std::str::FromStr for ModelSpec {
    type Err = ModelError;
    fn from_str(spec: &str) -> Result<Self, ModelError> {
        let bad = |reason: &str| ModelError::Spec { spec: spec.to_string(), reason: reason.to_string() };
        if spec == "scripted" {
            return Ok(ModelSpec::Scripted);
        }
        if let Some(path) = spec.strip_prefix("replay:") {
            if path.is_empty() {
                return Err(bad("replay:PATH needs the path of a trace"));
            }
            return Ok(ModelSpec::Replay(path.into()));
        }
        if let Some(path) = spec.strip_prefix("gguf:") {
            if path.is_empty() {
                return Err(bad("gguf:PATH needs the path of a .gguf file"));
            }
            return Ok(ModelSpec::Gguf(path.into()));
        }
        if crate::llm::registry::entries().contains_key(spec) {
            return Ok(ModelSpec::Registry(spec.to_string()));
        }
        if let Some(rest) = spec.strip_prefix("openai:") {
            let (url, model) = match rest.split_once('#') {
                Some((url, model)) => (url, Some(model.to_string()).filter(|m| !m.is_empty())),
                None => (rest, None),
            };
            if !url.starts_with("http://") && !url.starts_with("https://") {
                return Err(bad("openai:URL needs an http:// or https:// URL"));
            }
            return Ok(ModelSpec::OpenAi { url: url.trim_end_matches('/').to_string(), model });
        }
        let names: Vec<String> = crate::llm::registry::entries().into_keys().collect();
        Err(bad(&format!(
            "expected scripted, replay:PATH, gguf:PATH, openai:URL[#model] or a registry name ({})",
            names.join(", ")
        )))
    }
}
