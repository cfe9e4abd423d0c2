//! The same dot products as [`super::avx512`], in AVX2 + FMA: the kernel set of CPUs without
//! AVX-512 VNNI (AMD Zen 2/3, Intel before Ice Lake and its client cores since Alder Lake);
//! every machine this binary starts on has AVX2 + FMA. The driver and the block layouts are shared; what differs is the integer
//! multiply-add: without VNNI, `vpdpbusd` becomes `vpmaddubsw` then `vpmaddwd` against ones,
//! and `vpdpwssd` becomes `vpmaddwd` then `vpaddd`.
//!
//! Q8_0's signed quants are multiplied as |w| by sign(w)·x (`vpsignb`): the +128 bias of the
//! VNNI kernel would overflow `vpmaddubsw`'s i16 pairs (2·255·127 > 2¹⁵).
//!
//! Decode kernels take their rows one after another, each a single sequential stream: on the
//! AMD cores measured that streams from memory 3x faster than the AVX-512 set's rows
//! interleaved block by block (docs/kernels.md, attempts 7-8). Prefill kernels unpack a weight
//! block 64 values at a time (quants and scales in registers) and walk the inputs, each
//! input's integer sums held in a register.
//!
//! Safety, for every function here: the caller guarantees the CPU has avx2 and fma and that
//! `w` points at as many weight blocks as `acts` has blocks.

// Parallel arrays (rows, inputs, accumulators) indexed together read clearer as index loops.
#![allow(clippy::needless_range_loop)]

use super::x86::{f16_at, legacy_kernels, nibbles32, q4k_scales_mins, reduce256};
use super::{Act32, ActK};
use std::arch::x86_64::*;

/// Unsigned bytes times signed bytes, summed in fours into i32 lanes (`vpdpbusd` without
/// VNNI). Exact while each pair sum fits i16, as it does for quants below 128.
#[inline(always)]
unsafe fn dot_u8_i8(u: __m256i, s: __m256i) -> __m256i {
    // SAFETY: AVX2 enabled by the calling kernel.
    unsafe { _mm256_madd_epi16(_mm256_maddubs_epi16(u, s), _mm256_set1_epi16(1)) }
}

/// Byte-shuffle indices spreading i16 lane `k` of each 128-bit lane over the whole lane.
const SPREAD_I16: [[u8; 32]; 8] = {
    let mut masks = [[0u8; 32]; 8];
    let mut k = 0;
    while k < 8 {
        let mut b = 0;
        while b < 32 {
            masks[k][b] = (2 * k + b % 2) as u8;
            b += 1;
        }
        k += 1;
    }
    masks
};

/// The i16 lane `k` (0..8) of a vector holding 8 i16 in both 128-bit lanes, spread over all
/// 16 lanes by one in-lane byte shuffle.
#[inline(always)]
unsafe fn spread_i16(scales: __m256i, k: usize) -> __m256i {
    // SAFETY: AVX2 enabled by the calling kernel; the table row holds 32 bytes.
    unsafe { _mm256_shuffle_epi8(scales, _mm256_loadu_si256(SPREAD_I16[k].as_ptr().cast())) }
}

/// Byte-shuffle indices for [`q6k_scale_pair`]: bytes 0-7 take scale 2c, bytes 8-15 scale 2c+1.
const SCALE_PAIR: [[u8; 16]; 8] = {
    let mut masks = [[0u8; 16]; 8];
    let mut c = 0;
    while c < 8 {
        let mut b = 0;
        while b < 16 {
            masks[c][b] = (2 * c + b / 8) as u8;
            b += 1;
        }
        c += 1;
    }
    masks
};

/// Q6_K's i8 scales for the c-th 32 values: lanes 0-7 scale 2c, lanes 8-15 scale 2c+1, as i16.
#[inline(always)]
unsafe fn q6k_scale_pair(scales: __m128i, c: usize) -> __m256i {
    // SAFETY: AVX2 enabled by the calling kernel; the table row holds 16 bytes.
    unsafe { _mm256_cvtepi8_epi16(_mm_shuffle_epi8(scales, _mm_loadu_si128(SCALE_PAIR[c].as_ptr().cast()))) }
}

/// The quants of one Q4_K block, 32 values per vector in value order: vector 2j holds the low
/// nibbles of bytes 32j.., vector 2j+1 their high nibbles.
#[inline(always)]
unsafe fn q4k_quants(blk: *const u8, j: usize) -> (__m256i, __m256i) {
    // SAFETY: the caller's block holds the 128 bytes of nibbles; AVX2 enabled.
    unsafe {
        let q = _mm256_loadu_si256(blk.add(16 + 32 * j).cast());
        let m = _mm256_set1_epi8(0x0f);
        (_mm256_and_si256(q, m), _mm256_and_si256(_mm256_srli_epi16(q, 4), m))
    }
}

/// The quants of one Q6_K block for values 128n.., as four vectors of 32 values in value
/// order: low nibbles (of bytes 0-31, 32-63), then high nibbles, each with its 2-bit high part.
#[inline(always)]
unsafe fn q6k_quants(blk: *const u8, n: usize) -> [__m256i; 4] {
    // SAFETY: the caller's block holds the 192 bytes of quants; AVX2 enabled.
    unsafe {
        let (nibbles, twos) = (_mm256_set1_epi8(0x0f), _mm256_set1_epi8(0x03));
        let ql0 = _mm256_loadu_si256(blk.add(64 * n).cast());
        let ql1 = _mm256_loadu_si256(blk.add(64 * n + 32).cast());
        let qh = _mm256_loadu_si256(blk.add(128 + 32 * n).cast());
        let high = |shift: i32| -> __m256i {
            let h = match shift {
                0 => qh,
                2 => _mm256_srli_epi16(qh, 2),
                4 => _mm256_srli_epi16(qh, 4),
                _ => _mm256_srli_epi16(qh, 6),
            };
            _mm256_slli_epi16(_mm256_and_si256(h, twos), 4)
        };
        [
            _mm256_or_si256(_mm256_and_si256(ql0, nibbles), high(0)),
            _mm256_or_si256(_mm256_and_si256(ql1, nibbles), high(2)),
            _mm256_or_si256(_mm256_and_si256(_mm256_srli_epi16(ql0, 4), nibbles), high(4)),
            _mm256_or_si256(_mm256_and_si256(_mm256_srli_epi16(ql1, 4), nibbles), high(6)),
        ]
    }
}

/// Q4_K (144-byte blocks) · Q8_K, for `R` consecutive rows `row_bytes` apart, one row after
/// the other: on the AMD cores measured, one sequential stream at a time reads memory 3x
/// faster than `R` rows interleaved block by block (the AVX-512 kernels' order).
#[target_feature(enable = "avx2,fma")]
pub unsafe fn dot_q4k<const R: usize>(w: *const u8, row_bytes: usize, acts: &[ActK]) -> [f32; R] {
    // SAFETY: row `r` is in bounds (the module's contract).
    std::array::from_fn(|r| unsafe { dot_q4k_row(w.add(r * row_bytes), acts) })
}

#[inline(always)]
unsafe fn dot_q4k_row(w: *const u8, acts: &[ActK]) -> f32 {
    // SAFETY: AVX enabled by the calling kernel.
    let (mut acc, mut acc_mins) = unsafe { (_mm256_setzero_ps(), _mm256_setzero_ps()) };
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 144);
            let d = f16_at(blk) * act.d;
            let dmin = f16_at(blk.add(2));
            let packed = q4k_scales_mins(blk);
            let mins = _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_srli_si128(packed, 8)));
            let dsums = _mm256_loadu_ps(act.dsums32.as_ptr());
            acc_mins = _mm256_fmadd_ps(_mm256_mul_ps(_mm256_set1_ps(dmin), mins), dsums, acc_mins);
            // The 8 scales as i16 in both 128-bit lanes: one in-lane shuffle spreads each.
            let scales = _mm256_broadcastsi128_si256(_mm_cvtepu8_epi16(packed));
            let mut isum = _mm256_setzero_si256();
            for j in 0..4 {
                let (lo, hi) = q4k_quants(blk, j);
                let y = act.qs.as_ptr().add(64 * j);
                let plo = _mm256_maddubs_epi16(lo, _mm256_loadu_si256(y.cast()));
                let phi = _mm256_maddubs_epi16(hi, _mm256_loadu_si256(y.add(32).cast()));
                isum = _mm256_add_epi32(isum, _mm256_madd_epi16(plo, spread_i16(scales, 2 * j)));
                isum = _mm256_add_epi32(isum, _mm256_madd_epi16(phi, spread_i16(scales, 2 * j + 1)));
            }
            acc = _mm256_fmadd_ps(_mm256_set1_ps(d), _mm256_cvtepi32_ps(isum), acc);
        }
    }
    // SAFETY: AVX enabled by the calling kernel.
    unsafe { reduce256(_mm256_sub_ps(acc, acc_mins)) }
}

/// Q6_K (210-byte blocks) · Q8_K, for `R` consecutive rows `row_bytes` apart, one row after
/// the other (as [`dot_q4k`]).
#[target_feature(enable = "avx2,fma")]
pub unsafe fn dot_q6k<const R: usize>(w: *const u8, row_bytes: usize, acts: &[ActK]) -> [f32; R] {
    // SAFETY: row `r` is in bounds (the module's contract).
    std::array::from_fn(|r| unsafe { dot_q6k_row(w.add(r * row_bytes), acts) })
}

#[inline(always)]
unsafe fn dot_q6k_row(w: *const u8, acts: &[ActK]) -> f32 {
    // SAFETY: AVX enabled by the calling kernel.
    let mut acc = unsafe { _mm256_setzero_ps() };
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 210);
            let d = f16_at(blk.add(208)) * act.d;
            let scales = _mm_loadu_si128(blk.add(192).cast());
            // Σ scale·bsum, for the -32 offset of every quant.
            let bsums = _mm256_loadu_si256(act.bsums16.as_ptr().cast());
            let offset = _mm256_madd_epi16(_mm256_cvtepi8_epi16(scales), bsums);
            let mut isum = _mm256_sub_epi32(_mm256_setzero_si256(), _mm256_slli_epi32(offset, 5));
            for n in 0..2 {
                let q = q6k_quants(blk, n);
                for k in 0..4 {
                    let y = _mm256_loadu_si256(act.qs.as_ptr().add(128 * n + 32 * k).cast());
                    let p = _mm256_maddubs_epi16(q[k], y);
                    isum = _mm256_add_epi32(isum, _mm256_madd_epi16(p, q6k_scale_pair(scales, 4 * n + k)));
                }
            }
            acc = _mm256_fmadd_ps(_mm256_set1_ps(d), _mm256_cvtepi32_ps(isum), acc);
        }
    }
    // SAFETY: AVX enabled by the calling kernel.
    unsafe { reduce256(acc) }
}

/// Q4_K · Q8_K for one weight row against `C` activation rows (prefill, and the few rows of a
/// verifying pass): each 64 values' quants and scales are unpacked once and used for every
/// input, whose integer sums stay in registers. Every (row, input) sum takes the same float
/// steps in the same order as [`dot_q4k`], so a row's result does not depend on the batch.
#[target_feature(enable = "avx2,fma")]
pub unsafe fn dot_q4k_inputs<const C: usize>(w: *const u8, acts: [&[ActK]; C]) -> [f32; C] {
    let mut acc = [_mm256_setzero_ps(); C];
    let mut acc_mins = [_mm256_setzero_ps(); C];
    for b in 0..acts[0].len() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 144);
            let (d, dmin) = (f16_at(blk), f16_at(blk.add(2)));
            let packed = q4k_scales_mins(blk);
            let mins = _mm256_mul_ps(
                _mm256_set1_ps(dmin),
                _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_srli_si128(packed, 8))),
            );
            let scales8 = _mm256_broadcastsi128_si256(_mm_cvtepu8_epi16(packed));
            let mut isum = [_mm256_setzero_si256(); C];
            for j in 0..4 {
                let (lo, hi) = q4k_quants(blk, j);
                let (slo, shi) = (spread_i16(scales8, 2 * j), spread_i16(scales8, 2 * j + 1));
                for c in 0..C {
                    let y = acts[c][b].qs.as_ptr().add(64 * j);
                    let plo = _mm256_maddubs_epi16(lo, _mm256_loadu_si256(y.cast()));
                    let phi = _mm256_maddubs_epi16(hi, _mm256_loadu_si256(y.add(32).cast()));
                    isum[c] = _mm256_add_epi32(isum[c], _mm256_madd_epi16(plo, slo));
                    isum[c] = _mm256_add_epi32(isum[c], _mm256_madd_epi16(phi, shi));
                }
            }
            for c in 0..C {
                let act = &acts[c][b];
                acc_mins[c] = _mm256_fmadd_ps(mins, _mm256_loadu_ps(act.dsums32.as_ptr()), acc_mins[c]);
                acc[c] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(isum[c]), acc[c]);
            }
        }
    }
    // SAFETY: AVX enabled here.
    std::array::from_fn(|c| unsafe { reduce256(_mm256_sub_ps(acc[c], acc_mins[c])) })
}

/// Q6_K · Q8_K for one weight row against `C` activation rows (as [`dot_q4k_inputs`]: the same
/// float steps per (row, input) as [`dot_q6k`]).
#[target_feature(enable = "avx2,fma")]
pub unsafe fn dot_q6k_inputs<const C: usize>(w: *const u8, acts: [&[ActK]; C]) -> [f32; C] {
    let mut acc = [_mm256_setzero_ps(); C];
    for b in 0..acts[0].len() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 210);
            let d = f16_at(blk.add(208));
            let packed = _mm_loadu_si128(blk.add(192).cast());
            let scales16 = _mm256_cvtepi8_epi16(packed);
            let mut isum: [__m256i; C] = std::array::from_fn(|c| {
                let offset = _mm256_madd_epi16(scales16, _mm256_loadu_si256(acts[c][b].bsums16.as_ptr().cast()));
                _mm256_sub_epi32(_mm256_setzero_si256(), _mm256_slli_epi32(offset, 5))
            });
            for n in 0..2 {
                let q = q6k_quants(blk, n);
                for k in 0..4 {
                    let s = q6k_scale_pair(packed, 4 * n + k);
                    for c in 0..C {
                        let y = _mm256_loadu_si256(acts[c][b].qs.as_ptr().add(128 * n + 32 * k).cast());
                        isum[c] = _mm256_add_epi32(isum[c], _mm256_madd_epi16(_mm256_maddubs_epi16(q[k], y), s));
                    }
                }
            }
            for c in 0..C {
                acc[c] = _mm256_fmadd_ps(_mm256_set1_ps(d * acts[c][b].d), _mm256_cvtepi32_ps(isum[c]), acc[c]);
            }
        }
    }
    // SAFETY: AVX enabled here.
    std::array::from_fn(|c| unsafe { reduce256(acc[c]) })
}

/// The 32 bits at `p` as 32 bytes, 0xff where the bit is set (bit i of the word to byte i).
#[inline(always)]
unsafe fn bits_to_bytes(p: *const u8) -> __m256i {
    // SAFETY: the caller's block holds 4 bytes at `p`; AVX2 enabled.
    unsafe {
        let word = p.cast::<u32>().read_unaligned() as i32;
        // Byte i takes byte i/8 of the word, then tests its bit i%8 (all other bits forced on).
        let spread = _mm256_shuffle_epi8(
            _mm256_set1_epi32(word),
            _mm256_set_epi64x(0x0303_0303_0303_0303, 0x0202_0202_0202_0202, 0x0101_0101_0101_0101, 0),
        );
        let others = _mm256_set1_epi64x(0x7fbf_dfef_f7fb_fdfe_u64 as i64);
        _mm256_cmpeq_epi8(_mm256_or_si256(spread, others), _mm256_set1_epi64x(-1))
    }
}

/// A legacy block unpacked: its 32 quants in value order (unsigned unless the type is
/// [`LegacyBlock::SIGNED`]), the factor `d` of their dot product with the activations, and
/// the factor of the activation sum `d·Σq` that takes the quants' offset back.
type Legacy = (__m256i, f32, f32);

/// A legacy block type: its size and how to unpack it (static dispatch, so the unpacking is
/// inlined into the calling kernel and compiled with its features).
trait LegacyBlock {
    /// Bytes per block.
    const BYTES: usize;
    /// Whether the quants are signed (multiplied through `vpsignb`).
    const SIGNED: bool = false;
    /// Unpack the block at `blk`.
    unsafe fn unpack(blk: *const u8) -> Legacy;
}

/// Q5_0 (22 bytes): quants 0..31 for values (q - 16)·d.
struct Q5_0;
/// Q4_1 (20 bytes): values q·d + m.
struct Q4_1;
/// Q8_0 (34 bytes): signed quants.
struct Q8_0;

impl LegacyBlock for Q5_0 {
    const BYTES: usize = 22;
    #[inline(always)]
    unsafe fn unpack(blk: *const u8) -> Legacy {
        // SAFETY: the caller's block holds 22 bytes; AVX2 enabled.
        unsafe {
            let d = f16_at(blk);
            let high = _mm256_and_si256(bits_to_bytes(blk.add(2)), _mm256_set1_epi8(0x10));
            (_mm256_or_si256(nibbles32(blk.add(6)), high), d, -16.0 * d)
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
    const SIGNED: bool = true;
    #[inline(always)]
    unsafe fn unpack(blk: *const u8) -> Legacy {
        // SAFETY: the caller's block holds 34 bytes; AVX2 enabled.
        unsafe { (_mm256_loadu_si256(blk.add(2).cast()), f16_at(blk), 0.0) }
    }
}

/// The i32 lane sums of block quants `q` times activations `y`.
#[inline(always)]
unsafe fn dot_block<T: LegacyBlock>(q: __m256i, y: __m256i) -> __m256i {
    // SAFETY: AVX2 enabled by the calling kernel.
    unsafe { if T::SIGNED { dot_u8_i8(_mm256_sign_epi8(q, q), _mm256_sign_epi8(y, q)) } else { dot_u8_i8(q, y) } }
}

/// `R` rows of a legacy type (`T`) against one input, one row after the other (as
/// [`dot_q4k`]).
#[inline(always)]
unsafe fn dot_legacy<const R: usize, T: LegacyBlock>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
    // SAFETY: block `b` of each row is in bounds (the module's contract); features enabled by
    // the calling kernel.
    std::array::from_fn(|r| unsafe {
        let row = w.add(r * row_bytes);
        let mut acc = _mm256_setzero_ps();
        let mut offset = 0f32;
        for (b, act) in acts.iter().enumerate() {
            let (q, d, off) = T::unpack(row.add(b * T::BYTES));
            let dot = dot_block::<T>(q, _mm256_loadu_si256(act.qs.as_ptr().cast()));
            acc = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc);
            offset += off * act.dsum;
        }
        reduce256(acc) + offset
    })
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
                let dot = dot_block::<T>(q, _mm256_loadu_si256(act.qs.as_ptr().cast()));
                acc[c] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc[c]);
                offset[c] += off * act.dsum;
            }
        }
        std::array::from_fn(|c| reduce256(acc[c]) + offset[c])
    }
}

// The entry points of the legacy types, compiled with this set's features.
legacy_kernels!("avx2,fma");
