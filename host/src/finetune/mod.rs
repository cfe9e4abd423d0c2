//! `lightplanner finetune`: LoRA on a local GGUF base, on the samples of `lightplanner
//! dataset`, in Rust on candle (CPU). Each sample is rendered with the base model's own chat
//! template by the code inference uses ([`crate::model::chat`]): the prompt as the planner
//! sends it, then the reply and the end-of-turn token, the loss on those reply tokens only.
//! A held-out share of the samples gives the loss a model has not trained on. Checkpoints (the
//! adapters and the step reached) let an interrupted run resume; at the end the adapters are
//! merged into the base and written as a GGUF the planner runs ([`export`]).

pub mod export;
pub mod lora;
pub mod plot;

use crate::generate::dataset::Sample;
use crate::llm::tokenizer::Tokenizer;
use crate::llm::weights::Gguf;
use crate::model::chat::ChatTemplate;
use candle_core::backprop::GradStore;
use candle_nn::Optimizer;
use lora::{LoraConfig, LoraModel};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why training could not go on.
#[derive(Debug, thiserror::Error)]
pub enum FinetuneError {
    /// A file could not be read or written, or does not hold what it should.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// The tensor computation failed.
    #[error("training: {0}")]
    Candle(#[from] candle_core::Error),
}

fn file_error(path: &Path, reason: impl std::fmt::Display) -> FinetuneError {
    FinetuneError::File { path: path.display().to_string(), reason: reason.to_string() }
}

/// One sample, tokenized: the reply starts at `from`.
#[derive(Debug, Clone)]
pub struct Tokenized {
    /// Prompt, reply and the end-of-turn token.
    pub tokens: Vec<u32>,
    /// Index of the reply's first token.
    pub from: usize,
}

/// Read a JSONL file of samples; a bad line is an error naming its line number.
pub fn read_samples(path: &Path) -> Result<Vec<Sample>, FinetuneError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_error(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            let sample: Sample =
                serde_json::from_str(line).map_err(|e| file_error(path, format!("line {}: {e}", i + 1)))?;
            match sample.messages.last() {
                Some(m) if m.role == "assistant" && sample.messages.len() >= 2 => Ok(sample),
                _ => Err(file_error(path, format!("line {}: the last message must be the assistant's reply", i + 1))),
            }
        })
        .collect()
}

/// Render and tokenize `sample` as the planner would prompt `template`'s model, the reply
/// after the prompt and the end-of-turn token `end` after the reply.
pub fn tokenize(
    sample: &Sample,
    template: &ChatTemplate,
    tokenizer: &Tokenizer,
    end: u32,
) -> Result<Tokenized, FinetuneError> {
    let (reply, prompt) = sample.messages.split_last().expect("read_samples checked the reply");
    let text = template.render(prompt, &sample.tools).map_err(|e| file_error(Path::new("chat template"), e))?;
    let tokenizer_error = |e: crate::llm::tokenizer::TokenizerError| file_error(Path::new("tokenizer"), e);
    let mut tokens = tokenizer.encode(&text).map_err(tokenizer_error)?;
    let from = tokens.len();
    tokens.extend(tokenizer.encode_plain(&reply.content).map_err(tokenizer_error)?);
    tokens.push(end);
    Ok(Tokenized { tokens, from })
}

/// What to train, and how.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainOptions {
    /// The adapters.
    pub lora: LoraConfig,
    /// AdamW learning rate.
    pub learning_rate: f64,
    /// Passes over the training samples.
    pub epochs: usize,
    /// Share of the samples held out, in [0, 1).
    pub holdout: f64,
    /// Seed of the split, the order and the adapters' start.
    pub seed: u64,
    /// Optimizer steps between checkpoints (and held-out evaluations).
    pub checkpoint_every: usize,
    /// Stop after this many optimizer steps in all (0: the epochs decide).
    pub max_steps: usize,
    /// Samples longer than this many tokens are skipped.
    pub max_tokens: usize,
    /// Samples per optimizer step (their gradients averaged); the prompt they share is fed
    /// once for all of them, so a larger batch costs less per sample.
    #[serde(default = "one")]
    pub batch: usize,
}

fn one() -> usize {
    1
}

/// A point of the loss curves.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct LossPoint {
    /// Optimizer steps done.
    pub step: usize,
    /// Mean training loss over the steps since the previous point (none before the first).
    pub train: Option<f64>,
    /// Mean loss over the held-out samples, when evaluated.
    pub held_out: Option<f64>,
}

/// What a checkpoint folder's `state.json` holds besides the adapters.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// The base model file.
    pub base: PathBuf,
    /// The options it was started with.
    pub options: TrainOptions,
    /// Optimizer steps done.
    pub step: usize,
    /// The loss curves so far.
    pub curve: Vec<LossPoint>,
    /// Training and held-out sample counts.
    pub samples: (usize, usize),
    /// Seconds spent training so far (over every sitting).
    pub seconds: f64,
    /// Reply tokens trained on so far.
    pub tokens: usize,
    /// Training samples fed so far (over every sitting and epoch).
    #[serde(default)]
    pub seen: usize,
}

/// What the caller hears while training.
pub trait TrainProgress {
    /// One optimizer step done: its loss, reply tokens, and the state after it.
    fn step(&mut self, _loss: f64, _state: &TrainState) {}
    /// A checkpoint written (with the held-out loss when there is a held-out set).
    fn checkpoint(&mut self, _state: &TrainState) {}
}

/// A training run: the model with its adapters, the data, the state.
pub struct Trainer {
    /// The model.
    pub model: LoraModel,
    train: Vec<Tokenized>,
    held_out: Vec<Tokenized>,
    /// Where checkpoints go.
    pub dir: PathBuf,
    /// Progress so far.
    pub state: TrainState,
}

const ADAPTERS: &str = "adapters.safetensors";
const STATE: &str = "state.json";

impl Trainer {
    /// Load `base`, tokenize `samples` with its tokenizer and template, split them, and start
    /// fresh or resume from the checkpoint in `dir` (which must have been made from the same
    /// base and options).
    pub fn new(
        base: &Path,
        samples: &[Sample],
        options: TrainOptions,
        dir: &Path,
    ) -> Result<(Self, Tokenizer, ChatTemplate), FinetuneError> {
        let gguf = Gguf::open(base).map_err(|e| file_error(base, format!("not a readable GGUF file: {e}")))?;
        let tokenizer = Tokenizer::from_gguf(&gguf.content).map_err(|e| file_error(base, e))?;
        let source = gguf.content.metadata.get("tokenizer.chat_template").and_then(|v| v.to_string().ok());
        let template = ChatTemplate::from_gguf(source.map(String::as_str)).map_err(|e| file_error(base, e))?;
        let end = ["<|im_end|>", "<|endoftext|>", "</s>"]
            .iter()
            .find_map(|t| tokenizer.token_id(t))
            .ok_or_else(|| file_error(base, "the tokenizer has no end-of-turn token"))?;
        let mut all = Vec::with_capacity(samples.len());
        for sample in samples {
            let t = tokenize(sample, &template, &tokenizer, end)?;
            if t.tokens.len() <= options.max_tokens {
                all.push(t);
            }
        }
        if all.len() < 2 {
            return Err(file_error(
                dir,
                format!("{} samples of at most {} tokens: too few", all.len(), options.max_tokens),
            ));
        }
        all.shuffle(&mut ChaCha8Rng::seed_from_u64(options.seed));
        let held = ((all.len() as f64) * options.holdout).round() as usize;
        let held_out = all.split_off(all.len() - held.min(all.len() - 1));
        let model = LoraModel::load(&gguf, options.lora.clone(), options.seed, options.max_tokens)?;
        let fresh = TrainState {
            base: base.to_path_buf(),
            options: options.clone(),
            step: 0,
            curve: Vec::new(),
            samples: (all.len(), held_out.len()),
            seconds: 0.0,
            tokens: 0,
            seen: 0,
        };
        let mut trainer = Self { model, train: all, held_out, dir: dir.to_path_buf(), state: fresh };
        trainer.resume()?;
        Ok((trainer, tokenizer, template))
    }

    /// Pick up the checkpoint in `dir`, if there is one.
    fn resume(&mut self) -> Result<(), FinetuneError> {
        let state_path = self.dir.join(STATE);
        if !state_path.exists() {
            return Ok(());
        }
        let text = std::fs::read_to_string(&state_path).map_err(|e| file_error(&state_path, e))?;
        let saved: TrainState = serde_json::from_str(&text).map_err(|e| file_error(&state_path, e))?;
        if saved.base != self.state.base || saved.options.lora != self.state.options.lora {
            return Err(file_error(
                &state_path,
                "a checkpoint of another base model or adapter shape: use another --out or remove it",
            ));
        }
        let adapters_path = self.dir.join(ADAPTERS);
        let tensors = candle_core::safetensors::load(&adapters_path, &candle_core::Device::Cpu)
            .map_err(|e| file_error(&adapters_path, e))?;
        for (name, adapter) in self.model.adapters() {
            for (part, var) in [("a", &adapter.a), ("b", &adapter.b)] {
                let key = format!("{name}.lora_{part}");
                let t = tensors.get(&key).ok_or_else(|| file_error(&adapters_path, format!("no tensor {key}")))?;
                var.set(t).map_err(|e| file_error(&adapters_path, format!("{key}: {e}")))?;
            }
        }
        self.state = TrainState { options: self.state.options.clone(), samples: self.state.samples, ..saved };
        Ok(())
    }

    /// Write the adapters and the state (each atomically: a crash leaves the previous one).
    pub fn save(&self) -> Result<(), FinetuneError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| file_error(&self.dir, e))?;
        let mut tensors = std::collections::HashMap::new();
        for (name, adapter) in self.model.adapters() {
            tensors.insert(format!("{name}.lora_a"), adapter.a.as_tensor().clone());
            tensors.insert(format!("{name}.lora_b"), adapter.b.as_tensor().clone());
        }
        let adapters = self.dir.join(ADAPTERS);
        let partial = self.dir.join(format!("{ADAPTERS}.partial"));
        candle_core::safetensors::save(&tensors, &partial).map_err(|e| file_error(&partial, e))?;
        std::fs::rename(&partial, &adapters).map_err(|e| file_error(&adapters, e))?;
        let text = serde_json::to_string_pretty(&self.state).expect("the state serializes") + "\n";
        crate::eval::write_atomic(&self.dir.join(STATE), text.as_bytes())
            .map_err(|e| file_error(&self.dir.join(STATE), e))
    }

    /// Mean loss over the held-out samples (`None` when none are held out).
    pub fn held_out_loss(&self) -> Result<Option<f64>, FinetuneError> {
        if self.held_out.is_empty() {
            return Ok(None);
        }
        let all: Vec<&Tokenized> = self.held_out.iter().collect();
        let shared = self.model.prefix(&all[0].tokens[..shared_prompt(&all)])?;
        let mut sum = 0.0;
        for t in &self.held_out {
            sum += f64::from(self.model.loss_after(&shared, &t.tokens, t.from)?.detach().to_scalar::<f32>()?);
        }
        Ok(Some(sum / self.held_out.len() as f64))
    }

    /// The loss of one optimizer step's samples (their mean) and its gradients on the
    /// adapters: the prompt the samples share fed once, each sample's graph dropped after its
    /// backward pass (so memory stays that of one sample).
    fn batch_gradients(&self, batch: &[&Tokenized]) -> Result<(f64, GradStore), FinetuneError> {
        let shared = self.model.prefix(&batch[0].tokens[..shared_prompt(batch)])?;
        let vars = self.model.vars();
        let mut total = GradStore::default();
        let mut loss_sum = 0.0;
        for t in batch {
            let loss = self.model.loss_after(&shared, &t.tokens, t.from)?;
            loss_sum += f64::from(loss.to_scalar::<f32>()?);
            let grads = (loss / batch.len() as f64)?.backward()?;
            for var in &vars {
                if let Some(g) = grads.get(var.as_tensor()) {
                    let sum = match total.get(var.as_tensor()) {
                        Some(before) => (before + g)?,
                        None => g.clone(),
                    };
                    total.insert(var.as_tensor(), sum);
                }
            }
        }
        Ok((loss_sum / batch.len() as f64, total))
    }

    /// The total optimizer steps this run makes.
    pub fn total_steps(&self) -> usize {
        let by_epochs = self.state.options.epochs * self.train.len().div_ceil(self.batch_size());
        match self.state.options.max_steps {
            0 => by_epochs,
            n => n.min(by_epochs),
        }
    }

    /// Train from where the state is to the end (or until `stop` says so), checkpointing as
    /// the options say and at the end.
    pub fn train(&mut self, progress: &mut dyn TrainProgress, stop: &dyn Fn() -> bool) -> Result<(), FinetuneError> {
        let o = self.state.options.clone();
        let params = candle_nn::ParamsAdamW { lr: o.learning_rate, weight_decay: 0.0, ..Default::default() };
        let mut optimizer = candle_nn::AdamW::new(self.model.vars(), params)?;
        if self.state.curve.is_empty() {
            let held_out = self.held_out_loss()?;
            self.state.curve.push(LossPoint { step: 0, train: None, held_out });
        }
        let total = self.total_steps();
        let (mut since, mut sum) = (0usize, 0.0f64);
        // Sample order: a fresh shuffle per epoch, the same for the same seed and epoch (so a
        // resumed run goes on where it stopped).
        let shuffled = |epoch: usize| {
            let mut order: Vec<usize> = (0..self.train.len()).collect();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(o.seed.wrapping_add(epoch as u64 + 1)));
            order
        };
        let n = self.train.len();
        let mut epoch = self.state.seen / n;
        let mut order = shuffled(epoch);
        while self.state.step < total && !stop() {
            // The step's samples: the next ones of the epoch's order (a batch does not run
            // over the end of an epoch).
            if self.state.seen / n != epoch {
                epoch = self.state.seen / n;
                order = shuffled(epoch);
            }
            let at = self.state.seen % n;
            let batch: Vec<&Tokenized> =
                order[at..(at + self.batch_size()).min(n)].iter().map(|&i| &self.train[i]).collect();
            let started = std::time::Instant::now();
            let (value, grads) = self.batch_gradients(&batch)?;
            optimizer.step(&grads)?;
            self.state.step += 1;
            self.state.seen += batch.len();
            self.state.tokens += batch.iter().map(|t| t.tokens.len() - t.from).sum::<usize>();
            self.state.seconds += started.elapsed().as_secs_f64();
            since += 1;
            sum += value;
            progress.step(value, &self.state);
            let last = self.state.step == total || stop();
            if self.state.step.is_multiple_of(o.checkpoint_every.max(1)) || last {
                let held_out = self.held_out_loss()?;
                let train = Some(sum / since.max(1) as f64);
                self.state.curve.push(LossPoint { step: self.state.step, train, held_out });
                (since, sum) = (0, 0.0);
                self.save()?;
                progress.checkpoint(&self.state);
            }
        }
        Ok(())
    }

    /// Samples per optimizer step (at least one).
    pub fn batch_size(&self) -> usize {
        self.state.options.batch.max(1)
    }

    /// The training samples, tokenized (for tests and reports).
    pub fn train_samples(&self) -> &[Tokenized] {
        &self.train
    }
}

/// How many tokens every sample of `samples` starts with before its reply's last prompt
/// position: what one [`LoraModel::prefix`] can feed for all of them.
fn shared_prompt(samples: &[&Tokenized]) -> usize {
    let first = &samples[0].tokens;
    samples.iter().fold(samples[0].from - 1, |len, t| {
        let same = first.iter().zip(&t.tokens).take_while(|(a, b)| a == b).count();
        len.min(same).min(t.from - 1)
    })
}
