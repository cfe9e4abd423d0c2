//! The weights of a GGUF file, mapped rather than read: a quantized matrix is a view into the
//! mapped file in its on-disk block layout, multiplied there by our kernels
//! ([`super::kernels`], AVX-512 VNNI or AVX2) or, for types and CPUs they do not cover, candle's block
//! kernels (`k_quants::matmul`). One copy of the weights exists, in the page cache, shared by
//! every process that maps the same file — which keeps a 1.5B model under 1.5 GB resident.
//!
//! The other layout, [`WeightLayout::Repacked`], hands the blocks to candle's `QMatMul`,
//! which keeps interleaved copies (its prefill is faster, at ~2.8x the memory):
//! `--weights mapped|repacked`.

use candle_core::quantized::gguf_file::Content;
use candle_core::quantized::k_quants::{
    BlockQ2K, BlockQ3K, BlockQ4_0, BlockQ4_1, BlockQ4K, BlockQ5_0, BlockQ5_1, BlockQ5K, BlockQ6K, BlockQ8_0, GgmlType,
};
use candle_core::quantized::{GgmlDType, QTensor};
use candle_core::{Device, Result, Tensor, bail};
use half::{bf16, f16};
use memmap2::Mmap;
use std::path::Path;
use std::sync::Arc;

/// How the matrix weights are held in memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WeightLayout {
    /// Views into the mapped file, one copy, multiplied by our kernels: least memory (1.35 GB
    /// resident for the 1.5B Q4_K_M) and the fastest decode. The default.
    #[default]
    Mapped,
    /// candle's `QMatMul` with its repacked copies (AVX-512 VNNI tiles where the CPU has them):
    /// faster prefill there, ~2.8x the memory.
    Repacked,
}

impl std::str::FromStr for WeightLayout {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "mapped" => Ok(Self::Mapped),
            "repacked" => Ok(Self::Repacked),
            other => Err(format!("unknown weight layout '{other}' (expected mapped or repacked)")),
        }
    }
}

/// A GGUF file mapped into memory, with its parsed header.
pub struct Gguf {
    map: Arc<Mmap>,
    /// Metadata and tensor directory.
    pub content: Content,
}

impl Gguf {
    /// Map `path` and parse its header.
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path)?;
        // SAFETY: the model file is treated as read-only input; a process that truncates it
        // while we run would make reads fault, the same hazard every mmap-based loader accepts.
        // Populated up front: page faults on first touch would otherwise slow the first
        // tokens of every run several-fold.
        let map = unsafe { memmap2::MmapOptions::new().populate().map(&file)? };
        let content = Content::read(&mut std::io::Cursor::new(&map[..]))?;
        Ok(Self { map: Arc::new(map), content })
    }

    /// A matrix weight as a view into the file (no copy).
    pub fn matrix(&self, name: &str) -> Result<QMatrix> {
        let Some(info) = self.content.tensor_infos.get(name) else { bail!("the GGUF has no tensor '{name}'") };
        let (rows, cols) = match info.shape.dims() {
            [cols] => (1, *cols),
            [rows, cols] => (*rows, *cols),
            dims => bail!("tensor '{name}' has shape {dims:?}, expected a matrix"),
        };
        let dtype = info.ggml_dtype;
        if cols % dtype.block_size() != 0 {
            bail!("tensor '{name}': row width {cols} is not a multiple of the {dtype:?} block size");
        }
        let bytes = rows * cols / dtype.block_size() * dtype.type_size();
        let offset = (self.content.tensor_data_offset + info.offset) as usize;
        if offset + bytes > self.map.len() {
            bail!("tensor '{name}' runs past the end of the file (truncated download?)");
        }
        let matrix = QMatrix { map: self.map.clone(), offset, bytes, dtype, rows, cols };
        matrix.check_alignment(name)?;
        Ok(matrix)
    }

    /// Drop every mapped page from the resident set (see [`QMatrix::release_pages`]): after
    /// the repacked layout has copied the matrices out, the mapping only serves embedding rows.
    pub fn release_pages(&self) {
        #[cfg(unix)]
        // SAFETY: as in `QMatrix::release_pages`: a read-only file mapping reads dropped
        // pages back from the file.
        let _ = unsafe { self.map.unchecked_advise(memmap2::UncheckedAdvice::DontNeed) };
    }

    /// A tensor read into memory as candle's `QTensor` (for the repacked layout).
    pub fn qtensor(&self, name: &str) -> Result<QTensor> {
        self.content.tensor(&mut std::io::Cursor::new(&self.map[..]), name, &Device::Cpu)
    }

    /// A small tensor (norm weights, biases) dequantized to f32.
    pub fn vector(&self, name: &str) -> Result<Tensor> {
        self.qtensor(name)?.dequantize(&Device::Cpu)
    }
}

/// A `rows x cols` weight in GGUF block layout, living in the mapped file.
#[derive(Clone)]
pub struct QMatrix {
    map: Arc<Mmap>,
    offset: usize,
    bytes: usize,
    dtype: GgmlDType,
    rows: usize,
    cols: usize,
}

/// Runs `$body` with `$t` bound to the block type of `$dtype`.
macro_rules! with_block_type {
    ($dtype:expr, $t:ident, $body:block) => {
        match $dtype {
            GgmlDType::F32 => {
                type $t = f32;
                $body
            }
            GgmlDType::F16 => {
                type $t = f16;
                $body
            }
            GgmlDType::BF16 => {
                type $t = bf16;
                $body
            }
            GgmlDType::Q4_0 => {
                type $t = BlockQ4_0;
                $body
            }
            GgmlDType::Q4_1 => {
                type $t = BlockQ4_1;
                $body
            }
            GgmlDType::Q5_0 => {
                type $t = BlockQ5_0;
                $body
            }
            GgmlDType::Q5_1 => {
                type $t = BlockQ5_1;
                $body
            }
            GgmlDType::Q8_0 => {
                type $t = BlockQ8_0;
                $body
            }
            GgmlDType::Q2K => {
                type $t = BlockQ2K;
                $body
            }
            GgmlDType::Q3K => {
                type $t = BlockQ3K;
                $body
            }
            GgmlDType::Q4K => {
                type $t = BlockQ4K;
                $body
            }
            GgmlDType::Q5K => {
                type $t = BlockQ5K;
                $body
            }
            GgmlDType::Q6K => {
                type $t = BlockQ6K;
                $body
            }
            other => bail!("weights of type {other:?} are not supported"),
        }
    };
}

impl QMatrix {
    /// Output width.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The on-disk block type.
    pub fn dtype(&self) -> GgmlDType {
        self.dtype
    }

    fn blocks<T: GgmlType>(&self) -> &[T] {
        let data = &self.map[self.offset..self.offset + self.bytes];
        // SAFETY: `check_alignment` verified at construction that `data` is aligned for `T` and
        // a whole number of `T`s long; GGUF block structs are plain old data (any bit pattern).
        unsafe { std::slice::from_raw_parts(data.as_ptr().cast::<T>(), self.bytes / size_of::<T>()) }
    }

    fn check_alignment(&self, name: &str) -> Result<()> {
        let ptr = self.map[self.offset..].as_ptr() as usize;
        with_block_type!(self.dtype, T, {
            if !ptr.is_multiple_of(align_of::<T>()) || !self.bytes.is_multiple_of(size_of::<T>()) {
                bail!("tensor '{name}' is not aligned for {:?} blocks", self.dtype);
            }
        });
        Ok(())
    }

    /// `x · selfᵀ`: `x` is `(.., cols)` f32, the result `(.., rows)`.
    pub fn matmul(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let Some((&k, batch)) = dims.split_last() else { bail!("matmul of a scalar") };
        if k != self.cols {
            bail!("matmul: input width {k} does not match the weight's {}", self.cols);
        }
        let m: usize = batch.iter().product();
        let x = x.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let mut out = vec![0f32; m * self.rows];
        if super::kernels::supported(self.dtype) {
            let bytes = &self.map[self.offset..self.offset + self.bytes];
            super::kernels::matmul(self.dtype, bytes, self.rows, self.cols, &x, m, &mut out);
        } else {
            with_block_type!(self.dtype, T, {
                candle_core::quantized::k_quants::matmul::<T>((m, k, self.rows), &x, self.blocks::<T>(), &mut out)?;
            });
        }
        let mut shape = batch.to_vec();
        shape.push(self.rows);
        Tensor::from_vec(out, shape, &Device::Cpu)
    }

    /// Drop this matrix's pages from the resident set (they stay in the page cache and fault
    /// back in when touched): for the token embedding of a model with its own output matrix,
    /// of which a run reads only the rows of the tokens it sees.
    pub fn release_pages(&self) {
        #[cfg(unix)]
        {
            // Whole pages inside the matrix only, so no neighbouring tensor is touched.
            let page = 4096;
            let base = self.map.as_ptr() as usize;
            let start = (base + self.offset).next_multiple_of(page) - base;
            let end = (base + self.offset + self.bytes) / page * page - base;
            if end > start {
                // SAFETY: the mapping is a read-only file mapping: dropped pages are read back
                // from the file on the next access, so no data is lost and no reference dangles.
                let _ =
                    unsafe { self.map.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, start, end - start) };
            }
        }
    }

    /// Rows `ids` dequantized to f32, `(ids.len(), cols)` (the token embedding lookup).
    pub fn rows_f32(&self, ids: &[u32]) -> Result<Tensor> {
        let mut out = vec![0f32; ids.len() * self.cols];
        with_block_type!(self.dtype, T, {
            let per_row = self.cols / T::BLCK_SIZE;
            let blocks = self.blocks::<T>();
            for (&id, dst) in ids.iter().zip(out.chunks_exact_mut(self.cols)) {
                let id = id as usize;
                if id >= self.rows {
                    bail!("token id {id} is out of range for {} embedding rows", self.rows);
                }
                T::to_float(&blocks[id * per_row..(id + 1) * per_row], dst);
            }
        });
        Tensor::from_vec(out, (ids.len(), self.cols), &Device::Cpu)
    }
}
