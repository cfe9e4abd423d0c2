//! `lightplanner finetune` on SmolLM2 (the CI smoke test): a few LoRA steps on a handful of
//! samples (two per step, their prompt's start shared) lower their loss, the merged GGUF gives
//! the logits of base + adapter, and it loads and replies under the step grammar like any
//! other model.

use super::model_path;
use lightplanner::finetune::lora::{LoraConfig, Target};
use lightplanner::finetune::{TrainOptions, Trainer, export};
use lightplanner::generate::dataset::{DatasetOptions, Sample, episodes};
use lightplanner::llm::LocalModel;
use lightplanner::llm::weights::WeightLayout;

/// The samples of two generated episodes, with only the first tool listed (a prompt a third
/// as long: the test is of the pipeline, not of what the data teaches).
fn samples() -> Vec<Sample> {
    samples_with_examples(0)
}

/// [`samples`] with `examples` worked examples in each prompt (`dataset --examples K`).
fn samples_with_examples(examples: usize) -> Vec<Sample> {
    let dir = tempfile::tempdir().unwrap();
    let options = DatasetOptions {
        robot: "ur3-tabletop".into(),
        episodes: 2,
        seed: 9,
        fault_share: 0.0,
        examples,
        templates: lightplanner::generate::templates::training(),
    };
    let mut out = Vec::new();
    episodes(&options, dir.path(), |e| {
        out.extend(e.samples.iter().map(|s| {
            let mut sample = s.sample.clone();
            sample.tools.truncate(1);
            sample
        }));
        Ok(())
    })
    .unwrap();
    out
}

#[test]
fn a_few_lora_steps_lower_the_loss_and_the_merged_gguf_gives_the_adapted_logits_and_replies() {
    let samples: Vec<Sample> = samples().into_iter().take(2).collect();
    assert_eq!(samples.len(), 2);
    let dir = tempfile::tempdir().unwrap();
    let options = TrainOptions {
        lora: LoraConfig { rank: 4, alpha: 8.0, targets: vec![Target::Q, Target::V, Target::Down] },
        learning_rate: 3e-3,
        epochs: 6,
        holdout: 0.0,
        seed: 1,
        checkpoint_every: 3,
        max_steps: 6,
        max_tokens: 4096,
        batch: 2,
    };
    let base = model_path();
    let (mut trainer, tokenizer, _) = Trainer::new(&base, &samples, options, dir.path()).unwrap();
    let loss = |t: &Trainer| -> f64 {
        let all = t.train_samples();
        all.iter().map(|s| f64::from(t.model.loss(&s.tokens, s.from).unwrap().to_scalar::<f32>().unwrap())).sum::<f64>()
            / all.len() as f64
    };
    let before = loss(&trainer);
    trainer.train(&mut NoProgress, &|| false).unwrap();
    let after = loss(&trainer);
    assert!(after < before * 0.9, "the loss on the trained samples: {before:.3} -> {after:.3}");
    assert_eq!((trainer.state.step, trainer.state.seen), (6, 12), "six steps of both samples");

    // A prompt's start fed once and shared gives the logits of the whole prompt fed alone.
    let s = &trainer.train_samples()[0];
    let shared = trainer.model.prefix(&s.tokens[..s.from / 2]).unwrap();
    let whole: Vec<Vec<f32>> = trainer.model.logits(&s.tokens, s.from).unwrap().to_vec2().unwrap();
    let after_shared: Vec<Vec<f32>> =
        trainer.model.logits_after(&shared, &s.tokens, s.from).unwrap().to_vec2().unwrap();
    let worst =
        whole.iter().flatten().zip(after_shared.iter().flatten()).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-3, "largest logit difference with a shared prefix: {worst}");
    assert!(dir.path().join("adapters.safetensors").exists() && dir.path().join("state.json").exists());

    // A resumed trainer reads the same adapters back.
    let resumed = Trainer::new(&base, &samples, trainer.state.options.clone(), dir.path()).unwrap().0;
    assert_eq!(resumed.state.step, 6);
    assert!((loss(&resumed) - after).abs() < 1e-4);

    // The merged file against base + adapter in f32: the same next-token logits within the
    // noise the kernels' 8-bit activations and weights give the base file alone, plus a tenth
    // of the logits' spread for writing the merged projections in 8 bits, and nearer to them
    // than the base file is. (Measured on the samples of 6b636fe: merged 0.41, the base file's
    // own floor 0.15, spread 3.54; a bound of a tenth of the spread without the floor failed
    // there.)
    let merged = dir.path().join("merged.gguf");
    export::write_merged(&trainer.model, &base, &merged, "smollm2-test").unwrap();
    let mut local = LocalModel::load(&merged, "test", 4096, WeightLayout::Mapped).unwrap();
    let text = "Feedback: nothing has been done yet.\nGoal: Put the red block in the bowl";
    let tokens = tokenizer.encode(text).unwrap();
    let reference = trainer.model.logits(&tokens, tokens.len() - 1).unwrap().squeeze(0).unwrap();
    let reference: Vec<f32> = reference.to_vec1().unwrap();
    let (got, _) = local.prefill(&tokens[..tokens.len() - 1]).unwrap();
    let got: Vec<f32> = got.to_vec1().unwrap();
    let spread = {
        let mean = reference.iter().sum::<f32>() / reference.len() as f32;
        (reference.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / reference.len() as f32).sqrt()
    };
    let mean_abs = got.iter().zip(&reference).map(|(a, b)| (a - b).abs()).sum::<f32>() / got.len() as f32;
    // The floor: the base file through the same kernels against the base in f32 (a fresh
    // trainer's adapters are zero).
    let fresh = tempfile::tempdir().unwrap();
    let untrained = Trainer::new(&base, &samples, trainer.state.options.clone(), fresh.path()).unwrap().0;
    let plain: Vec<f32> =
        untrained.model.logits(&tokens, tokens.len() - 1).unwrap().squeeze(0).unwrap().to_vec1().unwrap();
    let mut base_local = LocalModel::load(&base, "test", 4096, WeightLayout::Mapped).unwrap();
    let (base_got, _) = base_local.prefill(&tokens[..tokens.len() - 1]).unwrap();
    let base_got: Vec<f32> = base_got.to_vec1().unwrap();
    let floor = base_got.iter().zip(&plain).map(|(a, b)| (a - b).abs()).sum::<f32>() / plain.len() as f32;
    let unadapted = base_got.iter().zip(&reference).map(|(a, b)| (a - b).abs()).sum::<f32>() / reference.len() as f32;
    eprintln!("merged |difference| {mean_abs}, base file {unadapted}, its floor {floor}, spread {spread}");
    assert!(
        mean_abs < floor + 0.1 * spread,
        "mean |difference| {mean_abs} against the base file's floor {floor} and a spread of {spread}"
    );
    assert!(
        mean_abs < unadapted,
        "the merged file ({mean_abs}) is no nearer the adapted logits than the base ({unadapted})"
    );
    let argmax = |v: &[f32]| v.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
    assert_eq!(argmax(&got), argmax(&reference));

    // It plans under the step grammar: one planner step of the main job's task.
    let out = crate::support::bin()
        .args(["run", "--task", "pick-largest-block", "--examples", "off", "--max-steps", "1", "--model"])
        .arg(format!("gguf:{}", merged.display()))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("[action]") || stdout.contains("2dDetection"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

struct NoProgress;
impl lightplanner::finetune::TrainProgress for NoProgress {}

/// The `prompt N chars` of a `run`'s first step.
fn first_prompt_chars(stdout: &str) -> usize {
    let at = stdout.find("(prompt ").unwrap_or_else(|| panic!("no step header in {stdout}"));
    stdout[at + 8..].split(' ').next().unwrap().parse().unwrap()
}

/// `lightplanner finetune` on two samples of `data` into the model cache `models` as `name`;
/// the registry file it leaves.
fn finetune_cli(models: &std::path::Path, name: &str, data: &[Sample]) -> String {
    let file = models.with_file_name(format!("{name}.jsonl"));
    let lines: Vec<String> = data.iter().take(2).map(|s| serde_json::to_string(s).unwrap()).collect();
    std::fs::write(&file, lines.join("\n") + "\n").unwrap();
    let base = format!("gguf:{}", model_path().display());
    let out = crate::support::bin()
        .env("LIGHTPLANNER_MODELS", models)
        .args(["finetune", "--model", &base, "--out", name, "--max-steps", "1", "--holdout", "0"])
        .args(["--rank", "2", "--targets", "q", "--batch", "2", "--data"])
        .arg(&file)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(models.join(format!("{name}.gguf")).exists(), "{stderr}");
    std::fs::read_to_string(models.join("registry.toml")).unwrap()
}

/// The registry entry `name` of a registry file.
fn entry<'a>(registry: &'a str, name: &str) -> &'a str {
    let head = format!("[models.{name}]\n");
    let at = registry.find(&head).unwrap_or_else(|| panic!("no {head} in {registry}"));
    let rest = &registry[at + head.len()..];
    &rest[..rest.find("\n[").unwrap_or(rest.len())]
}

#[test]
fn the_finetune_command_registers_its_model_and_run_gives_it_the_prompt_it_was_trained_on() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    std::fs::create_dir_all(&models).unwrap();
    let registry = finetune_cli(&models, "smollm2-cli-test", &samples());
    assert!(entry(&registry, "smollm2-cli-test").contains("examples = 0"), "{registry}");
    // Samples made with one worked example per prompt give a model registered with one.
    let registry = finetune_cli(&models, "smollm2-cli-test-1", &samples_with_examples(1));
    assert!(entry(&registry, "smollm2-cli-test-1").contains("examples = 1"), "{registry}");

    // `--model NAME` alone runs it with the prompt of its samples; an explicit `--examples`
    // still wins.
    let run = |model: &str, extra: &[&str]| {
        let out = crate::support::bin()
            .env("LIGHTPLANNER_MODELS", &models)
            .args(["run", "--task", "pick-largest-block", "--max-steps", "1", "--model", model])
            .args(extra)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(stdout.contains("[action]"), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        first_prompt_chars(&stdout)
    };
    let by_profile = run("smollm2-cli-test", &[]);
    assert_eq!(by_profile, run("smollm2-cli-test", &["--examples", "off"]));
    assert!(run("smollm2-cli-test", &["--examples", "2"]) > by_profile + 1000, "worked examples lengthen the prompt");
    assert_eq!(run("smollm2-cli-test-1", &[]), run("smollm2-cli-test-1", &["--examples", "1"]));
}
