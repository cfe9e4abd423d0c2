//! The transformer forward pass for the two GGUF architectures we run: `llama` (SmolLM2) and
//! `qwen2` (Qwen2.5, Qwen2.5-Coder, the paper's LightPlanner-1.5B), written on candle's
//! quantized building blocks so the KV cache is ours: it can be truncated to a shared prefix and
//! reused across planner steps. The matrix kernels are all behind [`QMatMul`] in this file, the
//! one place a faster kernel would replace them.
//!
//! Differences between the two: qwen2 has biases on q/k/v and rotates query/key halves (NeoX
//! style); llama GGUF files store q/k permuted for interleaved rotation (`rope_i`).

use candle_core::quantized::{QMatMul, QTensor, gguf_file};
use candle_core::{D, DType, Device, IndexOp, Module, Result, Tensor};
use std::sync::Arc;

/// Which architecture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arch {
    /// Llama / SmolLM2.
    Llama,
    /// Qwen2 / Qwen2.5.
    Qwen2,
}

/// Hyper-parameters read from the GGUF metadata.
#[derive(Debug, Clone)]
pub struct Config {
    /// Architecture.
    pub arch: Arch,
    /// Transformer blocks.
    pub layers: usize,
    /// Query heads.
    pub heads: usize,
    /// Key/value heads (grouped-query attention).
    pub kv_heads: usize,
    /// Model width.
    pub dim: usize,
    /// Width per head.
    pub head_dim: usize,
    /// RoPE base.
    pub rope_theta: f32,
    /// RMSNorm epsilon.
    pub eps: f64,
    /// Longest context the model was trained for.
    pub context: usize,
}

struct Layer {
    attn_norm: Tensor,
    wq: QMatMul,
    wk: QMatMul,
    wv: QMatMul,
    bias: Option<(Tensor, Tensor, Tensor)>,
    wo: QMatMul,
    ffn_norm: Tensor,
    gate: QMatMul,
    up: QMatMul,
    down: QMatMul,
}

/// Keys and values of every position computed so far, per layer.
#[derive(Clone, Default)]
pub struct KvCache {
    layers: Vec<Option<(Tensor, Tensor)>>,
    len: usize,
}

impl KvCache {
    /// Positions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Keep only the first `len` positions (a shared prompt prefix).
    pub fn truncate(&mut self, len: usize) -> Result<()> {
        if len >= self.len {
            return Ok(());
        }
        for slot in &mut self.layers {
            if let Some((k, v)) = slot.take() {
                *slot = if len == 0 { None } else { Some((k.narrow(2, 0, len)?, v.narrow(2, 0, len)?)) };
            }
        }
        self.len = len;
        Ok(())
    }
}

/// A loaded model.
pub struct Transformer {
    /// Its hyper-parameters.
    pub config: Config,
    embedding: Arc<QTensor>,
    layers: Vec<Layer>,
    norm: Tensor,
    output: QMatMul,
    cos: Tensor,
    sin: Tensor,
}

fn meta_u32(content: &gguf_file::Content, key: &str) -> Result<usize> {
    match content.metadata.get(key) {
        Some(v) => Ok(v.to_u32()? as usize),
        None => candle_core::bail!("GGUF metadata has no '{key}'"),
    }
}

fn meta_f32(content: &gguf_file::Content, key: &str) -> Option<f32> {
    content.metadata.get(key).and_then(|v| v.to_f32().ok())
}

impl Transformer {
    /// Load the weights of a `llama` or `qwen2` GGUF.
    pub fn load<R: std::io::Read + std::io::Seek>(
        content: &gguf_file::Content,
        reader: &mut R,
        device: &Device,
        max_context: usize,
    ) -> Result<Self> {
        let arch_name = content.metadata.get("general.architecture").and_then(|v| v.to_string().ok()).cloned();
        let arch = match arch_name.as_deref() {
            Some("llama") => Arch::Llama,
            Some("qwen2") => Arch::Qwen2,
            other => candle_core::bail!("unsupported GGUF architecture {other:?} (supported: llama, qwen2)"),
        };
        let p = arch_name.unwrap();
        let heads = meta_u32(content, &format!("{p}.attention.head_count"))?;
        let dim = meta_u32(content, &format!("{p}.embedding_length"))?;
        let config = Config {
            arch,
            layers: meta_u32(content, &format!("{p}.block_count"))?,
            heads,
            kv_heads: meta_u32(content, &format!("{p}.attention.head_count_kv"))?,
            dim,
            head_dim: dim / heads,
            rope_theta: meta_f32(content, &format!("{p}.rope.freq_base")).unwrap_or(10_000.0),
            eps: meta_f32(content, &format!("{p}.attention.layer_norm_rms_epsilon")).unwrap_or(1e-6) as f64,
            context: meta_u32(content, &format!("{p}.context_length"))?.min(max_context),
        };
        let mut tensor = |name: &str| content.tensor(reader, name, device);
        let embedding = Arc::new(tensor("token_embd.weight")?);
        let norm = tensor("output_norm.weight")?.dequantize(device)?;
        let output = match tensor("output.weight") {
            Ok(t) => QMatMul::from_qtensor(t)?,
            Err(_) => QMatMul::from_arc(embedding.clone())?,
        };
        let mut layers = Vec::with_capacity(config.layers);
        for i in 0..config.layers {
            let name = |n: &str| format!("blk.{i}.{n}");
            let bias = if arch == Arch::Qwen2 {
                Some((
                    tensor(&name("attn_q.bias"))?.dequantize(device)?,
                    tensor(&name("attn_k.bias"))?.dequantize(device)?,
                    tensor(&name("attn_v.bias"))?.dequantize(device)?,
                ))
            } else {
                None
            };
            layers.push(Layer {
                attn_norm: tensor(&name("attn_norm.weight"))?.dequantize(device)?,
                wq: QMatMul::from_qtensor(tensor(&name("attn_q.weight"))?)?,
                wk: QMatMul::from_qtensor(tensor(&name("attn_k.weight"))?)?,
                wv: QMatMul::from_qtensor(tensor(&name("attn_v.weight"))?)?,
                bias,
                wo: QMatMul::from_qtensor(tensor(&name("attn_output.weight"))?)?,
                ffn_norm: tensor(&name("ffn_norm.weight"))?.dequantize(device)?,
                gate: QMatMul::from_qtensor(tensor(&name("ffn_gate.weight"))?)?,
                up: QMatMul::from_qtensor(tensor(&name("ffn_up.weight"))?)?,
                down: QMatMul::from_qtensor(tensor(&name("ffn_down.weight"))?)?,
            });
        }
        let half = config.head_dim / 2;
        let inv: Vec<f32> =
            (0..half).map(|i| 1.0 / config.rope_theta.powf(2.0 * i as f32 / config.head_dim as f32)).collect();
        let inv = Tensor::from_vec(inv, (1, half), device)?;
        let positions =
            Tensor::arange(0u32, config.context as u32, device)?.to_dtype(DType::F32)?.reshape((config.context, 1))?;
        let freqs = positions.matmul(&inv)?;
        Ok(Self { cos: freqs.cos()?, sin: freqs.sin()?, config, embedding, layers, norm, output })
    }

    /// A cache sized for this model.
    pub fn new_cache(&self) -> KvCache {
        KvCache { layers: vec![None; self.config.layers], len: 0 }
    }

    /// Feed `tokens` after what `cache` holds; returns the logits of the last position.
    pub fn forward(&self, tokens: &[u32], cache: &mut KvCache) -> Result<Tensor> {
        let c = &self.config;
        let (seq, start) = (tokens.len(), cache.len);
        if start + seq > c.context {
            candle_core::bail!("the context is full: {} + {seq} tokens exceed {}", start, c.context);
        }
        let device = self.cos.device();
        let ids = Tensor::new(tokens, device)?;
        let mut x = self.embedding.embedding(&ids)?.unsqueeze(0)?;
        let cos = self.cos.narrow(0, start, seq)?;
        let sin = self.sin.narrow(0, start, seq)?;
        let mask = (seq > 1).then(|| causal_mask(seq, start, device)).transpose()?;
        for (layer, slot) in self.layers.iter().zip(cache.layers.iter_mut()) {
            let h = candle_nn::ops::rms_norm(&x, &layer.attn_norm, c.eps as f32)?;
            let (mut q, mut k, mut v) = (layer.wq.forward(&h)?, layer.wk.forward(&h)?, layer.wv.forward(&h)?);
            if let Some((bq, bk, bv)) = &layer.bias {
                q = q.broadcast_add(bq)?;
                k = k.broadcast_add(bk)?;
                v = v.broadcast_add(bv)?;
            }
            let heads = |t: Tensor, n: usize| t.reshape((1, seq, n, c.head_dim))?.transpose(1, 2)?.contiguous();
            let (q, k, v) = (heads(q, c.heads)?, heads(k, c.kv_heads)?, heads(v, c.kv_heads)?);
            let (q, k) = match c.arch {
                Arch::Qwen2 => {
                    (candle_nn::rotary_emb::rope(&q, &cos, &sin)?, candle_nn::rotary_emb::rope(&k, &cos, &sin)?)
                }
                Arch::Llama => {
                    (candle_nn::rotary_emb::rope_i(&q, &cos, &sin)?, candle_nn::rotary_emb::rope_i(&k, &cos, &sin)?)
                }
            };
            let (k, v) = match slot.take() {
                Some((pk, pv)) => (Tensor::cat(&[&pk, &k], 2)?, Tensor::cat(&[&pv, &v], 2)?),
                None => (k, v),
            };
            *slot = Some((k.clone(), v.clone()));
            let group = c.heads / c.kv_heads;
            let k = candle_transformers::utils::repeat_kv(k, group)?.contiguous()?;
            let v = candle_transformers::utils::repeat_kv(v, group)?.contiguous()?;
            let scale = 1.0 / (c.head_dim as f64).sqrt();
            let mut att = (q.matmul(&k.t()?)? * scale)?;
            if let Some(mask) = &mask {
                att = att.broadcast_add(mask)?;
            }
            let att = candle_nn::ops::softmax_last_dim(&att)?;
            let out = att.matmul(&v)?.transpose(1, 2)?.reshape((1, seq, c.dim))?;
            x = (x + layer.wo.forward(&out)?)?;
            let h = candle_nn::ops::rms_norm(&x, &layer.ffn_norm, c.eps as f32)?;
            let gated = (candle_nn::ops::silu(&layer.gate.forward(&h)?)? * layer.up.forward(&h)?)?;
            x = (x + layer.down.forward(&gated)?)?;
        }
        cache.len = start + seq;
        let last = x.i((.., seq - 1..seq, ..))?;
        let last = candle_nn::ops::rms_norm(&last, &self.norm, c.eps as f32)?;
        self.output.forward(&last)?.squeeze(0)?.squeeze(0)?.to_dtype(DType::F32)
    }
}

/// Additive mask for `seq` new positions after `start` cached ones: position i sees 0..=start+i.
fn causal_mask(seq: usize, start: usize, device: &Device) -> Result<Tensor> {
    let total = start + seq;
    let mask: Vec<f32> =
        (0..seq).flat_map(|i| (0..total).map(move |j| if j > start + i { f32::NEG_INFINITY } else { 0.0 })).collect();
    Tensor::from_vec(mask, (seq, total), device)
}

/// Index of the largest logit (greedy decoding).
pub fn argmax(logits: &Tensor) -> Result<u32> {
    logits.argmax(D::Minus1)?.to_scalar::<u32>()
}
