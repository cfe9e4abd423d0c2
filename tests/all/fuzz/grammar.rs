//! The step grammar against the validator: random replies each grammar accepts (a random walk
//! over the bytes it allows, for every robot's packs, every constraining mode and several sets
//! of detected boxes) all parse and pass the host's whole check (schema and box sources), so a
//! constrained model cannot write a step the host would refuse.

use super::fuzz;
use lightplanner::Robot;
use lightplanner::llm::constrain::grammar_walk;
use lightplanner::memory::Candidate;
use lightplanner::planner::dispatch;
use lightplanner::planner::grammar::{self, Bounds, Constrain, Queries, StepInputs, Style};
use lightplanner::task::Task;
use proptest::prelude::*;
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};

fn candidates(set: usize) -> Vec<Candidate> {
    let at = |label: &str, bbox: [f64; 4]| Candidate { label: label.into(), bbox, step: 1, latest: true };
    match set {
        0 => vec![at("red block", [10.0, 20.0, 30.0, 40.0]), at("bowl", [100.0, 120.0, 180.0, 200.0])],
        1 => vec![
            at("red block", [10.0, 20.0, 40.0, 50.0]),
            at("yellow block", [300.0, 20.0, 400.0, 120.0]),
            at("green block", [150.0, 20.0, 170.0, 40.0]),
            at("bowl", [500.0, 300.0, 580.0, 380.0]),
        ],
        // Labels with quotes and a backslash, a box with fractions.
        _ => vec![at("the \"odd\" cup\\", [0.5, 1.25, 639.0, 479.5]), at("plate", [1.0, 2.0, 3.0, 4.0])],
    }
}

/// One robot per pack combination the repository ships, in a world of one of its tasks.
fn robots() -> Vec<(&'static str, Robot)> {
    [
        ("ur3-tabletop", "stack-red-on-blue"),
        ("ur3-extended", "wipe-press-stack"),
        ("mobile-manipulator", "mobile/bring-red-cup-to-alice"),
    ]
    .into_iter()
    .map(|(robot, task)| {
        let task = Task::load(task).unwrap_or_else(|e| panic!("{task}: {e}"));
        (robot, task.sim_robot(robot, 0).unwrap_or_else(|e| panic!("{robot}: {e}")))
    })
    .collect()
}

#[test]
fn every_reply_the_grammar_accepts_passes_the_validator() {
    let robots = robots();
    let modes = [Constrain::Action, Constrain::Full, Constrain::Grounded, Constrain::Bound];
    // Short bounds (one byte per token here): the walks stay a few hundred bytes long.
    let bounds = Bounds { line: 48, parameters: 160, free: 48 };
    let strategy = (0..robots.len(), 0..modes.len(), 0..3usize, any::<u64>());
    fuzz("grammar/validator", 1000, strategy, |(r, m, set, seed)| {
        let (name, robot) = &robots[r];
        let tools = robot.tools();
        let seen = candidates(set);
        let sources = |skill: &str| robot.detection_sources(skill);
        let asked: [Vec<String>; 3] = [
            vec![],
            vec!["block".into(), "bowl".into()],
            vec!["a-b]^[c".into(), "the \"odd\" cup\\".into(), "b".into()],
        ];
        let allowed: [Option<Vec<String>>; 3] = [
            None,
            Some(vec!["block".into(), "red block".into(), "bowl".into(), "plate".into()]),
            Some(vec!["a-b]^[c d".into(), "the \"odd\" cup\\".into(), "cup".into()]),
        ];
        let inputs = StepInputs {
            tools: &tools,
            sources: &sources,
            candidates: &seen,
            bounds,
            facts: None,
            feasible: &|_, _| true,
            // What the gripper holds, where its name is fixed in a put (quotes in the last set).
            held: [None, Some("red block"), Some("the \"odd\" cup\\")][set],
            // The host's feedback line, forced under bound (quotes and a backslash in the last).
            feedback: [None, Some("pick succeeded."), Some("put failed (the \"odd\" cup\\); I must try another way.")]
                [set],
            // Queries refused, which no query may be or start with (class characters and
            // quotes in the last); queries are names.
            // and, in the last two sets, the names a query may be (quotes and class
            // characters in the last).
            looked: Some(Queries { skill: "2dDetection", refused: &asked[set][..], allowed: allowed[set].as_deref() }),
            // What is left of the task, forced with the feedback line (quotes in the last).
            task: [None, Some("Put the red block in the bowl"), Some("Put the \"odd\" cup\\ away")][set],
        };
        let lark = grammar::build(modes[m], Style::Native { reasoning: true }, &inputs).expect("a grammar");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Mostly ASCII where the grammar allows it (as text mostly is), any byte sometimes.
        let mut pick = |bytes: &[u8]| {
            if bytes.is_empty() {
                return rng.random_range(0..4usize);
            }
            let ascii: Vec<usize> = (0..bytes.len()).filter(|i| bytes[*i].is_ascii()).collect();
            if !ascii.is_empty() && rng.random_range(0..10) < 9 {
                ascii[rng.random_range(0..ascii.len())]
            } else {
                rng.random_range(0..bytes.len())
            }
        };
        let walked = grammar_walk(&lark, 6000, &mut pick);
        let text = match walked {
            Ok(Some(text)) => text,
            Ok(None) => return Ok("given up (too long, or a character it cannot finish)"),
            Err(e) => return Err(TestCaseError::fail(format!("{name} {:?}: {e}", modes[m]))),
        };
        let action = lightplanner::action::parse(&text);
        prop_assert!(
            action.is_ok(),
            "{name} {:?}: the grammar accepted a reply the parser refuses: {action:?}\n{text}",
            modes[m]
        );
        let action = action.unwrap();
        let checked = dispatch::check(robot, &action, &seen);
        prop_assert!(
            checked.valid(),
            "{name} {:?}: the grammar accepted {} {} which the validator refuses: {:?}\n{text}",
            modes[m],
            action.name,
            action.arguments,
            checked.violations()
        );
        // Classed by skill, so the figures show the walks reach every kind of call.
        Ok(Box::leak(format!("valid {}", action.name).into_boxed_str()))
    });
}
