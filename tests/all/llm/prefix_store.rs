//! The prompt prefix kept on disk (`--prefix-cache`, issue 23): a new process restores what an
//! earlier one prefilled, bit for bit, and replies as a fresh prefill would; a corrupt or cut
//! entry is dropped and the prompt prefilled; the folder stays within its bound.

use super::{MODEL, model_path};
use lightplanner::llm::LocalModel;
use lightplanner::llm::weights::WeightLayout;
use std::path::{Path, PathBuf};

/// A prompt of a few hundred tokens (past the store's threshold of 256), as the planner's
/// system text and tools are.
fn long_prompt(topic: &str) -> String {
    let rules: String =
        (1..=40).map(|i| format!("Rule {i}: pick a block only after a detection found it.\n")).collect();
    format!(
        "<|im_start|>system\nYou plan robot actions.\n{rules}<|im_end|>\n<|im_start|>user\n{topic}<|im_end|>\n\
         <|im_start|>assistant\n"
    )
}

fn fresh(store: Option<&Path>, max_bytes: Option<u64>) -> LocalModel {
    let mut model = LocalModel::load(&model_path(), MODEL, 2048, WeightLayout::Mapped).unwrap();
    model.options.max_tokens = 16;
    model.options.temperature = 0.0;
    if let Some(dir) = store {
        model.use_prefix_store(dir, max_bytes).unwrap();
    }
    model
}

fn reply(model: &mut LocalModel, prompt: &str) -> String {
    model.complete(prompt, None, &mut |_| {}).unwrap().text
}

fn entries(dir: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "kv"))
        .collect();
    found.sort();
    found
}

#[test]
fn a_stored_prefix_is_restored_bit_for_bit_and_replies_as_a_fresh_prefill() {
    let dir = tempfile::tempdir().unwrap();
    let prompt = long_prompt("Name three colours.");
    let mut writer = fresh(Some(dir.path()), None);
    let tokens = writer.tokenizer.encode(&prompt).unwrap();
    assert!(tokens.len() > 300, "{} tokens", tokens.len());
    let (_, fed) = writer.prefill(&tokens).unwrap();
    assert_eq!((fed, writer.restored_tokens()), (tokens.len(), 0), "an empty store restored something");
    let saved = writer.export_cache().unwrap();
    assert_eq!(entries(dir.path()).len(), 1, "the long prefill was not stored");
    // (Each reply from a model of its own: a prefill repeated in one model feeds its last
    // token alone, which rounds differently from a whole chunk.)
    let fresh_reply = reply(&mut fresh(None, None), &prompt);

    // A new process: the whole chunks of the prompt but its last token come from disk, the
    // rest is fed as the last chunk of a fresh prefill.
    let mut reader = fresh(Some(dir.path()), None);
    let (_, fed) = reader.prefill(&tokens).unwrap();
    let chunk = reader.options.prefill_chunk;
    let whole = (tokens.len() - 1) / chunk * chunk;
    assert!(whole >= chunk, "{} tokens", tokens.len());
    assert_eq!((fed, reader.restored_tokens()), (tokens.len() - whole, whole));
    let restored = reader.export_cache().unwrap();
    assert_eq!(restored.len(), saved.len());
    let same = restored.iter().zip(&saved).all(|(a, b)| a.to_bits() == b.to_bits());
    assert!(same, "the restored and completed cache differs from a fresh prefill's");
    let mut restoring = fresh(Some(dir.path()), None);
    assert_eq!(reply(&mut restoring, &prompt), fresh_reply);
    assert_eq!(restoring.restored_tokens(), whole);

    // Another prompt sharing the system part takes that much from the entry.
    let other = long_prompt("Which block is the largest?");
    let other_tokens = reader.tokenizer.encode(&other).unwrap();
    let mut third = fresh(Some(dir.path()), None);
    let shared = tokens.iter().zip(&other_tokens).take_while(|(a, b)| a == b).count();
    assert!(shared >= chunk, "{shared}");
    assert_eq!(reply(&mut third, &other), reply(&mut fresh(None, None), &other));
    assert_eq!(third.restored_tokens(), shared / chunk * chunk);
}

#[test]
fn a_corrupt_or_cut_entry_is_dropped_and_the_prompt_prefilled() {
    let dir = tempfile::tempdir().unwrap();
    let prompt = long_prompt("Name three animals.");
    let expected = reply(&mut fresh(Some(dir.path()), None), &prompt);
    for damage in ["flip a byte", "cut the file"] {
        let [entry] = entries(dir.path()).try_into().unwrap();
        let mut bytes = std::fs::read(&entry).unwrap();
        if damage == "flip a byte" {
            let at = bytes.len() - 100;
            bytes[at] ^= 0x40;
        } else {
            bytes.truncate(bytes.len() / 2);
        }
        std::fs::write(&entry, bytes).unwrap();
        let mut model = fresh(Some(dir.path()), None);
        assert_eq!(reply(&mut model, &prompt), expected, "{damage}");
        assert_eq!(model.restored_tokens(), 0, "{damage}: a damaged entry was used");
        // Dropped, and the fresh prefill stored again in its place.
        let again = entries(dir.path());
        assert_eq!(again.len(), 1, "{damage}");
        let mut check = fresh(Some(dir.path()), None);
        assert_eq!(reply(&mut check, &prompt), expected);
        assert!(check.restored_tokens() > 0, "{damage}: the re-stored entry was not used");
    }
}

#[test]
fn the_store_stays_within_its_bound_dropping_the_least_recently_used() {
    let dir = tempfile::tempdir().unwrap();
    let mut model = fresh(Some(dir.path()), None);
    reply(&mut model, &long_prompt("First."));
    let [first] = entries(dir.path()).try_into().unwrap();
    let one = std::fs::metadata(&first).unwrap().len();
    // Room for one entry and a half: the second stored drops the first.
    let mut bounded = fresh(Some(dir.path()), Some(one + one / 2));
    bounded.clear_cache();
    let different = format!("<|im_start|>system\nA different system text.\n{}", long_prompt("Second."));
    reply(&mut bounded, &different);
    let left = entries(dir.path());
    assert_eq!(left.len(), 1, "{left:?}");
    assert_ne!(left[0], first, "the older entry was kept");
}
