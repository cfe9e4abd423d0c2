//! Local inference with candle: a GGUF model (llama or qwen2 architecture, quantized) with its
//! own tokenizer and chat template, generating on the CPU. The fixed part of the prompt (system
//! prompt and tools) is prefilled once: every later step reuses the KV cache up to the longest
//! shared token prefix and only prefills the new suffix (task goal and memory).
//!
//! Reference: Qwen2.5 / SmolLM2 model cards; the LightPlanner paper's released model is a
//! Qwen2.5-1.5B fine-tune in the same GGUF format.

pub mod forward;
pub use lightplanner_kernels as kernels;
pub mod registry;
pub mod tokenizer;
pub mod weights;

use crate::model::{Model, ModelError, Reply, Request};
use candle_core::Tensor;
use candle_transformers::generation::{LogitsProcessor, Sampling};
use forward::{KvCache, Transformer};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tokenizer::Tokenizer;
use weights::{Gguf, WeightLayout};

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
    /// Tokens fed per forward call while prefilling (bounds the attention matrix).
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
            prefill_chunk: 256,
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
}

/// A GGUF model ready to generate.
pub struct LocalModel {
    path: PathBuf,
    spec: String,
    transformer: Transformer,
    /// Its tokenizer.
    pub tokenizer: Tokenizer,
    /// The chat template from its metadata, if it has one.
    pub chat_template: Option<String>,
    cache: KvCache,
    cached: Vec<u32>,
    /// Generation settings.
    pub options: GenerateOptions,
}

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
            tokenizer,
            chat_template,
            cache,
            cached: Vec::new(),
            options: GenerateOptions::default(),
        })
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
        self.cache = self.transformer.new_cache();
        self.cached.clear();
    }

    /// Logits after feeding `tokens`, reusing the cache for their longest cached prefix.
    /// Returns the logits of the last token and how many tokens were actually prefilled.
    pub fn prefill(&mut self, tokens: &[u32]) -> Result<(Tensor, usize), LlmError> {
        if tokens.is_empty() {
            return Err(LlmError::Candle(candle_core::Error::Msg("empty prompt".into())));
        }
        let shared = self.cached.iter().zip(tokens).take_while(|(a, b)| a == b).count();
        // At least the last token is fed again, so there are logits to sample from.
        let keep = shared.min(tokens.len() - 1);
        self.cache.truncate(keep);
        self.cached.truncate(keep);
        let mut logits = None;
        for chunk in tokens[keep..].chunks(self.options.prefill_chunk.max(1)) {
            logits = Some(self.transformer.forward(chunk, &mut self.cache)?);
            self.cached.extend_from_slice(chunk);
        }
        Ok((logits.expect("at least one chunk"), tokens.len() - keep))
    }

    /// Feed one generated token; its logits.
    pub fn step(&mut self, token: u32) -> Result<Tensor, LlmError> {
        let logits = self.transformer.forward(&[token], &mut self.cache)?;
        self.cached.push(token);
        Ok(logits)
    }

    /// Generate a reply to the rendered prompt `text`, streaming it through `on_token`.
    pub fn complete(&mut self, text: &str, on_token: &mut dyn FnMut(&str)) -> Result<Reply, LlmError> {
        let started = Instant::now();
        let tokens =
            self.tokenizer.encode(text).map_err(|e| LlmError::Candle(candle_core::Error::Msg(e.to_string())))?;
        let (mut logits, _prefilled) = self.prefill(&tokens)?;
        let prefill_ms = started.elapsed().as_secs_f64() * 1e3;
        let decode_start = Instant::now();
        let sampling = match (self.options.temperature, self.options.top_p) {
            (t, _) if t <= 0.0 => Sampling::ArgMax,
            (temperature, Some(p)) => Sampling::TopP { p, temperature },
            (temperature, None) => Sampling::All { temperature },
        };
        let mut sampler = LogitsProcessor::from_sampling(self.options.seed, sampling);
        let end_ids: Vec<u32> =
            [self.tokenizer.eos, self.tokenizer.token_id("<|im_end|>"), self.tokenizer.token_id("<|endoftext|>")]
                .into_iter()
                .flatten()
                .collect();
        let mut ids: Vec<u32> = Vec::new();
        let mut text_out = String::new();
        while ids.len() < self.options.max_tokens {
            let token = sampler.sample(&logits)?;
            if end_ids.contains(&token) {
                break;
            }
            ids.push(token);
            // Decode the whole reply and stream what is new, holding back a character that a
            // later token completes (shown as U+FFFD until then).
            let text =
                self.tokenizer.decode(&ids).map_err(|e| LlmError::Candle(candle_core::Error::Msg(e.to_string())))?;
            if !text.ends_with('\u{FFFD}') && text.len() > text_out.len() && text.starts_with(&text_out) {
                on_token(&text[text_out.len()..]);
                text_out = text;
            }
            if self.options.stop.iter().any(|s| text_out.contains(s.as_str())) {
                break;
            }
            logits = self.step(token)?;
        }
        let generated = ids.len();
        Ok(Reply {
            text: text_out,
            tokens: Some(generated),
            prefill_ms,
            decode_ms: decode_start.elapsed().as_secs_f64() * 1e3,
        })
    }
}

impl Model for LocalModel {
    fn spec(&self) -> String {
        self.spec.clone()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        self.complete(request.rendered, on_token).map_err(|e| ModelError::Failed(e.to_string()))
    }
}
