//! The terminal side of a run: Ctrl-C as a stop request, and the observer that streams a
//! run's reasoning, actions and outcomes and asks the operator for approval.

use lightplanner::action::ParsedAction;
use lightplanner::planner::{Approval, Observer};
use lightplanner::trace::Event;
use std::io::{BufRead, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The terminal: streams tokens, prints actions and outcomes, asks for approval.
pub struct Terminal {
    /// Where the stream goes (stdout, or stderr under `--json`).
    pub out: Box<dyn Write>,
    /// Set by Ctrl-C.
    pub stop: Arc<AtomicBool>,
}

impl Observer for Terminal {
    fn token(&mut self, text: &str) {
        let _ = write!(self.out, "{text}");
        let _ = self.out.flush();
    }

    fn event(&mut self, event: &Event) {
        let _ = match event {
            Event::Prompt { step, chars, memory_chars, .. } => {
                writeln!(self.out, "\n── step {step} (prompt {chars} chars, memory {memory_chars}) ──")
            }
            Event::ModelOutput { .. } => writeln!(self.out),
            Event::Plan { subgoals, .. } => writeln!(self.out, "\n(plan: {subgoals} subgoals)"),
            Event::Action { action, parse_error, violations, .. } => match (action, parse_error) {
                (Some(a), _) => {
                    for repair in &a.repairs {
                        let _ = writeln!(self.out, "  (repaired {repair})");
                    }
                    let note = if violations.is_empty() { String::new() } else { " (invalid)".into() };
                    writeln!(self.out, "→ {} {}{note}", a.name, a.arguments)
                }
                (None, Some(e)) => writeln!(self.out, "→ no action: {e}"),
                (None, None) => Ok(()),
            },
            Event::Outcome { outcome, .. } => {
                let status = if outcome.is_success() { "success" } else { "failed" };
                let cause = outcome.cause.map(|c| format!(" [{c}]")).unwrap_or_default();
                let feedback = outcome.feedback.as_deref().unwrap_or("");
                let result = outcome.result.as_ref().map(|r| format!(" {r}")).unwrap_or_default();
                writeln!(self.out, "← {status}{cause} {feedback}{result}")
            }
            Event::Resume { after_step, rebuilt, pending } => {
                let pending = pending.map(|p| format!("; step {p}'s action was cut off")).unwrap_or_default();
                writeln!(
                    self.out,
                    "── resumed after step {after_step} ({rebuilt} actions rebuilt in the simulator){pending} ──"
                )
            }
            Event::Interrupted { skill, reason, .. } => writeln!(self.out, "■ {skill} cut off: {reason}"),
            _ => Ok(()),
        };
        let _ = self.out.flush();
    }

    fn approve(&mut self, action: &ParsedAction) -> Approval {
        ask_operator(action, &mut std::io::stdin().lock(), &mut std::io::stderr())
    }

    fn resolve_interrupted(&mut self, action: &ParsedAction) -> Approval {
        let mut stderr = std::io::stderr();
        let _ = writeln!(
            stderr,
            "{} {} was cut off before it finished; the camera has looked again (above).",
            action.name, action.arguments
        );
        loop {
            let _ = write!(stderr, "Go on from here? [y]es / [s]top: ");
            let _ = stderr.flush();
            let mut line = String::new();
            if std::io::stdin().lock().read_line(&mut line).unwrap_or(0) == 0 {
                return Approval::Stop;
            }
            match line.trim().to_ascii_lowercase().as_str() {
                "y" | "yes" => return Approval::Yes,
                "s" | "stop" => return Approval::Stop,
                _ => {
                    let _ = writeln!(stderr, "answer y or s");
                }
            }
        }
    }

    fn should_stop(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

/// Ask the operator on `input` / `output` whether to run `action`; the end of the input stops.
pub fn ask_operator(action: &ParsedAction, input: &mut dyn BufRead, output: &mut dyn Write) -> Approval {
    loop {
        let _ = write!(output, "Run {} {}? [y]es / [n]o / [s]top: ", action.name, action.arguments);
        let _ = output.flush();
        let mut line = String::new();
        if input.read_line(&mut line).unwrap_or(0) == 0 {
            return Approval::Stop;
        }
        match line.trim().to_ascii_lowercase().as_str() {
            "y" | "yes" => return Approval::Yes,
            "n" | "no" => return Approval::No,
            "s" | "stop" => return Approval::Stop,
            _ => {
                let _ = writeln!(output, "answer y, n or s");
            }
        }
    }
}

/// A flag the first Ctrl-C sets (after printing `message`) so a long command can stop at its
/// next safe point; a second Ctrl-C quits at once.
pub fn stop_on_ctrl_c(message: &'static str) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\n{message}");
    });
    stop
}

/// [`stop_on_ctrl_c`] for a run that moves an arm: the first Ctrl-C stops after the step, the
/// second presses the emergency stop (the running skill is cut off, the arm holds where it is,
/// the journal records the interrupted action), a third quits at once.
pub fn stop_on_ctrl_c_with_estop(
    message: &'static str,
    estop: lightplanner::capability::estop::EStop,
) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let presses = AtomicUsize::new(0);
    let _ = ctrlc::set_handler(move || match presses.fetch_add(1, Ordering::SeqCst) {
        0 => {
            flag.store(true, Ordering::SeqCst);
            eprintln!("\n{message}");
        }
        1 => {
            estop.press();
            eprintln!(
                "\nemergency stop: the running skill is cut off, the arm holds where it is (Ctrl-C again to quit)"
            );
        }
        _ => std::process::exit(130),
    });
    stop
}
