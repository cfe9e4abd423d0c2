//! Generated tasks and worked examples: the generator never repeats a shipped task nor an
//! action order of the unseen split; the reasoning writer's lines are true of what the planner
//! observes and never come from the plan; retrieval finds examples of the task's own kind; the
//! committed bank is what `bank build` makes now; the planner shows the examples before the task.

use crate::support::{bin, repo_root};
use lightplanner::examples::Bank;
use lightplanner::generate::{self, Shipped};
use lightplanner::memory::MemoryMode;
use lightplanner::model::scripted::ScriptedModel;
use lightplanner::oracle::SimTruth;
use lightplanner::planner::Planner;
use lightplanner::task;
use lightplanner::trace::Event;

#[test]
fn generated_tasks_never_repeat_a_shipped_task_or_an_unseen_action_order() {
    let shipped = Shipped::load().unwrap();
    let mut templates = std::collections::BTreeSet::new();
    for seed in [1, 2] {
        let dir = tempfile::tempdir().unwrap();
        let made = generate::generate_from(
            &generate::templates::training(),
            generate::Turn::EachAttempt,
            48,
            seed,
            dir.path(),
        )
        .unwrap();
        assert!(made.len() >= 40, "seed {seed}: only {} tasks", made.len());
        for g in &made {
            assert_eq!(shipped.clash(&g.task), None, "{}", g.task.name());
            templates.insert(g.template);
        }
        let categories: std::collections::BTreeSet<_> =
            made.iter().map(|g| format!("{:?}", g.task.spec.category)).collect();
        assert_eq!(categories.len(), 2, "simple and dynamic: {categories:?}");
    }
    assert!(templates.len() >= 11, "templates used: {templates:?}");
}

#[test]
fn the_clash_check_sees_a_shipped_task_and_an_unseen_order() {
    let shipped = Shipped::load().unwrap();
    let unseen = lightplanner::eval::Suite::load("lightplan-sim-unseen").unwrap();
    assert!(shipped.clash(&unseen.tasks[0]).is_some());
    assert!(shipped.clash(&task::Task::load("stack-red-on-blue").unwrap()).is_some());
}

/// Every reply the scripted model writes on the shipped tasks, with the outcome before it.
fn replies() -> Vec<(String, Option<lightplanner::Outcome>, String)> {
    let mut out = Vec::new();
    for task in task::builtin().unwrap().into_iter().filter(|t| t.robot() == "ur3-tabletop") {
        let robot = task.sim_robot("ur3-tabletop", 1).unwrap();
        let mut model = ScriptedModel::new(&task, Box::new(SimTruth(&robot)));
        let mut recorder = crate::planner::Recorder::default();
        let options = crate::planner::options(&task, MemoryMode::Compact);
        Planner::new(&robot, &task, options, None).run(&mut model, &mut recorder).unwrap();
        let mut last = None;
        for event in &recorder.events {
            match event {
                Event::ModelOutput { text, .. } => out.push((task.name().to_string(), last.clone(), text.clone())),
                Event::Outcome { outcome, .. } => last = Some(outcome.clone()),
                _ => {}
            }
        }
    }
    out
}

#[test]
fn the_reasoning_lines_are_true_of_the_observed_state_and_never_quote_the_plan() {
    let replies = replies();
    assert!(replies.len() > 40);
    for (task, last, reply) in &replies {
        let lines: Vec<&str> = reply.lines().collect();
        assert!(
            lines[0].starts_with("Feedback: ")
                && lines[1].starts_with("Goal: ")
                && lines[2].starts_with("Parameters: ")
        );
        // Nothing from the reference plan: no step numbers of it, no scene ids (`red_block`).
        assert!(!reply.contains("plan step") && !reply.contains("target's box"), "{task}: {reply}");
        assert!(!lines[..3].iter().any(|l| l.contains('_')), "{task}: a scene id in {reply}");
        // The feedback says what the last outcome was.
        match last {
            None => assert!(lines[0].contains("nothing has been done"), "{reply}"),
            Some(o) if o.is_success() => assert!(lines[0].contains("succeeded"), "{task}: {reply}"),
            Some(_) => assert!(lines[0].contains("failed"), "{task}: {reply}"),
        }
        // The box the parameter line names is the one the action uses.
        if let Some(at) = reply.find("\"box\": [") {
            let boxed = &reply[at + 8..at + reply[at..].find(']').unwrap()];
            assert!(lines[2].contains(&format!("[{boxed}]")), "{task}: {reply}");
        }
    }
    // A property the instruction picks by: the goal line names the property, the parameter
    // line the answer with its number, as memory's order states it.
    let largest = replies.iter().find(|(t, _, r)| t == "pick-largest-block" && r.contains("\"pick\"")).unwrap();
    let lines: Vec<&str> = largest.2.lines().collect();
    assert!(lines[1].contains("next I pick the largest block") && !lines[1].contains("yellow"), "{}", largest.2);
    let boxed = &largest.2[largest.2.find("\"box\": ").unwrap() + 7..largest.2.find("]}}").unwrap() + 1];
    assert!(lines[2].starts_with("Parameters: by area the yellow block is the largest (area "), "{}", largest.2);
    assert!(lines[2].ends_with(&format!("): box {boxed}.")), "{}", largest.2);
}

#[test]
fn retrieval_finds_worked_examples_of_the_tasks_own_kind() {
    let bank = Bank::builtin().unwrap();
    assert!(bank.examples.len() >= 80, "{} examples", bank.examples.len());
    for (instruction, template) in [
        ("Pick up the largest block.", "by-size"),
        ("Put the leftmost block in the bowl.", "by-side"),
        ("Wipe the coffee stain off the table.", "wipe"),
        ("Put the block hidden in the drawer into the bowl, then close the drawer.", "hidden"),
        ("Release the green button, then put the red block in the bowl.", "press"),
    ] {
        let found = bank.nearest(instruction, 2);
        assert_eq!(found.len(), 2, "{instruction}");
        assert_eq!(
            found[0].template,
            template,
            "{instruction}: {:?}",
            found.iter().map(|e| &e.instruction).collect::<Vec<_>>()
        );
        assert_ne!(found[0].instruction, found[1].instruction, "two different tasks");
    }
    // A "pick up" task is shown a task that also ends with the pick, not one that goes on to put.
    let found = bank.nearest("Pick up the largest block.", 2);
    assert!(found[0].instruction.starts_with("Pick up the "), "{:?}", found[0].instruction);
}

#[test]
fn every_worked_example_ends_with_the_step_that_completes_the_task_and_the_finish() {
    // The 1.5B put the red block in the bowl and went on detecting: no example showed a put
    // task finishing. Each now ends with its completing action and taskFinish; a jump over
    // left-out steps is marked, and a step after left-out ones shows its listing whole.
    let bank = Bank::builtin().unwrap();
    let (mut jumps, mut drawer_puts) = (0, 0);
    for example in &bank.examples {
        // Each starts where the task starts: what to look for first is shown too.
        assert!(
            example.steps[0].memory.contains("This is step 1 of"),
            "{}: {}",
            example.instruction,
            example.steps[0].memory
        );
        let last = example.steps.last().unwrap();
        assert!(last.reply.contains("\"name\": \"taskFinish\""), "{}: {}", example.instruction, last.reply);
        let before = &example.steps[example.steps.len() - 2];
        assert!(before.reply.contains("\"box\""), "{}: the completing step acts on a box", example.instruction);
        // A put into a drawer the task opened shows the drawer looked at again while holding
        // the block: it slid, so its old box is not where it is now.
        if example.instruction.starts_with("Open the drawer and put") {
            let looks_again = example.steps.iter().any(|s| {
                s.reply.contains(r#""name": "2dDetection", "arguments": {"object": "drawer"}"#)
                    && !s.memory.contains("Holding: nothing")
            });
            assert!(looks_again, "{}: the drawer is not detected again after the pick", example.instruction);
            drawer_puts += 1;
        }
        for step in &example.steps[1..] {
            if step.skipped {
                jumps += 1;
                assert!(!step.memory.starts_with("Detections: as above."), "{}", example.instruction);
            }
        }
        let shown = lightplanner::examples::render(&[example]);
        assert_eq!(shown.matches("Later step. Memories: ").count(), example.steps.iter().filter(|s| s.skipped).count());
    }
    assert!(jumps > 0, "the long examples leave out their middle steps");
    assert!(drawer_puts > 0, "the bank has tasks that open a drawer and put a block in it");
}

#[test]
fn the_committed_bank_is_what_bank_build_makes_now() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bank.json");
    let status = bin().args(["bank", "build", "--out"]).arg(&out).status().unwrap();
    assert!(status.success());
    let fresh = std::fs::read_to_string(&out).unwrap();
    let committed = std::fs::read_to_string(repo_root().join("tasks/bank/bank.json")).unwrap();
    assert!(fresh == committed, "tasks/bank/bank.json is stale: run `lightplanner bank build` and commit it");
}

#[test]
fn the_planner_shows_the_examples_before_the_task_and_the_same_at_every_step() {
    let task = task::Task::load("pick-largest-block").unwrap();
    let robot = task.sim_robot("ur3-tabletop", 0).unwrap();
    let mut model = ScriptedModel::new(&task, Box::new(SimTruth(&robot)));
    let mut options = crate::planner::options(&task, MemoryMode::Compact);
    options.trace_prompts = true;
    let mut recorder = crate::planner::Recorder::default();
    Planner::new(&robot, &task, options, None).run(&mut model, &mut recorder).unwrap();
    let prompts: Vec<&String> = recorder
        .events
        .iter()
        .filter_map(|e| if let Event::Prompt { text: Some(t), .. } = e { Some(t) } else { None })
        .collect();
    assert!(prompts.len() >= 2);
    let at = prompts[0].find("Worked examples of other tasks").expect("the examples are shown");
    let goal = prompts[0].find("Task goal: Pick up the largest block.").unwrap();
    assert!(at < goal, "the examples come before the task");
    assert!(prompts[0][..at].contains("<tools>"), "after the system text and the tools");
    let shared = prompts[0].chars().zip(prompts[1].chars()).take_while(|(a, b)| a == b).count();
    assert!(shared > goal, "the examples are part of the prefix every step shares");
    assert!(!prompts[0].contains("white cube"), "the built-in one-shot example is not shown beside them");
}
