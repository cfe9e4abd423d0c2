//! Helpers both x86 kernel sets use: block fields read the same way whatever the vector
//! width. All are `#[inline(always)]`, so they compile with the calling kernel's features.
//!
//! Safety, for every function here: the caller's block holds the bytes read, and the calling
//! kernel enables AVX2 (or more).

use half::f16;
use std::arch::x86_64::*;

/// The f16 at `p`, as f32.
#[inline(always)]
pub(crate) unsafe fn f16_at(p: *const u8) -> f32 {
    // SAFETY: the caller's block holds two bytes at `p`.
    f16::from_bits(unsafe { p.cast::<u16>().read_unaligned() }).to_f32()
}

/// The sum of the 8 lanes.
#[inline(always)]
pub(crate) unsafe fn reduce256(v: __m256) -> f32 {
    // SAFETY: callers run with AVX enabled (the module's contract).
    unsafe {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let s = _mm_hadd_ps(s, s);
        _mm_cvtss_f32(_mm_hadd_ps(s, s))
    }
}

/// Q4_K's 12 bytes of 6-bit fields at `blk + 4`, unpacked: bytes 0-7 the 8 sub-block scales,
/// bytes 8-15 the 8 mins.
#[inline(always)]
pub(crate) unsafe fn q4k_scales_mins(blk: *const u8) -> __m128i {
    const KMASK1: u32 = 0x3f3f_3f3f;
    const KMASK2: u32 = 0x0f0f_0f0f;
    const KMASK3: u32 = 0x0303_0303;
    // SAFETY: the caller's block holds the 12 bytes; SSE2 is baseline on x86-64.
    unsafe {
        let u0 = blk.add(4).cast::<u32>().read_unaligned();
        let u1 = blk.add(8).cast::<u32>().read_unaligned();
        let u2 = blk.add(12).cast::<u32>().read_unaligned();
        _mm_set_epi32(
            (((u2 >> 4) & KMASK2) | (((u1 >> 6) & KMASK3) << 4)) as i32,
            (u1 & KMASK1) as i32,
            ((u2 & KMASK2) | (((u0 >> 6) & KMASK3) << 4)) as i32,
            (u0 & KMASK1) as i32,
        )
    }
}

/// The 32 nibbles of a legacy block as bytes in value order: low nibbles are values 0-15,
/// high nibbles 16-31.
#[inline(always)]
pub(crate) unsafe fn nibbles32(qs: *const u8) -> __m256i {
    // SAFETY: the caller's block holds 16 bytes at `qs`; AVX2 enabled.
    unsafe {
        let q = _mm_loadu_si128(qs.cast());
        let m = _mm_set1_epi8(0x0f);
        _mm256_set_m128i(_mm_and_si128(_mm_srli_epi16(q, 4), m), _mm_and_si128(q, m))
    }
}

/// The six `#[target_feature]` entry points of the legacy types (Q5_0, Q4_1, Q8_0; decode and
/// prefill) for a kernel set: each set defines `dot_legacy`, `dot_legacy_inputs` and the block
/// types, and this compiles them with its `features`.
macro_rules! legacy_kernels {
    ($features:literal) => {
        /// Q5_0 · Q8 blocks of 32, `R` rows.
        #[target_feature(enable = $features)]
        pub unsafe fn dot_q5_0<const R: usize>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
            // SAFETY: the module's contract.
            unsafe { dot_legacy::<R, Q5_0>(w, row_bytes, acts) }
        }

        /// Q4_1 · Q8 blocks of 32, `R` rows.
        #[target_feature(enable = $features)]
        pub unsafe fn dot_q4_1<const R: usize>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
            // SAFETY: the module's contract.
            unsafe { dot_legacy::<R, Q4_1>(w, row_bytes, acts) }
        }

        /// Q8_0 · Q8 blocks of 32, `R` rows.
        #[target_feature(enable = $features)]
        pub unsafe fn dot_q8_0<const R: usize>(w: *const u8, row_bytes: usize, acts: &[Act32]) -> [f32; R] {
            // SAFETY: the module's contract.
            unsafe { dot_legacy::<R, Q8_0>(w, row_bytes, acts) }
        }

        /// Q5_0 for one row against `C` inputs (prefill).
        #[target_feature(enable = $features)]
        pub unsafe fn dot_q5_0_inputs<const C: usize>(w: *const u8, acts: [&[Act32]; C]) -> [f32; C] {
            // SAFETY: the module's contract.
            unsafe { dot_legacy_inputs::<C, Q5_0>(w, acts) }
        }

        /// Q4_1 for one row against `C` inputs (prefill).
        #[target_feature(enable = $features)]
        pub unsafe fn dot_q4_1_inputs<const C: usize>(w: *const u8, acts: [&[Act32]; C]) -> [f32; C] {
            // SAFETY: the module's contract.
            unsafe { dot_legacy_inputs::<C, Q4_1>(w, acts) }
        }

        /// Q8_0 for one row against `C` inputs (prefill).
        #[target_feature(enable = $features)]
        pub unsafe fn dot_q8_0_inputs<const C: usize>(w: *const u8, acts: [&[Act32]; C]) -> [f32; C] {
            // SAFETY: the module's contract.
            unsafe { dot_legacy_inputs::<C, Q8_0>(w, acts) }
        }
    };
}
pub(crate) use legacy_kernels;
