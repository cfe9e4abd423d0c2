//! Skill schema files: each is an OpenAI function object (name, description, parameters) whose
//! `parameters` is a JSON Schema 2020-12. The file is checked against the function-object
//! schema kept in `schemas/`; `parameters` becomes the validator every call passes first.

use crate::catalog::{self, Location};
use crate::outcome::Violation;
use jsonschema::Validator;
use serde_json::Value;

/// The schema every skill schema file must satisfy.
pub const FUNCTION_SCHEMA_PATH: &str = "schemas/function.schema.json";

/// A schema file that is missing, malformed or not a valid function object.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {field}: {reason}")]
pub struct SchemaError {
    /// The offending file.
    pub file: String,
    /// JSON pointer of the offending field, or `-` for the whole file.
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

/// One skill's LLM signature, loaded and compiled.
pub struct SkillSchema {
    /// The file it came from.
    pub location: Location,
    /// The function object as written (what the LLM sees).
    pub function: Value,
    /// Its `parameters`, compiled.
    validator: Validator,
}

impl std::fmt::Debug for SkillSchema {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SkillSchema").field("location", &self.location).finish_non_exhaustive()
    }
}

fn error(location: &Location, field: &str, reason: impl Into<String>) -> SchemaError {
    SchemaError {
        file: location.to_string(),
        field: if field.is_empty() { "-".into() } else { field.into() },
        reason: reason.into(),
    }
}

/// Read a JSON file.
pub fn read_json(location: &Location) -> Result<Value, SchemaError> {
    let text = location.read_text().map_err(|e| error(location, "", format!("cannot read: {e}")))?;
    serde_json::from_str(&text).map_err(|e| error(location, "", format!("not valid JSON: {e}")))
}

/// Compile a JSON Schema as 2020-12, with no remote or file `$ref` resolution.
pub fn compile(schema: &Value) -> Result<Validator, String> {
    jsonschema::options().with_draft(jsonschema::Draft::Draft202012).build(schema).map_err(|e| e.to_string())
}

/// Every violation of `instance` against `validator`, as JSON pointer + reason.
pub fn violations(validator: &Validator, instance: &Value) -> Vec<Violation> {
    validator
        .iter_errors(instance)
        .map(|e| Violation { pointer: e.instance_path().to_string(), reason: e.to_string() })
        .collect()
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
pub fn check_meta(location: &Location, field: &str, schema: &Value) -> Result<(), SchemaError> {
    if let Err(err) = jsonschema::meta::validate(schema) {
        return Err(error(location, &format!("{field}{}", err.instance_path()), err.to_string()));
    }
    Ok(())
}

impl SkillSchema {
    /// Load a skill schema file, check it is a function object named `expected_name` with a
    /// valid 2020-12 `parameters` schema, and compile it.
    pub fn load(location: &Location, expected_name: &str) -> Result<Self, SchemaError> {
        let function = read_json(location)?;
        Self::from_value(location, expected_name, function)
    }

    /// As [`SkillSchema::load`], from an already-parsed document.
    pub fn from_value(location: &Location, expected_name: &str, function: Value) -> Result<Self, SchemaError> {
        if let Some(v) = violations(function_validator(), &function).into_iter().next() {
            return Err(error(location, &v.pointer, v.reason));
        }
        let name = function["name"].as_str().unwrap_or_default();
        if name != expected_name {
            return Err(error(location, "/name", format!("is '{name}' but the pack lists it as '{expected_name}'")));
        }
        let parameters = &function["parameters"];
        check_meta(location, "/parameters", parameters)?;
        let validator = compile(parameters).map_err(|e| error(location, "/parameters", e))?;
        Ok(Self { location: location.clone(), function, validator })
    }

    /// The skill's name.
    pub fn name(&self) -> &str {
        self.function["name"].as_str().unwrap_or_default()
    }

    /// The `parameters` schema as written.
    pub fn parameters(&self) -> &Value {
        &self.function["parameters"]
    }

    /// The function in the OpenAI tools format: `{"type": "function", "function": {...}}`.
    pub fn as_tool(&self) -> Value {
        serde_json::json!({"type": "function", "function": self.function})
    }

    /// Every violation of `args` against the parameters schema.
    pub fn validate(&self, args: &Value) -> Vec<Violation> {
        violations(&self.validator, args)
    }
}
