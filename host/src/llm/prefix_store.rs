//! The KV cache of a prompt prefix kept on disk, so a new process does not prefill again what an
//! earlier one did: the system text, the tools and the worked examples (2,000+ tokens, half a
//! minute on 2 cores for the 1.5B) are read back in a fraction of a second.
//!
//! An entry holds the keys and values of every position of one prompt, exactly as the process
//! that wrote it computed them (f32, bit for bit), with the prompt's tokens. A key and value at
//! position i depend only on the tokens up to i, so any prompt sharing its first n tokens with an
//! entry can take those n positions from it: the longest such share wins, cut down to whole
//! prefill chunks past what the process holds already, so that what is fed after it is fed in
//! the chunks the process would have fed anyway (candle's tiled kernels round a row of a chunk
//! differently from a row fed alone): a first prompt restored this way is bit for bit a fresh
//! prefill's, and a rerun of a task computes bit for bit what its first run did. Entries are keyed by
//! what makes the numbers what they are — the model file's sha256, its chat template, the weight
//! layout, the kernel set and this binary — written to a temporary file and renamed (two eval
//! processes may share the folder), checked by length and CRC-32 when read (a corrupt or cut
//! file is dropped with a warning and the prompt prefilled), and bounded in total size, the
//! least recently used dropped first.

use super::forward::{KvCache, Transformer};
use super::weights::WeightLayout;
use crate::shared::sha256_hex;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// The file format's first bytes. Then: the header's length (u64 LE), the header (JSON),
/// the parts of [`KvCache::export_part`] as f32 LE, and the CRC-32 of those parts (u32 LE).
const MAGIC: &[u8; 8] = b"LPKV0002";
/// The shortest share worth reading an entry for (tokens).
const MIN_SHARED: usize = 32;
/// Default bound of the folder (bytes): `LIGHTPLANNER_PREFIX_CACHE_MIB` overrides it.
const DEFAULT_MAX_BYTES: u64 = 2 << 30;

/// Where a model's stored prefixes are, and under which key.
#[derive(Debug, Clone)]
pub struct PrefixStore {
    dir: PathBuf,
    /// Hex digest of everything the numbers depend on besides the tokens.
    key: String,
    max_bytes: u64,
}

/// The header of an entry.
#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    key: String,
    tokens: Vec<u32>,
    /// Parts, and floats per part.
    parts: usize,
    part_floats: usize,
}

impl PrefixStore {
    /// The store of the model at `model_path` (with `chat_template` and `layout`) in
    /// `dir`; the model file is hashed once and the hash remembered by its size and mtime.
    pub fn open(dir: &Path, model_path: &Path, chat_template: &str, layout: WeightLayout) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let model = file_sha256_remembered(dir, model_path)?;
        let binary = std::env::current_exe()
            .and_then(std::fs::metadata)
            .map(|m| format!("{} {:?}", m.len(), m.modified().ok()))
            .unwrap_or_default();
        let kernels = format!("{:?}", super::kernels::isa());
        let identity = format!(
            "model {model}\ntemplate {}\nlayout {layout:?}\nkernels {kernels}\nbinary {} {binary}\nkv f32",
            sha256_hex(chat_template.as_bytes()),
            env!("CARGO_PKG_VERSION"),
        );
        let max_bytes = std::env::var("LIGHTPLANNER_PREFIX_CACHE_MIB")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .map_or(DEFAULT_MAX_BYTES, |mib| mib << 20);
        Ok(Self { dir: dir.to_path_buf(), key: sha256_hex(identity.as_bytes()), max_bytes })
    }

    /// The same store bounded to `bytes` on disk.
    pub fn with_max_bytes(mut self, bytes: u64) -> Self {
        self.max_bytes = bytes;
        self
    }

    /// The default folder: `prefix/` in lightplanner's cache folder.
    pub fn default_dir() -> PathBuf {
        crate::shared::cache_dir().join("prefix")
    }

    fn entries(&self) -> Vec<PathBuf> {
        let prefix = format!("{}-", &self.key[..16]);
        let Ok(read) = std::fs::read_dir(&self.dir) else { return Vec::new() };
        read.flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.extension().is_some_and(|x| x == "kv")
                    && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(&prefix))
            })
            .collect()
    }

    /// The stored prefix sharing the most leading tokens with `tokens`, when it reaches past
    /// `from` (what the caller holds already) by whole multiples of `align` (the prefill chunk:
    /// what is fed after it is then fed in the chunks the caller would have fed from `from`, so
    /// a rerun restores exactly what its first run computed, bit for bit), and short of the
    /// last token (fed for its logits); read into `into` (its buffers reused), and how many
    /// positions it holds then. When an entry turns out unreadable, `into` holds nothing.
    pub fn restore(
        &self,
        tokens: &[u32],
        model: &Transformer,
        from: usize,
        align: usize,
        into: &mut KvCache,
    ) -> Option<usize> {
        let align = align.max(1);
        let limit = tokens.len().saturating_sub(1);
        let mut best: Option<(usize, PathBuf)> = None;
        for path in self.entries() {
            let Ok(header) = read_header(&path) else { continue };
            if header.key != self.key {
                continue;
            }
            let shared = header.tokens.iter().zip(tokens).take_while(|(a, b)| a == b).count().min(limit);
            let shared = from + shared.saturating_sub(from) / align * align;
            if shared > from && shared >= MIN_SHARED && best.as_ref().is_none_or(|(n, _)| shared > *n) {
                best = Some((shared, path));
            }
        }
        let (shared, path) = best?;
        match read_entry(&path, model, shared, into) {
            Ok(()) => {
                // Used now: the last to be dropped.
                let _ =
                    File::options().append(true).open(&path).and_then(|f| f.set_modified(std::time::SystemTime::now()));
                Some(shared)
            }
            Err(why) => {
                tracing::warn!("prefix cache {}: {why}; it is removed and the prompt prefilled", path.display());
                let _ = std::fs::remove_file(&path);
                into.truncate(0);
                None
            }
        }
    }

    /// Store `cache`, which holds exactly `tokens`; then drop the least recently used
    /// entries past the size bound.
    pub fn store(&self, tokens: &[u32], cache: &KvCache) -> std::io::Result<PathBuf> {
        let words: Vec<u8> = tokens.iter().flat_map(|t| t.to_le_bytes()).collect();
        let name = format!("{}-{}.kv", &self.key[..16], &sha256_hex(&words)[..16]);
        let path = self.dir.join(name);
        if path.is_file() {
            return Ok(path);
        }
        let parts = cache.parts();
        let part_floats = if parts == 0 { 0 } else { cache.export_part(0).map_err(std::io::Error::other)?.len() };
        let header = Header { key: self.key.clone(), tokens: tokens.to_vec(), parts, part_floats };
        let header = serde_json::to_vec(&header).map_err(std::io::Error::other)?;
        let name = path.file_name().unwrap_or_default().to_string_lossy().into_owned();
        let partial = self.dir.join(format!(".{name}.{}.partial", std::process::id()));
        let written = (|| {
            let mut out = BufWriter::new(File::create(&partial)?);
            out.write_all(MAGIC)?;
            out.write_all(&(header.len() as u64).to_le_bytes())?;
            out.write_all(&header)?;
            let mut crc = crc32fast::Hasher::new();
            for part in 0..parts {
                let floats = cache.export_part(part).map_err(std::io::Error::other)?;
                let bytes: Vec<u8> = floats.iter().flat_map(|f| f.to_le_bytes()).collect();
                crc.update(&bytes);
                out.write_all(&bytes)?;
            }
            out.write_all(&crc.finalize().to_le_bytes())?;
            out.into_inner().map_err(|e| e.into_error())?.sync_all()
        })();
        if let Err(e) = written.and_then(|_| std::fs::rename(&partial, &path)) {
            let _ = std::fs::remove_file(&partial);
            return Err(e);
        }
        self.bound();
        Ok(path)
    }

    /// Drop the least recently used entries (of every model) until the folder is within its
    /// bound.
    fn bound(&self) {
        let Ok(read) = std::fs::read_dir(&self.dir) else { return };
        let mut files: Vec<(std::time::SystemTime, u64, PathBuf)> = read
            .flatten()
            .filter(|e| e.path().extension().is_some_and(|x| x == "kv"))
            .filter_map(|e| {
                let meta = e.metadata().ok()?;
                Some((meta.modified().ok()?, meta.len(), e.path()))
            })
            .collect();
        files.sort();
        let mut total: u64 = files.iter().map(|(_, len, _)| len).sum();
        for (_, len, path) in files {
            if total <= self.max_bytes {
                break;
            }
            if std::fs::remove_file(&path).is_ok() {
                total -= len;
            }
        }
    }
}

fn read_header_from(file: &mut impl Read) -> std::io::Result<Header> {
    let bad = |why: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, why.to_string());
    let mut magic = [0u8; 8];
    file.read_exact(&mut magic)?;
    if &magic != MAGIC {
        return Err(bad("not a prefix cache file of this version"));
    }
    let mut len = [0u8; 8];
    file.read_exact(&mut len)?;
    let len = u64::from_le_bytes(len);
    if len > 64 << 20 {
        return Err(bad("a header past 64 MiB"));
    }
    let mut header = vec![0u8; len as usize];
    file.read_exact(&mut header)?;
    serde_json::from_slice(&header).map_err(|e| bad(&format!("its header is not readable: {e}")))
}

fn read_header(path: &Path) -> std::io::Result<Header> {
    read_header_from(&mut BufReader::new(File::open(path)?))
}

/// The first `keep` positions of the entry at `path`, read a part at a time and checked whole
/// (length and checksum) before `into` is said to hold it.
fn read_entry(path: &Path, model: &Transformer, keep: usize, into: &mut KvCache) -> Result<(), String> {
    let mut file = BufReader::new(File::open(path).map_err(|e| e.to_string())?);
    let header = read_header_from(&mut file).map_err(|e| e.to_string())?;
    let len = header.tokens.len();
    if header.parts != 2 * model.config.layers || header.part_floats != model.cache_part_floats(len) {
        return Err(format!(
            "it holds {} parts of {} floats, {len} positions of this model take {} of {}",
            header.parts,
            header.part_floats,
            2 * model.config.layers,
            model.cache_part_floats(len)
        ));
    }
    let mut crc = crc32fast::Hasher::new();
    let mut bytes = Vec::new();
    model
        .import_cache(into, len, keep, |floats| {
            bytes.resize(floats * 4, 0);
            file.read_exact(&mut bytes).map_err(|e| candle_core::Error::Msg(format!("it is cut ({e})")))?;
            crc.update(&bytes);
            Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
        })
        .map_err(|e| e.to_string())?;
    let mut stored = [0u8; 4];
    file.read_exact(&mut stored).map_err(|e| format!("it is cut ({e})"))?;
    if crc.finalize() != u32::from_le_bytes(stored) {
        return Err("its data does not match its checksum".into());
    }
    Ok(())
}

/// The sha256 of `path`, remembered in `dir` by the file's path, size and mtime, so a 1 GB
/// model is hashed once, not at every start.
fn file_sha256_remembered(dir: &Path, path: &Path) -> std::io::Result<String> {
    let meta = std::fs::metadata(path)?;
    let absolute = std::path::absolute(path)?;
    let stamp = format!("{} {} {:?}", absolute.display(), meta.len(), meta.modified().ok());
    let memo = dir.join(format!("{}.sha256", &sha256_hex(absolute.display().to_string().as_bytes())[..16]));
    if let Ok(text) = std::fs::read_to_string(&memo)
        && let Some((hash, seen)) = text.split_once('\n')
        && seen == stamp
    {
        return Ok(hash.to_string());
    }
    let hash = super::registry::file_sha256(path)?;
    let partial = memo.with_extension(format!("partial{}", std::process::id()));
    if std::fs::write(&partial, format!("{hash}\n{stamp}")).is_ok() {
        let _ = std::fs::rename(&partial, &memo);
    }
    Ok(hash)
}
