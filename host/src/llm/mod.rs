//! Local inference with candle: a GGUF model (llama or qwen2 architecture, quantized) with its
//! own tokenizer and chat template, generating on the CPU. The fixed part of the prompt (system
//! prompt and tools) is prefilled once: every later step reuses the KV cache up to the longest
//! shared token prefix and only prefills the new suffix (task goal and memory).
//!
//! Reference: Qwen2.5 / SmolLM2 model cards; the LightPlanner paper's released model is a
//! Qwen2.5-1.5B fine-tune in the same GGUF format.

mod attention;
pub mod constrain;
pub mod forward;
pub use lightplanner_kernels as kernels;
pub mod prefix_store;
pub mod registry;
pub mod speculative;
pub mod tokenizer;
pub mod weights;

/// Context-size limit in tokens (prompt and reply) when none is given; a model's own limit
/// caps it. A long task's prompt with two worked examples that end in the finish reaches 4,400
/// tokens (14,507 characters on `second-from-left-on-plate`); the key-value cache is allocated
/// for it but only the positions written take memory.
pub const DEFAULT_CONTEXT: usize = 8192;

use candle_core::{Device, Tensor};
use candle_transformers::generation::{LogitsProcessor, Sampling};
use constrain::{ConstrainError, Constrainer, StepConstraint};
use forward::{KvCache, Transformer};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use tokenizer::Tokenizer;
use weights::{Gguf, WeightLayout};

/// What one generation produced: the text, its token count, where the time went and how the
/// grammar constrained it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Completion {
    /// The generated text.
    pub text: String,
    /// Tokens generated (sampled and forced).
    pub tokens: usize,
    /// Milliseconds spent on the prompt.
    pub prefill_ms: f64,
    /// Prompt tokens actually computed (the rest came from the KV cache or the prefix store).
    pub prefilled: usize,
    /// Milliseconds spent generating.
    pub decode_ms: f64,
    /// How constrained decoding went (with a grammar).
    pub constraint: Option<constrain::ConstraintStats>,
    /// When the call was chosen by likelihood: among how many candidates.
    pub chose_among: Option<usize>,
}

/// How replies are generated.
#[derive(Debug, Clone)]
pub struct GenerateOptions {
    /// Most tokens per reply.
    pub max_tokens: usize,
    /// 0: greedy; otherwise the sampling temperature.
    pub temperature: f64,
    /// Nucleus sampling mass (with a temperature).
    pub top_p: Option<f64>,
    /// Sampling seed: the same seed gives the same output.
    pub seed: u64,
    /// Texts that end a reply (kept in it).
    pub stop: Vec<String>,
    /// Tokens fed per forward call while prefilling: bounds the attention matrix (at 256 two
    /// of them, 44 MB each for the README's main job, were a tenth of its memory) and is the
    /// step a prefix restored from disk is cut to (on average half a chunk of the shared
    /// prefix is prefilled again in each new process).
    pub prefill_chunk: usize,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        Self {
            max_tokens: 384,
            temperature: 0.0,
            top_p: None,
            seed: 0,
            stop: vec!["[/action]".into(), "</tool_call>".into(), "<|im_end|>".into()],
            prefill_chunk: 128,
        }
    }
}

/// Why a local model could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum LlmError {
    /// The file could not be read.
    #[error("{path}: {reason}")]
    File {
        /// The GGUF file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// Inference failed.
    #[error("inference: {0}")]
    Candle(#[from] candle_core::Error),
    /// The step grammar could not be applied.
    #[error(transparent)]
    Constrain(#[from] ConstrainError),
}

/// A prompt read and ready for its reply ([`LocalModel::prompt`]).
struct Prompted {
    /// The prompt's tokens.
    tokens: Vec<u32>,
    /// The grammar's state, when the reply is constrained.
    constraint: Option<StepConstraint>,
    /// The logits after the prompt's last token.
    logits: Tensor,
    /// Tokens actually computed (the rest came from a cache).
    prefilled: usize,
}

/// A GGUF model ready to generate.
pub struct LocalModel {
    path: PathBuf,
    spec: String,
    transformer: Transformer,
    /// Its tokenizer.
    pub tokenizer: Arc<Tokenizer>,
    /// The chat template from its metadata, if it has one.
    pub chat_template: Option<String>,
    cache: KvCache,
    cached: Vec<u32>,
    /// Generation settings.
    pub options: GenerateOptions,
    /// Trained on the reference prompt dialect (`<think>` + `[action]`), as the registry says.
    pub reference_dialect: bool,
    /// Built on the first constrained reply.
    constrainer: Option<Constrainer>,
    /// Prompt prefixes kept on disk across processes ([`LocalModel::use_prefix_store`]).
    store: Option<prefix_store::PrefixStore>,
    restored: usize,
    layout: WeightLayout,
    /// Set by another thread to end the reply being generated after its current token
    /// ([`LocalModel::set_cancel`]).
    cancel: Option<Arc<AtomicBool>>,
}

/// Prefills of at least this many new tokens are stored (when a store is in use): below it the
/// prefill costs less than writing and reading the entry back is worth.
const STORE_AFTER: usize = 256;

impl LocalModel {
    /// Load `path` (a GGUF file), with a context of at most `max_context` tokens and the
    /// weights held as `layout` says.
    pub fn load(path: &Path, spec: &str, max_context: usize, layout: WeightLayout) -> Result<Self, LlmError> {
        let err = |reason: String| LlmError::File { path: path.display().to_string(), reason };
        let gguf = Gguf::open(path).map_err(|e| err(format!("not a readable GGUF file: {e}")))?;
        let content = &gguf.content;
        let tokenizer = Tokenizer::from_gguf(content).map_err(|e| err(e.to_string()))?;
        let chat_template = content.metadata.get("tokenizer.chat_template").and_then(|v| v.to_string().ok()).cloned();
        let transformer = Transformer::load(&gguf, layout, max_context).map_err(|e| err(e.to_string()))?;
        let cache = transformer.new_cache();
        Ok(Self {
            path: path.to_path_buf(),
            spec: spec.to_string(),
            transformer,
            tokenizer: Arc::new(tokenizer),
            chat_template,
            cache,
            cached: Vec::new(),
            options: GenerateOptions::default(),
            reference_dialect: false,
            constrainer: None,
            store: None,
            restored: 0,
            layout,
            cancel: None,
        })
    }

    /// Keep prompt prefixes on disk in `dir` ([`prefix_store`]), at most `max_bytes` of them
    /// (`None`: `LIGHTPLANNER_PREFIX_CACHE_MIB`, else 2 GiB): a new process restores the
    /// longest stored share of its prompt instead of prefilling it, and a long prefill is
    /// stored for the next. Hashes the model file the first time (remembered after).
    pub fn use_prefix_store(&mut self, dir: &Path, max_bytes: Option<u64>) -> std::io::Result<()> {
        let template = self.chat_template.clone().unwrap_or_default();
        let mut store = prefix_store::PrefixStore::open(dir, &self.path, &template, self.layout)?;
        if let Some(bytes) = max_bytes {
            store = store.with_max_bytes(bytes);
        }
        self.store = Some(store);
        Ok(())
    }

    /// The KV cache as the prefix store writes it (every position held): for checking that a
    /// restored prefix is the one saved, bit for bit.
    pub fn export_cache(&self) -> Result<Vec<f32>, LlmError> {
        let mut all = Vec::new();
        for part in 0..self.cache.parts() {
            all.extend(self.cache.export_part(part)?);
        }
        Ok(all)
    }

    /// A flag that ends the reply being generated once set (after the token in progress): a
    /// server cancels the decoding of a client that went away. `None`: never cancelled.
    pub fn set_cancel(&mut self, flag: Option<Arc<AtomicBool>>) {
        self.cancel = flag;
    }

    fn cancelled(&self) -> bool {
        self.cancel.as_ref().is_some_and(|flag| flag.load(Ordering::Relaxed))
    }

    /// The longest prompt plus reply it holds, in tokens.
    pub fn context_limit(&self) -> usize {
        self.transformer.context()
    }

    /// The tokens a store restored on the last prefill (0: none).
    pub fn restored_tokens(&self) -> usize {
        self.restored
    }

    /// The spec it was opened by (a registry name or `gguf:PATH`), for traces.
    pub fn spec(&self) -> &str {
        &self.spec
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Tokens currently reusable from the KV cache.
    pub fn cached_tokens(&self) -> usize {
        self.cached.len()
    }

    /// Forget the KV cache (the next prompt is prefilled whole).
    pub fn clear_cache(&mut self) {
        // Its buffers stay (see `Transformer::import_cache` on why they are not dropped).
        self.cache.truncate(0);
        self.cached.clear();
    }

    /// Logits after feeding `tokens`, reusing the cache for their longest cached prefix.
    /// Returns the logits of the last token and how many tokens were actually prefilled.
    pub fn prefill(&mut self, tokens: &[u32]) -> Result<(Tensor, usize), LlmError> {
        if tokens.is_empty() {
            return Err(LlmError::Candle(candle_core::Error::Msg("empty prompt".into())));
        }
        let mut shared = self.cached.iter().zip(tokens).take_while(|(a, b)| a == b).count();
        self.restored = 0;
        if let Some(store) = &self.store
            && shared + STORE_AFTER < tokens.len()
        {
            match store.restore(tokens, &self.transformer, shared, self.options.prefill_chunk, &mut self.cache) {
                Some(restored) => {
                    tracing::info!("prefix cache: {restored} of {} prompt tokens restored from disk", tokens.len());
                    self.cached = tokens[..restored].to_vec();
                    self.restored = restored;
                    shared = restored;
                }
                // An unreadable entry was read over what the cache held.
                None if self.cache.len() < shared => {
                    self.cached.clear();
                    shared = 0;
                }
                None => {}
            }
        }
        // At least the last token is fed again, so there are logits to sample from.
        let keep = shared.min(tokens.len() - 1);
        self.cache.truncate(keep);
        self.cached.truncate(keep);
        let logits = self.feed(&tokens[keep..])?;
        let fed = tokens.len() - keep;
        if fed >= STORE_AFTER
            && let Some(store) = &self.store
            && let Err(e) = store.store(&self.cached, &self.cache)
        {
            tracing::warn!("prefix cache: the prompt's cache was not stored: {e}");
        }
        Ok((logits, fed))
    }

    /// Feed `tokens` (at least one) after the cache, in chunks; the logits of the last.
    fn feed(&mut self, tokens: &[u32]) -> Result<Tensor, LlmError> {
        let mut logits = None;
        for chunk in tokens.chunks(self.options.prefill_chunk.max(1)) {
            logits = Some(self.transformer.forward(chunk, &mut self.cache)?);
            self.cached.extend_from_slice(chunk);
        }
        Ok(logits.expect("at least one token"))
    }

    /// Feed `tokens` after the cache in one pass; the logits of every one (rows): the
    /// verifying pass of speculative decoding (public so `bench llm` can time it).
    pub fn extend_all(&mut self, tokens: &[u32]) -> Result<Tensor, LlmError> {
        let rows = self.transformer.forward_all(tokens, &mut self.cache)?;
        self.cached.extend_from_slice(tokens);
        Ok(rows)
    }

    /// Keep only the first `len` tokens of the cache (what a verifying pass rejected goes).
    pub fn truncate_cache(&mut self, len: usize) {
        self.cache.truncate(len);
        self.cached.truncate(len);
    }

    /// Append and feed what the grammar forces at this point of `reply` (the same way for
    /// plain and speculative decoding, so both give the same tokens).
    fn take_forced(
        &mut self,
        constraint: &mut StepConstraint,
        reply: &mut ReplyText,
        on_token: &mut dyn FnMut(&str),
    ) -> Result<Forced, LlmError> {
        let mut forced = constraint.forced()?;
        if forced.is_empty() {
            return Ok(if constraint.finished() { Forced::Finished } else { Forced::Nothing });
        }
        forced.truncate(self.options.max_tokens.saturating_sub(reply.ids.len()));
        reply.extend(&forced, &self.tokenizer, on_token)?;
        if constraint.finished() || reply.stopped(&self.options.stop) || forced.is_empty() {
            return Ok(Forced::Finished);
        }
        Ok(Forced::Fed(self.feed(&forced)?, forced))
    }

    /// The tokens that end a reply.
    fn end_ids(&self) -> Vec<u32> {
        let mut ids: Vec<u32> =
            [self.tokenizer.eos, self.tokenizer.token_id("<|im_end|>"), self.tokenizer.token_id("<|endoftext|>")]
                .into_iter()
                .flatten()
                .collect();
        ids.dedup();
        ids
    }

    /// A matcher for one reply under the Lark grammar `lark` (the token environment is built
    /// on first use).
    pub fn constraint(&mut self, lark: &str) -> Result<StepConstraint, LlmError> {
        if self.constrainer.is_none() {
            let ends = self.end_ids();
            self.constrainer = Some(Constrainer::new(self.tokenizer.clone(), self.transformer.vocab(), &ends)?);
        }
        Ok(self.constrainer.as_ref().expect("just built").start(lark)?)
    }

    /// Feed one generated token; its logits.
    pub fn step(&mut self, token: u32) -> Result<Tensor, LlmError> {
        let logits = self.transformer.forward(&[token], &mut self.cache)?;
        self.cached.push(token);
        Ok(logits)
    }

    /// The start of every reply: `text` tokenized, `grammar`'s matcher built and the prompt
    /// prefilled. At `-vv` it logs where that wait went (what `bench task` reports as one
    /// prefill figure).
    fn prompt(&mut self, text: &str, grammar: Option<&str>) -> Result<Prompted, LlmError> {
        let started = Instant::now();
        let tokens = self.tokenizer.encode(text).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let encoded = started.elapsed();
        let constraint = grammar.map(|g| self.constraint(g)).transpose()?;
        let compiled = started.elapsed();
        let (logits, prefilled) = self.prefill(&tokens)?;
        let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
        tracing::debug!(
            tokens = tokens.len(),
            prefilled,
            restored = self.restored,
            encode_ms = ms(encoded),
            grammar_ms = ms(compiled - encoded),
            forward_ms = ms(started.elapsed() - compiled),
            "prompt"
        );
        Ok(Prompted { tokens, constraint, logits, prefilled })
    }

    /// Generate a reply to the rendered prompt `text`, streaming it through `on_token`; with
    /// `grammar` (a Lark grammar: the planner's step grammar) every token is masked by it and the
    /// tokens it forces are fed in one batch without sampling.
    pub fn complete(
        &mut self,
        text: &str,
        grammar: Option<&str>,
        on_token: &mut dyn FnMut(&str),
    ) -> Result<Completion, LlmError> {
        self.complete_choosing(text, grammar, None, on_token)
    }

    /// As [`LocalModel::complete`]; with `choices` (skill -> the complete `arguments` texts of its
    /// feasible calls) and a most `max`, once the reply has written a call's name and at most
    /// `max` of that skill's calls fit what it wrote, the rest of the
    /// call is the one the model finds most likely (summed log-probabilities of each candidate's
    /// tokens, scored one batched pass each over the shared prefix), not its greedy path.
    pub fn complete_choosing(
        &mut self,
        text: &str,
        grammar: Option<&str>,
        choices: Option<(&Choices, usize)>,
        on_token: &mut dyn FnMut(&str),
    ) -> Result<Completion, LlmError> {
        let started = Instant::now();
        let Prompted { tokens: _, mut constraint, mut logits, prefilled } = self.prompt(text, grammar)?;
        let prefill_ms = started.elapsed().as_secs_f64() * 1e3;
        let decode_start = Instant::now();
        let sampling = match (self.options.temperature, self.options.top_p) {
            (t, _) if t <= 0.0 => Sampling::ArgMax,
            (temperature, Some(p)) => Sampling::TopP { p, temperature },
            (temperature, None) => Sampling::All { temperature },
        };
        let mut sampler = LogitsProcessor::from_sampling(self.options.seed, sampling);
        let end_ids = self.end_ids();
        let mut reply = ReplyText::default();
        while reply.ids.len() < self.options.max_tokens && !self.cancelled() {
            if let Some(suffixes) = choices.and_then(|(c, max)| choice_point(&reply.text, c, max)) {
                let (best, _) = self.most_likely(&logits, &suffixes)?;
                let tokens =
                    self.tokenizer.encode(&suffixes[best]).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
                reply.extend(&tokens, &self.tokenizer, on_token)?;
                reply.chosen = Some(suffixes.len());
                break;
            }
            if let Some(c) = constraint.as_mut() {
                match self.take_forced(c, &mut reply, on_token)? {
                    Forced::Nothing => {}
                    Forced::Fed(next, _) => {
                        logits = next;
                        continue;
                    }
                    Forced::Finished => break,
                }
            }
            let token = match constraint.as_mut() {
                None => sampler.sample(&logits)?,
                Some(c) => {
                    let token = sampler.sample(&masked(c, &logits)?)?;
                    c.consume(token)?;
                    token
                }
            };
            if end_ids.contains(&token) {
                break;
            }
            reply.extend(&[token], &self.tokenizer, on_token)?;
            if constraint.as_ref().is_some_and(StepConstraint::finished) || reply.stopped(&self.options.stop) {
                break;
            }
            logits = self.step(token)?;
        }
        let mut completion = reply.finish(prefill_ms, decode_start, constraint);
        completion.prefilled = prefilled;
        Ok(completion)
    }
}

/// Per skill, the `arguments` texts of its feasible calls, written as the grammar spells them.
pub type Choices = std::collections::BTreeMap<String, Vec<String>>;

/// Whether `text` (a reply so far) stands where a call's arguments begin or have begun, with
/// between 2 and `max` of its skill's choices still fitting: the rest of each (closing the call
/// and the action block).
fn choice_point(text: &str, choices: &Choices, max: usize) -> Option<Vec<String>> {
    let call = &text[text.rfind("[action]{\"name\": \"")? + "[action]{\"name\": \"".len()..];
    let (name, rest) = call.split_once('"')?;
    let written = rest.strip_prefix(", \"arguments\": ")?;
    let fitting: Vec<String> = choices
        .get(name)?
        .iter()
        .filter_map(|args| args.strip_prefix(written).map(|tail| format!("{tail}}}[/action]")))
        .collect();
    (2..=max).contains(&fitting.len()).then_some(fitting)
}

impl LocalModel {
    /// After the prompt `text`, the index of the most likely of `suffixes` and every one's
    /// summed log-probability (what `--choose score` does at a choice point).
    pub fn choose_continuation(&mut self, text: &str, suffixes: &[String]) -> Result<(usize, Vec<f64>), LlmError> {
        let tokens = self.tokenizer.encode(text).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let (logits, _) = self.prefill(&tokens)?;
        self.most_likely(&logits, suffixes)
    }

    /// The index of the continuation of `suffixes` the model finds most likely after the
    /// context whose last logits are `logits`, and each one's score; the cache is left as it was.
    fn most_likely(&mut self, logits: &Tensor, suffixes: &[String]) -> Result<(usize, Vec<f64>), LlmError> {
        let base = self.cached.len();
        let first = candle_nn::ops::log_softmax(&logits.flatten_all()?, candle_core::D::Minus1)?.to_vec1::<f32>()?;
        let mut best = (0, f64::NEG_INFINITY);
        let mut scores = Vec::with_capacity(suffixes.len());
        for (i, suffix) in suffixes.iter().enumerate() {
            let tokens = self.tokenizer.encode(suffix).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            let Some((&head, _)) = tokens.split_first() else {
                scores.push(f64::NEG_INFINITY);
                continue;
            };
            let mut score = f64::from(first[head as usize]);
            if tokens.len() > 1 {
                let rows = self.extend_all(&tokens[..tokens.len() - 1])?;
                let rows = candle_nn::ops::log_softmax(&rows, candle_core::D::Minus1)?.to_vec2::<f32>()?;
                for (row, &next) in rows.iter().zip(&tokens[1..]) {
                    score += f64::from(row[next as usize]);
                }
                self.truncate_cache(base);
            }
            tracing::debug!(suffix, score, "candidate call");
            scores.push(score);
            if score > best.1 {
                best = (i, score);
            }
        }
        Ok((best.0, scores))
    }
}

/// `logits` with every token the grammar forbids at this point set to minus infinity.
fn masked(constraint: &mut StepConstraint, logits: &Tensor) -> Result<Tensor, LlmError> {
    let mut values = logits.flatten_all()?.to_vec1::<f32>()?;
    constraint.mask(&mut values)?;
    let width = values.len();
    Ok(Tensor::from_vec(values, width, &Device::Cpu)?)
}

/// What the grammar forced at one point of a reply.
enum Forced {
    /// Nothing: the model chooses the next token.
    Nothing,
    /// These tokens, already fed: the logits after them.
    Fed(Tensor, Vec<u32>),
    /// The reply is complete (or out of room).
    Finished,
}

/// A reply being generated: its tokens and the text streamed so far.
#[derive(Default)]
struct ReplyText {
    ids: Vec<u32>,
    text: String,
    /// How many candidate calls were scored, when the call was chosen by likelihood.
    chosen: Option<usize>,
}

impl ReplyText {
    /// Append tokens and stream the text that is new, holding back a character that a later
    /// token completes (decoded as U+FFFD until then).
    fn extend(
        &mut self,
        tokens: &[u32],
        tokenizer: &Tokenizer,
        on_token: &mut dyn FnMut(&str),
    ) -> Result<(), LlmError> {
        self.ids.extend_from_slice(tokens);
        let text = tokenizer.decode(&self.ids).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        if !text.ends_with('\u{FFFD}') && text.len() > self.text.len() && text.starts_with(&self.text) {
            on_token(&text[self.text.len()..]);
            self.text = text;
        }
        Ok(())
    }

    /// The finished reply, with its timings and grammar statistics.
    fn finish(self, prefill_ms: f64, decode_start: Instant, constraint: Option<StepConstraint>) -> Completion {
        Completion {
            chose_among: self.chosen,
            text: self.text,
            tokens: self.ids.len(),
            prefill_ms,
            prefilled: 0,
            decode_ms: decode_start.elapsed().as_secs_f64() * 1e3,
            constraint: constraint.map(|c| c.stats),
        }
    }

    /// Whether a stop text has appeared.
    fn stopped(&self, stop: &[String]) -> bool {
        stop.iter().any(|s| self.text.contains(s.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_choice_point_is_a_written_call_name_with_few_fitting_calls() {
        let mut choices = Choices::new();
        choices.insert(
            "pick".into(),
            vec![
                r#"{"object": "red block", "box": [1, 2, 3, 4]}"#.into(),
                r#"{"object": "blue block", "box": [5, 6, 7, 8]}"#.into(),
            ],
        );
        let head = "Feedback: x\nGoal: y\nParameters: z\n[action]{\"name\": \"pick\", \"arguments\": ";
        let tails = choice_point(head, &choices, 6).unwrap();
        assert_eq!(tails[1], r#"{"object": "blue block", "box": [5, 6, 7, 8]}}[/action]"#);
        // Part of the arguments written already: only the calls that fit, and only their rest.
        assert_eq!(choice_point(&format!("{head}{{\"object\": \"b"), &choices, 6), None, "one fits: nothing to choose");
        assert_eq!(
            choice_point(&format!("{head}{{\"object\": \""), &choices, 6).unwrap()[0],
            r#"red block", "box": [1, 2, 3, 4]}}[/action]"#
        );
        assert_eq!(choice_point(head, &choices, 1), None, "more than the most scored");
        assert_eq!(choice_point("[action]{\"name\": \"put\", \"arguments\": ", &choices, 6), None);
        assert_eq!(choice_point("Feedback: x", &choices, 6), None);
    }
}
