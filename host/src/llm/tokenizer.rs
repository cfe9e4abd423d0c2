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

    /// Encode `text` as the model would see it in the middle of a reply: no start-of-text token
    /// is added (what the grammar's forced text is tokenized with).
    pub fn encode_plain(&self, text: &str) -> Result<Vec<u32>, TokenizerError> {
        let encoding = self.inner.encode_fast(text, false).map_err(|e| TokenizerError(e.to_string()))?;
        Ok(encoding.get_ids().to_vec())
    }

    /// Every token's bytes, by id, for the grammar's token trie: a byte-level BPE token's text
    /// mapped back to bytes (GPT-2's byte-to-unicode table), a SentencePiece token's with `▁` as
    /// a space and `<0xNN>` as that byte; special tokens as llguidance marks them (0xFF + name),
    /// so no grammar text can produce them.
    pub fn token_bytes(&self) -> Vec<Vec<u8>> {
        let byte_level = matches!(self.inner.get_decoder(), Some(tokenizers::decoders::DecoderWrapper::ByteLevel(_)));
        let unicode_to_byte = unicode_to_byte();
        let added = self.inner.get_added_tokens_decoder();
        (0..self.vocab_size() as u32)
            .map(|id| {
                if let Some(token) = added.get(&id) {
                    if token.special {
                        let mut bytes = vec![0xFF];
                        bytes.extend_from_slice(token.content.as_bytes());
                        return bytes;
                    }
                    return token.content.as_bytes().to_vec();
                }
                let Some(text) = self.inner.id_to_token(id) else { return Vec::new() };
                if byte_level {
                    text.chars()
                        .flat_map(|c| match unicode_to_byte.get(&c) {
                            Some(&b) => vec![b],
                            None => c.to_string().into_bytes(),
                        })
                        .collect()
                } else if let Some(hex) = text.strip_prefix("<0x").and_then(|t| t.strip_suffix('>')) {
                    u8::from_str_radix(hex, 16).map(|b| vec![b]).unwrap_or_else(|_| text.into_bytes())
                } else {
                    text.replace('\u{2581}', " ").into_bytes()
                }
            })
            .collect()
    }

    /// Decode ids to text, special tokens included.
    pub fn decode(&self, ids: &[u32]) -> Result<String, TokenizerError> {
        self.inner.decode(ids, false).map_err(|e| TokenizerError(e.to_string()))
    }
}

/// GPT-2's byte-level alphabet, inverted: the printable character each byte is written as in a
/// byte-level BPE vocabulary, back to the byte.
fn unicode_to_byte() -> std::collections::HashMap<char, u8> {
    let printable = |b: u32| (33..=126).contains(&b) || (161..=172).contains(&b) || (174..=255).contains(&b);
    let mut map = std::collections::HashMap::new();
    let mut shifted = 0;
    for b in 0..=255u32 {
        let c = if printable(b) {
            b
        } else {
            shifted += 1;
            255 + shifted
        };
        map.insert(char::from_u32(c).expect("valid code point"), b as u8);
    }
    map
}
