//! `lightplanner bench llm`: the local model's prefill and decode speed (tokens/s, median of
//! several runs), peak RSS, and the per-step planning latency over a 7-step task with and
//! without the prefix KV cache (each step: its prompt's prefill, then a fixed 64-token decode,
//! so steps are comparable), and what a verifying pass of speculative decoding costs: one
//! forward pass over n tokens with every position's logits, against a decode step.

use super::stats::median;
use anyhow::{Context, Result, bail};
use clap::Args;
use lightplanner::eval::peak_rss_mib;
use lightplanner::llm::LocalModel;
use lightplanner::model::scripted::ScriptedModel;
use lightplanner::oracle::SimTruth;
use lightplanner::planner::{Observer, Planner, RunOptions};
use lightplanner::task::Task;
use lightplanner::trace::Event;
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `bench llm`.
#[derive(Debug, Args)]
pub struct LlmArgs {
    /// A registry name or gguf:PATH.
    #[arg(long, default_value = "qwen2.5-coder-1.5b-instruct")]
    model: String,
    #[command(flatten)]
    local: crate::commands::model::LocalArgs,
    /// Runs per figure (the median is reported).
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Prompt tokens for the prefill figure.
    #[arg(long, default_value_t = 512)]
    prefill_tokens: usize,
    /// Tokens for the decode figure.
    #[arg(long, default_value_t = 32)]
    decode_tokens: usize,
    /// The task whose prompts the per-step latency uses.
    #[arg(long, default_value = "green-in-box-blue-on-red")]
    task: String,
    /// Token counts of the verifying-pass figure (each timed after the decode figure's
    /// context, then rolled back; 1 is a plain decode step).
    #[arg(long, value_delimiter = ',', default_values_t = [1, 2, 3, 4, 5, 6, 8])]
    verify_tokens: Vec<usize>,
    /// Passes per verifying-pass figure (the median is reported).
    #[arg(long, default_value_t = 5)]
    verify_runs: usize,
    /// Skip the per-step series without the prefix cache (the slow half of the benchmark).
    #[arg(long)]
    cached_only: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Collects the rendered prompt of each step.
struct Prompts(Vec<String>);

impl Observer for Prompts {
    fn event(&mut self, event: &Event) {
        if let Event::Prompt { text: Some(text), .. } = event {
            self.0.push(text.clone());
        }
    }
}

/// Decode `n` tokens greedily after `logits`, ignoring end tokens; milliseconds.
fn decode_fixed(model: &mut LocalModel, mut logits: candle_core::Tensor, n: usize) -> Result<f64> {
    let started = Instant::now();
    for _ in 0..n {
        let token = lightplanner::llm::forward::argmax(&logits)?;
        logits = model.step(token)?;
    }
    Ok(started.elapsed().as_secs_f64() * 1e3)
}

/// `bench llm`.
pub fn run(args: LlmArgs) -> Result<ExitCode> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let mut model = crate::commands::model::open_local(&args.model, &args.local)?;
    let threads = candle_core::utils::get_num_threads();
    let template = lightplanner::model::local::template_of(&model)?;

    // The step prompts of a real task, rendered with the model's own template.
    let task = Task::load(&args.task)?;
    let robot = task.sim_robot("ur3-tabletop", 0)?;
    let mut scripted = ScriptedModel::new(&task, Box::new(SimTruth(&robot)));
    let options = RunOptions { trace_prompts: true, ..RunOptions::defaults(&task, template, 0, "ur3-tabletop") };
    let mut prompts = Prompts(Vec::new());
    Planner::new(&robot, &task, options, None).run(&mut scripted, &mut prompts)?;
    let steps: Vec<Vec<u32>> = prompts.0.iter().take(7).map(|p| model.tokenizer.encode(p)).collect::<Result<_, _>>()?;
    if steps.len() < 7 {
        bail!("task '{}' has only {} steps; pick one of 7 or more", args.task, steps.len());
    }

    // Prefill and decode speed on a prompt of the requested length.
    let base = steps.last().context("no prompt")?.clone();
    let prompt: Vec<u32> = base.iter().cycle().take(args.prefill_tokens).copied().collect();
    let (mut prefill, mut decode) = (Vec::new(), Vec::new());
    for _ in 0..args.runs {
        model.clear_cache();
        let started = Instant::now();
        let (logits, _) = model.prefill(&prompt)?;
        prefill.push(prompt.len() as f64 / started.elapsed().as_secs_f64());
        let ms = decode_fixed(&mut model, logits, args.decode_tokens)?;
        decode.push(args.decode_tokens as f64 / (ms / 1e3));
    }

    // The verifying pass: n tokens after the context above, every position's logits.
    let context = model.cached_tokens();
    let mut verify = Vec::new();
    for &n in &args.verify_tokens {
        let fed: Vec<u32> = base.iter().cycle().take(n.max(1)).copied().collect();
        let mut times = Vec::new();
        for _ in 0..args.verify_runs.max(1) {
            let started = Instant::now();
            model.extend_all(&fed)?;
            times.push(started.elapsed().as_secs_f64() * 1e3);
            model.truncate_cache(context);
        }
        verify.push((fed.len(), median(&times)));
    }
    let one = verify.iter().find(|(n, _)| *n == 1).map(|(_, ms)| *ms);
    eprintln!("verifying pass after {context} tokens: {verify:.1?} (tokens, ms)");

    // Per-step latency, with the prefix cache and without it.
    // With the cache, the fixed prefix every step shares (system prompt and tools) is computed
    // once beforehand, as a long-lived planner does for every task with the same packs.
    let shared = steps
        .iter()
        .skip(1)
        .fold(steps[0].len(), |n, s| n.min(steps[0].iter().zip(s).take_while(|(a, b)| a == b).count()));
    let mut per_step = |cached: bool| -> Result<Vec<f64>> {
        model.clear_cache();
        if cached {
            model.prefill(&steps[0][..shared])?;
        }
        let mut out = Vec::new();
        for tokens in &steps {
            if !cached {
                model.clear_cache();
            }
            let started = Instant::now();
            let (logits, _) = model.prefill(tokens)?;
            decode_fixed(&mut model, logits, 64)?;
            out.push(started.elapsed().as_secs_f64() * 1e3);
        }
        Ok(out)
    };
    let with_cache = per_step(true)?;
    eprintln!(
        "prefill {:.1} tok/s, decode {:.1} tok/s; per step with the prefix cache: {:.0?} ms",
        median(&prefill),
        median(&decode),
        with_cache
    );
    let without_cache = if args.cached_only { vec![f64::NAN; with_cache.len()] } else { per_step(false)? };
    let report = serde_json::json!({
        "model": args.model,
        "file": model.path().display().to_string(),
        "threads": threads,
        "weights": format!("{:?}", args.local.weights).to_lowercase(),
        "runs": args.runs,
        "prefill_tokens": prompt.len(),
        "prefill_tok_s": median(&prefill),
        "decode_tokens": args.decode_tokens,
        "decode_tok_s": median(&decode),
        "peak_rss_mib": peak_rss_mib(),
        "task": args.task,
        "step_prompt_tokens": steps.iter().map(Vec::len).collect::<Vec<_>>(),
        "shared_prefix_tokens": shared,
        "step_ms_with_prefix_cache": with_cache,
        "step_ms_without_prefix_cache": without_cache,
        "step7_over_step1_with_cache": with_cache[6] / with_cache[0].max(1e-9),
        "verify_context_tokens": context,
        "verify_pass_ms": verify.iter().map(|(n, ms)| serde_json::json!({"tokens": n, "ms": ms})).collect::<Vec<_>>(),
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "model {} ({threads} threads, {:?} weights, median of {} runs)",
            args.model, args.local.weights, args.runs
        );
        println!("prefill  {:8.1} tok/s  ({} tokens)", report["prefill_tok_s"].as_f64().unwrap(), prompt.len());
        println!("decode   {:8.1} tok/s  ({} tokens)", report["decode_tok_s"].as_f64().unwrap(), args.decode_tokens);
        if let Some(rss) = peak_rss_mib() {
            println!("peak RSS {rss:8.0} MiB");
        }
        println!("per step (prefill + 64-token decode), task {}, shared prefix {shared} tokens:", args.task);
        println!("  step  prompt tok   with cache ms   without cache ms");
        for i in 0..7 {
            println!("  {:4}  {:10}   {:13.0}   {:16.0}", i + 1, steps[i].len(), with_cache[i], without_cache[i]);
        }
        println!("verifying pass after {context} tokens (every position's logits):");
        println!("  tokens        ms   decode steps");
        for (n, ms) in &verify {
            println!("  {n:6}  {ms:8.1}   {:12.2}", one.map_or(f64::NAN, |one| ms / one));
        }
    }
    Ok(ExitCode::SUCCESS)
}
