//! The local candle models ([`crate::llm`]) behind the [`Model`] trait: a GGUF model alone, or
//! checking a drafter's tokens (speculative decoding: a draft model or prompt lookup). Both decode under the step grammar.

use super::chat::{ChatTemplate, TemplateError};
use super::{Model, ModelError, Reply, Request};
use crate::llm::speculative::Speculative;
use crate::llm::{Completion, LlmError, LocalModel};

/// A decoding error as the planner sees it: the grammar's, which a plainer grammar may avoid,
/// or the model's.
fn model_error(e: LlmError) -> ModelError {
    match e {
        LlmError::Constrain(_) => ModelError::Grammar(e.to_string()),
        other => ModelError::Failed(other.to_string()),
    }
}

/// The chat template a local model's prompts are rendered with: its own (GGUF metadata), else
/// the built-in ChatML.
pub fn template_of(model: &LocalModel) -> Result<ChatTemplate, TemplateError> {
    ChatTemplate::from_gguf(model.chat_template.as_deref())
}

impl From<Completion> for Reply {
    fn from(c: Completion) -> Self {
        Reply {
            text: c.text,
            tokens: Some(c.tokens),
            prefill_ms: c.prefill_ms,
            decode_ms: c.decode_ms,
            constraint: c.constraint,
        }
    }
}

impl Model for LocalModel {
    fn spec(&self) -> String {
        LocalModel::spec(self).to_string()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        self.complete_choosing(request.rendered, request.grammar, request.choices, on_token)
            .map(Reply::from)
            .map_err(model_error)
    }

    fn constrains(&self) -> bool {
        true
    }

    fn reference_dialect(&self) -> bool {
        self.reference_dialect
    }
}

impl Model for Speculative {
    /// The target's: its replies are the target's own, token for token, so a trace names the
    /// model `run --resume` and `replay` open again (the drafter only changes the speed).
    fn spec(&self) -> String {
        self.target.spec().to_string()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        // Choosing a call by likelihood scores whole candidates: the target does it alone.
        let completion = if request.choices.is_some() {
            self.target.complete_choosing(request.rendered, request.grammar, request.choices, on_token)
        } else {
            self.complete(request.rendered, request.grammar, on_token)
        };
        completion.map(Reply::from).map_err(model_error)
    }

    fn constrains(&self) -> bool {
        true
    }

    fn reference_dialect(&self) -> bool {
        self.target.reference_dialect
    }
}
