//! Each kernel against candle's dequantization of the same blocks: random weight rows and
//! activations, the f64 dot of the dequantized values as reference. The integer parts of the
//! kernels are exact, so the bound is float rounding: 1e-5 of Σ|w·x|.

use super::*;
use candle_core::Device;
use candle_core::quantized::ggml_file::qtensor_from_ggml;

/// A small deterministic generator (xorshift), so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn byte(&mut self) -> u8 {
        (self.next() >> 32) as u8
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }
}

fn put_f16(bytes: &mut [u8], at: usize, v: f32) {
    bytes[at..at + 2].copy_from_slice(&half::f16::from_f32(v).to_le_bytes());
}

/// `rows` random rows of `cols` values in `dtype` blocks, with sane f16 scales.
fn random_rows(dtype: GgmlDType, rows: usize, cols: usize, rng: &mut Rng) -> Vec<u8> {
    let (size, values) = block_shape(dtype);
    let blocks = rows * cols / values;
    let mut bytes: Vec<u8> = (0..blocks * size).map(|_| rng.byte()).collect();
    for b in 0..blocks {
        let blk = &mut bytes[b * size..(b + 1) * size];
        match dtype {
            GgmlDType::Q4K => {
                put_f16(blk, 0, 0.01 + rng.unit().abs() * 0.02);
                put_f16(blk, 2, rng.unit().abs() * 0.02);
            }
            GgmlDType::Q6K => put_f16(blk, 208, rng.unit() * 0.02),
            GgmlDType::Q4_1 => {
                put_f16(blk, 0, rng.unit() * 0.05);
                put_f16(blk, 2, rng.unit() * 0.3);
            }
            _ => put_f16(blk, 0, rng.unit() * 0.05),
        }
    }
    bytes
}

fn dequantize(dtype: GgmlDType, bytes: &[u8], rows: usize, cols: usize) -> Vec<f32> {
    let t = qtensor_from_ggml(dtype, bytes, vec![rows, cols], &Device::Cpu).unwrap();
    t.dequantize(&Device::Cpu).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

/// The activations as the kernels see them (after quantization), and as f32.
fn activations(dtype: GgmlDType, x: &[f32]) -> Vec<f32> {
    if matches!(dtype, GgmlDType::Q4K | GgmlDType::Q6K) {
        let mut q = Vec::new();
        quantize_k(x, &mut q);
        q.iter().flat_map(|b| b.qs.iter().map(move |&v| v as f32 * b.d)).collect()
    } else {
        let mut q = Vec::new();
        quantize_32(x, &mut q);
        q.iter().flat_map(|b| b.qs.iter().map(move |&v| v as f32 * b.d)).collect()
    }
}

fn check(isa: Isa, dtype: GgmlDType, rows: usize, cols: usize, m: usize) {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ (rows * 31 + cols + m) as u64);
    let bytes = random_rows(dtype, rows, cols, &mut rng);
    let w = dequantize(dtype, &bytes, rows, cols);
    let x: Vec<f32> = (0..m * cols).map(|_| rng.unit() * 3.0).collect();
    let mut out = vec![0f32; m * rows];
    matmul_with(isa, dtype, &bytes, rows, cols, &x, m, &mut out);
    for i in 0..m {
        let a = activations(dtype, &x[i * cols..(i + 1) * cols]);
        for r in 0..rows {
            let wr = &w[r * cols..(r + 1) * cols];
            let exact: f64 = wr.iter().zip(&a).map(|(&w, &a)| w as f64 * a as f64).sum();
            let scale: f64 = wr.iter().zip(&a).map(|(&w, &a)| (w as f64 * a as f64).abs()).sum();
            let got = out[i * rows + r] as f64;
            assert!(
                (got - exact).abs() <= 1e-5 * scale + 1e-6,
                "{isa:?} {dtype:?} {rows}x{cols} m={m}: row {r} of input {i}: {got} vs {exact} (scale {scale})"
            );
        }
    }
}

#[test]
fn kernels_match_candles_dequantization() {
    let sets = available();
    // Every x86-64 CPU this binary starts on has AVX2 + FMA (checked at start-up), so at
    // least that set runs here; off x86-64 there is none and the dispatch must refuse.
    if cfg!(target_arch = "x86_64") {
        assert!(sets.contains(&Isa::Avx2), "an x86-64 CPU without AVX2 + FMA");
    } else {
        assert!(sets.is_empty() && TYPES.iter().all(|&t| !supported(t)));
    }
    for &isa in sets {
        eprintln!("checking the {isa:?} kernels");
        for dtype in TYPES {
            // A row count that is not a multiple of the work item, one and several inputs.
            check(isa, dtype, 37, 512, 1);
            check(isa, dtype, 40, 1536, 3);
            // Eight inputs at a time (the prefill kernels) and a remainder.
            check(isa, dtype, 21, 512, 11);
        }
    }
    if !sets.contains(&Isa::Avx512Vnni) {
        eprintln!("this CPU has no AVX-512 VNNI: those kernels were not run");
    }
}

#[test]
fn quantized_activations_keep_their_sums() {
    let mut rng = Rng(7);
    let x: Vec<f32> = (0..512).map(|_| rng.unit()).collect();
    let mut k = Vec::new();
    quantize_k(&x, &mut k);
    for b in &k {
        for (j, s) in b.bsums16.iter().enumerate() {
            assert_eq!(*s, b.qs[16 * j..16 * j + 16].iter().map(|&q| q as i16).sum::<i16>());
        }
        assert_eq!(b.qs.iter().map(|&q| q.unsigned_abs()).max(), Some(127));
    }
    let zeros = vec![0f32; 256];
    quantize_k(&zeros, &mut k);
    assert_eq!(k[0].d, 0.0);
    assert!(k[0].qs.iter().all(|&q| q == 0));
}

/// A row's sum is the same bits whatever the batch it is computed in: one input alone (the
/// decode kernels), or in a group of 2, 4 or 8 (the prefill kernels) — what lets speculative
/// decoding verify drafted tokens in one pass and still give the plain greedy reply.
#[test]
fn a_rows_sum_does_not_depend_on_the_batch() {
    for &isa in available() {
        for dtype in TYPES {
            let (rows, cols) = (37, 512);
            let mut rng = Rng(0x5eed ^ rows as u64);
            let bytes = random_rows(dtype, rows, cols, &mut rng);
            let x: Vec<f32> = (0..15 * cols).map(|_| rng.unit() * 3.0).collect();
            let mut alone = vec![0f32; 15 * rows];
            for i in 0..15 {
                let input = &x[i * cols..(i + 1) * cols];
                matmul_with(isa, dtype, &bytes, rows, cols, input, 1, &mut alone[i * rows..(i + 1) * rows]);
            }
            for m in 2..=15 {
                let mut out = vec![0f32; m * rows];
                matmul_with(isa, dtype, &bytes, rows, cols, &x[..m * cols], m, &mut out);
                for (i, (got, want)) in out.chunks(rows).zip(alone.chunks(rows)).enumerate() {
                    let same = got.iter().zip(want).all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "{isa:?} {dtype:?}: input {i} of a batch of {m} differs from it alone");
                }
            }
        }
    }
}
