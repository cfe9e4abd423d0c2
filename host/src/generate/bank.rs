//! `lightplanner bank build`: solve generated tasks with the scripted model through the real
//! planner (so each step's memory is exactly what a model is shown, and each reply is the
//! reasoning writer's three lines and the oracle's action), and keep the steps that show the
//! reasoning: the first step (what to look for first), the first step that acts on a detected
//! box and the one after it, and the last two steps (the action that completes the task and
//! the finish after it), so every example shows when a task is done, with the detection before
//! them when one comes right before (what to look at once the object is held).

use super::{GenerateError, Generated};
use crate::examples::{Bank, Example, ExampleStep};
use crate::model::chat::ChatTemplate;
use crate::model::scripted::ScriptedModel;
use crate::oracle::SimTruth;
use crate::planner::{Observer, Planner, RunOptions};
use crate::trace::Event;
use std::path::Path;

/// Steps kept from the decisive one on: it and the one after it.
const STEPS_KEPT: usize = 2;
/// Steps kept at the end: the one that completes the task and the finish.
const LAST_KEPT: usize = 2;

/// Collects each step's memory and reply.
#[derive(Default)]
struct Steps {
    memory: Vec<String>,
    replies: Vec<String>,
}

impl Observer for Steps {
    fn event(&mut self, event: &Event) {
        match event {
            Event::Prompt { memory, .. } => self.memory.push(memory.clone()),
            Event::ModelOutput { text, .. } => self.replies.push(text.clone()),
            _ => {}
        }
    }
}

/// The worked example of one generated task; `None` when its run did not succeed.
pub fn example(generated: &Generated) -> Option<Example> {
    let task = &generated.task;
    let robot = task.sim_robot(task.robot(), 0).ok()?;
    let mut model = ScriptedModel::new(task, Box::new(SimTruth(&robot)));
    let options = RunOptions { examples: 0, ..RunOptions::defaults(task, ChatTemplate::chatml(), 0, task.robot()) };
    let mut steps = Steps::default();
    let summary = Planner::new(&robot, task, options, None).run(&mut model, &mut steps).ok()?;
    if !summary.success {
        return None;
    }
    let decisive = steps.replies.iter().position(|r| r.contains("\"box\""))?;
    let total = steps.replies.len();
    // The first step too: which object to look for first is a choice of its own (the 1.5B,
    // never shown one, detected blocks first on "press the button, then ..." and "open the
    // drawer and ..." tasks, and then could neither press nor open).
    let mut shown: Vec<usize> = (decisive > 0).then_some(0).into_iter().collect();
    shown.extend(decisive..total.min(decisive + STEPS_KEPT));
    // And the detection right before the completing action: what to look at once the object
    // is held (the 1.5B, shown "detect block" and then the put, detected blocks again after
    // its pick on drawer and press tasks and never the place, eval-results/745a0c0).
    let mut last_start = total.saturating_sub(LAST_KEPT);
    if last_start > 0 && !steps.replies[last_start - 1].contains("\"box\"") {
        last_start -= 1;
    }
    let last_start = last_start.max(shown.last().map_or(0, |l| l + 1));
    shown.extend(last_start..total);
    let kept = shown
        .iter()
        .enumerate()
        .map(|(j, &i)| {
            // A step right after a shown one says their shared listing in three words; a step
            // after left-out ones shows its memory whole.
            let after_shown = j > 0 && shown[j - 1] + 1 == i;
            let memory =
                if after_shown { shorten(&steps.memory[i], &steps.memory[i - 1]) } else { steps.memory[i].clone() };
            ExampleStep { memory, reply: steps.replies[i].clone(), skipped: j > 0 && !after_shown }
        })
        .collect();
    Some(Example {
        task: task.name().to_string(),
        template: generated.template.to_string(),
        instruction: task.spec.instruction.clone(),
        steps: kept,
    })
}

/// `memory` with the detection listing it shares with `previous` said in three words (an
/// example is paid for in prompt tokens).
fn shorten(memory: &str, previous: &str) -> String {
    let listing = |text: &str| -> usize {
        let boxes =
            |l: &&str| l.starts_with("Latest detection") || l.starts_with("Earlier detections") || l.starts_with("- ");
        text.lines().take_while(boxes).count()
    };
    let n = listing(memory);
    // The same listing, or the same less objects taken since (the "Moved since" line says so).
    let before: Vec<&str> = previous.lines().take(listing(previous)).collect();
    let same = n > 0 && memory.lines().take(n).all(|l| before.contains(&l));
    if !same {
        return memory.to_string();
    }
    let rest: Vec<&str> = memory.lines().skip(n).collect();
    format!("Detections: as above.\n{}", rest.join("\n"))
}

/// Generate `count` tasks from `seed` (in `work`) and make the bank of their worked examples.
pub fn build(count: usize, seed: u64, work: &Path) -> Result<Bank, GenerateError> {
    let generated = super::generate(count, seed, work)?;
    let examples = generated.iter().filter_map(example).collect();
    Ok(Bank { made_by: format!("lightplanner bank build --count {count} --seed {seed}"), examples })
}
