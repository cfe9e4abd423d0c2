//! `lightplanner finetune`: LoRA on a local GGUF base with the samples of `lightplanner
//! dataset`, then the merged model written into the model cache and registered there.

use anyhow::{Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lightplanner::finetune::lora::{LoraConfig, Target};
use lightplanner::finetune::{TrainOptions, TrainProgress, TrainState, Trainer, read_samples};
use lightplanner::llm::registry;
use lightplanner::model::ModelSpec;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

/// Arguments of `finetune`.
#[derive(Debug, Args)]
pub struct FinetuneArgs {
    /// The base model: a registry name (pulled if needed) or gguf:PATH.
    #[arg(long)]
    model: String,
    /// The samples (`lightplanner dataset --out FILE`).
    #[arg(long)]
    data: PathBuf,
    /// Name of the result: the merged GGUF is written to the model cache as NAME.gguf and
    /// registered there, so `--model NAME` runs it (a name the registry has is refused).
    #[arg(long)]
    out: String,
    /// Adapter rank.
    #[arg(long, default_value_t = 8)]
    rank: usize,
    /// Adapter scale numerator (the output is scaled by alpha / rank).
    #[arg(long, default_value_t = 16.0)]
    alpha: f64,
    /// The projections that get an adapter, in every layer (q, k, v, o, gate, up, down).
    #[arg(long, value_delimiter = ',', default_value = "q,k,v,o")]
    targets: Vec<Target>,
    /// AdamW learning rate.
    #[arg(long, default_value_t = 2e-4)]
    lr: f64,
    /// Passes over the training samples.
    #[arg(long, default_value_t = 1)]
    epochs: usize,
    /// Samples per optimizer step, their gradients averaged. The prompt they share (the system
    /// text and the tools) is fed once per step, so a batch of 8 costs far less than 8 steps.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Stop after this many optimizer steps (--batch samples each); 0: the epochs decide.
    #[arg(long, default_value_t = 0)]
    max_steps: usize,
    /// Share of the samples held out for the held-out loss.
    #[arg(long, default_value_t = 0.1)]
    holdout: f64,
    /// Seed of the split, the order and the adapters' start.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Optimizer steps between checkpoints and held-out evaluations.
    #[arg(long, default_value_t = 25)]
    checkpoint_every: usize,
    /// Samples longer than this many tokens are left out (SmolLM2's samples of
    /// `dataset --examples 0` run 1,700 to 3,000 tokens: at 2,048 three in four were left out).
    #[arg(long, default_value_t = 4096)]
    max_tokens: usize,
    /// Where checkpoints go (default: the model cache's finetune/NAME/); running the same
    /// command again resumes from the last one.
    #[arg(long)]
    checkpoints: Option<PathBuf>,
    /// Print the final state (loss curves, counts, time) as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// The progress bar: loss, tokens per second, ETA.
struct Bar(ProgressBar);

impl TrainProgress for Bar {
    fn step(&mut self, loss: f64, state: &TrainState) {
        self.0.set_position(state.step as u64);
        let rate = state.tokens as f64 / state.seconds.max(1e-9);
        self.0.set_message(format!("loss {loss:.3}, {} samples, {rate:.0} reply tok/s", state.seen));
    }

    fn checkpoint(&mut self, state: &TrainState) {
        if let Some(point) = state.curve.last() {
            let held = point.held_out.map_or(String::new(), |h| format!(", held-out {h:.3}"));
            let rate = state.tokens as f64 / state.seconds.max(1e-9);
            let line = format!(
                "step {} ({} samples): train {:.3}{held}, {:.0} s, {rate:.1} reply tok/s",
                point.step,
                state.seen,
                point.train.unwrap_or(f64::NAN),
                state.seconds
            );
            // A bar on a terminal; a line per checkpoint in a log.
            if self.0.is_hidden() { eprintln!("{line}") } else { self.0.println(line) }
        }
    }
}

/// `lightplanner finetune`.
pub fn run(args: FinetuneArgs) -> Result<ExitCode> {
    if registry::builtin_entries().contains_key(&args.out) {
        bail!("--out {}: a built-in model has that name; choose another", args.out);
    }
    if !(0.0..1.0).contains(&args.holdout) {
        bail!("--holdout {}: a share in [0, 1) is needed", args.holdout);
    }
    if args.batch == 0 {
        bail!("--batch must be at least 1");
    }
    if args.rank == 0 || args.targets.is_empty() {
        bail!("--rank must be at least 1 and --targets must name a projection");
    }
    let base = match args.model.parse::<ModelSpec>()? {
        ModelSpec::Gguf(path) => path,
        ModelSpec::Registry(name) => super::model::pull(&name)?,
        _ => bail!("--model {}: a registry name or gguf:PATH is needed (a local GGUF base)", args.model),
    };
    let samples = read_samples(&args.data)?;
    let checkpoints =
        args.checkpoints.clone().unwrap_or_else(|| registry::cache_dir().join("finetune").join(&args.out));
    let options = TrainOptions {
        lora: LoraConfig { rank: args.rank, alpha: args.alpha, targets: args.targets.clone() },
        learning_rate: args.lr,
        epochs: args.epochs,
        holdout: args.holdout,
        seed: args.seed,
        checkpoint_every: args.checkpoint_every,
        max_steps: args.max_steps,
        max_tokens: args.max_tokens,
        batch: args.batch,
    };
    eprintln!("loading {} and {} samples ...", base.display(), samples.len());
    let (mut trainer, _, _) = Trainer::new(&base, &samples, options, &checkpoints)?;
    let (train, held) = trainer.state.samples;
    let total = trainer.total_steps();
    if trainer.state.step > 0 {
        eprintln!("resuming at step {} of {total} from {}", trainer.state.step, checkpoints.display());
    }
    eprintln!("{train} training samples, {held} held out; {total} steps; checkpoints in {}", checkpoints.display());
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps, {elapsed} elapsed, ETA {eta} {msg}")
            .expect("valid template"),
    );
    bar.set_position(trainer.state.step as u64);
    let stop = super::terminal::stop_on_ctrl_c("stopping after this step; run the same command again to resume");
    let mut progress = Bar(bar);
    trainer.train(&mut progress, &|| stop.load(Ordering::Relaxed))?;
    progress.0.finish_and_clear();
    let plot = checkpoints.join("loss.svg");
    lightplanner::finetune::plot::loss_curves(
        &trainer.state.curve,
        &format!("{} on {}", args.out, args.data.display()),
        &plot,
    )?;
    if trainer.state.step < total {
        eprintln!("stopped at step {} of {total}; the checkpoint is in {}", trainer.state.step, checkpoints.display());
        return Ok(ExitCode::from(1));
    }
    let out = registry::cache_dir().join(format!("{}.gguf", args.out));
    lightplanner::finetune::export::write_merged(&trainer.model, &base, &out, &args.out)?;
    let examples = trained_examples(&samples);
    let description = format!(
        "{} fine-tuned by lightplanner finetune on {} ({} steps, LoRA rank {}); {} in its prompt",
        base.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        args.data.display(),
        trainer.state.step,
        args.rank,
        match examples {
            0 => "no worked examples".to_string(),
            1 => "1 worked example".to_string(),
            k => format!("{k} worked examples"),
        }
    );
    registry::register_local(&args.out, &out, &description, Some(examples))
        .map_err(|e| anyhow::anyhow!("registering the model: {e}"))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&trainer.state)?);
    }
    let first = trainer.state.curve.first().and_then(|p| p.held_out);
    let last = trainer.state.curve.last().and_then(|p| p.held_out);
    eprintln!(
        "{} steps in {:.0} s ({} reply tokens); held-out loss {} -> {}; loss curves in {}",
        trainer.state.step,
        trainer.state.seconds,
        trainer.state.tokens,
        first.map_or("-".into(), |v| format!("{v:.3}")),
        last.map_or("-".into(), |v| format!("{v:.3}")),
        plot.display()
    );
    eprintln!("wrote {} (registered as '{}': --model {})", out.display(), args.out, args.out);
    Ok(ExitCode::SUCCESS)
}

/// The worked examples per prompt the samples were made with (`dataset --examples K`): the
/// profile the registered model is run with, so inference shows what training showed.
fn trained_examples(samples: &[lightplanner::generate::dataset::Sample]) -> usize {
    samples
        .iter()
        .flat_map(|s| s.messages.iter().filter(|m| m.role == "user"))
        .map(|m| lightplanner::examples::shown_in(&m.content))
        .max()
        .unwrap_or(0)
}
