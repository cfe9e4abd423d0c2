//! Deriving a skill's `parameters` schema from its arguments type.

use schemars::{JsonSchema, generate::SchemaSettings};

/// The JSON Schema (2020-12) of `T`, as it appears in the skill's schema file under
/// `parameters`: the root's `$schema`, `title` and `description` are dropped (the file format
/// fixes the dialect; the function's own description is what the LLM reads), definitions are
/// inlined, and an argument-less skill still lists its (empty) `properties`.
pub fn parameters_schema<T: JsonSchema>() -> serde_json::Value {
    let mut settings = SchemaSettings::draft2020_12();
    settings.inline_subschemas = true;
    let schema = settings.into_generator().into_root_schema_for::<T>();
    let mut value = schema.to_value();
    if let Some(root) = value.as_object_mut() {
        root.remove("$schema");
        root.remove("title");
        root.remove("description");
        root.entry("properties").or_insert_with(|| serde_json::json!({}));
    }
    value
}
