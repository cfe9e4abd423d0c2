//! Speculative decoding: a small draft model (Qwen2.5-Coder-0.5B) proposes a few tokens, the
//! target (the 1.5B) checks them all in one batched forward pass and keeps the longest prefix
//! it agrees with, plus its own next token. Greedy only, so the reply is the target's own
//! greedy reply token for token; under a step grammar every drafted and verified token is
//! masked by it (the draft runs ahead on a copy of the grammar state, thrown away after the
//! round), and positions where the grammar forces tokens are left to the plain forced-token
//! path. With a temperature the
//! target decodes alone.

use super::constrain::StepConstraint;
use super::forward::argmax;
use super::{Completion, Forced, LlmError, LocalModel, ReplyText, masked};
use candle_core::{IndexOp, Tensor};
use serde::Serialize;
use std::time::Instant;

/// How drafting went, over every reply so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct DraftStats {
    /// Verification passes of the target.
    pub rounds: usize,
    /// Tokens the draft proposed.
    pub drafted: usize,
    /// Drafted tokens the target kept.
    pub accepted: usize,
    /// Milliseconds the draft spent proposing (its prompt prefill excluded).
    pub draft_ms: f64,
    /// Milliseconds the target spent verifying.
    pub verify_ms: f64,
}

impl DraftStats {
    /// Share of drafted tokens kept.
    pub fn acceptance(&self) -> f64 {
        self.accepted as f64 / self.drafted.max(1) as f64
    }
}

/// A target model decoding with a draft model's proposals.
pub struct Speculative {
    /// The model whose replies these are.
    pub target: LocalModel,
    /// The model that proposes (same tokenizer).
    pub draft: LocalModel,
    /// Tokens drafted per round.
    pub lookahead: usize,
    /// Drafting so far.
    pub stats: DraftStats,
}

/// The target's token for `logits` under `constraint` (masked), not yet consumed.
fn choose(constraint: Option<&mut StepConstraint>, logits: &Tensor) -> Result<u32, LlmError> {
    match constraint {
        None => Ok(argmax(logits)?),
        Some(c) => Ok(argmax(&masked(c, logits)?)?),
    }
}

impl Speculative {
    /// Pair `target` with `draft`; their vocabularies must be the same.
    pub fn new(target: LocalModel, draft: LocalModel, lookahead: usize) -> Result<Self, LlmError> {
        let (t, d) = (target.tokenizer.vocab_size(), draft.tokenizer.vocab_size());
        if t != d || target.transformer.vocab() != draft.transformer.vocab() {
            return Err(LlmError::File {
                path: draft.path().display().to_string(),
                reason: format!("the draft's vocabulary ({d} tokens) is not the target's ({t})"),
            });
        }
        Ok(Self { target, draft, lookahead: lookahead.max(1), stats: DraftStats::default() })
    }

    /// The target's greedy reply to `text` (under `grammar`), computed with the draft's help.
    pub fn complete(
        &mut self,
        text: &str,
        grammar: Option<&str>,
        on_token: &mut dyn FnMut(&str),
    ) -> Result<Completion, LlmError> {
        if self.target.options.temperature > 0.0 {
            return self.target.complete(text, grammar, on_token);
        }
        let started = Instant::now();
        let target = &mut self.target;
        let prompt = target.tokenizer.encode(text).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let mut constraint = grammar.map(|g| target.constraint(g)).transpose()?;
        let (mut logits, prefilled) = target.prefill(&prompt)?;
        // The draft reads the prompt too (its own prefix cache makes later steps cheap).
        self.draft.prefill(&prompt)?;
        let prefill_ms = started.elapsed().as_secs_f64() * 1e3;
        let decode_start = Instant::now();
        let (max, stop, ends) = (target.options.max_tokens, target.options.stop.clone(), target.end_ids());
        let mut reply = ReplyText::default();
        // What the target's cache holds: the prompt and every kept token.
        let mut sequence = prompt;
        'reply: while reply.ids.len() < max {
            if let Some(c) = constraint.as_mut() {
                match target.take_forced(c, &mut reply, on_token)? {
                    Forced::Nothing => {}
                    Forced::Fed(next, tokens) => {
                        logits = next;
                        sequence.extend_from_slice(&tokens);
                        continue;
                    }
                    Forced::Finished => break,
                }
            }
            // The target's next token, then the draft's guesses after it.
            let next = choose(constraint.as_mut(), &logits)?;
            if ends.contains(&next) {
                break;
            }
            if let Some(c) = constraint.as_mut() {
                c.consume(next)?;
            }
            reply.extend(&[next], &target.tokenizer, on_token)?;
            if constraint.as_ref().is_some_and(StepConstraint::finished)
                || reply.stopped(&stop)
                || reply.ids.len() >= max
            {
                break;
            }
            let drafting = Instant::now();
            let room = (max - reply.ids.len()).min(self.lookahead);
            let mut proposal = sequence.clone();
            proposal.push(next);
            let (mut draft_logits, _) = self.draft.prefill(&proposal)?;
            let mut drafted = Vec::new();
            // The draft runs ahead on its own copy of the grammar state.
            let mut ahead = constraint.as_ref().map(StepConstraint::fork);
            while drafted.len() < room {
                if ahead.as_mut().is_some_and(|c| c.forced_ahead()) {
                    break;
                }
                let guess = choose(ahead.as_mut(), &draft_logits)?;
                if ends.contains(&guess) {
                    break;
                }
                if let Some(c) = ahead.as_mut() {
                    c.consume(guess)?;
                }
                drafted.push(guess);
                if ahead.as_ref().is_some_and(StepConstraint::finished) || drafted.len() == room {
                    break;
                }
                draft_logits = self.draft.step(guess)?;
            }
            if let (Some(c), Some(fork)) = (constraint.as_mut(), ahead) {
                c.absorb(fork);
            }
            self.stats.draft_ms += drafting.elapsed().as_secs_f64() * 1e3;
            let verifying = Instant::now();
            // One pass of the target over its token and the guesses: row i predicts guess i.
            let mut fed = vec![next];
            fed.extend_from_slice(&drafted);
            let rows = target.extend_all(&fed)?;
            sequence.push(next);
            self.stats.rounds += 1;
            self.stats.drafted += drafted.len();
            let mut kept = 0;
            for (i, &guess) in drafted.iter().enumerate() {
                let row = rows.i(i)?;
                if constraint.as_mut().is_some_and(|c| c.forced_ahead()) {
                    break;
                }
                if choose(constraint.as_mut(), &row)? != guess {
                    break;
                }
                if let Some(c) = constraint.as_mut() {
                    c.consume(guess)?;
                }
                kept += 1;
                sequence.push(guess);
                reply.extend(&[guess], &target.tokenizer, on_token)?;
                if constraint.as_ref().is_some_and(StepConstraint::finished)
                    || reply.stopped(&stop)
                    || reply.ids.len() >= max
                {
                    self.stats.accepted += kept;
                    break 'reply;
                }
            }
            self.stats.accepted += kept;
            self.stats.verify_ms += verifying.elapsed().as_secs_f64() * 1e3;
            target.truncate_cache(sequence.len());
            logits = rows.i(kept)?;
        }
        Ok(super::Completion { prefilled, ..reply.finish(prefill_ms, decode_start, constraint) })
    }
}
