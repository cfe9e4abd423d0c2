//! The attention weights of one layer in one pass over memory: the query-key scores scaled,
//! the positions a query may not see dropped (causal) and each row turned into its softmax,
//! in place, row by row, over both threads.
//!
//! Done as three candle ops (`* scale`, `broadcast_add(mask)`, `softmax_last_dim`) each one read
//! and wrote the whole score matrix: at the 5,000 tokens of context a planning step has, that
//! is 31 MB per layer for a 128-token chunk, swept three times and allocated three times over.
//! Here a row (20 KB) is scaled, masked and normalised while it stays in cache.

use candle_core::{CpuStorage, InplaceOp1, Layout, Result, Tensor};

/// Softmax of `scale · scores` over the positions each query row sees, in place.
///
/// `scores` is `(kv_heads, group · rows, seen)`, contiguous: for each KV head the `group` query
/// heads that share it, each with `rows` query positions, against `seen` key positions. Query
/// position `i` (of `rows`, after `seen - rows` cached ones) sees keys `0..=seen - rows + i`;
/// the keys past it get weight 0 (what `-inf` in an additive mask gives).
pub fn causal_softmax(scores: &Tensor, scale: f64, rows: usize) -> Result<()> {
    if !scores.device().is_cpu() {
        candle_core::bail!("causal_softmax runs on the CPU only");
    }
    let seen = scores.dim(candle_core::D::Minus1)?;
    if rows == 0 || rows > seen {
        candle_core::bail!("{rows} query rows against {seen} keys");
    }
    scores.inplace_op1(&CausalSoftmax { scale: scale as f32, rows, seen })
}

struct CausalSoftmax {
    scale: f32,
    rows: usize,
    seen: usize,
}

impl InplaceOp1 for CausalSoftmax {
    fn name(&self) -> &'static str {
        "causal-softmax"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> Result<()> {
        let CpuStorage::F32(data) = storage else { candle_core::bail!("causal_softmax takes f32 scores") };
        let Some((from, to)) = layout.contiguous_offsets() else {
            candle_core::bail!("causal_softmax takes contiguous scores")
        };
        let data = &mut data[from..to];
        let (seen, rows, scale) = (self.seen, self.rows, self.scale);
        if !data.len().is_multiple_of(seen) {
            candle_core::bail!("{} scores are not whole rows of {seen}", data.len());
        }
        let n_rows = data.len() / seen;
        let cached = seen - rows;
        let base = SharedRows(data.as_mut_ptr());
        let one_row = |r: usize| {
            // SAFETY: rows `r` of `n_rows` are disjoint slices of `data`, each taken by one
            // item of the pool only; `data` outlives the pool's call.
            let row = unsafe { std::slice::from_raw_parts_mut(base.at(r * seen), seen) };
            let visible = cached + r % rows + 1;
            let (kept, hidden) = row.split_at_mut(visible);
            let mut max = f32::NEG_INFINITY;
            for x in kept.iter_mut() {
                *x *= scale;
                max = max.max(*x);
            }
            let mut sum = 0f32;
            for x in kept.iter_mut() {
                *x = (*x - max).exp();
                sum += *x;
            }
            let inv = 1.0 / sum;
            kept.iter_mut().for_each(|x| *x *= inv);
            hidden.fill(0.0);
        };
        // Decode's few rows are not worth waking the pool for.
        if n_rows * seen < 1 << 16 {
            (0..n_rows).for_each(one_row);
        } else {
            candle_core::utils::barrier_pool().execute_chunked(n_rows, |range| range.for_each(one_row));
        }
        Ok(())
    }
}

/// The score matrix's base pointer, shared by the pool's threads (each writes its own rows).
#[derive(Clone, Copy)]
struct SharedRows(*mut f32);
// SAFETY: only disjoint rows are written through it, one thread each.
unsafe impl Send for SharedRows {}
unsafe impl Sync for SharedRows {}

impl SharedRows {
    fn at(self, offset: usize) -> *mut f32 {
        // SAFETY: callers stay within the matrix.
        unsafe { self.0.add(offset) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    /// What the forward pass did before: scale, an additive causal mask, candle's softmax.
    fn by_candle_ops(scores: &Tensor, scale: f64, rows: usize) -> Tensor {
        let (heads, stacked, seen) = scores.dims3().unwrap();
        let cached = seen - rows;
        let mask: Vec<f32> = (0..rows)
            .flat_map(|i| (0..seen).map(move |j| if j > cached + i { f32::NEG_INFINITY } else { 0.0 }))
            .collect();
        let mask = Tensor::from_vec(mask, (rows, seen), &Device::Cpu).unwrap();
        let att = (scores * scale).unwrap();
        let att = att.reshape((heads, stacked / rows, rows, seen)).unwrap().broadcast_add(&mask).unwrap();
        candle_nn::ops::softmax_last_dim(&att.reshape((heads, stacked, seen)).unwrap()).unwrap()
    }

    #[test]
    fn the_fused_softmax_gives_what_scale_mask_and_softmax_gave() {
        // Sizes on both sides of the pool's threshold, with and without cached positions.
        for (heads, group, rows, seen) in [(2, 3, 1, 9), (2, 6, 5, 5), (2, 6, 7, 40), (2, 6, 128, 700)] {
            let n = heads * group * rows * seen;
            let values: Vec<f32> = (0..n).map(|i| ((i * 7919 % 1000) as f32 / 100.0) - 5.0).collect();
            let scores = Tensor::from_vec(values, (heads, group * rows, seen), &Device::Cpu).unwrap();
            let expected = by_candle_ops(&scores, 0.088, rows);
            let fused = scores.copy().unwrap();
            causal_softmax(&fused, 0.088, rows).unwrap();
            let diff = (fused - &expected).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap();
            let diff = diff.to_dtype(DType::F32).unwrap().to_scalar::<f32>().unwrap();
            assert!(diff < 1e-6, "{heads}x{group}x{rows}x{seen}: differs by {diff}");
        }
    }

    #[test]
    fn a_query_gives_no_weight_to_the_keys_after_it() {
        let scores = Tensor::ones((1, 3, 5), DType::F32, &Device::Cpu).unwrap();
        causal_softmax(&scores, 1.0, 3).unwrap();
        let rows = scores.to_vec3::<f32>().unwrap();
        // Two cached keys, then the three queries' own positions.
        assert_eq!(rows[0][0], [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0, 0.0]);
        assert_eq!(rows[0][2], [0.2; 5]);
        assert!(causal_softmax(&scores, 1.0, 6).is_err(), "more queries than keys");
    }
}
