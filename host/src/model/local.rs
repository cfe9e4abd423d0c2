//! The local candle models ([`crate::llm`]) behind the [`Model`] trait: a GGUF model alone, or
//! checking a draft model's tokens (speculative decoding). Both decode under the step grammar.

use super::chat::{ChatTemplate, TemplateError};
use super::{Model, ModelError, Reply, Request};
use crate::llm::speculative::Speculative;
use crate::llm::{Completion, LocalModel};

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
            .map_err(|e| ModelError::Failed(e.to_string()))
    }

    fn constrains(&self) -> bool {
        true
    }

    fn reference_dialect(&self) -> bool {
        self.reference_dialect
    }
}

impl Model for Speculative {
    fn spec(&self) -> String {
        format!("{}+draft:{}", self.target.spec(), self.draft.spec())
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        self.complete(request.rendered, request.grammar, on_token)
            .map(Reply::from)
            .map_err(|e| ModelError::Failed(e.to_string()))
    }

    fn constrains(&self) -> bool {
        true
    }

    fn reference_dialect(&self) -> bool {
        self.target.reference_dialect
    }
}
