//! Aggregating judged episodes into the paper's Table II layout (category x horizon, SR and
//! CR in percent) plus what the paper does not report but a user needs: invalid actions,
//! retries, empty detections, steps, tokens and time per step by phase.

use super::Episode;
use crate::task::{HorizonClass, TaskCategory};
use serde::Serialize;
use std::fmt::Write;

/// SR and CR over a set of episodes.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Cell {
    /// Episodes in the cell.
    pub episodes: usize,
    /// Success rate, percent.
    pub sr: f64,
    /// Completion rate, percent.
    pub cr: f64,
}

impl Cell {
    fn of<'a>(episodes: impl Iterator<Item = &'a Episode>) -> Cell {
        let (mut n, mut ok, mut cr) = (0usize, 0usize, 0.0);
        for e in episodes {
            n += 1;
            ok += usize::from(e.success);
            cr += e.completion_rate;
        }
        let pct = |x: f64| if n == 0 { 0.0 } else { 100.0 * x / n as f64 };
        Cell { episodes: n, sr: pct(ok as f64), cr: pct(cr) }
    }
}

/// Mean cost of the steps at one step index, across episodes.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StepIndexCost {
    /// 1-based step index.
    pub step: usize,
    /// Episodes that reached it.
    pub episodes: usize,
    /// Mean prefill ms.
    pub prefill_ms: f64,
    /// Mean decode ms.
    pub decode_ms: f64,
    /// Mean skill ms.
    pub skill_ms: f64,
    /// Mean total ms.
    pub total_ms: f64,
}

/// The summary of a run (`summary.json`).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Suite name.
    pub suite: String,
    /// Model spec.
    pub model: String,
    /// Ablation, if any.
    pub ablate: Option<super::Ablation>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// `cells[category][horizon]`, simple then dynamic, short / medium / long.
    pub cells: Vec<(TaskCategory, Vec<(HorizonClass, Cell)>)>,
    /// Per category over all horizons.
    pub by_category: Vec<(TaskCategory, Cell)>,
    /// Everything.
    pub overall: Cell,
    /// Rejected (never executed) actions, summed.
    pub invalid_actions: usize,
    /// Retries, summed.
    pub retries: usize,
    /// Calls refused as infeasible, summed (counted apart from failures).
    pub refusals: usize,
    /// Detections that found nothing, summed.
    pub empty_detections: usize,
    /// Failures by kind.
    pub failures: Vec<(String, usize)>,
    /// Mean model calls per episode.
    pub mean_steps: f64,
    /// Mean generated tokens per step.
    pub mean_tokens_per_step: f64,
    /// Mean ms per step by phase.
    pub ms_per_step: StepIndexCost,
    /// Mean cost at each step index (the paper's per-round latency figure).
    pub by_step_index: Vec<StepIndexCost>,
    /// Peak resident memory of the process, MiB.
    pub peak_rss_mib: Option<f64>,
    /// Wall-clock seconds spent on the episodes (including resumed ones' own times).
    pub episode_seconds: f64,
}

const CATEGORIES: [TaskCategory; 2] = [TaskCategory::Simple, TaskCategory::Dynamic];
const HORIZONS: [HorizonClass; 3] = [HorizonClass::Short, HorizonClass::Medium, HorizonClass::Long];

fn mean_cost(step: usize, costs: &[&super::StepCost]) -> StepIndexCost {
    let n = costs.len().max(1) as f64;
    let sum = |f: &dyn Fn(&super::StepCost) -> f64| costs.iter().map(|c| f(c)).sum::<f64>() / n;
    StepIndexCost {
        step,
        episodes: costs.len(),
        prefill_ms: sum(&|c| c.prefill_ms),
        decode_ms: sum(&|c| c.decode_ms),
        skill_ms: sum(&|c| c.skill_ms),
        total_ms: sum(&|c| c.prefill_ms + c.decode_ms + c.skill_ms + c.other_ms),
    }
}

impl Report {
    /// Aggregate `episodes`.
    pub fn new(
        suite: &str,
        model: &str,
        ablate: Option<super::Ablation>,
        seeds: &[u64],
        episodes: &[Episode],
    ) -> Report {
        let cells = CATEGORIES
            .iter()
            .map(|&c| {
                let row = HORIZONS
                    .iter()
                    .map(|&h| (h, Cell::of(episodes.iter().filter(|e| e.category == c && e.horizon == h))))
                    .collect();
                (c, row)
            })
            .collect();
        let by_category =
            CATEGORIES.iter().map(|&c| (c, Cell::of(episodes.iter().filter(|e| e.category == c)))).collect();
        let mut failures: Vec<(String, usize)> = Vec::new();
        for f in episodes.iter().filter_map(|e| e.failure.as_ref()) {
            match failures.iter_mut().find(|(k, _)| *k == f.kind) {
                Some((_, n)) => *n += 1,
                None => failures.push((f.kind.clone(), 1)),
            }
        }
        failures.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let all_costs: Vec<&super::StepCost> = episodes.iter().flat_map(|e| &e.step_costs).collect();
        let longest = episodes.iter().map(|e| e.step_costs.len()).max().unwrap_or(0);
        let by_step_index = (0..longest)
            .map(|i| {
                let at: Vec<&super::StepCost> = episodes.iter().filter_map(|e| e.step_costs.get(i)).collect();
                mean_cost(i + 1, &at)
            })
            .collect();
        let n = episodes.len().max(1) as f64;
        let steps: usize = episodes.iter().map(|e| e.steps).sum();
        Report {
            suite: suite.to_string(),
            model: model.to_string(),
            ablate,
            seeds: seeds.to_vec(),
            cells,
            by_category,
            overall: Cell::of(episodes.iter()),
            invalid_actions: episodes.iter().map(|e| e.invalid_actions).sum(),
            retries: episodes.iter().map(|e| e.retries).sum(),
            refusals: episodes.iter().map(|e| e.refusals).sum(),
            empty_detections: episodes.iter().map(|e| e.empty_detections).sum(),
            failures,
            mean_steps: steps as f64 / n,
            mean_tokens_per_step: episodes.iter().map(|e| e.tokens).sum::<usize>() as f64 / steps.max(1) as f64,
            ms_per_step: mean_cost(0, &all_costs),
            by_step_index,
            peak_rss_mib: episodes.iter().filter_map(|e| e.peak_rss_mib).chain(super::peak_rss_mib()).reduce(f64::max),
            episode_seconds: episodes.iter().map(|e| e.wall_ms).sum::<f64>() / 1e3,
        }
    }

    /// The cell for `category` and `horizon`.
    pub fn cell(&self, category: TaskCategory, horizon: HorizonClass) -> &Cell {
        let row = &self.cells.iter().find(|(c, _)| *c == category).expect("both categories").1;
        &row.iter().find(|(h, _)| *h == horizon).expect("three horizons").1
    }

    /// The table as text, laid out like the paper's Table II.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let ablation = self.ablate.map(|a| format!(", without {a:?}")).unwrap_or_default();
        let _ = writeln!(
            out,
            "suite {}, model {}{ablation}, {} episodes, seeds {:?}",
            self.suite, self.model, self.overall.episodes, self.seeds
        );
        let _ = writeln!(
            out,
            "{:<6}| {:^26} | {:^26} | {:^7}",
            "", "Simple semantic mapping", "Dynamic semantic reasoning", "All"
        );
        let _ = writeln!(
            out,
            "{:<6}| {:>8}{:>9}{:>9} | {:>8}{:>9}{:>9} | {:>7}",
            "", "Short", "Medium", "Long", "Short", "Medium", "Long", ""
        );
        for (label, pick) in [("SR %", 0), ("CR %", 1)] {
            let mut line = format!("{label:<6}|");
            for c in CATEGORIES {
                for (i, h) in HORIZONS.iter().enumerate() {
                    let cell = self.cell(c, *h);
                    let v = if pick == 0 { cell.sr } else { cell.cr };
                    let text = if cell.episodes == 0 { "-".to_string() } else { format!("{v:.1}") };
                    let width = if i == 0 { 8 } else { 9 };
                    let _ = write!(line, "{text:>width$}");
                }
                line.push_str(" |");
            }
            let v = if pick == 0 { self.overall.sr } else { self.overall.cr };
            let _ = writeln!(line, "{v:>7.1}");
            out.push_str(&line);
        }
        let c = &self.ms_per_step;
        let _ = writeln!(
            out,
            "invalid actions {}, infeasible refused {}, retries {}, empty detections {}, steps/episode {:.1}, tokens/step {:.0}",
            self.invalid_actions,
            self.refusals,
            self.retries,
            self.empty_detections,
            self.mean_steps,
            self.mean_tokens_per_step
        );
        let _ = writeln!(
            out,
            "per step: {:.0} ms (prefill {:.0}, decode {:.0}, skill {:.1}){}",
            c.total_ms,
            c.prefill_ms,
            c.decode_ms,
            c.skill_ms,
            self.peak_rss_mib.map(|m| format!(", peak RSS {m:.0} MiB")).unwrap_or_default()
        );
        if !self.failures.is_empty() {
            let list: Vec<String> = self.failures.iter().map(|(k, n)| format!("{k} {n}")).collect();
            let _ = writeln!(out, "failures: {}", list.join(", "));
        }
        out
    }
}
