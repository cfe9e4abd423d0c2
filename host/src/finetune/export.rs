//! The end of a fine-tuning run: the adapters merged into the base (`W + s·B A`), the adapted
//! projections re-quantized to Q8_0 (a 4-bit re-quantization would round much of a small
//! update away) and every other tensor copied block for block, with the base's metadata —
//! tokenizer and chat template included, so the model prompts and tokenizes as its base did —
//! written as a GGUF the planner loads like any other.

use super::{FinetuneError, file_error};
use crate::finetune::lora::LoraModel;
use crate::llm::weights::Gguf;
use candle_core::quantized::gguf_file::Value;
use candle_core::quantized::{GgmlDType, QTensor};
use std::path::Path;

/// The type the adapted projections are written in.
pub const MERGED_TYPE: GgmlDType = GgmlDType::Q8_0;

/// Write `base` with `model`'s adapters merged to `out` (atomically), named `name` in its
/// metadata.
pub fn write_merged(model: &LoraModel, base: &Path, out: &Path, name: &str) -> Result<(), FinetuneError> {
    let gguf = Gguf::open(base).map_err(|e| file_error(base, format!("not a readable GGUF file: {e}")))?;
    let mut names: Vec<&String> = gguf.content.tensor_infos.keys().collect();
    names.sort_by_key(|n| gguf.content.tensor_infos[*n].offset);
    let mut tensors: Vec<(String, QTensor)> = Vec::with_capacity(names.len());
    for tensor_name in names {
        let tensor = match model.merged(tensor_name)? {
            Some(merged) => QTensor::quantize(&merged, MERGED_TYPE)?,
            None => gguf.qtensor(tensor_name)?,
        };
        tensors.push((tensor_name.clone(), tensor));
    }
    let mut metadata: Vec<(String, Value)> =
        gguf.content.metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    metadata.retain(|(k, _)| k != "general.name" && !k.starts_with("lightplanner."));
    metadata.push(("general.name".into(), Value::String(name.to_string())));
    let base_name = base.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    metadata.push(("lightplanner.finetune.base".into(), Value::String(base_name)));
    let lora = &model.lora;
    let targets: Vec<&str> = lora.targets.iter().map(|t| t.as_str()).collect();
    metadata.push((
        "lightplanner.finetune.lora".into(),
        Value::String(format!("rank {} alpha {} on {}", lora.rank, lora.alpha, targets.join(","))),
    ));
    let partial = out.with_extension("gguf.partial");
    let mut file = std::io::BufWriter::new(std::fs::File::create(&partial).map_err(|e| file_error(&partial, e))?);
    let meta_refs: Vec<(&str, &Value)> = metadata.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let tensor_refs: Vec<(&str, &QTensor)> = tensors.iter().map(|(k, t)| (k.as_str(), t)).collect();
    candle_core::quantized::gguf_file::write(&mut file, &meta_refs, &tensor_refs)?;
    use std::io::Write;
    file.flush().map_err(|e| file_error(&partial, e))?;
    drop(file);
    std::fs::rename(&partial, out).map_err(|e| file_error(out, e))
}
