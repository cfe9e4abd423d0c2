//! Speculative decoding keeps greedy replies the target's own: SmolLM2-135M drafting for
//! itself, and SmolLM2-135M drafting from its prompt (prompt lookup), on a few prompts of 64
//! tokens, with and without a step grammar, give exactly the plain decoder's text. (0.5B drafting for the 1.5B on the shipped tasks: `lightplanner bench
//! speculative`, see docs/kernels.md.)

use super::{MODEL, model_path};
use lightplanner::llm::LocalModel;
use lightplanner::llm::speculative::Speculative;
use lightplanner::llm::weights::WeightLayout;

const PROMPTS: [&str; 3] = [
    "<|im_start|>user\nName three colours and say why the sky is blue.<|im_end|>\n<|im_start|>assistant\n",
    "<|im_start|>user\nWrite a JSON object with a name and an age.<|im_end|>\n<|im_start|>assistant\n",
    "<|im_start|>user\nList the steps to put a red block into a bowl with a robot arm.<|im_end|>\n<|im_start|>assistant\n",
];

const GRAMMAR: &str = "start: \"Plan: \" LINE \"\\n[action]\" %json {\"type\": \"object\", \"properties\": {\"name\": {\"enum\": [\"pick\", \"put\"]}, \"object\": {\"type\": \"string\", \"maxLength\": 24}}, \"required\": [\"name\", \"object\"], \"additionalProperties\": false} \"[/action]\"\nLINE: /[^\\n]{1,120}/\n";

/// Prompts whose replies copy from them, so prompt lookup has something to propose.
const COPYING: [&str; 2] = [
    "<|im_start|>user\nThe detector found: red block [12, 40, 88, 120], blue block [140, 52, 210, 118], green bowl [300, 20, 420, 160]. Repeat the list exactly.<|im_end|>\n<|im_start|>assistant\n",
    "<|im_start|>user\nPick the blue block. Its box is [140, 52, 210, 118]. Write: Plan: pick the blue block at its box.<|im_end|>\n<|im_start|>assistant\n",
];

fn load() -> LocalModel {
    let mut model = LocalModel::load(&model_path(), MODEL, 2048, WeightLayout::Mapped).expect("the test model loads");
    model.options.max_tokens = 64;
    model.options.temperature = 0.0;
    model
}

/// Every prompt with and without the grammar, decoded plainly and speculatively: the same
/// text and token count, streamed as returned. The tokens generated in all.
fn assert_plain_replies(speculative: &mut Speculative, prompts: &[&str]) -> usize {
    let mut tokens = 0;
    for grammar in [None, Some(GRAMMAR)] {
        for &prompt in prompts {
            speculative.target.clear_cache();
            let plain = speculative.target.complete(prompt, grammar, &mut |_| {}).unwrap();
            speculative.target.clear_cache();
            let mut streamed = String::new();
            let drafted = speculative.complete(prompt, grammar, &mut |t| streamed.push_str(t)).unwrap();
            assert_eq!(drafted.text, plain.text, "grammar {grammar:?}, prompt {prompt:?}");
            assert_eq!(drafted.tokens, plain.tokens);
            assert_eq!(streamed, drafted.text, "the stream is the reply");
            tokens += drafted.tokens;
        }
    }
    tokens
}

#[test]
fn drafting_for_itself_gives_the_plain_greedy_reply_token_for_token() {
    let mut speculative = Speculative::new(load(), load(), 4).unwrap();
    assert_plain_replies(&mut speculative, &PROMPTS);
    let stats = speculative.stats;
    assert!(stats.rounds > 0 && stats.drafted > 0, "{stats:?}");
    assert!(stats.acceptance() > 0.9, "a model drafting for itself agrees with itself: {stats:?}");
}

#[test]
fn drafting_from_the_prompt_gives_the_plain_greedy_reply_token_for_token() {
    let mut speculative = Speculative::lookup(load(), 4);
    let prompts: Vec<&str> = PROMPTS.iter().chain(&COPYING).copied().collect();
    let tokens = assert_plain_replies(&mut speculative, &prompts);
    let stats = speculative.stats;
    assert!(stats.accepted > 10, "replies that copy their prompt keep drafted tokens: {stats:?}");
    assert!(stats.rounds < tokens / 2, "rounds are tried only where the prompt matches ({tokens} tokens): {stats:?}");
}
