//! The transformer of [`crate::llm::forward`] again, for training: the GGUF's weights
//! dequantized to f32 and frozen, low-rank adapters (LoRA: `W x + s·B A x`, `A` random, `B`
//! zero, so training starts at the base model) on the chosen projections as the only trained
//! variables, and every operation one candle can differentiate (its fused RMSNorm, RoPE and
//! softmax kernels have no backward pass; the compositions here compute the same functions).
//! One sequence at a time; samples that start with the same prompt can share its keys and values
//! ([`Prefix`]).

use crate::llm::forward::{Arch, Config};
use crate::llm::weights::Gguf;
use candle_core::{D, DType, Device, Result, Tensor, Var};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use std::collections::BTreeMap;

/// A projection an adapter can sit on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// Attention query.
    Q,
    /// Attention key.
    K,
    /// Attention value.
    V,
    /// Attention output.
    O,
    /// MLP gate.
    Gate,
    /// MLP up.
    Up,
    /// MLP down.
    Down,
}

impl Target {
    /// Every projection.
    pub const ALL: [Target; 7] = [Target::Q, Target::K, Target::V, Target::O, Target::Gate, Target::Up, Target::Down];

    /// The tensor's name in layer `layer` of a GGUF.
    pub fn tensor(self, layer: usize) -> String {
        let name = match self {
            Target::Q => "attn_q",
            Target::K => "attn_k",
            Target::V => "attn_v",
            Target::O => "attn_output",
            Target::Gate => "ffn_gate",
            Target::Up => "ffn_up",
            Target::Down => "ffn_down",
        };
        format!("blk.{layer}.{name}.weight")
    }

    /// The name as options spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Target::Q => "q",
            Target::K => "k",
            Target::V => "v",
            Target::O => "o",
            Target::Gate => "gate",
            Target::Up => "up",
            Target::Down => "down",
        }
    }
}

impl std::str::FromStr for Target {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Target::ALL.into_iter().find(|t| t.as_str() == s).ok_or_else(|| {
            let names: Vec<&str> = Target::ALL.iter().map(|t| t.as_str()).collect();
            format!("unknown projection '{s}' (expected one of {})", names.join(", "))
        })
    }
}

/// The adapters' shape.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LoraConfig {
    /// Rank of `A` (`r x in`) and `B` (`out x r`).
    pub rank: usize,
    /// `s = alpha / rank` scales the adapter's output.
    pub alpha: f64,
    /// The projections that get one, in every layer.
    pub targets: Vec<Target>,
}

impl LoraConfig {
    /// The scale of the adapter's output.
    pub fn scale(&self) -> f64 {
        self.alpha / self.rank as f64
    }
}

/// One adapter: `A` and `B`.
pub struct Adapter {
    /// `r x in`, random at the start.
    pub a: Var,
    /// `out x r`, zero at the start.
    pub b: Var,
}

struct Proj {
    w: Tensor,
    adapter: Option<Adapter>,
}

impl Proj {
    /// `x Wᵀ + s·(x Aᵀ) Bᵀ`; `detached`: the adapter as a constant (no gradient to it).
    fn forward(&self, x: &Tensor, scale: f64, detached: bool) -> Result<Tensor> {
        let base = x.matmul(&self.w.t()?)?;
        let Some(ad) = &self.adapter else { return Ok(base) };
        let (a, b) = if detached {
            (ad.a.as_tensor().detach(), ad.b.as_tensor().detach())
        } else {
            (ad.a.as_tensor().clone(), ad.b.as_tensor().clone())
        };
        base + (x.matmul(&a.t()?)?.matmul(&b.t()?)? * scale)?
    }
}

struct Layer {
    attn_norm: Tensor,
    q: Proj,
    k: Proj,
    v: Proj,
    bias: Option<(Tensor, Tensor, Tensor)>,
    o: Proj,
    ffn_norm: Tensor,
    gate: Proj,
    up: Proj,
    down: Proj,
}

/// The keys and values of a token sequence, per layer, with the adapters as they were when it
/// was made ([`LoraModel::prefix`]).
#[derive(Default)]
pub struct Prefix {
    tokens: Vec<u32>,
    cache: Vec<(Tensor, Tensor)>,
}

/// The model being trained.
pub struct LoraModel {
    /// Hyper-parameters, as the inference model reads them.
    pub config: Config,
    /// The adapters' shape.
    pub lora: LoraConfig,
    embedding: Tensor,
    output: Option<Tensor>,
    norm: Tensor,
    layers: Vec<Layer>,
    cos: Tensor,
    sin: Tensor,
}

impl LoraModel {
    /// Dequantize `gguf` and put fresh adapters on `lora.targets` (`A` drawn from `seed`).
    pub fn load(gguf: &Gguf, lora: LoraConfig, seed: u64, max_context: usize) -> Result<Self> {
        let device = Device::Cpu;
        let config = crate::llm::forward::read_config(&gguf.content, max_context)?;
        let full = |name: &str| gguf.qtensor(name)?.dequantize(&device);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut proj = |name: String, target: Target| -> Result<Proj> {
            let w = full(&name)?;
            let adapter = if lora.targets.contains(&target) {
                let (out, inp) = w.dims2()?;
                // Kaiming-uniform bound for a fan-in of `inp`, as LoRA initializes `A`.
                let bound = (1.0 / inp as f64).sqrt();
                let values: Vec<f32> = (0..lora.rank * inp).map(|_| rng.random_range(-bound..bound) as f32).collect();
                let a = Var::from_tensor(&Tensor::from_vec(values, (lora.rank, inp), &device)?)?;
                let b = Var::zeros((out, lora.rank), DType::F32, &device)?;
                Some(Adapter { a, b })
            } else {
                None
            };
            Ok(Proj { w, adapter })
        };
        let mut layers = Vec::with_capacity(config.layers);
        for i in 0..config.layers {
            let n = |s: &str| format!("blk.{i}.{s}");
            let bias = if config.arch == Arch::Qwen2 {
                Some((
                    gguf.vector(&n("attn_q.bias"))?,
                    gguf.vector(&n("attn_k.bias"))?,
                    gguf.vector(&n("attn_v.bias"))?,
                ))
            } else {
                None
            };
            layers.push(Layer {
                attn_norm: gguf.vector(&n("attn_norm.weight"))?,
                q: proj(Target::Q.tensor(i), Target::Q)?,
                k: proj(Target::K.tensor(i), Target::K)?,
                v: proj(Target::V.tensor(i), Target::V)?,
                bias,
                o: proj(Target::O.tensor(i), Target::O)?,
                ffn_norm: gguf.vector(&n("ffn_norm.weight"))?,
                gate: proj(Target::Gate.tensor(i), Target::Gate)?,
                up: proj(Target::Up.tensor(i), Target::Up)?,
                down: proj(Target::Down.tensor(i), Target::Down)?,
            });
        }
        let embedding = full("token_embd.weight")?;
        let output =
            if gguf.content.tensor_infos.contains_key("output.weight") { Some(full("output.weight")?) } else { None };
        let norm = gguf.vector("output_norm.weight")?;
        let (cos, sin) = crate::llm::forward::rope_tables(&config)?;
        Ok(Self { config, lora, embedding, output, norm, layers, cos, sin })
    }

    /// The projections with an adapter, by the name of the tensor each adapts.
    fn adapted(&self) -> Vec<(String, &Proj, &Adapter)> {
        let mut out = Vec::new();
        for (i, l) in self.layers.iter().enumerate() {
            let projs = [&l.q, &l.k, &l.v, &l.o, &l.gate, &l.up, &l.down];
            for (t, p) in Target::ALL.into_iter().zip(projs) {
                if let Some(a) = &p.adapter {
                    out.push((t.tensor(i), p, a));
                }
            }
        }
        out
    }

    /// Every adapter by the name of the tensor it adapts.
    pub fn adapters(&self) -> BTreeMap<String, &Adapter> {
        self.adapted().into_iter().map(|(name, _, a)| (name, a)).collect()
    }

    /// The trained variables.
    pub fn vars(&self) -> Vec<Var> {
        self.adapters().values().flat_map(|a| [a.a.clone(), a.b.clone()]).collect()
    }

    /// The keys and values of `tokens`, computed with the adapters detached: the prompt that
    /// several samples start with, fed once for all of them (the system text and the tools
    /// are the same in every step of a robot's dataset, about 2,000 tokens of each sample's
    /// 2,500 on SmolLM2).
    pub fn prefix(&self, tokens: &[u32]) -> Result<Prefix> {
        let mut cache = Vec::new();
        if !tokens.is_empty() {
            self.pass(tokens, 0, &[], Some(&mut cache), true)?;
        }
        Ok(Prefix { tokens: tokens.to_vec(), cache })
    }

    /// Logits (`tokens.len() - from` x vocab) predicting tokens `from..` from the ones before:
    /// the rows a loss on the reply needs.
    ///
    /// The prompt before position `from - 1` is fed first with the adapters applied but
    /// detached (no graph is kept), its keys and values cached as inference caches them; only
    /// the positions from `from - 1` on are computed with gradients, attending over that cache.
    /// The forward pass is exact; the gradient leaves out what flows back through the prompt's
    /// keys and values. That is what makes a 2,000-token sample trainable on a CPU: the full
    /// graph of SmolLM2 on one such sample needs over 24 GB for the attention alone, this one
    /// about a twentieth of it, and a third of the arithmetic.
    pub fn logits(&self, tokens: &[u32], from: usize) -> Result<Tensor> {
        self.logits_after(&Prefix::default(), tokens, from)
    }

    /// [`Self::logits`] for a sample that starts with `shared`'s tokens: their keys and values
    /// are taken from it, the rest of the prompt is fed after them. The same logits as
    /// [`Self::logits`] while the adapters have not changed since `shared` was made.
    pub fn logits_after(&self, shared: &Prefix, tokens: &[u32], from: usize) -> Result<Tensor> {
        let c = &self.config;
        let seq = tokens.len();
        if from == 0 || from >= seq || seq > c.context {
            candle_core::bail!("logits of {from}.. for {seq} tokens (context {})", c.context);
        }
        let end = from - 1;
        if shared.tokens.len() > end || !tokens.starts_with(&shared.tokens) {
            candle_core::bail!("the shared prefix ({} tokens) is not the start of this prompt", shared.tokens.len());
        }
        let mut own = Vec::new();
        let cache = if end > shared.tokens.len() {
            self.pass(&tokens[shared.tokens.len()..end], shared.tokens.len(), &shared.cache, Some(&mut own), true)?;
            &own
        } else {
            &shared.cache
        };
        let x = self.pass(&tokens[end..seq - 1], end, cache, None, false)?;
        let x = rms_norm(&x, &self.norm, c.eps)?;
        x.matmul(&self.output.as_ref().unwrap_or(&self.embedding).t()?)
    }

    /// Every layer over `tokens` at positions `start..`, attending over `cache` (the keys and
    /// values of positions `0..start`, per layer) and themselves; with `keep`, their own keys
    /// and values are pushed there. `detached`: the adapters enter as constants.
    fn pass(
        &self,
        tokens: &[u32],
        start: usize,
        cache: &[(Tensor, Tensor)],
        mut keep: Option<&mut Vec<(Tensor, Tensor)>>,
        detached: bool,
    ) -> Result<Tensor> {
        let c = &self.config;
        let seq = tokens.len();
        let total = start + seq;
        let device = Device::Cpu;
        let ids = Tensor::from_vec(tokens.to_vec(), seq, &device)?;
        let mut x = self.embedding.index_select(&ids, 0)?;
        let (cos, sin) = (self.cos.narrow(0, start, seq)?, self.sin.narrow(0, start, seq)?);
        let mask: Vec<f32> =
            (0..seq).flat_map(|i| (0..total).map(move |j| if j > start + i { -1e9 } else { 0.0 })).collect();
        let mask = Tensor::from_vec(mask, (seq, total), &device)?;
        let group = c.heads / c.kv_heads;
        let attn_scale = 1.0 / (c.head_dim as f64).sqrt();
        let s = self.lora.scale();
        for (i, l) in self.layers.iter().enumerate() {
            let proj = |p: &Proj, h: &Tensor| p.forward(h, s, detached);
            let h = rms_norm(&x, &l.attn_norm, c.eps)?;
            let (mut q, mut k, mut v) = (proj(&l.q, &h)?, proj(&l.k, &h)?, proj(&l.v, &h)?);
            if let Some((bq, bk, bv)) = &l.bias {
                q = q.broadcast_add(bq)?;
                k = k.broadcast_add(bk)?;
                v = v.broadcast_add(bv)?;
            }
            let heads = |t: Tensor, n: usize| t.reshape((seq, n, c.head_dim))?.transpose(0, 1)?.contiguous();
            let (q, k, v) = (heads(q, c.heads)?, heads(k, c.kv_heads)?, heads(v, c.kv_heads)?);
            let rope = |t: &Tensor| -> Result<Tensor> {
                let t = t.unsqueeze(0)?;
                let r = match c.arch {
                    Arch::Qwen2 => candle_nn::rotary_emb::rope_slow(&t, &cos, &sin)?,
                    Arch::Llama => candle_nn::rotary_emb::rope_i_slow(&t, &cos, &sin)?,
                };
                r.squeeze(0)
            };
            let (q, k) = (rope(&q)?, rope(&k)?);
            let (k, v) = match cache.get(i) {
                Some((ck, cv)) => (Tensor::cat(&[ck, &k], 1)?, Tensor::cat(&[cv, &v], 1)?),
                None => (k, v),
            };
            if let Some(keep) = keep.as_deref_mut() {
                keep.push((k.detach(), v.detach()));
            }
            // Each KV head serves `group` query heads.
            let widen = |t: Tensor| -> Result<Tensor> {
                t.unsqueeze(1)?
                    .broadcast_as((c.kv_heads, group, total, c.head_dim))?
                    .reshape((c.heads, total, c.head_dim))
            };
            let (k, v) = (widen(k)?, widen(v)?);
            let att = ((q * attn_scale)?.matmul(&k.t()?)?).broadcast_add(&mask)?;
            let att = candle_nn::ops::softmax(&att, D::Minus1)?;
            let out = att.matmul(&v)?.transpose(0, 1)?.reshape((seq, c.dim))?;
            x = (x + proj(&l.o, &out)?)?;
            let h = rms_norm(&x, &l.ffn_norm, c.eps)?;
            let gated = (proj(&l.gate, &h)?.silu()? * proj(&l.up, &h)?)?;
            x = (x + proj(&l.down, &gated)?)?;
        }
        Ok(x)
    }

    /// Mean cross-entropy of `tokens[from..]` given what precedes each.
    pub fn loss(&self, tokens: &[u32], from: usize) -> Result<Tensor> {
        self.loss_after(&Prefix::default(), tokens, from)
    }

    /// [`Self::loss`] over [`Self::logits_after`]: the prompt's start taken from `shared`.
    pub fn loss_after(&self, shared: &Prefix, tokens: &[u32], from: usize) -> Result<Tensor> {
        let logits = self.logits_after(shared, tokens, from)?;
        let targets = Tensor::from_vec(tokens[from..].to_vec(), tokens.len() - from, &Device::Cpu)?;
        candle_nn::loss::cross_entropy(&logits, &targets)
    }

    /// The adapted matrix `W + s·B A` of the tensor `name` (`None`: it has no adapter).
    pub fn merged(&self, name: &str) -> Result<Option<Tensor>> {
        let Some((_, p, a)) = self.adapted().into_iter().find(|(n, _, _)| n == name) else { return Ok(None) };
        let delta = (a.b.as_tensor().matmul(a.a.as_tensor())? * self.lora.scale())?;
        Ok(Some((&p.w + delta)?))
    }
}

/// RMSNorm from differentiable operations.
fn rms_norm(x: &Tensor, weight: &Tensor, eps: f64) -> Result<Tensor> {
    let mean = x.sqr()?.mean_keepdim(D::Minus1)?;
    x.broadcast_div(&(mean + eps)?.sqrt()?)?.broadcast_mul(weight)
}
