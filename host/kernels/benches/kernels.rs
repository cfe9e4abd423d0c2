//! The quantized matrix kernels alone, on the shapes of Qwen2.5-1.5B's matrices (random
//! weights: speed does not depend on the values): ours on the mapped block layout against
//! candle's kernels on the same blocks (`k_quants::matmul`) and candle's `QMatMul` (its
//! repacked copies), for one input row (decode) and 64 rows (a prefill chunk).
//!
//! Run: `cargo bench -p lightplanner-kernels [-- FILTER]`; `CANDLE_NUM_THREADS` sets
//! the threads (the planner uses 2 on this machine). Throughput is reported in weight bytes
//! read per second, comparable with the memory bandwidth.

use candle_core::quantized::ggml_file::qtensor_from_ggml;
use candle_core::quantized::k_quants::{BlockQ4K, BlockQ6K};
use candle_core::quantized::{GgmlDType, QMatMul};
use candle_core::{Device, Module, Tensor};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group};
use lightplanner_kernels as kernels;
use std::hint::black_box;

/// Random blocks with finite f16 scales at the offsets each type keeps them.
fn random_weights(dtype: GgmlDType, rows: usize, cols: usize) -> Vec<u8> {
    let (size, values) = (dtype.type_size(), dtype.block_size());
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut bytes: Vec<u8> = (0..rows * cols / values * size)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 24) as u8
        })
        .collect();
    let scale = half::f16::from_f32(0.01).to_le_bytes();
    for blk in bytes.chunks_exact_mut(size) {
        let at: &[usize] = match dtype {
            GgmlDType::Q6K => &[208],
            GgmlDType::Q4K | GgmlDType::Q4_1 => &[0, 2],
            _ => &[0],
        };
        for &a in at {
            blk[a..a + 2].copy_from_slice(&scale);
        }
    }
    bytes
}

fn candle_plain(dtype: GgmlDType, w: &[u8], m: usize, k: usize, n: usize, x: &[f32], out: &mut [f32]) {
    // SAFETY: `w` is 8-byte aligned (the bytes of a `Vec<u64>`) and a whole number of
    // blocks, which are plain old data.
    unsafe {
        match dtype {
            GgmlDType::Q4K => {
                let blocks = std::slice::from_raw_parts(w.as_ptr().cast::<BlockQ4K>(), w.len() / 144);
                candle_core::quantized::k_quants::matmul((m, k, n), x, blocks, out).unwrap()
            }
            _ => {
                let blocks = std::slice::from_raw_parts(w.as_ptr().cast::<BlockQ6K>(), w.len() / 210);
                candle_core::quantized::k_quants::matmul((m, k, n), x, blocks, out).unwrap()
            }
        }
    }
}

fn matmuls(c: &mut Criterion) {
    // (name, type, rows = output width, cols = input width)
    let shapes = [
        ("ffn_up_q4k", GgmlDType::Q4K, 8960, 1536),
        ("ffn_down_q6k", GgmlDType::Q6K, 1536, 8960),
        ("output_q6k", GgmlDType::Q6K, 151936, 1536),
    ];
    for (name, dtype, n, k) in shapes {
        let bytes = random_weights(dtype, n, k);
        // An 8-byte aligned copy for candle's block structs.
        let mut aligned = vec![0u64; bytes.len().div_ceil(8)];
        // SAFETY: `aligned` has at least `bytes.len()` bytes.
        let aligned_bytes = unsafe { std::slice::from_raw_parts_mut(aligned.as_mut_ptr().cast::<u8>(), bytes.len()) };
        aligned_bytes.copy_from_slice(&bytes);
        let qmatmul =
            QMatMul::from_qtensor(qtensor_from_ggml(dtype, &bytes, vec![n, k], &Device::Cpu).unwrap()).unwrap();
        let mut group = c.benchmark_group(name);
        group.sample_size(10);
        for m in [1usize, 64] {
            if n > 100_000 && m > 1 {
                continue; // the output matrix only ever sees the last position
            }
            group.throughput(Throughput::Bytes(bytes.len() as u64));
            let x: Vec<f32> = (0..m * k).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
            let mut out = vec![0f32; m * n];
            if kernels::supported(dtype) {
                group.bench_with_input(BenchmarkId::new("ours", m), &m, |b, &m| {
                    b.iter(|| kernels::matmul(dtype, &bytes, n, k, black_box(&x), m, &mut out))
                });
            }
            group.bench_with_input(BenchmarkId::new("candle_plain", m), &m, |b, &m| {
                b.iter(|| candle_plain(dtype, aligned_bytes, m, k, n, black_box(&x), &mut out))
            });
            let xt = Tensor::from_vec(x.clone(), (m, k), &Device::Cpu).unwrap();
            group.bench_with_input(BenchmarkId::new("candle_repacked", m), &m, |b, _| {
                b.iter(|| qmatmul.forward(black_box(&xt)).unwrap())
            });
        }
        group.finish();
    }
}

criterion_group!(benches, matmuls);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
