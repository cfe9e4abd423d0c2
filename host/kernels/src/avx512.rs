//! The dot products of one weight row (GGUF blocks, unaligned bytes) with one quantized
//! activation row, in AVX-512 BW/VL + VNNI. Each returns the f32 dot product; integer sums are
//! exact, only the float accumulation order differs from a scalar reference.
//!
//! k-quants (Q4_K, Q6_K): `vpmaddubsw` multiplies unsigned weight quants by signed activations
//! into i16 pairs (no overflow: 2·63·127 < 2¹⁵), `vpdpwssd` multiplies those by the sub-block
//! scales and accumulates in i32; offsets (Q4_K's mins, Q6_K's -32) come from the activation
//! block sums. Legacy types (Q5_0, Q4_1, Q8_0): `vpdpbusd` on one 32-value block per 256-bit
//! vector, the offset again from the activation sum.
//!
//! Safety, for every function here: the caller guarantees the CPU has avx512f/bw/vl/vnni and
//! that `w` points at as many weight blocks as `acts` has blocks.

// Parallel arrays (rows, inputs, accumulators) indexed together read clearer as index loops.
#![allow(clippy::needless_range_loop)]

use super::x86::{f16_at, legacy_kernels, nibbles32, q4k_scales_mins, reduce256};
use super::{Act32, ActK};
use std::arch::x86_64::*;

/// Permutation indices spreading 8 (Q4_K: lanes 0-15 scale 2j, 16-31 scale 2j+1) or 16 (Q6_K:
/// scale 4j + lane/8) i16 scales over the 32 pair lanes of the j-th 64 values.
#[inline(always)]
unsafe fn scale_index(per_pair_lanes: usize) -> [__m512i; 4] {
    let per_block = 32 / per_pair_lanes;
    std::array::from_fn(|j| {
        let lanes: [i16; 32] = std::array::from_fn(|l| (per_block * j + l / per_pair_lanes) as i16);
        // SAFETY: reading 64 bytes from a 64-byte array; callers run with AVX-512F enabled.
        unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) }
    })
}

/// The j-th 64 quants of a Q4_K block as bytes in value order: 32 bytes of nibbles broadcast
/// to both halves, the high half shifted by 4 (`halves`), both masked to 4 bits.
#[inline(always)]
unsafe fn q4k_quants(blk: *const u8, j: usize, halves: __m512i) -> __m512i {
    // SAFETY: the caller's block holds the 128 bytes of nibbles; AVX-512F enabled.
    unsafe {
        let q = _mm512_broadcast_i64x4(_mm256_loadu_si256(blk.add(16 + 32 * j).cast()));
        _mm512_and_si512(_mm512_srlv_epi64(q, halves), _mm512_set1_epi8(0x0f))
    }
}

/// The n-th 128 quants of a Q6_K block (0..63, value order) as two 64-byte vectors: low
/// nibbles merged with their 2-bit high parts, whose shifts are (0, 2) and (4, 6) per half.
#[inline(always)]
unsafe fn q6k_quants(blk: *const u8, n: usize, shift_a: __m512i, shift_b: __m512i) -> (__m512i, __m512i) {
    // SAFETY: the caller's block holds the 192 bytes of quants; AVX-512BW enabled.
    unsafe {
        let (nibbles, twos) = (_mm512_set1_epi8(0x0f), _mm512_set1_epi8(0x03));
        let ql = _mm512_loadu_si512(blk.add(64 * n).cast());
        let qh = _mm512_broadcast_i64x4(_mm256_loadu_si256(blk.add(128 + 32 * n).cast()));
        let high_a = _mm512_slli_epi16(_mm512_and_si512(_mm512_srlv_epi64(qh, shift_a), twos), 4);
        let high_b = _mm512_slli_epi16(_mm512_and_si512(_mm512_srlv_epi64(qh, shift_b), twos), 4);
        let qa = _mm512_or_si512(_mm512_and_si512(ql, nibbles), high_a);
        let qb = _mm512_or_si512(_mm512_and_si512(_mm512_srli_epi16(ql, 4), nibbles), high_b);
        (qa, qb)
    }
}

/// Q4_K (144-byte blocks) · Q8_K, for `R` consecutive rows `row_bytes` apart (the activation
/// loads are shared, and `R` independent streams keep more weight reads in flight).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q4k<const R: usize>(w: *const u8, row_bytes: usize, acts: &[ActK]) -> [f32; R] {
    // SAFETY: AVX-512 is enabled here.
    let idx = unsafe { scale_index(16) };
    // The low 256 bits keep the low nibbles, the high 256 bits get the high nibbles.
    let halves = _mm512_set_epi64(4, 4, 4, 4, 0, 0, 0, 0);
    let mut acc = [_mm512_setzero_ps(); R];
    let mut acc_mins = [_mm256_setzero_ps(); R];
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of each row is in bounds (the module's contract).
        unsafe {
            let y: [__m512i; 4] = std::array::from_fn(|j| _mm512_loadu_si512(act.qs.as_ptr().add(64 * j).cast()));
            let dsums = _mm256_loadu_ps(act.dsums32.as_ptr());
            for r in 0..R {
                let blk = w.add(r * row_bytes + b * 144);
                let d = f16_at(blk) * act.d;
                let dmin = f16_at(blk.add(2));
                let packed = q4k_scales_mins(blk);
                let scales = _mm512_castsi256_si512(_mm256_cvtepu8_epi16(packed));
                let mins = _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_srli_si128(packed, 8)));
                acc_mins[r] = _mm256_fmadd_ps(_mm256_mul_ps(_mm256_set1_ps(dmin), mins), dsums, acc_mins[r]);
                let mut isum = _mm512_setzero_si512();
                for j in 0..4 {
                    let pairs = _mm512_maddubs_epi16(q4k_quants(blk, j, halves), y[j]);
                    isum = _mm512_dpwssd_epi32(isum, pairs, _mm512_permutexvar_epi16(idx[j], scales));
                }
                acc[r] = _mm512_fmadd_ps(_mm512_set1_ps(d), _mm512_cvtepi32_ps(isum), acc[r]);
            }
        }
    }
    std::array::from_fn(|r| _mm512_reduce_add_ps(_mm512_sub_ps(acc[r], _mm512_zextps256_ps512(acc_mins[r]))))
}

/// Q6_K (210-byte blocks) · Q8_K, for `R` consecutive rows `row_bytes` apart.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q6k<const R: usize>(w: *const u8, row_bytes: usize, acts: &[ActK]) -> [f32; R] {
    // Scales are per 16 values: pair lane k of the j-th 64 values takes scale 4j + k/8.
    // SAFETY: AVX-512 is enabled here.
    let idx = unsafe { scale_index(8) };
    // The high-bit pairs of values l and l+32 (low/high 256 bits) sit at shifts 0/2, of
    // values l+64 and l+96 at 4/6.
    let shift_a = _mm512_set_epi64(2, 2, 2, 2, 0, 0, 0, 0);
    let shift_b = _mm512_set_epi64(6, 6, 6, 6, 4, 4, 4, 4);
    let mut acc = [_mm512_setzero_ps(); R];
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of each row is in bounds (the module's contract).
        unsafe {
            let y: [__m512i; 4] = std::array::from_fn(|j| _mm512_loadu_si512(act.qs.as_ptr().add(64 * j).cast()));
            let bsums = _mm256_loadu_si256(act.bsums16.as_ptr().cast());
            for r in 0..R {
                let blk = w.add(r * row_bytes + b * 210);
                let d = f16_at(blk.add(208)) * act.d;
                let scales16 = _mm256_cvtepi8_epi16(_mm_loadu_si128(blk.add(192).cast()));
                // Σ scale·bsum, for the -32 offset of every quant.
                let offset = _mm256_madd_epi16(scales16, bsums);
                let scales = _mm512_zextsi256_si512(scales16);
                let mut isum =
                    _mm512_sub_epi32(_mm512_setzero_si512(), _mm512_zextsi256_si512(_mm256_slli_epi32(offset, 5)));
                for n in 0..2 {
                    let (qa, qb) = q6k_quants(blk, n, shift_a, shift_b);
                    let pa = _mm512_maddubs_epi16(qa, y[2 * n]);
                    let pb = _mm512_maddubs_epi16(qb, y[2 * n + 1]);
                    isum = _mm512_dpwssd_epi32(isum, pa, _mm512_permutexvar_epi16(idx[2 * n], scales));
                    isum = _mm512_dpwssd_epi32(isum, pb, _mm512_permutexvar_epi16(idx[2 * n + 1], scales));
                }
                acc[r] = _mm512_fmadd_ps(_mm512_set1_ps(d), _mm512_cvtepi32_ps(isum), acc[r]);
            }
        }
    }
    std::array::from_fn(|r| _mm512_reduce_add_ps(acc[r]))
}

/// A legacy block unpacked: its 32 quants as unsigned bytes in value order, the factor `d` of
/// their dot product with the activations, and the factor of the activation sum `d·Σq` that
/// takes the quants' offset back (the block's value is `d·q·x + offset·Σx`).
type Legacy = (__m256i, f32, f32);

/// A legacy block type: its size and how to unpack it (static dispatch, so the unpacking is
/// inlined into the calling kernel and compiled with its features).
trait LegacyBlock {
    /// Bytes per block.
    const BYTES: usize;
    /// Unpack the block at `blk`.
    unsafe fn unpack(blk: *const u8) -> Legacy;
}

/// Q5_0 (22 bytes): quants 0..31 for values (q - 16)·d.
struct Q5_0;
/// Q4_1 (20 bytes): values q·d + m.
struct Q4_1;
/// Q8_0 (34 bytes): signed quants, biased by +128 for the unsigned-by-signed product.
struct Q8_0;

impl LegacyBlock for Q5_0 {
    const BYTES: usize = 22;
    #[inline(always)]
    unsafe fn unpack(blk: *const u8) -> Legacy {
        // SAFETY: the caller's block holds 22 bytes; AVX-512BW/VL enabled.
        unsafe {
            let d = f16_at(blk);
            let high = blk.add(2).cast::<u32>().read_unaligned();
            let q = _mm256_or_si256(nibbles32(blk.add(6)), _mm256_maskz_mov_epi8(high, _mm256_set1_epi8(0x10)));
            (q, d, -16.0 * d)
        }
    }
}

impl LegacyBlock for Q4_1 {
    const BYTES: usize = 20;
    #[inline(always)]
    unsafe fn unpack(blk: *const u8) -> Legacy {
        // SAFETY: the caller's block holds 20 bytes; AVX2 enabled.
        unsafe { (nibbles32(blk.add(4)), f16_at(blk), f16_at(blk.add(2))) }
    }
}

impl LegacyBlock for Q8_0 {
    const BYTES: usize = 34;
    #[inline(always)]
    unsafe fn unpack(blk: *const u8) -> Legacy {
        // SAFETY: the caller's block holds 34 bytes; AVX2 enabled.
        unsafe {
            let d = f16_at(blk);
            (_mm256_xor_si256(_mm256_loadu_si256(blk.add(2).cast()), _mm256_set1_epi8(-128)), d, -128.0 * d)
        }
    }
}

/// `R` rows of a legacy type (`T`) against one input.
#[inline(always)]
unsafe fn dot_legacy<const R: usize, T: LegacyBlock>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
    // SAFETY: block `b` of each row is in bounds (the module's contract); features enabled by
    // the calling kernel.
    unsafe {
        let mut acc = [_mm256_setzero_ps(); R];
        let mut offset = [0f32; R];
        for (b, act) in acts.iter().enumerate() {
            let y = _mm256_loadu_si256(act.qs.as_ptr().cast());
            for r in 0..R {
                let (q, d, off) = T::unpack(w.add(r * row_bytes + b * T::BYTES));
                let dot = _mm256_dpbusd_epi32(_mm256_setzero_si256(), q, y);
                acc[r] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc[r]);
                offset[r] += off * act.dsum;
            }
        }
        std::array::from_fn(|r| reduce256(acc[r]) + offset[r])
    }
}

/// One row of a legacy type against `C` inputs (prefill): each block unpacked once.
#[inline(always)]
unsafe fn dot_legacy_inputs<const C: usize, T: LegacyBlock>(w: *const u8, acts: [&[Act32]; C]) -> [f32; C] {
    // SAFETY: as in `dot_legacy`.
    unsafe {
        let mut acc = [_mm256_setzero_ps(); C];
        let mut offset = [0f32; C];
        for b in 0..acts[0].len() {
            let (q, d, off) = T::unpack(w.add(b * T::BYTES));
            for c in 0..C {
                let act = &acts[c][b];
                let dot = _mm256_dpbusd_epi32(_mm256_setzero_si256(), q, _mm256_loadu_si256(act.qs.as_ptr().cast()));
                acc[c] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc[c]);
                offset[c] += off * act.dsum;
            }
        }
        std::array::from_fn(|c| reduce256(acc[c]) + offset[c])
    }
}

// The entry points of the legacy types, compiled with this set's features.
legacy_kernels!("avx512f,avx512bw,avx512vl,avx512vnni");

/// Q4_K · Q8_K for one weight row against `C` activation rows (prefill): the weight quants
/// and scales are unpacked once and multiplied against every input.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q4k_inputs<const C: usize>(w: *const u8, acts: [&[ActK]; C]) -> [f32; C] {
    // SAFETY: AVX-512 is enabled here.
    let idx = unsafe { scale_index(16) };
    let halves = _mm512_set_epi64(4, 4, 4, 4, 0, 0, 0, 0);
    let mut acc = [_mm512_setzero_ps(); C];
    let mut acc_mins = [_mm256_setzero_ps(); C];
    for b in 0..acts[0].len() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 144);
            let (d, dmin) = (f16_at(blk), f16_at(blk.add(2)));
            let packed = q4k_scales_mins(blk);
            let scales = _mm512_castsi256_si512(_mm256_cvtepu8_epi16(packed));
            // dmin·min per sub-block: the min term of input c is this against its d·bsums.
            let mins = _mm256_mul_ps(
                _mm256_set1_ps(dmin),
                _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_srli_si128(packed, 8))),
            );
            let mut isum = [_mm512_setzero_si512(); C];
            for j in 0..4 {
                let q = q4k_quants(blk, j, halves);
                let s = _mm512_permutexvar_epi16(idx[j], scales);
                for c in 0..C {
                    let y = _mm512_loadu_si512(acts[c][b].qs.as_ptr().add(64 * j).cast());
                    isum[c] = _mm512_dpwssd_epi32(isum[c], _mm512_maddubs_epi16(q, y), s);
                }
            }
            for c in 0..C {
                let act = &acts[c][b];
                acc_mins[c] = _mm256_fmadd_ps(mins, _mm256_loadu_ps(act.dsums32.as_ptr()), acc_mins[c]);
                acc[c] = _mm512_fmadd_ps(_mm512_set1_ps(d * act.d), _mm512_cvtepi32_ps(isum[c]), acc[c]);
            }
        }
    }
    std::array::from_fn(|c| {
        let both = _mm512_sub_ps(acc[c], _mm512_zextps256_ps512(acc_mins[c]));
        _mm512_reduce_add_ps(both)
    })
}

/// Q6_K · Q8_K for one weight row against `C` activation rows (prefill).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q6k_inputs<const C: usize>(w: *const u8, acts: [&[ActK]; C]) -> [f32; C] {
    // SAFETY: AVX-512 is enabled here.
    let idx = unsafe { scale_index(8) };
    let shift_a = _mm512_set_epi64(2, 2, 2, 2, 0, 0, 0, 0);
    let shift_b = _mm512_set_epi64(6, 6, 6, 6, 4, 4, 4, 4);
    let mut acc = [_mm512_setzero_ps(); C];
    for b in 0..acts[0].len() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 210);
            let d = f16_at(blk.add(208));
            let scales16 = _mm256_cvtepi8_epi16(_mm_loadu_si128(blk.add(192).cast()));
            let scales = _mm512_zextsi256_si512(scales16);
            let mut isum: [__m512i; C] = std::array::from_fn(|c| {
                let offset = _mm256_madd_epi16(scales16, _mm256_loadu_si256(acts[c][b].bsums16.as_ptr().cast()));
                _mm512_sub_epi32(_mm512_setzero_si512(), _mm512_zextsi256_si512(_mm256_slli_epi32(offset, 5)))
            });
            for n in 0..2 {
                let (qa, qb) = q6k_quants(blk, n, shift_a, shift_b);
                let (sa, sb) =
                    (_mm512_permutexvar_epi16(idx[2 * n], scales), _mm512_permutexvar_epi16(idx[2 * n + 1], scales));
                for c in 0..C {
                    let y = acts[c][b].qs.as_ptr().add(128 * n);
                    let pa = _mm512_maddubs_epi16(qa, _mm512_loadu_si512(y.cast()));
                    let pb = _mm512_maddubs_epi16(qb, _mm512_loadu_si512(y.add(64).cast()));
                    isum[c] = _mm512_dpwssd_epi32(_mm512_dpwssd_epi32(isum[c], pa, sa), pb, sb);
                }
            }
            for c in 0..C {
                acc[c] = _mm512_fmadd_ps(_mm512_set1_ps(d * acts[c][b].d), _mm512_cvtepi32_ps(isum[c]), acc[c]);
            }
        }
    }
    std::array::from_fn(|c| _mm512_reduce_add_ps(acc[c]))
}
