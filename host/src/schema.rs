//! Skill schema files: each is an OpenAI function object (name, description, parameters) whose
//! `parameters` is a JSON Schema 2020-12. The file is checked against the function-object
//! schema kept in `schemas/`; `parameters` becomes the validator every call passes first.

use crate::catalog::{self, Location};
use crate::diagnostic::Diagnostic;
use crate::outcome::Violation;
use jsonschema::Validator;
use serde_json::Value;

/// The schema every skill schema file must satisfy.
pub const FUNCTION_SCHEMA_PATH: &str = "schemas/function.schema.json";

/// One skill's LLM signature, loaded and compiled.
pub struct SkillSchema {
    /// The file it came from.
    pub location: Location,
    /// The function object as written (what the LLM sees).
    pub function: Value,
    /// Its `parameters`, compiled.
    validator: Validator,
    /// Its arguments that must be copied from a detection.
    sources: Vec<DetectionSource>,
}

/// The annotation that marks an argument as copied from a detection result.
pub const SOURCE_KEY: &str = "x-lightplanner-source";
/// The annotation naming the argument that holds the detected object's label (default `object`).
pub const LABEL_KEY: &str = "x-lightplanner-label";

/// The argument that names the object in the gripper (`put`'s `object1`): the host knows it
/// (the name the call that took the object gave), so the step grammar fixes it and
/// `--choose score` fills it.
pub const HELD_ARGUMENT: &str = "object1";

/// Whether the tool's `function` names the held object ([`HELD_ARGUMENT`]): a skill that puts
/// down what the gripper holds.
pub fn takes_held(function: &Value) -> bool {
    function.pointer(&format!("/parameters/properties/{HELD_ARGUMENT}")).is_some()
}

/// The arguments that name an object, the one a call acts on or holds first (`pick`'s
/// `object`, `put`'s `object1` then `object2`): what the reasoning writer quotes, what the
/// goal grammar takes as a skill that names an object, what the host names a held object by.
pub const OBJECT_ARGUMENTS: [&str; 3] = ["object", HELD_ARGUMENT, "object2"];

/// The first object name a call's arguments give ([`OBJECT_ARGUMENTS`] in order): a
/// detection's query, a pick's object; what the loop guards compare calls by.
pub fn first_object_name(arguments: &Value) -> Option<&str> {
    OBJECT_ARGUMENTS.iter().find_map(|f| arguments.get(*f)).and_then(Value::as_str)
}

/// An argument JSON Schema cannot fully describe: its value must be a box that a detection of
/// this run returned (`"x-lightplanner-source": "detection"`). The step grammar offers only
/// remembered boxes there, and the planner re-checks every call (`planner::references`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DetectionSource {
    /// The argument holding the box, e.g. `box`.
    pub field: String,
    /// The argument naming the detected object, e.g. `object` (`object2` for `put`).
    pub label: Option<String>,
}

impl std::fmt::Debug for SkillSchema {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SkillSchema").field("location", &self.location).finish_non_exhaustive()
    }
}

fn error(location: &Location, field: &str, reason: impl Into<String>) -> Diagnostic {
    Diagnostic::new(location, field, reason)
}

/// Read a JSON file.
pub fn read_json(location: &Location) -> Result<Value, Diagnostic> {
    let text = location.read_text().map_err(|e| error(location, "", format!("cannot read: {e}")))?;
    serde_json::from_str(&text).map_err(|e| error(location, "", format!("not valid JSON: {e}")))
}

/// Compile a JSON Schema as 2020-12, with no remote or file `$ref` resolution.
pub fn compile(schema: &Value) -> Result<Validator, jsonschema::ValidationError<'static>> {
    jsonschema::options().with_draft(jsonschema::Draft::Draft202012).build(schema)
}

/// Every violation of `instance` against `validator`, as JSON pointer + reason.
pub fn violations(validator: &Validator, instance: &Value) -> Vec<Violation> {
    validator
        .iter_errors(instance)
        .map(|e| Violation { pointer: e.instance_path().to_string(), reason: bounded_reason(&e) })
        .collect()
}

/// Longest string argument the host passes to a skill (characters): labels and names are a
/// few words; a 10 MB argument was echoed into reports, traces and the next prompt
/// (docs/reliability.md row 23).
pub const MAX_ARGUMENT_CHARS: usize = 1024;

fn oversized_strings(value: &Value, pointer: &mut String, found: &mut Vec<Violation>) {
    match value {
        Value::String(text) => {
            let chars = text.chars().count();
            if chars > MAX_ARGUMENT_CHARS {
                found.push(Violation {
                    pointer: pointer.clone(),
                    reason: format!("a string of {chars} characters: the host takes at most {MAX_ARGUMENT_CHARS}"),
                });
            }
        }
        Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                let len = pointer.len();
                pointer.push_str(&format!("/{i}"));
                oversized_strings(item, pointer, found);
                pointer.truncate(len);
            }
        }
        Value::Object(map) => {
            for (key, item) in map {
                let len = pointer.len();
                pointer.push('/');
                pointer.push_str(&key.replace('~', "~0").replace('/', "~1"));
                oversized_strings(item, pointer, found);
                pointer.truncate(len);
            }
        }
        _ => {}
    }
}

/// Longest instance a violation's reason quotes whole (characters).
const QUOTED_CHARS: usize = 120;

/// The validator's message with an oversized instance replaced by what it is, so a 10 MB
/// argument gives a short refusal, not a 10 MB one (docs/reliability.md row 23).
fn bounded_reason(e: &jsonschema::ValidationError<'_>) -> String {
    let message = e.to_string();
    let quoted = e.instance().to_string();
    if quoted.chars().count() <= QUOTED_CHARS {
        return message;
    }
    let what = match e.instance().as_ref() {
        Value::String(text) => format!("a string of {} characters", text.chars().count()),
        Value::Array(items) => format!("an array of {} items", items.len()),
        Value::Object(map) => format!("an object of {} fields", map.len()),
        _ => format!("a value of {} characters", quoted.chars().count()),
    };
    let message = message.replace(&quoted, &format!("({what})"));
    if message.chars().count() <= 4 * QUOTED_CHARS {
        return message;
    }
    let cut: String = message.chars().take(4 * QUOTED_CHARS).collect();
    format!("{cut}...")
}

/// The compiled function-object schema.
fn function_validator() -> &'static Validator {
    static VALIDATOR: std::sync::OnceLock<Validator> = std::sync::OnceLock::new();
    VALIDATOR.get_or_init(|| {
        let bytes = catalog::builtin_file(FUNCTION_SCHEMA_PATH).expect("function schema is embedded");
        let schema: Value = serde_json::from_slice(bytes).expect("function schema is valid JSON");
        compile(&schema).expect("function schema compiles")
    })
}

/// Check that `schema` is itself a valid JSON Schema 2020-12 (against the meta-schema).
pub fn check_meta(location: &Location, field: &str, schema: &Value) -> Result<(), Diagnostic> {
    if let Err(err) = jsonschema::meta::validate(schema) {
        return Err(error(location, &format!("{field}{}", err.instance_path()), err.to_string()));
    }
    Ok(())
}

impl SkillSchema {
    /// Load a skill schema file, check it is a function object named `expected_name` with a
    /// valid 2020-12 `parameters` schema, and compile it.
    pub fn load(location: &Location, expected_name: &str) -> Result<Self, Diagnostic> {
        let function = read_json(location)?;
        Self::from_value(location, expected_name, function)
    }

    /// As [`SkillSchema::load`], from an already-parsed document.
    pub fn from_value(location: &Location, expected_name: &str, function: Value) -> Result<Self, Diagnostic> {
        if let Some(v) = violations(function_validator(), &function).into_iter().next() {
            return Err(error(location, &v.pointer, v.reason));
        }
        let name = function["name"].as_str().unwrap_or_default();
        if name != expected_name {
            return Err(error(location, "/name", format!("is '{name}' but the pack lists it as '{expected_name}'")));
        }
        let parameters = &function["parameters"];
        check_meta(location, "/parameters", parameters)?;
        let validator = compile(parameters).map_err(|e| error(location, "/parameters", e.to_string()))?;
        let sources = detection_sources(location, parameters)?;
        Ok(Self { location: location.clone(), function, validator, sources })
    }

    /// The skill's name.
    pub fn name(&self) -> &str {
        self.function["name"].as_str().unwrap_or_default()
    }

    /// The `parameters` schema as written.
    pub fn parameters(&self) -> &Value {
        &self.function["parameters"]
    }

    /// The function in the OpenAI tools format: `{"type": "function", "function": {...}}`,
    /// without the host's `x-lightplanner-*` annotations (they are for the host, not the model).
    pub fn as_tool(&self) -> Value {
        let mut function = self.function.clone();
        strip_annotations(&mut function);
        serde_json::json!({"type": "function", "function": function})
    }

    /// The arguments that must be copied from a detection.
    pub fn detection_sources(&self) -> &[DetectionSource] {
        &self.sources
    }

    /// Every violation of `args` against the parameters schema, and every string past the
    /// host's cap of [`MAX_ARGUMENT_CHARS`] whatever the schema says.
    pub fn validate(&self, args: &Value) -> Vec<Violation> {
        let mut found = Vec::new();
        oversized_strings(args, &mut String::new(), &mut found);
        if !found.is_empty() {
            return found;
        }
        violations(&self.validator, args)
    }
}

/// The detection-sourced arguments of a `parameters` schema, checked: the source must be
/// `detection` and the label argument a string property of the same schema.
fn detection_sources(location: &Location, parameters: &Value) -> Result<Vec<DetectionSource>, Diagnostic> {
    let mut sources = Vec::new();
    let Some(properties) = parameters.get("properties").and_then(Value::as_object) else { return Ok(sources) };
    for (field, schema) in properties {
        let pointer = format!("/parameters/properties/{field}");
        let Some(source) = schema.get(SOURCE_KEY) else {
            if schema.get(LABEL_KEY).is_some() {
                return Err(error(
                    location,
                    &format!("{pointer}/{LABEL_KEY}"),
                    format!("needs {SOURCE_KEY} beside it"),
                ));
            }
            continue;
        };
        if source != "detection" {
            return Err(error(location, &format!("{pointer}/{SOURCE_KEY}"), "the only source is \"detection\""));
        }
        let label = match schema.get(LABEL_KEY) {
            Some(Value::String(name)) => Some(name.clone()),
            Some(_) => return Err(error(location, &format!("{pointer}/{LABEL_KEY}"), "must be an argument name")),
            None => properties.contains_key("object").then(|| "object".to_string()),
        };
        if let Some(name) = &label {
            let is_string = properties.get(name).and_then(|p| p.get("type")).is_some_and(|t| t == "string");
            if !is_string {
                return Err(error(
                    location,
                    &format!("{pointer}/{LABEL_KEY}"),
                    format!("names '{name}', which is not a string argument of this skill"),
                ));
            }
        }
        sources.push(DetectionSource { field: field.clone(), label });
    }
    Ok(sources)
}

/// Remove every `x-lightplanner-*` key, at any depth.
fn strip_annotations(value: &mut Value) {
    match value {
        Value::Object(map) => {
            map.retain(|key, _| !key.starts_with("x-lightplanner-"));
            map.values_mut().for_each(strip_annotations);
        }
        Value::Array(items) => items.iter_mut().for_each(strip_annotations),
        _ => {}
    }
}
