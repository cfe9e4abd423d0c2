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

use super::{Act32, ActK};
use half::f16;
use std::arch::x86_64::*;

#[inline(always)]
unsafe fn f16_at(p: *const u8) -> f32 {
    // SAFETY: the caller's block holds two bytes at `p`.
    f16::from_bits(unsafe { p.cast::<u16>().read_unaligned() }).to_f32()
}

/// Q4_K (144-byte blocks) · Q8_K, for `R` consecutive rows `row_bytes` apart (the activation
/// loads are shared, and `R` independent streams keep more weight reads in flight).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q4k<const R: usize>(w: *const u8, row_bytes: usize, acts: &[ActK]) -> [f32; R] {
    const KMASK1: u32 = 0x3f3f_3f3f;
    const KMASK2: u32 = 0x0f0f_0f0f;
    const KMASK3: u32 = 0x0303_0303;
    // For the 64 values j (32 i16 pair lanes): lanes 0-15 take sub-block scale 2j, 16-31 2j+1.
    let idx: [__m512i; 4] = std::array::from_fn(|j| {
        let lanes: [i16; 32] = std::array::from_fn(|l| (2 * j + l / 16) as i16);
        // SAFETY: reading 64 bytes from a 64-byte array.
        unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) }
    });
    let nibbles = _mm512_set1_epi8(0x0f);
    // The low 256 bits keep the low nibbles, the high 256 bits get the high nibbles.
    let halves = _mm512_set_epi64(4, 4, 4, 4, 0, 0, 0, 0);
    let mut acc = [_mm512_setzero_ps(); R];
    let mut acc_mins = [_mm_setzero_ps(); R];
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of each row is in bounds (the module's contract).
        unsafe {
            let y: [__m512i; 4] = std::array::from_fn(|j| _mm512_loadu_si512(act.qs.as_ptr().add(64 * j).cast()));
            let bsums = _mm_loadu_si128(act.bsums32.as_ptr().cast());
            for r in 0..R {
                let blk = w.add(r * row_bytes + b * 144);
                let d = f16_at(blk) * act.d;
                let dmin = f16_at(blk.add(2)) * act.d;
                let u0 = blk.add(4).cast::<u32>().read_unaligned();
                let u1 = blk.add(8).cast::<u32>().read_unaligned();
                let u2 = blk.add(12).cast::<u32>().read_unaligned();
                // Unpack the 6-bit fields: bytes 0-7 become the 8 scales, 8-15 the mins.
                let packed = _mm_set_epi32(
                    (((u2 >> 4) & KMASK2) | (((u1 >> 6) & KMASK3) << 4)) as i32,
                    (u1 & KMASK1) as i32,
                    ((u2 & KMASK2) | (((u0 >> 6) & KMASK3) << 4)) as i32,
                    (u0 & KMASK1) as i32,
                );
                let scales = _mm512_castsi256_si512(_mm256_cvtepu8_epi16(packed));
                let mins = _mm_cvtepu8_epi16(_mm_srli_si128(packed, 8));
                let min_dot = _mm_madd_epi16(mins, bsums);
                acc_mins[r] = _mm_fmadd_ps(_mm_set1_ps(dmin), _mm_cvtepi32_ps(min_dot), acc_mins[r]);
                let mut isum = _mm512_setzero_si512();
                for j in 0..4 {
                    let q = _mm512_broadcast_i64x4(_mm256_loadu_si256(blk.add(16 + 32 * j).cast()));
                    let q = _mm512_and_si512(_mm512_srlv_epi64(q, halves), nibbles);
                    let pairs = _mm512_maddubs_epi16(q, y[j]);
                    isum = _mm512_dpwssd_epi32(isum, pairs, _mm512_permutexvar_epi16(idx[j], scales));
                }
                acc[r] = _mm512_fmadd_ps(_mm512_set1_ps(d), _mm512_cvtepi32_ps(isum), acc[r]);
            }
        }
    }
    std::array::from_fn(|r| {
        let mins = _mm_hadd_ps(acc_mins[r], acc_mins[r]);
        _mm512_reduce_add_ps(acc[r]) - _mm_cvtss_f32(_mm_hadd_ps(mins, mins))
    })
}

/// Q6_K (210-byte blocks) · Q8_K, for `R` consecutive rows `row_bytes` apart.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q6k<const R: usize>(w: *const u8, row_bytes: usize, acts: &[ActK]) -> [f32; R] {
    // Scales are per 16 values; pair lane k of 64 values starting at 64h covers scale 4h + k/8.
    let idx: [__m512i; 4] = std::array::from_fn(|h| {
        let lanes: [i16; 32] = std::array::from_fn(|k| (4 * h + k / 8) as i16);
        // SAFETY: reading 64 bytes from a 64-byte array.
        unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) }
    });
    let nibbles = _mm512_set1_epi8(0x0f);
    let twos = _mm512_set1_epi8(0x03);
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
                    let ql = _mm512_loadu_si512(blk.add(64 * n).cast());
                    let qh = _mm512_broadcast_i64x4(_mm256_loadu_si256(blk.add(128 + 32 * n).cast()));
                    let high_a = _mm512_slli_epi16(_mm512_and_si512(_mm512_srlv_epi64(qh, shift_a), twos), 4);
                    let high_b = _mm512_slli_epi16(_mm512_and_si512(_mm512_srlv_epi64(qh, shift_b), twos), 4);
                    let qa = _mm512_or_si512(_mm512_and_si512(ql, nibbles), high_a);
                    let qb = _mm512_or_si512(_mm512_and_si512(_mm512_srli_epi16(ql, 4), nibbles), high_b);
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

#[inline(always)]
unsafe fn reduce256(v: __m256) -> f32 {
    // SAFETY: callers run with AVX enabled (the module's contract).
    unsafe {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let s = _mm_hadd_ps(s, s);
        _mm_cvtss_f32(_mm_hadd_ps(s, s))
    }
}

/// The 32 nibbles of a legacy block as bytes in value order: low nibbles are values 0-15,
/// high nibbles 16-31.
#[inline(always)]
unsafe fn nibbles32(qs: *const u8) -> __m256i {
    // SAFETY: the caller's block holds 16 bytes at `qs`; callers run with AVX2 enabled.
    unsafe {
        let q = _mm_loadu_si128(qs.cast());
        let m = _mm_set1_epi8(0x0f);
        _mm256_set_m128i(_mm_and_si128(_mm_srli_epi16(q, 4), m), _mm_and_si128(q, m))
    }
}

/// Q5_0 (22-byte blocks) · Q8 blocks of 32, `R` rows. Quants are 0..31 for values (q - 16)·d.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q5_0<const R: usize>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
    let bit4 = _mm256_set1_epi8(0x10);
    let mut acc = [_mm256_setzero_ps(); R];
    let mut offset = [0f32; R];
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of each row is in bounds (the module's contract).
        unsafe {
            let y = _mm256_loadu_si256(act.qs.as_ptr().cast());
            for r in 0..R {
                let blk = w.add(r * row_bytes + b * 22);
                let d = f16_at(blk);
                let high = blk.add(2).cast::<u32>().read_unaligned();
                let q = _mm256_or_si256(nibbles32(blk.add(6)), _mm256_maskz_mov_epi8(high, bit4));
                let dot = _mm256_dpbusd_epi32(_mm256_setzero_si256(), q, y);
                acc[r] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc[r]);
                offset[r] += d * act.dsum;
            }
        }
    }
    // SAFETY: plain register arithmetic.
    std::array::from_fn(|r| unsafe { reduce256(acc[r]) } - 16.0 * offset[r])
}

/// Q4_1 (20-byte blocks) · Q8 blocks of 32, `R` rows. Values are q·d + m.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q4_1<const R: usize>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
    let mut acc = [_mm256_setzero_ps(); R];
    let mut offset = [0f32; R];
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of each row is in bounds (the module's contract).
        unsafe {
            let y = _mm256_loadu_si256(act.qs.as_ptr().cast());
            for r in 0..R {
                let blk = w.add(r * row_bytes + b * 20);
                let (d, min) = (f16_at(blk), f16_at(blk.add(2)));
                let dot = _mm256_dpbusd_epi32(_mm256_setzero_si256(), nibbles32(blk.add(4)), y);
                acc[r] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc[r]);
                offset[r] += min * act.dsum;
            }
        }
    }
    // SAFETY: plain register arithmetic.
    std::array::from_fn(|r| unsafe { reduce256(acc[r]) } + offset[r])
}

/// Q8_0 (34-byte blocks) · Q8 blocks of 32, `R` rows. The signed weights are biased by +128
/// to use the unsigned-by-signed product; the bias is taken back through the activation sum.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q8_0<const R: usize>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
    let bias = _mm256_set1_epi8(-128);
    let mut acc = [_mm256_setzero_ps(); R];
    let mut offset = [0f32; R];
    for (b, act) in acts.iter().enumerate() {
        // SAFETY: block `b` of each row is in bounds (the module's contract).
        unsafe {
            let y = _mm256_loadu_si256(act.qs.as_ptr().cast());
            for r in 0..R {
                let blk = w.add(r * row_bytes + b * 34);
                let d = f16_at(blk);
                let q = _mm256_xor_si256(_mm256_loadu_si256(blk.add(2).cast()), bias);
                let dot = _mm256_dpbusd_epi32(_mm256_setzero_si256(), q, y);
                acc[r] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc[r]);
                offset[r] += d * act.dsum;
            }
        }
    }
    // SAFETY: plain register arithmetic.
    std::array::from_fn(|r| unsafe { reduce256(acc[r]) } - 128.0 * offset[r])
}

/// Q4_K · Q8_K for one weight row against `C` activation rows (prefill): the weight quants
/// and scales are unpacked once and multiplied against every input.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q4k_inputs<const C: usize>(w: *const u8, acts: [&[ActK]; C]) -> [f32; C] {
    const KMASK1: u32 = 0x3f3f_3f3f;
    const KMASK2: u32 = 0x0f0f_0f0f;
    const KMASK3: u32 = 0x0303_0303;
    let idx: [__m512i; 4] = std::array::from_fn(|j| {
        let lanes: [i16; 32] = std::array::from_fn(|l| (2 * j + l / 16) as i16);
        // SAFETY: reading 64 bytes from a 64-byte array.
        unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) }
    });
    let nibbles = _mm512_set1_epi8(0x0f);
    let halves = _mm512_set_epi64(4, 4, 4, 4, 0, 0, 0, 0);
    let mut acc = [_mm512_setzero_ps(); C];
    let mut acc_mins = [_mm256_setzero_ps(); C];
    for b in 0..acts[0].len() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 144);
            let (d, dmin) = (f16_at(blk), f16_at(blk.add(2)));
            let u0 = blk.add(4).cast::<u32>().read_unaligned();
            let u1 = blk.add(8).cast::<u32>().read_unaligned();
            let u2 = blk.add(12).cast::<u32>().read_unaligned();
            let packed = _mm_set_epi32(
                (((u2 >> 4) & KMASK2) | (((u1 >> 6) & KMASK3) << 4)) as i32,
                (u1 & KMASK1) as i32,
                ((u2 & KMASK2) | (((u0 >> 6) & KMASK3) << 4)) as i32,
                (u0 & KMASK1) as i32,
            );
            let scales = _mm512_castsi256_si512(_mm256_cvtepu8_epi16(packed));
            // dmin·min per sub-block: the min term of input c is this against its d·bsums.
            let mins = _mm256_mul_ps(
                _mm256_set1_ps(dmin),
                _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(_mm_srli_si128(packed, 8))),
            );
            let mut isum = [_mm512_setzero_si512(); C];
            for j in 0..4 {
                let q = _mm512_broadcast_i64x4(_mm256_loadu_si256(blk.add(16 + 32 * j).cast()));
                let q = _mm512_and_si512(_mm512_srlv_epi64(q, halves), nibbles);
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
    let idx: [__m512i; 4] = std::array::from_fn(|h| {
        let lanes: [i16; 32] = std::array::from_fn(|k| (4 * h + k / 8) as i16);
        // SAFETY: reading 64 bytes from a 64-byte array.
        unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) }
    });
    let nibbles = _mm512_set1_epi8(0x0f);
    let twos = _mm512_set1_epi8(0x03);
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
                let ql = _mm512_loadu_si512(blk.add(64 * n).cast());
                let qh = _mm512_broadcast_i64x4(_mm256_loadu_si256(blk.add(128 + 32 * n).cast()));
                let high_a = _mm512_slli_epi16(_mm512_and_si512(_mm512_srlv_epi64(qh, shift_a), twos), 4);
                let high_b = _mm512_slli_epi16(_mm512_and_si512(_mm512_srlv_epi64(qh, shift_b), twos), 4);
                let qa = _mm512_or_si512(_mm512_and_si512(ql, nibbles), high_a);
                let qb = _mm512_or_si512(_mm512_and_si512(_mm512_srli_epi16(ql, 4), nibbles), high_b);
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

/// Q5_0 · Q8 blocks of 32 for one weight row against `C` activation rows (prefill).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
pub unsafe fn dot_q5_0_inputs<const C: usize>(w: *const u8, acts: [&[Act32]; C]) -> [f32; C] {
    let bit4 = _mm256_set1_epi8(0x10);
    let mut acc = [_mm256_setzero_ps(); C];
    let mut offset = [0f32; C];
    for b in 0..acts[0].len() {
        // SAFETY: block `b` of the row is in bounds (the module's contract).
        unsafe {
            let blk = w.add(b * 22);
            let d = f16_at(blk);
            let high = blk.add(2).cast::<u32>().read_unaligned();
            let q = _mm256_or_si256(nibbles32(blk.add(6)), _mm256_maskz_mov_epi8(high, bit4));
            for c in 0..C {
                let act = &acts[c][b];
                let y = _mm256_loadu_si256(act.qs.as_ptr().cast());
                let dot = _mm256_dpbusd_epi32(_mm256_setzero_si256(), q, y);
                acc[c] = _mm256_fmadd_ps(_mm256_set1_ps(d * act.d), _mm256_cvtepi32_ps(dot), acc[c]);
                offset[c] += d * act.dsum;
            }
        }
    }
    // SAFETY: plain register arithmetic.
    std::array::from_fn(|c| unsafe { reduce256(acc[c]) } - 16.0 * offset[c])
}
