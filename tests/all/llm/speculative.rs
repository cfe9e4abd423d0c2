//! Speculative decoding keeps greedy replies the target's own: SmolLM2-135M drafting for
//! itself, on a few prompts of 64 tokens, with and without a step grammar, gives exactly the
//! plain decoder's text. (0.5B drafting for the 1.5B on the shipped tasks: `lightplanner bench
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

fn load() -> LocalModel {
    let mut model = LocalModel::load(&model_path(), MODEL, 2048, WeightLayout::Mapped).expect("the test model loads");
    model.options.max_tokens = 64;
    model.options.temperature = 0.0;
    model
}

#[test]
fn drafting_for_itself_gives_the_plain_greedy_reply_token_for_token() {
    let mut speculative = Speculative::new(load(), load(), 4).unwrap();
    for grammar in [None, Some(GRAMMAR)] {
        for prompt in PROMPTS {
            speculative.target.clear_cache();
            let plain = speculative.target.complete(prompt, grammar, &mut |_| {}).unwrap();
            speculative.target.clear_cache();
            let mut streamed = String::new();
            let drafted = speculative.complete(prompt, grammar, &mut |t| streamed.push_str(t)).unwrap();
            assert_eq!(drafted.text, plain.text, "grammar {grammar:?}, prompt {prompt:?}");
            assert_eq!(drafted.tokens, plain.tokens);
            assert_eq!(streamed, drafted.text, "the stream is the reply");
        }
    }
    let stats = speculative.stats;
    assert!(stats.rounds > 0 && stats.drafted > 0, "{stats:?}");
    assert!(stats.acceptance() > 0.9, "a model drafting for itself agrees with itself: {stats:?}");
}
