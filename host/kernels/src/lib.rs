//! lightplanner's quantized matrix kernels, on the GGUF block layout exactly as it lies in the
//! mapped file: no copy of the weights is made, so the resident set is the file and the KV cache.
//!
//! Activations are quantized once per matmul to 8 bits (super-blocks of 256 for the k-quants,
//! blocks of 32 for the legacy types), then each weight row is multiplied against them with
//! integer dot products: AVX-512 VNNI (`vpdpwssd` / `vpdpbusd`) where the CPU has it, else AVX2
//! (`vpmaddubsw` + `vpmaddwd`), chosen once at run time. Elsewhere (aarch64) [`supported`]
//! says no and the caller uses candle's kernels on the same views.
//!
//! Work is split over candle's barrier pool (the same threads candle's own ops use), so on two
//! cores our matmuls and candle's element-wise ops never compete for them.
//!
//! Block layouts (ggml's, byte for byte): `Q4_K` = d f16, dmin f16, 12 bytes of 6-bit scales
//! and mins, 128 bytes of nibbles (144 bytes per 256 values); `Q6_K` = 128 bytes of low
//! nibbles, 64 of high 2-bit pairs, 16 i8 scales, d f16 (210); `Q5_0` = d f16, 32 high bits,
//! 16 bytes of nibbles (22 per 32); `Q4_1` = d f16, m f16, 16 bytes of nibbles (20); `Q8_0` =
//! d f16, 32 i8 (34).

// Off x86-64 only `supported` (false) and the quantizers are used: the driver below still
// compiles there, so an aarch64 build checks it, but nothing calls it.
#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(target_arch = "x86_64")]
mod x86;

use candle_core::quantized::GgmlDType;
use std::sync::OnceLock;

/// Values per k-quant super-block.
pub const QK_K: usize = 256;
/// Values per legacy block.
pub const QK32: usize = 32;

/// A super-block of 256 activations quantized to i8, with the sums the k-quant kernels use to
/// apply weight offsets (mins, the -32 of Q6_K) without touching every value again.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
pub struct ActK {
    /// The quantized values.
    pub qs: [i8; QK_K],
    /// Scale: value = d * q.
    pub d: f32,
    /// Sums of `qs` over each run of 16 values.
    pub bsums16: [i16; QK_K / 16],
    /// `d` times the sums of `qs` over each run of 32 values, as f32: Q4_K's min term is one
    /// FMA against them.
    pub dsums32: [f32; QK_K / 32],
}

/// A block of 32 activations quantized to i8, with `d * Σq` for the weight offsets of the
/// legacy types (Q4_1's min, Q5_0's -16, Q8_0's +128 bias in the unsigned product).
#[derive(Clone, Copy)]
#[repr(C, align(32))]
pub struct Act32 {
    /// The quantized values.
    pub qs: [i8; QK32],
    /// Scale: value = d * q.
    pub d: f32,
    /// `d * Σ qs`.
    pub dsum: f32,
}

/// Scale and inverse scale mapping the largest magnitude of `x` to 127.
fn scale_of(x: &[f32]) -> (f32, f32) {
    let amax = x.iter().fold(0f32, |m, v| m.max(v.abs()));
    if amax == 0.0 { (0.0, 0.0) } else { (amax / 127.0, 127.0 / amax) }
}

fn quantize_into(x: &[f32], inv: f32, qs: &mut [i8]) {
    for (q, v) in qs.iter_mut().zip(x) {
        *q = (v * inv).round_ties_even().clamp(-127.0, 127.0) as i8;
    }
}

/// Quantize one row of activations (length a multiple of 256) to super-blocks.
pub fn quantize_k(x: &[f32], out: &mut Vec<ActK>) {
    out.clear();
    for chunk in x.chunks_exact(QK_K) {
        let (d, inv) = scale_of(chunk);
        let mut block = ActK { qs: [0; QK_K], d, bsums16: [0; 16], dsums32: [0.0; 8] };
        quantize_into(chunk, inv, &mut block.qs);
        for (i, run) in block.qs.chunks_exact(16).enumerate() {
            block.bsums16[i] = run.iter().map(|&q| q as i16).sum();
        }
        let b = &block.bsums16;
        block.dsums32 = std::array::from_fn(|j| d * (b[2 * j] + b[2 * j + 1]) as f32);
        out.push(block);
    }
}

/// Quantize one row of activations (length a multiple of 32) to blocks of 32.
pub fn quantize_32(x: &[f32], out: &mut Vec<Act32>) {
    out.clear();
    for chunk in x.chunks_exact(QK32) {
        let (d, inv) = scale_of(chunk);
        let mut block = Act32 { qs: [0; QK32], d, dsum: 0.0 };
        quantize_into(chunk, inv, &mut block.qs);
        block.dsum = d * block.qs.iter().map(|&q| q as i32).sum::<i32>() as f32;
        out.push(block);
    }
}

/// Which kernels this process uses, decided once from the CPU (and `LIGHTPLANNER_KERNELS`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// Our AVX-512 BW/VL + VNNI kernels.
    Avx512Vnni,
    /// Our AVX2 + FMA kernels: x86 CPUs without AVX-512 VNNI (AMD Zen 2/3, older Intel), or
    /// `LIGHTPLANNER_KERNELS=avx2` on one that has it (to compare the two).
    Avx2,
    /// candle's kernels (AVX2 on x86, NEON on aarch64): aarch64, or
    /// `LIGHTPLANNER_KERNELS=candle` (to compare ours with candle's).
    Candle,
}

/// The kernel set for this CPU.
pub fn isa() -> Isa {
    static ISA: OnceLock<Isa> = OnceLock::new();
    *ISA.get_or_init(|| {
        let best = available().first().copied().unwrap_or(Isa::Candle);
        match std::env::var("LIGHTPLANNER_KERNELS").as_deref() {
            Ok("candle") => Isa::Candle,
            Ok("avx2") if available().contains(&Isa::Avx2) => Isa::Avx2,
            _ => best,
        }
    })
}

/// Our kernel sets this CPU can run, widest first (detected once: every matmul checks it).
pub fn available() -> &'static [Isa] {
    static SETS: OnceLock<Vec<Isa>> = OnceLock::new();
    SETS.get_or_init(|| {
        // Pushed to on x86-64 only.
        #[allow(unused_mut)]
        let mut sets = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("avx512vnni")
            {
                sets.push(Isa::Avx512Vnni);
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                sets.push(Isa::Avx2);
            }
        }
        sets
    })
}

/// The weight types our kernels multiply.
const TYPES: [GgmlDType; 5] = [GgmlDType::Q4K, GgmlDType::Q6K, GgmlDType::Q5_0, GgmlDType::Q4_1, GgmlDType::Q8_0];

/// Whether our kernels multiply weights of `dtype` on this CPU.
pub fn supported(dtype: GgmlDType) -> bool {
    isa() != Isa::Candle && TYPES.contains(&dtype)
}

/// Bytes of one block of `dtype`, and the values it holds.
fn block_shape(dtype: GgmlDType) -> (usize, usize) {
    (dtype.type_size(), dtype.block_size())
}

/// A raw pointer that may cross to the pool's threads: every work item writes its own
/// disjoint elements of the output.
#[derive(Clone, Copy)]
struct SharedOut(*mut f32);
// SAFETY: see the type's doc; the pool joins every worker before `matmul` returns.
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// The element at `index` (a method, so closures capture the whole `Send` wrapper).
    fn at(self, index: usize) -> *mut f32 {
        self.0.wrapping_add(index)
    }
}

/// Weight rows per work item: large enough to amortise the hand-off, small enough that the
/// two threads finish together.
const ROWS_PER_ITEM: usize = 16;

/// `out = x · wᵀ` for `w` of `rows x cols` in `dtype` blocks (`weights` its bytes) and `x` of
/// `m x cols`; `out` is `m x rows`. Callers check [`supported`] first.
pub fn matmul(dtype: GgmlDType, weights: &[u8], rows: usize, cols: usize, x: &[f32], m: usize, out: &mut [f32]) {
    assert!(supported(dtype), "no kernel of ours for {dtype:?} on this CPU");
    matmul_with(isa(), dtype, weights, rows, cols, x, m, out);
}

/// [`matmul`] with a chosen kernel set (one of [`available`]): the tests run every set the
/// CPU has.
#[allow(clippy::too_many_arguments)]
fn matmul_with(
    isa: Isa,
    dtype: GgmlDType,
    weights: &[u8],
    rows: usize,
    cols: usize,
    x: &[f32],
    m: usize,
    out: &mut [f32],
) {
    assert!(available().contains(&isa) && TYPES.contains(&dtype), "no {isa:?} kernel for {dtype:?} on this CPU");
    let (block_bytes, block_values) = block_shape(dtype);
    let row_bytes = cols / block_values * block_bytes;
    assert_eq!(weights.len(), rows * row_bytes, "weight bytes do not match {rows}x{cols} {dtype:?}");
    assert_eq!(x.len(), m * cols);
    assert_eq!(out.len(), m * rows);
    #[cfg(target_arch = "x86_64")]
    {
        // One kernel table per (set, type): the same driver runs either set.
        macro_rules! table {
            ($set:ident, $four:ident, $inputs:ident) => {
                Kernels {
                    four: $set::$four::<4>,
                    one: $set::$four::<1>,
                    inputs: $set::$inputs::<INPUTS>,
                    inputs4: $set::$inputs::<4>,
                    inputs2: $set::$inputs::<2>,
                }
            };
        }
        macro_rules! tables {
            ($set:ident) => {
                match dtype {
                    GgmlDType::Q4K | GgmlDType::Q6K => {
                        let kernels: Kernels<ActK> = match dtype {
                            GgmlDType::Q4K => table!($set, dot_q4k, dot_q4k_inputs),
                            _ => table!($set, dot_q6k, dot_q6k_inputs),
                        };
                        run(&quantize_rows(x, cols, quantize_k), weights, rows, row_bytes, &kernels, out);
                    }
                    _ => {
                        let kernels: Kernels<Act32> = match dtype {
                            GgmlDType::Q5_0 => table!($set, dot_q5_0, dot_q5_0_inputs),
                            GgmlDType::Q4_1 => table!($set, dot_q4_1, dot_q4_1_inputs),
                            _ => table!($set, dot_q8_0, dot_q8_0_inputs),
                        };
                        run(&quantize_rows(x, cols, quantize_32), weights, rows, row_bytes, &kernels, out);
                    }
                }
            };
        }
        match isa {
            Isa::Avx512Vnni => tables!(avx512),
            Isa::Avx2 => tables!(avx2),
            Isa::Candle => unreachable!("not one of `available`"),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (isa, weights, row_bytes, x, out);
        unreachable!("`available` is empty off x86_64");
    }
}

/// Each input row of `x` quantized by `quantize`.
fn quantize_rows<A>(x: &[f32], cols: usize, quantize: fn(&[f32], &mut Vec<A>)) -> Vec<Vec<A>> {
    x.chunks_exact(cols)
        .map(|row| {
            let mut q = Vec::new();
            quantize(row, &mut q);
            q
        })
        .collect()
}

/// A kernel: `R` weight rows (the first at the pointer, the next `row_bytes` on) against one
/// quantized activation row.
type Dot<A, const R: usize> = unsafe fn(*const u8, usize, &[A]) -> [f32; R];

/// Inputs per prefill kernel call: each unpacked weight block is used this many times.
const INPUTS: usize = 8;

/// A prefill kernel: one weight row against `C` quantized activation rows.
type DotInputs<A, const C: usize> = unsafe fn(*const u8, [&[A]; C]) -> [f32; C];

/// The kernels of one weight type.
struct Kernels<A: 'static> {
    /// Four weight rows against one input (decode).
    four: Dot<A, 4>,
    /// One weight row against one input (the remainder).
    one: Dot<A, 1>,
    /// One weight row against [`INPUTS`] inputs (prefill).
    inputs: DotInputs<A, INPUTS>,
    /// One weight row against 4 inputs (what is left after groups of [`INPUTS`], and the
    /// few rows of a verifying pass).
    inputs4: DotInputs<A, 4>,
    /// One weight row against 2 inputs.
    inputs2: DotInputs<A, 2>,
}

/// One weight row's products with the `C` inputs from `first` on, written to their places.
///
/// # Safety
/// As for the kernels: the CPU has the features, `w` holds as many blocks as each input, and
/// the (input, row) elements written belong to the caller's item only.
#[inline(always)]
unsafe fn row_group<A, const C: usize>(
    kernel: DotInputs<A, C>,
    w: *const u8,
    acts: &[Vec<A>],
    first: usize,
    r: usize,
    rows: usize,
    dst: SharedOut,
) {
    let group: [&[A]; C] = std::array::from_fn(|c| acts[first + c].as_slice());
    // SAFETY: the caller's contract.
    let sums = unsafe { kernel(w, group) };
    for (c, sum) in sums.into_iter().enumerate() {
        // SAFETY: the caller's contract.
        unsafe { *dst.at((first + c) * rows + r) = sum };
    }
}

/// Every (input row, weight row) dot product, weight rows split over the pool in items of
/// [`ROWS_PER_ITEM`]: each item keeps its weight rows hot in cache while it walks the inputs.
fn run<A: Sync>(acts: &[Vec<A>], weights: &[u8], rows: usize, row_bytes: usize, k: &Kernels<A>, out: &mut [f32]) {
    let dst = SharedOut(out.as_mut_ptr());
    let items = rows.div_ceil(ROWS_PER_ITEM);
    let row = |r: usize| weights[r * row_bytes..].as_ptr();
    candle_core::utils::barrier_pool().execute_chunked(items, |range| {
        for item in range {
            let (start, end) = (item * ROWS_PER_ITEM, ((item + 1) * ROWS_PER_ITEM).min(rows));
            let mut i = 0;
            // SAFETY (all kernel calls and writes below): the CPU has the features
            // (`supported`); every row r < rows holds `act.len()` blocks; the (input, row)
            // elements written here belong to this item only. Inputs go in groups of 8, then
            // 4, then 2 (each weight block unpacked once per group), the last one alone; a
            // row's sum is the same whichever kernel computes it.
            while i + INPUTS <= acts.len() {
                for r in start..end {
                    unsafe { row_group(k.inputs, row(r), acts, i, r, rows, dst) };
                }
                i += INPUTS;
            }
            if i + 4 <= acts.len() {
                for r in start..end {
                    unsafe { row_group(k.inputs4, row(r), acts, i, r, rows, dst) };
                }
                i += 4;
            }
            if i + 2 <= acts.len() {
                for r in start..end {
                    unsafe { row_group(k.inputs2, row(r), acts, i, r, rows, dst) };
                }
                i += 2;
            }
            for (i, act) in acts.iter().enumerate().skip(i) {
                let mut r = start;
                while r + 4 <= end {
                    let sums = unsafe { (k.four)(row(r), row_bytes, act) };
                    unsafe { std::ptr::copy_nonoverlapping(sums.as_ptr(), dst.at(i * rows + r), 4) };
                    r += 4;
                }
                for r in r..end {
                    unsafe { *dst.at(i * rows + r) = (k.one)(row(r), row_bytes, act)[0] };
                }
            }
        }
    });
}

#[cfg(test)]
mod tests;
