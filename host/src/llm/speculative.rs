//! Speculative decoding: something cheap proposes a few tokens, the target checks them all in
//! one batched forward pass and keeps the longest prefix it agrees with, plus its own next
//! token. The proposals come from a small draft model (Qwen2.5-Coder-0.5B for the 1.5B) or
//! from the prompt itself ([`Drafter::Lookup`]: the last few tokens are looked up in the
//! prompt and what followed them there is proposed, since a planner's reply copies boxes,
//! labels and phrases from its memory and the instruction). Greedy only, so the reply is the
//! target's own greedy reply token for token; under a step grammar every drafted and verified
//! token is masked by it (the drafter runs ahead on a copy of the grammar state, thrown away
//! after the round), and positions where the grammar forces tokens are left to the plain
//! forced-token path. With a temperature the target decodes alone.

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

/// Where proposals come from.
pub enum Drafter {
    /// A smaller model with the target's tokenizer, decoding greedily ahead.
    Model(Box<LocalModel>),
    /// The prompt and the reply so far: the longest of their last [`LOOKUP_NGRAM`] tokens
    /// (down to [`LOOKUP_MIN`]) that occurred before, and the tokens that followed it there.
    /// Costs nothing to draft; a round is tried only when something matches.
    Lookup,
}

/// The `--draft` value that drafts from the prompt instead of a model.
pub const LOOKUP_SPEC: &str = "lookup";

/// Tokens drafted per round from the prompt (`--draft lookup`): on the 1.5B's planning steps
/// one drafted token is kept 81% of the time and costs half a decode step to check; longer
/// drafts were slower (docs/kernels.md).
pub const LOOKUP_LOOKAHEAD: usize = 1;

/// Tokens a draft model proposes per round.
pub const DRAFT_LOOKAHEAD: usize = 4;

/// The measured best lookahead for the drafter `draft` names (`lookup` or a model).
pub fn default_lookahead(draft: &str) -> usize {
    if draft == LOOKUP_SPEC { LOOKUP_LOOKAHEAD } else { DRAFT_LOOKAHEAD }
}

/// The longest token n-gram prompt lookup matches.
pub const LOOKUP_NGRAM: usize = 4;

/// The shortest n-gram prompt lookup trusts (a single token matches almost anywhere).
pub const LOOKUP_MIN: usize = 2;

/// A target model decoding with a drafter's proposals.
pub struct Speculative {
    /// The model whose replies these are.
    pub target: LocalModel,
    /// What proposes.
    pub drafter: Drafter,
    /// Tokens drafted per round.
    pub lookahead: usize,
    /// Drafting so far.
    pub stats: DraftStats,
}

/// The tokens that followed the most recent earlier occurrence of the end of `sequence` (its
/// last `LOOKUP_NGRAM` tokens, else fewer down to `LOOKUP_MIN`), at most `room` of them.
pub fn lookup_draft(sequence: &[u32], room: usize) -> &[u32] {
    for n in (LOOKUP_MIN..=LOOKUP_NGRAM).rev() {
        if sequence.len() <= n {
            continue;
        }
        let tail = &sequence[sequence.len() - n..];
        // Most recent first: the reply's own recent text is the likeliest to repeat.
        if let Some(at) = (0..sequence.len() - n).rev().find(|&i| &sequence[i..i + n] == tail) {
            let from = at + n;
            return &sequence[from..(from + room).min(sequence.len())];
        }
    }
    &[]
}

/// The target's token for `logits` under `constraint` (masked), not yet consumed.
fn choose(constraint: Option<&mut StepConstraint>, logits: &Tensor) -> Result<u32, LlmError> {
    match constraint {
        None => Ok(argmax(logits)?),
        Some(c) => Ok(argmax(&masked(c, logits)?)?),
    }
}

impl Speculative {
    /// `target` drafting from its own prompt ([`Drafter::Lookup`]).
    pub fn lookup(target: LocalModel, lookahead: usize) -> Self {
        Self { target, drafter: Drafter::Lookup, lookahead: lookahead.max(1), stats: DraftStats::default() }
    }

    /// Pair `target` with `draft`; their vocabularies must be the same.
    pub fn new(target: LocalModel, draft: LocalModel, lookahead: usize) -> Result<Self, LlmError> {
        let (t, d) = (target.tokenizer.vocab_size(), draft.tokenizer.vocab_size());
        if t != d || target.transformer.vocab() != draft.transformer.vocab() {
            return Err(LlmError::File {
                path: draft.path().display().to_string(),
                reason: format!("the draft's vocabulary ({d} tokens) is not the target's ({t})"),
            });
        }
        let drafter = Drafter::Model(Box::new(draft));
        Ok(Self { target, drafter, lookahead: lookahead.max(1), stats: DraftStats::default() })
    }

    /// The target's greedy reply to `text` (under `grammar`), computed with the drafter's help.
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
        let super::Prompted { tokens: prompt, mut constraint, mut logits, prefilled } = target.prompt(text, grammar)?;
        // A draft model reads the prompt too (its own prefix cache makes later steps cheap).
        if let Drafter::Model(draft) = &mut self.drafter {
            draft.prefill(&prompt)?;
        }
        let prefill_ms = started.elapsed().as_secs_f64() * 1e3;
        let decode_start = Instant::now();
        let (max, stop, ends) = (target.options.max_tokens, target.options.stop.clone(), target.end_ids());
        let mut reply = ReplyText::default();
        // What the target's cache holds: the prompt and every kept token.
        let mut sequence = prompt;
        'reply: while reply.ids.len() < max && !target.cancelled() {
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
            // The sequence the drafter continues ends with the target's token.
            sequence.push(next);
            let drafted = match &mut self.drafter {
                Drafter::Model(draft) => {
                    on_fork(&mut constraint, |ahead| draft_by_model(draft, &sequence, room, ahead, &ends))?
                }
                Drafter::Lookup => match lookup_draft(&sequence, room) {
                    // Nothing in the prompt matches: no grammar state to copy.
                    [] => Vec::new(),
                    found => on_fork(&mut constraint, |ahead| draft_by_lookup(found, ahead, &ends)),
                },
            };
            self.stats.draft_ms += drafting.elapsed().as_secs_f64() * 1e3;
            if drafted.is_empty() {
                // Nothing proposed: a plain decode step, no round.
                logits = target.step(next)?;
                continue;
            }
            let verifying = Instant::now();
            // One pass of the target over its token and the guesses: row i predicts guess i.
            let mut fed = vec![next];
            fed.extend_from_slice(&drafted);
            let rows = target.extend_all(&fed)?;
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

/// `draft` run on a copy of the grammar state (the drafter runs ahead on it; it is thrown away
/// after, its mask time counted as the reply's).
fn on_fork<T>(constraint: &mut Option<StepConstraint>, draft: impl FnOnce(Option<&mut StepConstraint>) -> T) -> T {
    let mut ahead = constraint.as_ref().map(StepConstraint::fork);
    let drafted = draft(ahead.as_mut());
    if let (Some(c), Some(fork)) = (constraint.as_mut(), ahead) {
        c.absorb(fork);
    }
    drafted
}

/// Up to `room` tokens the draft model proposes greedily after `proposal`, stopping where the
/// grammar (its copy `ahead`) forces tokens or ends the reply.
fn draft_by_model(
    draft: &mut LocalModel,
    proposal: &[u32],
    room: usize,
    mut ahead: Option<&mut StepConstraint>,
    ends: &[u32],
) -> Result<Vec<u32>, LlmError> {
    let (mut draft_logits, _) = draft.prefill(proposal)?;
    let mut drafted = Vec::new();
    while drafted.len() < room {
        if ahead.as_mut().is_some_and(|c| c.forced_ahead()) {
            break;
        }
        let guess = choose(ahead.as_deref_mut(), &draft_logits)?;
        if ends.contains(&guess) {
            break;
        }
        if let Some(c) = ahead.as_mut() {
            c.consume(guess)?;
        }
        drafted.push(guess);
        if ahead.as_ref().is_some_and(|c| c.finished()) || drafted.len() == room {
            break;
        }
        draft_logits = draft.step(guess)?;
    }
    Ok(drafted)
}

/// The prompt-lookup proposal `found` ([`lookup_draft`]), cut where the grammar (its copy
/// `ahead`) forces tokens, refuses one, or ends the reply.
fn draft_by_lookup(found: &[u32], mut ahead: Option<&mut StepConstraint>, ends: &[u32]) -> Vec<u32> {
    let mut drafted = Vec::new();
    for &guess in found {
        if ends.contains(&guess) {
            break;
        }
        if let Some(c) = ahead.as_mut()
            && (c.forced_ahead() || c.consume(guess).is_err())
        {
            break;
        }
        drafted.push(guess);
        if ahead.as_ref().is_some_and(|c| c.finished()) {
            break;
        }
    }
    drafted
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lookup_proposes_what_followed_the_longest_recent_match() {
        // "... 7 8 9 | 1 2 3 4 5 ... 1 2 3" -> "4 5" after the last "1 2 3".
        let seq = [9, 1, 2, 3, 4, 5, 6, 1, 2, 3];
        assert_eq!(lookup_draft(&seq, 2), &[4, 5]);
        assert_eq!(lookup_draft(&seq, 10), &[4, 5, 6, 1, 2, 3], "as far as the sequence goes");
        // The most recent occurrence wins over an older one.
        let seq = [5, 6, 1, 5, 6, 2, 5, 6];
        assert_eq!(lookup_draft(&seq, 1), &[2]);
        // A longer match beats a more recent shorter one.
        let seq = [1, 2, 3, 7, 9, 2, 3, 8, 1, 2, 3];
        assert_eq!(lookup_draft(&seq, 1), &[7]);
        // One token in common is not enough.
        assert!(lookup_draft(&[4, 1, 5, 6, 1], 3).is_empty());
        assert!(lookup_draft(&[1, 2], 3).is_empty());
    }
}
