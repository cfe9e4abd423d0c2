//! Models behind one trait, so the planner does not care where the next reply comes from:
//! `scripted` (the simulator's oracle), `replay:PATH` (a recorded trace's replies, for
//! byte-identical reruns), `openai:URL[#model]` (any OpenAI-compatible chat endpoint), and the
//! local candle models (`gguf:PATH` or a registry name, see [`crate::llm`]). [`open`] is the
//! one place a `--model` spec becomes a model, for every command.

pub mod chat;
pub mod local;
pub mod openai;
pub mod replay;
pub mod scripted;

pub use crate::llm::constrain::ConstraintStats;
use crate::llm::registry::{self, Dialect, Progress};
use crate::llm::weights::WeightLayout;
use crate::llm::{GenerateOptions, LocalModel};
use crate::memory::StepRecord;
use crate::oracle::SimTruth;
use crate::robot::Robot;
use crate::task::Task;
use chat::{ChatTemplate, Message};
use serde_json::Value;
use std::path::PathBuf;

/// What a model is asked at one step.
pub struct Request<'a> {
    /// 1-based step (a plan: the step it comes before).
    pub step: usize,
    /// What the reply is: a step (reasoning and one action) or the plan written first.
    pub purpose: Purpose,
    /// The chat so far (system first).
    pub messages: &'a [Message],
    /// The functions, OpenAI tools format.
    pub tools: &'a [Value],
    /// The chat rendered through the chat template (what a local model tokenizes).
    pub rendered: &'a str,
    /// Every step so far, for models that read structure rather than text (`scripted`).
    pub history: &'a [StepRecord],
    /// The step grammar (Lark, `planner::grammar`) the reply must follow, for models that
    /// [`Model::constrains`]; `None`: unconstrained.
    pub grammar: Option<&'a str>,
    /// For `--choose score`: per skill the feasible calls' argument texts, and how few must
    /// remain for the model to choose among them by likelihood; `None`: greedy.
    pub choices: Option<(&'a crate::llm::Choices, usize)>,
}

/// What a request asks the model to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Purpose {
    /// One planning step: the reasoning lines and one action.
    #[default]
    Step,
    /// The plan, before the first action or after the model asked to re-plan
    /// (`planner::plan`).
    Plan,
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
    pub constraint: Option<ConstraintStats>,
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
    /// The step grammar failed part way through a reply (the grammar engine ran out of its
    /// limits on one token mask): the model itself is fine, so the planner asks again under
    /// a plainer grammar rather than ending the episode.
    #[error("{0}")]
    Grammar(String),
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

/// A borrowed model is a model: the planner takes `&mut dyn Model` whether the model lives for
/// one task or for the process.
impl<M: Model + ?Sized> Model for &mut M {
    fn spec(&self) -> String {
        (**self).spec()
    }
    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        (**self).generate(request, on_token)
    }
    fn constrains(&self) -> bool {
        (**self).constrains()
    }
    fn reference_dialect(&self) -> bool {
        (**self).reference_dialect()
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
        if registry::entries().contains_key(spec) {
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
        let names: Vec<String> = registry::entries().into_keys().collect();
        Err(bad(&format!(
            "expected scripted, replay:PATH, gguf:PATH, openai:URL[#model] or a registry name ({})",
            names.join(", ")
        )))
    }
}

/// How a local model runs and generates (`--threads`, `--context`, `--weights`, `--draft`...).
#[derive(Debug, Clone)]
pub struct LocalOptions {
    /// Threads for inference (`None`: all cores). The first load in a process fixes it.
    pub threads: Option<usize>,
    /// Context-size limit in tokens.
    pub context: usize,
    /// How the weights are held.
    pub weights: WeightLayout,
    /// What drafts tokens for speculative decoding: a smaller model with the same tokenizer,
    /// or `lookup` (the prompt itself).
    pub draft: Option<String>,
    /// Tokens the draft proposes per round.
    pub lookahead: usize,
    /// Generation settings (reply budget, temperature, seed).
    pub generate: GenerateOptions,
    /// Where prompt prefixes are kept across processes (`--prefix-cache`); `None`: nowhere.
    pub prefix_cache: Option<PathBuf>,
}

impl Default for LocalOptions {
    fn default() -> Self {
        Self {
            threads: None,
            context: crate::llm::DEFAULT_CONTEXT,
            weights: WeightLayout::Mapped,
            draft: None,
            lookahead: crate::llm::speculative::DRAFT_LOOKAHEAD,
            generate: GenerateOptions::default(),
            prefix_cache: None,
        }
    }
}

/// Everything [`open`] may need besides the spec.
#[derive(Debug, Clone, Default)]
pub struct OpenOptions {
    /// For local models.
    pub local: LocalOptions,
    /// For `openai:` endpoints.
    pub openai: openai::OpenAiOptions,
    /// A chat template file overriding the model's own (a `tokenizer_config.json` or Jinja).
    pub chat_template: Option<PathBuf>,
}

/// A `--model` spec opened once, for as many tasks as a command runs: a model that lives for
/// the process (local, remote), or the oracle, which is made per task because it reads that
/// task's plan and world.
pub struct Source {
    kind: SourceKind,
    template: ChatTemplate,
}

enum SourceKind {
    Shared(Box<dyn Model>),
    Scripted,
    Replay(Option<replay::ReplayModel>),
}

impl Source {
    /// The chat template prompts are rendered with: the model's own (GGUF metadata) unless
    /// [`OpenOptions::chat_template`] names one, else the built-in ChatML.
    pub fn template(&self) -> &ChatTemplate {
        &self.template
    }

    /// Whether this is the scripted oracle (it needs a task with a reference plan).
    pub fn is_scripted(&self) -> bool {
        matches!(self.kind, SourceKind::Scripted)
    }

    /// The model that plans `task` on `robot`: the shared one, a fresh oracle for this task, or
    /// the trace's replies (one run only).
    pub fn for_task<'s>(&'s mut self, task: &'s Task, robot: &'s Robot) -> Result<Box<dyn Model + 's>, ModelError> {
        match &mut self.kind {
            SourceKind::Shared(model) => Ok(Box::new(model.as_mut())),
            SourceKind::Scripted => {
                if task.spec.plan.is_empty() {
                    return Err(ModelError::Failed(
                        "the scripted model needs a task with a reference plan (a task file or a built-in task)".into(),
                    ));
                }
                Ok(Box::new(scripted::ScriptedModel::new(task, Box::new(SimTruth(robot)))))
            }
            SourceKind::Replay(replay) => replay
                .take()
                .map(|m| Box::new(m) as Box<dyn Model + 's>)
                .ok_or_else(|| ModelError::Failed("a replay: trace holds the replies of one run".into())),
        }
    }
}

/// Open `spec` as `options` say, pulling a registry model into the cache on first use (with
/// `progress`). Every command that plans goes through here.
pub fn open(spec: &ModelSpec, options: &OpenOptions, progress: &mut dyn Progress) -> Result<Source, ModelError> {
    let fail = |e: &dyn std::fmt::Display| ModelError::Failed(e.to_string());
    let given = options.chat_template.as_deref().map(ChatTemplate::from_file).transpose().map_err(|e| fail(&e))?;
    let (kind, own) = match spec {
        ModelSpec::Scripted => (SourceKind::Scripted, None),
        ModelSpec::Replay(path) => (SourceKind::Replay(Some(replay::ReplayModel::open(path)?)), None),
        ModelSpec::OpenAi { url, model } => {
            let model = openai::OpenAiModel::new(url, model.clone(), options.openai.clone());
            (SourceKind::Shared(Box::new(model)), None)
        }
        ModelSpec::Gguf(_) | ModelSpec::Registry(_) => {
            let main = open_local(spec, &options.local, progress)?;
            let own = Some(local::template_of(&main).map_err(|e| fail(&e))?);
            let model: Box<dyn Model> = match &options.local.draft {
                None => Box::new(main),
                Some(draft) if draft == crate::llm::speculative::LOOKUP_SPEC => {
                    Box::new(crate::llm::speculative::Speculative::lookup(main, options.local.lookahead))
                }
                Some(draft) => {
                    let draft_spec: ModelSpec = draft.parse()?;
                    let draft = open_local(&draft_spec, &options.local, progress)?;
                    let pair = crate::llm::speculative::Speculative::new(main, draft, options.local.lookahead);
                    Box::new(pair.map_err(|e| ModelError::Failed(format!("--draft: {e}")))?)
                }
            };
            (SourceKind::Shared(model), own)
        }
    };
    Ok(Source { kind, template: given.or(own).unwrap_or_else(ChatTemplate::chatml) })
}

/// Load a local model (`gguf:PATH` or a registry name, pulled when missing).
pub fn open_local(
    spec: &ModelSpec,
    options: &LocalOptions,
    progress: &mut dyn Progress,
) -> Result<LocalModel, ModelError> {
    let fail = |e: &dyn std::fmt::Display| ModelError::Failed(e.to_string());
    if let Some(threads) = options.threads {
        if threads == 0 {
            return Err(ModelError::Spec { spec: format!("{spec:?}"), reason: "--threads must be at least 1".into() });
        }
        // candle's matmul pool reads these once, when first used (which is after this point).
        // SAFETY: no other thread of this process reads or writes the environment while the
        // model is being set up.
        unsafe {
            std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
            std::env::set_var("CANDLE_NUM_THREADS", threads.to_string());
        }
        let _ = rayon::ThreadPoolBuilder::new().num_threads(threads).build_global();
    }
    let (path, name) = match spec {
        ModelSpec::Gguf(path) => (path.clone(), format!("gguf:{}", path.display())),
        ModelSpec::Registry(name) => (registry::pull(name, progress).map_err(|e| fail(&e))?, name.clone()),
        other => return Err(ModelError::Spec { spec: format!("{other:?}"), reason: "not a local model".into() }),
    };
    progress.note(&format!("loading {} ...", path.display()));
    let mut model = LocalModel::load(&path, &name, options.context, options.weights)
        .map_err(|e| ModelError::Failed(format!("cannot load model '{name}': {e}")))?;
    model.reference_dialect = registry::entries().get(&name).is_some_and(|e| e.dialect == Dialect::Reference);
    model.options = options.generate.clone();
    if let Some(dir) = &options.prefix_cache
        && let Err(e) = model.use_prefix_store(dir, None)
    {
        tracing::warn!("prefix cache {}: {e}; prompts are prefilled in full", dir.display());
    }
    Ok(model)
}
