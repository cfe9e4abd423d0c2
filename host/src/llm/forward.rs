//! The transformer forward pass for the two GGUF architectures we run: `llama` (SmolLM2) and
//! `qwen2` (Qwen2.5, Qwen2.5-Coder, the paper's LightPlanner-1.5B), written on candle's
//! quantized building blocks so the KV cache is ours: it can be truncated to a shared prefix and
//! reused across planner steps. Every matrix product goes through [`Linear`] here, which hands
//! it to [`super::weights`] (our kernels in [`super::kernels`] on the mapped blocks) or to
//! candle's `QMatMul` (`--weights repacked`): the one place kernels are chosen.
//!
//! Differences between the two: qwen2 has biases on q/k/v and rotates query/key halves (NeoX
//! style); llama GGUF files store q/k permuted for interleaved rotation (`rope_i`).

use super::weights::{Gguf, QMatrix, WeightLayout};
use candle_core::quantized::QMatMul;
use candle_core::{D, DType, Device, IndexOp, Module, Result, Tensor};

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

/// A matrix weight with the kernel that multiplies by it.
enum Linear {
    /// A view into the mapped file, multiplied by candle's block kernels.
    Mapped(QMatrix),
    /// candle's `QMatMul`, with its repacked copies.
    Repacked(QMatMul),
}

impl Linear {
    fn load(gguf: &Gguf, name: &str, layout: WeightLayout) -> Result<Self> {
        Ok(match layout {
            WeightLayout::Mapped => Self::Mapped(gguf.matrix(name)?),
            WeightLayout::Repacked => Self::Repacked(QMatMul::from_qtensor(gguf.qtensor(name)?)?),
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            Self::Mapped(m) => m.matmul(x),
            Self::Repacked(m) => m.forward(x),
        }
    }
}

struct Layer {
    attn_norm: Tensor,
    wq: Linear,
    wk: Linear,
    wv: Linear,
    bias: Option<(Tensor, Tensor, Tensor)>,
    wo: Linear,
    ffn_norm: Tensor,
    gate: Linear,
    up: Linear,
    down: Linear,
}

/// Keys and values of every position computed so far, per layer, in buffers allocated once
/// for the whole context (`(kv_heads, context, head_dim)`, written in place: no copy of the
/// cache per token). The buffers are zero-initialised lazily by the OS, so only the positions
/// actually used become resident.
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

    /// Keep only the first `len` positions (a shared prompt prefix); later writes overwrite
    /// the rest.
    pub fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }

    /// Every position held, in parts: layer by layer, keys then values, each `(kv_heads,
    /// len, head_dim)` row-major f32 — what the prefix store writes to disk, one part at a
    /// time (a whole copy of a 1.5B's 2,000-token cache would be 200 MB more memory).
    pub fn export_part(&self, part: usize) -> Result<Vec<f32>> {
        let Some(Some((k, v))) = self.layers.get(part / 2) else {
            candle_core::bail!("part {part} of the cache was never written")
        };
        let buf = if part.is_multiple_of(2) { k } else { v };
        buf.narrow(1, 0, self.len)?.contiguous()?.flatten_all()?.to_vec1::<f32>()
    }

    /// How many parts [`KvCache::export_part`] has.
    pub fn parts(&self) -> usize {
        2 * self.layers.len()
    }
}

/// A loaded model.
pub struct Transformer {
    /// Its hyper-parameters.
    pub config: Config,
    embedding: QMatrix,
    layers: Vec<Layer>,
    norm: Tensor,
    output: Linear,
    cos: Tensor,
    sin: Tensor,
}

fn meta_u32(content: &candle_core::quantized::gguf_file::Content, key: &str) -> Result<usize> {
    match content.metadata.get(key) {
        Some(v) => Ok(v.to_u32()? as usize),
        None => candle_core::bail!("GGUF metadata has no '{key}'"),
    }
}

fn meta_f32(content: &candle_core::quantized::gguf_file::Content, key: &str) -> Option<f32> {
    content.metadata.get(key).and_then(|v| v.to_f32().ok())
}

/// The hyper-parameters of a `llama` or `qwen2` GGUF, its context capped at `max_context`.
pub fn read_config(content: &candle_core::quantized::gguf_file::Content, max_context: usize) -> Result<Config> {
    let arch_name = content.metadata.get("general.architecture").and_then(|v| v.to_string().ok()).cloned();
    let arch = match arch_name.as_deref() {
        Some("llama") => Arch::Llama,
        Some("qwen2") => Arch::Qwen2,
        other => candle_core::bail!("unsupported GGUF architecture {other:?} (supported: llama, qwen2)"),
    };
    let p = arch_name.unwrap_or_default();
    let heads = meta_u32(content, &format!("{p}.attention.head_count"))?;
    let dim = meta_u32(content, &format!("{p}.embedding_length"))?;
    Ok(Config {
        arch,
        layers: meta_u32(content, &format!("{p}.block_count"))?,
        heads,
        kv_heads: meta_u32(content, &format!("{p}.attention.head_count_kv"))?,
        dim,
        head_dim: dim / heads,
        rope_theta: meta_f32(content, &format!("{p}.rope.freq_base")).unwrap_or(10_000.0),
        eps: meta_f32(content, &format!("{p}.attention.layer_norm_rms_epsilon")).unwrap_or(1e-6) as f64,
        context: meta_u32(content, &format!("{p}.context_length"))?.min(max_context),
    })
}

/// RoPE's cosine and sine tables, `(context, head_dim / 2)`.
pub fn rope_tables(config: &Config) -> Result<(Tensor, Tensor)> {
    let device = &Device::Cpu;
    let half = config.head_dim / 2;
    let inv: Vec<f32> =
        (0..half).map(|i| 1.0 / config.rope_theta.powf(2.0 * i as f32 / config.head_dim as f32)).collect();
    let inv = Tensor::from_vec(inv, (1, half), device)?;
    let positions =
        Tensor::arange(0u32, config.context as u32, device)?.to_dtype(DType::F32)?.reshape((config.context, 1))?;
    let freqs = positions.matmul(&inv)?;
    Ok((freqs.cos()?, freqs.sin()?))
}

impl Transformer {
    /// Load the weights of a `llama` or `qwen2` GGUF.
    pub fn load(gguf: &Gguf, layout: WeightLayout, max_context: usize) -> Result<Self> {
        let content = &gguf.content;
        let config = read_config(content, max_context)?;
        let arch = config.arch;
        let linear = |name: &str| Linear::load(gguf, name, layout);
        let embedding = gguf.matrix("token_embd.weight")?;
        let norm = gguf.vector("output_norm.weight")?;
        // Models with tied embeddings (Qwen2.5 small sizes, SmolLM2) have no output matrix.
        let output_name =
            if content.tensor_infos.contains_key("output.weight") { "output.weight" } else { "token_embd.weight" };
        let output = linear(output_name)?;
        if output_name == "output.weight" {
            embedding.release_pages();
        }
        let mut layers = Vec::with_capacity(config.layers);
        for i in 0..config.layers {
            let name = |n: &str| format!("blk.{i}.{n}");
            let bias = if arch == Arch::Qwen2 {
                Some((
                    gguf.vector(&name("attn_q.bias"))?,
                    gguf.vector(&name("attn_k.bias"))?,
                    gguf.vector(&name("attn_v.bias"))?,
                ))
            } else {
                None
            };
            layers.push(Layer {
                attn_norm: gguf.vector(&name("attn_norm.weight"))?,
                wq: linear(&name("attn_q.weight"))?,
                wk: linear(&name("attn_k.weight"))?,
                wv: linear(&name("attn_v.weight"))?,
                bias,
                wo: linear(&name("attn_output.weight"))?,
                ffn_norm: gguf.vector(&name("ffn_norm.weight"))?,
                gate: linear(&name("ffn_gate.weight"))?,
                up: linear(&name("ffn_up.weight"))?,
                down: linear(&name("ffn_down.weight"))?,
            });
        }
        if layout == WeightLayout::Repacked {
            gguf.release_pages();
        }
        let (cos, sin) = rope_tables(&config)?;
        Ok(Self { cos, sin, config, embedding, layers, norm, output })
    }

    /// Width of the logits: the embedding's rows (can exceed the tokenizer's vocabulary, e.g.
    /// Qwen2.5 pads 151,665 tokens to 151,936 rows).
    pub fn vocab(&self) -> usize {
        self.embedding.rows()
    }

    /// The longest context it holds (the GGUF's trained length capped by `--context`).
    pub fn context(&self) -> usize {
        self.config.context
    }

    /// A cache sized for this model.
    pub fn new_cache(&self) -> KvCache {
        KvCache { layers: vec![None; self.config.layers], len: 0 }
    }

    /// Floats of one part of [`KvCache::export_part`] for `len` positions of this model.
    pub fn cache_part_floats(&self, len: usize) -> usize {
        let c = &self.config;
        c.kv_heads * len * c.head_dim
    }

    /// Make `into` hold the first `keep` of `len` positions, its parts (the layout of
    /// [`KvCache::export_part`], in order) given by `next_part`, in the buffers it has (of the
    /// whole context, as a prefill makes them; allocated where it has none). Reusing them
    /// matters: a buffer dropped and allocated again comes back from the heap, where the
    /// allocator zeroes it whole, so every context position became resident (peak RSS 1,756
    /// MiB over three tasks of an eval at a context of 8192; 1,458 MiB with the buffers reused).
    /// On an error `into` holds nothing.
    pub fn import_cache(
        &self,
        into: &mut KvCache,
        len: usize,
        keep: usize,
        mut next_part: impl FnMut(usize) -> Result<Vec<f32>>,
    ) -> Result<()> {
        let c = &self.config;
        if keep > len || len > c.context {
            candle_core::bail!("a stored cache of {len} positions does not fit a context of {}", c.context);
        }
        let device = self.cos.device();
        // What it held is overwritten from here on.
        into.len = 0;
        into.layers.resize(c.layers, None);
        for slot in into.layers.iter_mut() {
            if slot.is_none() {
                let zeros = || Tensor::zeros((c.kv_heads, c.context, c.head_dim), DType::F32, device);
                *slot = Some((zeros()?, zeros()?));
            }
            let (k, v) = slot.as_ref().expect("allocated above");
            for buf in [k, v] {
                let part = next_part(self.cache_part_floats(len))?;
                let stored = Tensor::from_vec(part, (c.kv_heads, len, c.head_dim), device)?.narrow(1, 0, keep)?;
                buf.slice_set(&stored.contiguous()?, 1, 0)?;
            }
        }
        into.len = keep;
        Ok(())
    }

    /// Feed `tokens` after what `cache` holds; returns the logits of the last position.
    pub fn forward(&self, tokens: &[u32], cache: &mut KvCache) -> Result<Tensor> {
        let x = self.hidden(tokens, cache, false)?;
        let last = x.i((.., tokens.len() - 1..tokens.len(), ..))?;
        self.logits(&last)?.squeeze(0)?.squeeze(0)
    }

    /// As [`Transformer::forward`], with the logits of every fed position, one row each
    /// (`tokens.len()` x vocab): what verifying drafted tokens needs. Attention is computed
    /// one position at a time, with the shapes a single-token step uses, so each row equals
    /// the logits that feeding the tokens one by one would give (the matrix kernels already
    /// compute each row alike whatever the batch).
    pub fn forward_all(&self, tokens: &[u32], cache: &mut KvCache) -> Result<Tensor> {
        let x = self.hidden(tokens, cache, true)?;
        self.logits(&x)?.squeeze(0)
    }

    /// The final norm and the output projection.
    fn logits(&self, x: &Tensor) -> Result<Tensor> {
        let x = candle_nn::ops::rms_norm(x, &self.norm, self.config.eps as f32)?;
        self.output.forward(&x)?.to_dtype(DType::F32)
    }

    /// The hidden states of `tokens` after every layer (1 x seq x dim), appending their keys
    /// and values to `cache`; with `per_position`, attention runs position by position.
    fn hidden(&self, tokens: &[u32], cache: &mut KvCache, per_position: bool) -> Result<Tensor> {
        let c = &self.config;
        let (seq, start) = (tokens.len(), cache.len);
        if start + seq > c.context {
            candle_core::bail!("the context is full: {} + {seq} tokens exceed {}", start, c.context);
        }
        let device = self.cos.device();
        let mut x = self.embedding.rows_f32(tokens)?.unsqueeze(0)?;
        let cos = self.cos.narrow(0, start, seq)?;
        let sin = self.sin.narrow(0, start, seq)?;
        // The CPU applies the causal mask inside its fused softmax ([`super::attention`]).
        let mask = (seq > 1 && !device.is_cpu()).then(|| causal_mask(seq, start, device)).transpose()?;
        let total = start + seq;
        let group = c.heads / c.kv_heads;
        let scale = 1.0 / (c.head_dim as f64).sqrt();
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
            // Append to the preallocated cache in place, then attend over its first `total` rows.
            let (kbuf, vbuf) = match slot {
                Some(bufs) => bufs,
                None => slot.insert((
                    Tensor::zeros((c.kv_heads, c.context, c.head_dim), DType::F32, device)?,
                    Tensor::zeros((c.kv_heads, c.context, c.head_dim), DType::F32, device)?,
                )),
            };
            kbuf.slice_set(&k.squeeze(0)?.contiguous()?, 1, start)?;
            vbuf.slice_set(&v.squeeze(0)?.contiguous()?, 1, start)?;
            // Grouped-query attention without copying K/V per query head: the `group` query
            // heads that share a KV head are stacked as rows of one matmul against it.
            let attend = |q: &Tensor, rows: usize, seen: usize, mask: Option<&Tensor>| -> Result<Tensor> {
                let (k, v) = (kbuf.narrow(1, 0, seen)?, vbuf.narrow(1, 0, seen)?);
                let q = q.reshape((c.kv_heads, group * rows, c.head_dim))?;
                let scores = q.matmul(&k.t()?)?;
                let weights = if device.is_cpu() {
                    super::attention::causal_softmax(&scores, scale, rows)?;
                    scores
                } else {
                    let mut att = (scores * scale)?;
                    if let Some(mask) = mask {
                        att = att.reshape((c.kv_heads, group, rows, seen))?.broadcast_add(mask)?;
                        att = att.reshape((c.kv_heads, group * rows, seen))?;
                    }
                    candle_nn::ops::softmax_last_dim(&att)?
                };
                weights.matmul(&v)?.reshape((1, c.heads, rows, c.head_dim))
            };
            let heads_out = if per_position && seq > 1 {
                let per: Vec<Tensor> = (0..seq)
                    .map(|i| attend(&q.narrow(2, i, 1)?.contiguous()?, 1, start + i + 1, None))
                    .collect::<Result<_>>()?;
                Tensor::cat(&per, 2)?
            } else {
                attend(&q, seq, total, mask.as_ref())?
            };
            let out = heads_out.transpose(1, 2)?.reshape((1, seq, c.dim))?;
            x = (x + layer.wo.forward(&out)?)?;
            let h = candle_nn::ops::rms_norm(&x, &layer.ffn_norm, c.eps as f32)?;
            let gated = (candle_nn::ops::silu(&layer.gate.forward(&h)?)? * layer.up.forward(&h)?)?;
            x = (x + layer.down.forward(&gated)?)?;
        }
        cache.len = start + seq;
        Ok(x)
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
