//! The tokenizer, built from the GGUF's own metadata (`tokenizer.ggml.*`: tokens, merges, token
//! types, pre-tokenizer type) with candle's GGUF → `tokenizers` bridge; special tokens the chat
//! template writes (`<|im_start|>`, `<tool_call>`) are matched whole. One correction: candle
//! maps the `smollm` pre-tokenizer to plain GPT-2, but SmolLM2's own tokenizer first splits
//! every digit apart, so we install that sequence.

use candle_core::quantized::gguf_file;
use candle_core::quantized::tokenizer::TokenizerFromGguf;
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::pre_tokenizers::digits::Digits;
use tokenizers::pre_tokenizers::sequence::Sequence;

/// Why a tokenizer could not be built.
#[derive(Debug, thiserror::Error)]
#[error("tokenizer: {0}")]
pub struct TokenizerError(String);

/// A GGUF model's tokenizer.
pub struct Tokenizer {
    inner: tokenizers::Tokenizer,
    /// End-of-sequence token.
    pub eos: Option<u32>,
}

impl Tokenizer {
    /// Build the tokenizer a GGUF file describes.
    pub fn from_gguf(content: &gguf_file::Content) -> Result<Self, TokenizerError> {
        let mut inner = tokenizers::Tokenizer::from_gguf(content).map_err(|e| TokenizerError(e.to_string()))?;
        let pre = content.metadata.get("tokenizer.ggml.pre").and_then(|v| v.to_string().ok()).cloned();
        if pre.as_deref() == Some("smollm") {
            let sequence = Sequence::new(vec![Digits::new(true).into(), ByteLevel::new(false, true, true).into()]);
            inner.with_pre_tokenizer(Some(sequence));
        }
        let eos = content.metadata.get("tokenizer.ggml.eos_token_id").and_then(|v| v.to_u32().ok());
        Ok(Self { inner, eos })
    }

    /// Vocabulary size, special tokens included.
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// The id of a token's exact text (a special token such as `<|im_end|>`).
    pub fn token_id(&self, text: &str) -> Option<u32> {
        self.inner.token_to_id(text)
    }

    /// Encode `text`; special tokens written in it become their ids.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>, TokenizerError> {
        let encoding = self.inner.encode_fast(text, true).map_err(|e| TokenizerError(e.to_string()))?;
        Ok(encoding.get_ids().to_vec())
    }

    /// Decode ids to text, special tokens included.
    pub fn decode(&self, ids: &[u32]) -> Result<String, TokenizerError> {
        self.inner.decode(ids, false).map_err(|e| TokenizerError(e.to_string()))
    }
}
