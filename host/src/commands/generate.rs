//! `lightplanner generate-tasks` and `lightplanner bank build`: tasks over random scenes, and
//! the bank of worked examples made from them.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// What the committed default bank was built with (`tasks/bank/bank.json`); a test rebuilds it
/// with these and compares.
pub const BANK_COUNT: usize = 144;
/// The seed of the default bank.
pub const BANK_SEED: u64 = 1;

/// Arguments of `generate-tasks`.
#[derive(Debug, Args)]
pub struct GenerateArgs {
    /// How many tasks.
    #[arg(long, default_value_t = 24)]
    count: usize,
    /// Seed: the same seed gives the same tasks and scenes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Folder for the task files (scenes go to its `scenes/`); run them with
    /// `lightplanner eval --suite DIR`.
    #[arg(long)]
    out: PathBuf,
    /// Print one JSON object per task.
    #[arg(long)]
    json: bool,
}

/// `bank` subcommands.
#[derive(Debug, Subcommand)]
pub enum BankCommand {
    /// Generate tasks, solve them with the scripted model through the planner, and write the
    /// worked examples (the first step of each, the decisive step and the one after, the
    /// completing step and the finish) as a bank. `run --bank FILE` and `eval --bank FILE`
    /// retrieve from it; the default bank is this command's
    /// output at its default arguments, committed as tasks/bank/bank.json.
    Build {
        /// How many tasks to generate (some yield no example).
        #[arg(long, default_value_t = BANK_COUNT)]
        count: usize,
        /// Seed of the tasks.
        #[arg(long, default_value_t = BANK_SEED)]
        seed: u64,
        /// Where to write the bank.
        #[arg(long, default_value = "tasks/bank/bank.json")]
        out: PathBuf,
    },
    /// Print the worked examples a task would be shown: the K most like its instruction.
    ///
    /// Example: lightplanner bank nearest "Pick up the largest block."
    Nearest {
        /// The instruction (or a built-in task's name).
        instruction: String,
        /// How many.
        #[arg(long, default_value_t = lightplanner::planner::DEFAULT_EXAMPLES)]
        examples: usize,
        /// The bank (default: the built-in one).
        #[arg(long)]
        bank: Option<PathBuf>,
    },
}

/// `lightplanner generate-tasks`.
pub fn generate(args: GenerateArgs) -> Result<ExitCode> {
    let made = lightplanner::generate::generate(args.count, args.seed, &args.out)?;
    for g in &made {
        if args.json {
            let row = serde_json::json!({
                "name": g.task.name(), "template": g.template, "category": g.task.spec.category,
                "length": g.task.length(), "instruction": g.task.spec.instruction,
            });
            println!("{row}");
        } else {
            println!("{:44} {:12} {:>2}  {}", g.task.name(), g.template, g.task.length(), g.task.spec.instruction);
        }
    }
    eprintln!("{} tasks in {}", made.len(), args.out.display());
    Ok(ExitCode::SUCCESS)
}

/// `lightplanner bank ...`.
pub fn bank(command: BankCommand) -> Result<ExitCode> {
    let (count, seed, out) = match command {
        BankCommand::Build { count, seed, out } => (count, seed, out),
        BankCommand::Nearest { instruction, examples, bank } => {
            let bank = match bank {
                Some(path) => super::model::open_bank(&path)?,
                None => std::sync::Arc::new(lightplanner::examples::Bank::builtin()?),
            };
            let instruction = lightplanner::task::Task::load(&instruction).map_or(instruction, |t| t.spec.instruction);
            print!("{}", lightplanner::examples::render(&bank.nearest(&instruction, examples)));
            return Ok(ExitCode::SUCCESS);
        }
    };
    let work = tempfile_dir()?;
    let bank = lightplanner::generate::bank::build(count, seed, &work);
    let _ = std::fs::remove_dir_all(&work);
    let bank = bank?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let text = serde_json::to_string_pretty(&bank)? + "\n";
    lightplanner::eval::write_atomic(&out, text.as_bytes())?;
    eprintln!("{} worked examples from {count} generated tasks in {}", bank.examples.len(), out.display());
    Ok(ExitCode::SUCCESS)
}

fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("lightplanner-bank-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}

/// Arguments of `dataset`.
#[derive(Debug, Args)]
pub struct DatasetArgs {
    /// The robot the episodes run on (a built-in profile or a path); its packs must have the
    /// tabletop skills the generated tasks use.
    #[arg(long, default_value = "ur3-tabletop")]
    robot: String,
    /// Episodes: one generated task each, run once by the oracle through the planner.
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    /// Seed of the tasks, trial seeds and faults: the same seed writes the same file.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Share of the episodes with one injected fault (empty detection, missed grasp, slipped
    /// handle, refused call), so the model learns to read feedback and recover.
    #[arg(long, default_value_t = 0.3)]
    faults: f64,
    /// Worked examples in each sample's prompt (0: none, the short profile; a model trained on
    /// it runs with `--examples off`).
    #[arg(long, default_value_t = 0)]
    examples: usize,
    /// A template's weight in the rotation episodes are drawn from, as NAME=W (repeatable; the
    /// others keep 1, 0 leaves one out): e.g. `--weight two-moves=4 --weight by-size=2` for a
    /// model that fails two-part and comparison tasks. Names: the bank's templates and
    /// `two-moves`.
    #[arg(long = "weight", value_name = "NAME=W", value_parser = parse_weight)]
    weights: Vec<(String, u32)>,
    /// The JSONL file to write (OpenAI fine-tuning shape: `messages`, `tools` per line).
    #[arg(long)]
    out: PathBuf,
    /// Print the counts as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn parse_weight(text: &str) -> Result<(String, u32), String> {
    let (name, weight) = text.split_once('=').ok_or_else(|| format!("`{text}`: NAME=W is needed"))?;
    let weight = weight.trim().parse().map_err(|_| format!("`{text}`: the weight must be a whole number"))?;
    Ok((name.trim().to_string(), weight))
}

/// `lightplanner dataset`.
pub fn dataset(args: DatasetArgs) -> Result<ExitCode> {
    use lightplanner::generate::dataset::{DatasetOptions, Stats, episodes};
    use std::io::Write;
    if !(0.0..=1.0).contains(&args.faults) {
        anyhow::bail!("--faults {}: a share between 0 and 1 is needed", args.faults);
    }
    let options = DatasetOptions {
        robot: args.robot.clone(),
        episodes: args.episodes,
        seed: args.seed,
        fault_share: args.faults,
        examples: args.examples,
        templates: lightplanner::generate::templates::weighted(&args.weights)
            .map_err(|e| anyhow::anyhow!("--weight: {e}"))?,
    };
    // Written beside the target and renamed at the end: an interrupted run leaves no half file.
    let partial = args.out.with_extension("jsonl.partial");
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let file = std::fs::File::create(&partial).with_context(|| format!("cannot write {}", partial.display()))?;
    let mut writer = std::io::BufWriter::new(file);
    let work = tempfile_dir()?;
    eprintln!("generating {} tasks (each proven by the oracle) ...", args.episodes);
    let bar = indicatif::ProgressBar::new(args.episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes, {elapsed} elapsed, ETA {eta} {msg}")
            .expect("valid template"),
    );
    let mut stats = Stats::default();
    let mut write_error = None;
    let made = episodes(&options, &work, |episode| {
        stats.add(episode);
        bar.inc(1);
        bar.set_message(format!("{} samples", stats.samples));
        if episode.success {
            for step in &episode.samples {
                let line = serde_json::to_string(&step.sample).expect("a sample serializes");
                if let Err(e) = writeln!(writer, "{line}") {
                    write_error.get_or_insert(e);
                }
            }
        }
        Ok(())
    });
    bar.finish_and_clear();
    let _ = std::fs::remove_dir_all(&work);
    made?;
    if let Some(e) = write_error {
        return Err(anyhow::anyhow!("cannot write {}: {e}", partial.display()));
    }
    writer.flush().with_context(|| format!("cannot write {}", partial.display()))?;
    drop(writer);
    std::fs::rename(&partial, &args.out).with_context(|| format!("cannot move the data to {}", args.out.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&stats)?);
    }
    let faults: Vec<String> = stats.faults.iter().map(|(k, n)| format!("{n} {k}")).collect();
    eprintln!(
        "{} samples ({} after a fault) from {} of {} episodes in {}; faults: {}",
        stats.samples,
        stats.recovery_samples,
        stats.successful,
        stats.episodes,
        args.out.display(),
        if faults.is_empty() { "none".to_string() } else { faults.join(", ") }
    );
    Ok(ExitCode::SUCCESS)
}
