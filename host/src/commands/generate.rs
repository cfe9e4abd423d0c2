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
    /// worked examples (the decisive step of each, and the one after) as a bank. `run --bank
    /// FILE` and `eval --bank FILE` retrieve from it; the default bank is this command's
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
