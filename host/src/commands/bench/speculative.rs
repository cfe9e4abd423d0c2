//! `lightplanner bench speculative`: speculative decoding on real planning steps. The target
//! plans a task alone (greedy, under the step grammar); then every step's prompt and grammar is
//! decoded again with the drafter's help (a draft model or prompt lookup). Reported: plain and speculative decode speed, the
//! draft's acceptance rate, and whether every reply came out token for token the same.

use anyhow::{Result, bail};
use clap::Args;
use lightplanner::llm::speculative::{LOOKUP_SPEC, Speculative};
use lightplanner::model::{Model, ModelError, Reply, Request};
use lightplanner::planner::{Planner, Quiet, RunOptions};
use lightplanner::task::Task;
use std::process::ExitCode;

/// Arguments of `bench speculative`.
#[derive(Debug, Args)]
pub struct SpeculativeArgs {
    /// The target: a registry name or gguf:PATH.
    #[arg(long, default_value = "qwen2.5-coder-1.5b-instruct")]
    model: String,
    /// Its drafter: --draft (`lookup`, the default, or a draft model such as
    /// qwen2.5-coder-0.5b-instruct).
    #[command(flatten)]
    local: crate::commands::model::LocalArgs,
    /// The task whose planning steps are decoded.
    #[arg(long, default_value = "green-in-box-blue-on-red")]
    task: String,
    /// Most planning steps.
    #[arg(long, default_value_t = 6)]
    steps: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// One planning step as the target decoded it alone.
struct Step {
    prompt: String,
    grammar: Option<String>,
    reply: Reply,
}

/// The target alone, recording every step.
struct Plain<'a> {
    model: &'a mut Speculative,
    steps: Vec<Step>,
}

impl Model for Plain<'_> {
    fn spec(&self) -> String {
        self.model.target.spec().to_string()
    }

    fn generate(&mut self, request: &Request<'_>, on_token: &mut dyn FnMut(&str)) -> Result<Reply, ModelError> {
        let reply = self.model.target.generate(request, on_token)?;
        let grammar = request.grammar.map(str::to_string);
        self.steps.push(Step { prompt: request.rendered.to_string(), grammar, reply: reply.clone() });
        Ok(reply)
    }

    fn constrains(&self) -> bool {
        true
    }
}

/// Run `bench speculative`.
pub fn run(args: SpeculativeArgs) -> Result<ExitCode> {
    if args.steps == 0 {
        bail!("--steps must be at least 1");
    }
    if args.local.draft == crate::commands::model::DRAFT_OFF {
        bail!("bench speculative compares plain decoding with a drafter: give --draft lookup or a draft model");
    }
    let draft_name = args.local.draft.clone();
    let lookahead = args.local.lookahead();
    let target = crate::commands::model::open_local(&args.model, &args.local)?;
    let template = lightplanner::model::local::template_of(&target)?;
    let mut model = if draft_name == LOOKUP_SPEC {
        Speculative::lookup(target, lookahead)
    } else {
        let draft = crate::commands::model::open_local(&draft_name, &args.local)?;
        Speculative::new(target, draft, lookahead)?
    };

    let task = Task::load(&args.task)?;
    let robot = task.sim_robot("ur3-tabletop", 0)?;
    let mut options = RunOptions::defaults(&task, template, 0, "ur3-tabletop");
    options.constrain = args.local.constrain;
    options.max_steps = args.steps;
    let mut plain = Plain { model: &mut model, steps: Vec::new() };
    Planner::new(&robot, &task, options, None).run(&mut plain, &mut Quiet)?;
    let steps = plain.steps;

    let (mut plain_tokens, mut plain_ms, mut spec_tokens, mut spec_ms, mut same) = (0, 0.0, 0, 0.0, 0);
    let mut rows = Vec::new();
    for (i, step) in steps.iter().enumerate() {
        let before = model.stats;
        let reply = model.complete(&step.prompt, step.grammar.as_deref(), &mut |_| {})?;
        let equal = reply.text == step.reply.text;
        same += usize::from(equal);
        let (pt, st) = (step.reply.tokens.unwrap_or(0), reply.tokens);
        plain_tokens += pt;
        plain_ms += step.reply.decode_ms;
        spec_tokens += st;
        spec_ms += reply.decode_ms;
        let drafted = model.stats.drafted - before.drafted;
        let accepted = model.stats.accepted - before.accepted;
        eprintln!(
            "step {}: {pt} tokens, plain {:.1} tok/s, speculative {:.1} tok/s, {accepted}/{drafted} drafted kept, {}",
            i + 1,
            pt as f64 / (step.reply.decode_ms / 1e3),
            st as f64 / (reply.decode_ms / 1e3),
            if equal { "same reply" } else { "DIFFERENT reply" }
        );
        rows.push(serde_json::json!({
            "step": i + 1, "tokens": pt, "plain_decode_ms": step.reply.decode_ms,
            "speculative_decode_ms": reply.decode_ms, "drafted": drafted, "accepted": accepted, "same": equal,
        }));
    }
    let report = serde_json::json!({
        "model": args.model,
        "draft": draft_name,
        "lookahead": model.lookahead,
        "constrain": args.local.constrain,
        "task": args.task,
        "steps": rows,
        "plain_decode_tok_s": plain_tokens as f64 / (plain_ms / 1e3),
        "speculative_decode_tok_s": spec_tokens as f64 / (spec_ms / 1e3),
        "acceptance": model.stats.acceptance(),
        "draft_ms": model.stats.draft_ms,
        "verify_ms": model.stats.verify_ms,
        "rounds": model.stats.rounds,
        "same_replies": same,
        "replies": steps.len(),
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{} with draft {} (lookahead {}), {} steps of {}, --constrain {:?}:",
            args.model,
            draft_name,
            model.lookahead,
            steps.len(),
            args.task,
            args.local.constrain
        );
        println!(
            "decode: plain {:.1} tok/s, speculative {:.1} tok/s ({:.2}x); {:.0}% of drafted tokens kept; {}/{} replies identical",
            report["plain_decode_tok_s"].as_f64().unwrap_or(0.0),
            report["speculative_decode_tok_s"].as_f64().unwrap_or(0.0),
            report["speculative_decode_tok_s"].as_f64().unwrap_or(0.0)
                / report["plain_decode_tok_s"].as_f64().unwrap_or(1.0),
            model.stats.acceptance() * 100.0,
            same,
            steps.len()
        );
        let rounds = model.stats.rounds.max(1) as f64;
        println!(
            "per round ({} rounds): drafting {:.0} ms, verifying {:.0} ms",
            model.stats.rounds,
            model.stats.draft_ms / rounds,
            model.stats.verify_ms / rounds
        );
    }
    Ok(if same == steps.len() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
