//! Static skill templates, the `dynamic-skills` ablation: the way template planners call
//! skills. The model sees the skills without their `box` parameter and names only the object;
//! the host fills the box from the first detection whose label is that name. The paper's
//! dynamic parameterized calls are the opposite: perception returns every box and the model
//! computes which one the task means.

use crate::action::ParsedAction;
use crate::memory::Memory;
use serde_json::Value;

/// The parameter the host fills.
const BOX: &str = "box";

/// The tools with the `box` parameter removed from every skill that has one.
pub fn static_tools(tools: &[Value]) -> Vec<Value> {
    tools
        .iter()
        .map(|tool| {
            let mut tool = tool.clone();
            if let Some(params) = tool.pointer_mut("/function/parameters").and_then(Value::as_object_mut) {
                if let Some(props) = params.get_mut("properties").and_then(Value::as_object_mut) {
                    props.remove(BOX);
                }
                if let Some(required) = params.get_mut("required").and_then(Value::as_array_mut) {
                    required.retain(|r| r != BOX);
                }
            }
            tool
        })
        .collect()
}

/// The label whose box a call needs: the object acted on (`put`'s destination is its last
/// object argument), a drawer's handle for `open` / `close`.
fn label_of(action: &ParsedAction) -> Option<String> {
    let args = action.arguments.as_object()?;
    let name = ["object2", "object"].iter().find_map(|k| args.get(*k).and_then(Value::as_str))?;
    Some(match action.name.as_str() {
        "open" | "close" if !name.ends_with("handle") => format!("{name} handle"),
        _ => name.to_string(),
    })
}

/// Set the call's `box` from memory when its skill takes one (`tools` are the full, unstripped
/// tools). With no detection of that label the box stays out, and validation tells the model.
pub fn fill_box(action: &mut ParsedAction, tools: &[Value], memory: &Memory) {
    let takes_box = tools.iter().any(|t| {
        t.pointer("/function/name").and_then(Value::as_str) == Some(action.name.as_str())
            && t.pointer("/function/parameters/properties/box").is_some()
    });
    if !takes_box {
        return;
    }
    let found = label_of(action).and_then(|label| memory.first_box_for(&label));
    if let Some(args) = action.arguments.as_object_mut() {
        args.remove(BOX);
        if let Some(b) = found {
            args.insert(BOX.into(), serde_json::json!(b.map(|v| v.round() as i64)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::action::Dialect;
    use crate::memory::{MemoryMode, StepRecord};
    use crate::outcome::Outcome;
    use serde_json::json;

    fn tools() -> Vec<Value> {
        vec![json!({"type": "function", "function": {"name": "pick", "parameters": {
            "type": "object",
            "properties": {"object": {"type": "string"}, "box": {"type": "array"}},
            "required": ["object", "box"]}}})]
    }

    fn call(args: Value) -> ParsedAction {
        ParsedAction { name: "pick".into(), arguments: args, dialect: Dialect::Native, repairs: vec![] }
    }

    #[test]
    fn the_model_sees_no_box_and_the_host_fills_the_first_matching_one() {
        let stripped = static_tools(&tools());
        let params = &stripped[0]["function"]["parameters"];
        assert!(params["properties"].get("box").is_none());
        assert_eq!(params["required"], json!(["object"]));

        let mut memory = Memory::new(MemoryMode::Compact, true);
        let detection: Outcome = serde_json::from_value(json!({
            "skill": "2dDetection", "status": "success",
            "result": [{"label": "red block", "box": [1, 2, 3, 4]}, {"label": "red block", "box": [5, 6, 7, 8]}]
        }))
        .unwrap();
        memory.record(StepRecord {
            step: 1,
            reply: String::new(),
            action: None,
            outcome: detection,
            executed: true,
            moved: Default::default(),
        });
        let mut action = call(json!({"object": "Red block", "box": [9, 9, 9, 9]}));
        fill_box(&mut action, &tools(), &memory);
        assert_eq!(action.arguments["box"], json!([1, 2, 3, 4]), "the first detection of the label wins");
        let mut unseen = call(json!({"object": "blue block"}));
        fill_box(&mut unseen, &tools(), &memory);
        assert!(unseen.arguments.get("box").is_none(), "no detection: validation will say the box is missing");
    }
}
