//! Constrained decoding with llguidance: a token environment built from the model's own
//! tokenizer (one trie per model, as wide as its logits), and per reply a matcher for the step
//! grammar (`planner::grammar`) that masks the logits before every sampled token and names the
//! tokens the grammar forces, which the decoder then feeds in one batch without sampling.

use super::tokenizer::Tokenizer;
use llguidance::api::TopLevelGrammar;
use llguidance::toktrie::{
    ApproximateTokEnv, InferenceCapabilities, TokEnv, TokRxInfo, TokTrie, TokenId, TokenizerEnv,
};
use llguidance::{Matcher, ParserFactory};
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;

/// The lexer work one token mask may take (llguidance's `ParserLimits::step_lexer_fuel`,
/// about 14,000 a millisecond): 10x its default of 200,000, which a 150k-token vocabulary ran
/// through on a goal line under `bound` (689,000 spent, "too many expressions constructed",
/// the 0.5B's `unstack-restack-hold-pink`, eval-results/d3a4bb2/q05-unseen). At worst a mask
/// then takes about 0.15 s, less than one decode step of the 1.5B.
pub const STEP_LEXER_FUEL: u64 = 2_000_000;

/// Why a grammar could not be used.
#[derive(Debug, thiserror::Error)]
#[error("constrained decoding: {0}")]
pub struct ConstrainError(pub String);

/// The model's tokens as llguidance sees them.
struct TokenEnv {
    trie: TokTrie,
    tokenizer: Arc<Tokenizer>,
}

impl TokenizerEnv for TokenEnv {
    fn tok_trie(&self) -> &TokTrie {
        &self.trie
    }

    fn tokenize_bytes(&self, bytes: &[u8]) -> Vec<TokenId> {
        self.trie.tokenize_with_greedy_fallback(bytes, |text| self.tokenizer.encode_plain(text).unwrap_or_default())
    }
}

/// What builds a matcher for each reply: built once per model (the token trie and its slices
/// take a moment for a 150k vocabulary).
pub struct Constrainer {
    factory: ParserFactory,
}

impl Constrainer {
    /// Build the token environment of `tokenizer` for logits `vocab` wide; `ends` are the
    /// tokens that end a reply (the grammar allows them only once it is complete).
    pub fn new(tokenizer: Arc<Tokenizer>, vocab: usize, ends: &[u32]) -> Result<Self, ConstrainError> {
        let mut words = tokenizer.token_bytes();
        if words.len() > vocab {
            return Err(ConstrainError(format!(
                "the tokenizer has {} tokens but the logits are only {vocab} wide",
                words.len()
            )));
        }
        // Rows of the logits no token owns (padding): unreachable special names.
        while words.len() < vocab {
            let mut name = format!(".<[{}]>", words.len()).into_bytes();
            name[0] = TokTrie::SPECIAL_TOKEN_MARKER;
            words.push(name);
        }
        let eos = *ends.first().ok_or_else(|| ConstrainError("the model has no end-of-reply token".into()))?;
        let info = TokRxInfo::new(vocab as u32, eos);
        let mut trie = TokTrie::from(&info, &words);
        if ends.len() > 1 {
            trie = trie.with_eos_tokens(ends);
        }
        let env: TokEnv = Arc::new(TokenEnv { trie, tokenizer });
        let caps = InferenceCapabilities { ff_tokens: true, ..Default::default() };
        // No token slices: llguidance's JSON-string slices are sub-tries of the whole
        // vocabulary (88 MiB resident for the 1.5B's 151,936 tokens, a sixth of its heap) that
        // speed up masks of free string lexemes; our grammars enumerate the strings, and the
        // README's main job took the same mask time without them (7.6 / 9.4 / 4.2 ms a step
        // against 4.7 / 9.6 / 3.2).
        let mut factory = ParserFactory::new(&env, caps, &[]).map_err(|e| ConstrainError(e.to_string()))?;
        factory.quiet();
        factory.limits_mut().step_lexer_fuel = STEP_LEXER_FUEL;
        Ok(Self { factory })
    }

    /// A matcher for one reply under `lark`; a grammar that does not compile is an error
    /// naming llguidance's reason.
    pub fn start(&self, lark: &str) -> Result<StepConstraint, ConstrainError> {
        let parser = self
            .factory
            .create_parser(TopLevelGrammar::from_lark(lark.to_string()))
            .map_err(|e| ConstrainError(format!("the step grammar does not compile: {e}")))?;
        let matcher = Matcher::new(Ok(parser));
        if let Some(err) = matcher.get_error() {
            return Err(ConstrainError(err));
        }
        Ok(StepConstraint { matcher, stats: ConstraintStats::default() })
    }
}

/// How constrained decoding went for one reply.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct ConstraintStats {
    /// Tokens the grammar forced (fed without sampling).
    pub forced: usize,
    /// Tokens sampled under a mask.
    pub sampled: usize,
    /// Microseconds each mask took, in order.
    pub mask_us: Vec<f64>,
}

/// The grammar state of one reply.
pub struct StepConstraint {
    matcher: Matcher,
    /// What happened so far.
    pub stats: ConstraintStats,
}

impl StepConstraint {
    /// The tokens the grammar forces from here, already consumed by the matcher (empty when
    /// the model has a choice).
    pub fn forced(&mut self) -> Result<Vec<u32>, ConstrainError> {
        let tokens = self.matcher.consume_ff_tokens();
        self.check()?;
        self.stats.forced += tokens.len();
        Ok(tokens)
    }

    /// Set every logit the grammar forbids to minus infinity.
    pub fn mask(&mut self, logits: &mut [f32]) -> Result<(), ConstrainError> {
        let started = Instant::now();
        let allowed = self.matcher.compute_mask_or_eos().map_err(|e| ConstrainError(e.to_string()))?;
        // One bit per token, 32 to a word: skip the words that allow all of theirs.
        for (word, chunk) in allowed.as_slice().iter().zip(logits.chunks_mut(32)) {
            if *word == u32::MAX {
                continue;
            }
            for (bit, logit) in chunk.iter_mut().enumerate() {
                if word & (1 << bit) == 0 {
                    *logit = f32::NEG_INFINITY;
                }
            }
        }
        if allowed.is_zero() {
            return Err(ConstrainError("the grammar allows no token here".into()));
        }
        self.stats.mask_us.push(started.elapsed().as_secs_f64() * 1e6);
        Ok(())
    }

    /// Advance past a sampled token.
    pub fn consume(&mut self, token: u32) -> Result<(), ConstrainError> {
        self.matcher.consume_token(token).map_err(|e| ConstrainError(e.to_string()))?;
        self.stats.sampled += 1;
        Ok(())
    }

    /// Whether the grammar forces tokens from here (without consuming them).
    pub fn forced_ahead(&mut self) -> bool {
        !self.matcher.compute_ff_tokens().is_empty()
    }

    /// An independent copy of the grammar state (to draft ahead and throw away: llguidance
    /// cannot roll back past token-bounded lexemes), with no statistics of its own yet.
    pub fn fork(&self) -> StepConstraint {
        StepConstraint { matcher: self.matcher.deep_clone(), stats: ConstraintStats::default() }
    }

    /// Count a discarded fork's mask time as this reply's.
    pub fn absorb(&mut self, fork: StepConstraint) {
        self.stats.mask_us.extend(fork.stats.mask_us);
    }

    /// The reply is complete: the grammar accepts nothing more.
    pub fn finished(&self) -> bool {
        self.matcher.is_stopped()
    }

    fn check(&self) -> Result<(), ConstrainError> {
        match self.matcher.get_error() {
            Some(err) => Err(ConstrainError(err)),
            None => Ok(()),
        }
    }
}

/// Whether `text` is a complete reply under `lark`, checked byte by byte with no model (one
/// token per byte): how the tests prove a pack's grammar compiles and means what
/// it should.
pub fn grammar_accepts(lark: &str, text: &str) -> Result<bool, ConstrainError> {
    let mut matcher = byte_matcher(lark)?;
    let tokens: Vec<TokenId> = text.bytes().map(TokenId::from).collect();
    let consumed = matcher.try_consume_tokens(&tokens).map_err(|e| ConstrainError(e.to_string()))?;
    Ok(consumed == tokens.len() && (matcher.is_stopped() || matcher.is_accepting().unwrap_or(false)))
}

/// A matcher for `lark` over one token per byte.
fn byte_matcher(lark: &str) -> Result<Matcher, ConstrainError> {
    static FACTORY: std::sync::OnceLock<ParserFactory> = std::sync::OnceLock::new();
    let factory = FACTORY.get_or_init(|| {
        let env: TokEnv = Arc::new(ApproximateTokEnv::single_byte());
        let mut factory = ParserFactory::new_simple(&env).expect("the byte environment builds");
        factory.quiet();
        factory.limits_mut().step_lexer_fuel = STEP_LEXER_FUEL;
        factory
    });
    let parser = factory
        .create_parser(TopLevelGrammar::from_lark(lark.to_string()))
        .map_err(|e| ConstrainError(format!("the step grammar does not compile: {e}")))?;
    Ok(Matcher::new(Ok(parser)))
}

/// A random reply `lark` accepts, one byte at a time, each chosen by `pick` (an index into the
/// bytes the grammar allows there that keep the text UTF-8; `pick(&[])` with no byte left asks
/// whether to end, where the grammar may end: `0` ends); `None` when it runs past `max_bytes` or
/// into a character the grammar cannot finish. How the fuzz tests check that whatever the
/// grammar lets a model write, the validator takes.
pub fn grammar_walk(
    lark: &str,
    max_bytes: usize,
    pick: &mut dyn FnMut(&[u8]) -> usize,
) -> Result<Option<String>, ConstrainError> {
    let mut matcher = byte_matcher(lark)?;
    let failed = |e: anyhow::Error| ConstrainError(e.to_string());
    let mut out = Vec::new();
    // The bytes of a character begun and not yet complete.
    let mut partial: Vec<u8> = Vec::new();
    while out.len() < max_bytes {
        let can_end = matcher.is_stopped() || matcher.is_accepting().map_err(failed)?;
        let allowed: Vec<u8> = if matcher.is_stopped() {
            Vec::new()
        } else {
            let mask = matcher.compute_mask().map_err(failed)?;
            // A model's text is UTF-8: only bytes that keep it so (the grammar itself, byte by
            // byte, would allow any byte where it allows any character).
            let keeps_utf8 = |b: u8| {
                let mut next = partial.clone();
                next.push(b);
                std::str::from_utf8(&next).map_or_else(|e| e.error_len().is_none(), |_| true)
            };
            let allowed: Vec<u8> = (0u8..=255).filter(|b| mask.is_allowed(TokenId::from(*b))).collect();
            let text: Vec<u8> = allowed.iter().copied().filter(|b| keeps_utf8(*b)).collect();
            if text.is_empty() && !allowed.is_empty() {
                // Only bytes no UTF-8 text has here (the walk chose a character the grammar
                // cannot finish): give this walk up.
                return Ok(None);
            }
            text
        };
        if allowed.is_empty() || (can_end && pick(&[]) == 0) {
            if !can_end {
                return Err(ConstrainError(format!(
                    "the grammar allows no byte after {:?} and cannot end there",
                    String::from_utf8_lossy(&out)
                )));
            }
            let text = String::from_utf8(out).map_err(|e| ConstrainError(format!("not UTF-8: {e}")))?;
            return Ok(Some(text));
        }
        let byte = allowed[pick(&allowed) % allowed.len()];
        matcher.consume_token(TokenId::from(byte)).map_err(failed)?;
        out.push(byte);
        partial.push(byte);
        if std::str::from_utf8(&partial).is_ok() {
            partial.clear();
        }
    }
    Ok(None)
}
