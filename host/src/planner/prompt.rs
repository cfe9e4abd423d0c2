//! Prompt building: the system instructions (the paper's three reasoning levels and our action
//! format) and the user turn in the reference protocol (`Task goal: ...\nMemories: ...`). The
//! chat is rendered through the model's own template ([`crate::model::chat`]).

/// Who the model is and what detection gives it; [`BOX_RULE`] or [`NAME_RULE`] follows.
const INTRO: &str = "\
You are LightPlanner, the task planner of a robot arm with a camera. You reach the task goal by \
calling the provided functions, one per reply. Detection returns every matching object with its \
box [x0, y0, x1, y1] in pixels (x grows to the right of the image, y downwards); ";

/// How boxes are passed: copied by the model (the paper's dynamic parameterized calls)...
const BOX_RULE: &str = "an action needs the box of the object it acts on, copied from the latest detection.";
/// ...or, with static skill templates (`dynamic-skills` ablation), filled in by the host from the
/// first detection with the named label.
const NAME_RULE: &str = "an action names the object it acts on by its detected label; the robot finds its box itself.";

/// The paper's three reasoning levels (left out by the `reasoning` ablation).
const REASONING: &str = "\
Before each action, reason at three levels, one short line each:
Feedback: what the last step's result says; if it failed, why, and how to fix it.
Goal: which part of the task goal is done and what the next action must achieve.
Parameters: check each argument; choose the box the task asks for (compare centres for \
left/right, areas for large/small) and copy its four numbers exactly.
Then write exactly one action on its own line:";

/// What replaces [`REASONING`] when the model must act without reasoning.
const ACTION_ONLY: &str = "Write exactly one action on its own line and nothing else:";

/// The action format, and when to stop.
const FORMAT: &str = "\
[action]{\"name\": \"<function name>\", \"arguments\": {<arguments as JSON>}}[/action]
When the goal is reached, call taskFinish.";

/// The system prompt for a run: with or without the reasoning levels, the worked example, and
/// boxes passed by the model or filled by the host (static skill templates).
pub fn system(reasoning: bool, example: bool, static_skills: bool) -> String {
    let boxes = if static_skills { NAME_RULE } else { BOX_RULE };
    let steps = if reasoning { REASONING } else { ACTION_ONLY };
    let mut text = format!("{INTRO}{boxes}\n\n{steps}\n{FORMAT}");
    if example {
        let mut shot = EXAMPLE.to_string();
        if !reasoning {
            shot = shot
                .lines()
                .filter(|l| !["Feedback:", "Goal:", "Parameters:"].iter().any(|p| l.starts_with(p)))
                .collect::<Vec<_>>()
                .join("\n");
        }
        if static_skills {
            shot = shot.replace(", \"box\": [12, 420, 52, 460]", "");
            shot = shot.replace("so its box is [12, 420, 52, 460].", "so I pick the white cube.");
        }
        text.push_str("\n\n");
        text.push_str(&shot);
    }
    text
}

/// A worked example (one-shot), as the paper's GPT-4 + LightPlanner setting allows: detect
/// first, then compute the parameter from the detection. Its boxes are made up; a real reply
/// copies them from the memory.
pub const EXAMPLE: &str = "\
Example. Task goal: Put the smaller cube in the basket.
Memories: None yet: nothing has been detected. This is step 1 of at most 12.
Reply:
Feedback: nothing has been done yet.
Goal: I need the cubes' boxes before I can pick one.
Parameters: the query is \"cube\".
[action]{\"name\": \"2dDetection\", \"arguments\": {\"object\": \"cube\"}}[/action]
Next step. Memories: Latest detection (step 1, \"cube\"), 2 found; copy a box from here:
- white cube: box [12, 420, 52, 460], centre (32, 440), area 1600 px2
- black cube: box [560, 402, 620, 462], centre (590, 432), area 3600 px2
Succeeded so far: 2dDetection x1.
Holding: nothing.
Last step:
- step 1: 2dDetection(\"cube\") -> success: 2 found (above)
This is step 2 of at most 12. 1 steps taken: 1 succeeded, 0 failed.
Reply:
Feedback: the detection succeeded and found two cubes.
Goal: the smaller cube must go into the basket; first pick it.
Parameters: the white cube's area 1600 is smaller than the black cube's 3600, so its box is [12, 420, 52, 460].
[action]{\"name\": \"pick\", \"arguments\": {\"object\": \"white cube\", \"box\": [12, 420, 52, 460]}}[/action]
End of example.";

/// The user turn of the reference protocol.
pub fn user_turn(instruction: &str, memory: &str) -> String {
    format!("Task goal: {instruction}\nMemories: {memory}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ablations_change_only_their_part_of_the_system_prompt() {
        let full = system(true, true, false);
        assert!(full.contains(REASONING) && full.contains(BOX_RULE) && full.contains("\"box\": [12, 420"));
        let terse = system(false, true, false);
        assert!(!terse.contains("Feedback:") && !terse.contains("Parameters:"), "{terse}");
        assert!(terse.contains(ACTION_ONLY) && terse.contains("[action]{\"name\": \"pick\""));
        let named = system(true, true, true);
        assert!(named.contains(NAME_RULE) && !named.contains(BOX_RULE));
        assert!(!named.contains("\"box\": [12, 420"), "the example's call names the object only");
        assert!(system(true, false, false).ends_with(FORMAT));
    }
}
