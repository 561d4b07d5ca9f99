//! run › summary: `summary.json`, what a finished run reports about itself — written by the
//! session at the end of every run, read back (typed) by experiments, sweeps, the monitor and
//! resume. Every summary written since run format 1 reads: fields added since default, and a
//! figure written as `null` (serde_json's NaN) reads as NaN.

use serde::{Deserialize, Serialize};

use crate::eval::EvalSummary;
use crate::optimum::StopBound;
use crate::records::f64_or_nan;
use crate::train::{EvaluationRecord, StopReason};

/// `summary.json`: what a finished run reports about itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// The config's name.
    pub name: String,
    /// The run seed.
    pub seed: u64,
    /// Episodes run.
    pub episodes: u64,
    /// Environment steps.
    pub total_steps: u64,
    /// Gradient updates.
    pub updates: u64,
    /// Why training ended.
    pub stop: StopReason,
    /// Wall time of the training loop.
    #[serde(deserialize_with = "f64_or_nan")]
    pub wall_seconds: f64,
    /// Time inside gradient updates.
    #[serde(deserialize_with = "f64_or_nan")]
    pub update_seconds: f64,
    /// Mean time of one update.
    #[serde(deserialize_with = "f64_or_nan")]
    pub mean_update_us: f64,
    /// Environment steps per second of wall time, updates included.
    #[serde(deserialize_with = "f64_or_nan")]
    pub env_steps_per_second: f64,
    /// Wall time ÷ time inside updates: the overhead outside the network.
    #[serde(deserialize_with = "f64_or_nan")]
    pub wall_over_update_time: f64,
    /// The last evaluation, if any.
    pub last_evaluation: Option<EvaluationRecord>,
    /// The best value the stop criterion could reach (return criteria only).
    pub stop_bound: Option<StopBound>,
    /// The unreachable-goal warning, if the stop value is above that bound.
    pub warning: Option<String>,
    /// Which agent `agent/` holds (the best evaluation so far, or the final one); the held-out
    /// evaluation measures it. `agent-final/` always holds the last one.
    pub agent: AgentChoice,
    /// The greedy evaluation on held-out starts after training.
    pub holdout: Option<HoldoutSummary>,
}

/// The held-out evaluation of `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HoldoutSummary {
    /// Reset seed of the first held-out start (start i uses it + i).
    pub first_seed: u64,
    /// Step limit of each episode.
    pub max_steps: u32,
    /// The figures.
    #[serde(flatten)]
    pub summary: EvalSummary,
    /// The shortest plans' mean steps over the same starts (noise-free PickPlace tasks; the
    /// planner's figure), and the optimality gap against it (`optimum::optimality_gap`).
    /// Written since f2893a7.
    #[serde(skip_serializing_if = "Option::is_none", flatten)]
    pub optimum: Option<HoldoutOptimum>,
    /// The agent's exact figures over the same starts and its gap to the task optimum split
    /// into mask, objective and learning ([`crate::optimum::split::gap_split`]), for PickPlace under
    /// fully observed noise where the tables fit (without noise the figures above are exact
    /// already). Computed once the run's other files are written, outside `wall_seconds`.
    /// Written since 0.2.0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exact: Option<crate::optimum::split::GapSplit>,
}

/// The optimum over the held-out starts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HoldoutOptimum {
    /// Mean steps of shortest plans from the held-out starts.
    #[serde(deserialize_with = "f64_or_nan")]
    pub optimal_mean_steps: f64,
    /// Mean steps (failures counted at the step limit) ÷ `optimal_mean_steps`.
    #[serde(deserialize_with = "f64_or_nan")]
    pub optimality_gap: f64,
}

/// Which agent a run folder's `agent/` holds, as `summary.json` says.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentChoice {
    /// The best evaluation so far, or the last agent (no evaluator ran).
    pub kind: AgentKind,
    /// The training episode after which it was saved.
    pub episode: u64,
    /// Its evaluation on the evaluator's starts (best agents).
    pub success_rate: Option<f64>,
    /// Its evaluator statistic (best agents).
    pub statistic: Option<f64>,
}

/// [`AgentChoice::kind`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AgentKind {
    /// The agent of the best evaluation so far (highest success rate on the evaluator's
    /// starts, then highest statistic; a tie goes to the later evaluation).
    Best,
    /// The last agent.
    Final,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `summary.json` of every vintage since run format 1 reads, typed: the committed fixtures
    /// of 94d868a (a best agent; a bit-flip run), of f9504c1 (run format 0: the same schema)
    /// and of this wave's start (the held-out optimum), each equal to its JSON once written
    /// again.
    #[test]
    fn summaries_of_every_vintage_read() {
        let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/runs");
        let mut read = 0;
        for entry in std::fs::read_dir(&fixtures).unwrap() {
            let path = entry.unwrap().path().join("summary.json");
            if !path.is_file() {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let summary: RunSummary =
                serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let again: serde_json::Value = serde_json::to_value(&summary).unwrap();
            let original: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(again, original, "{}", path.display());
            read += 1;
        }
        assert_eq!(read, 4);
    }

    /// A figure serde_json wrote as `null` (a NaN: no successful episode) reads as NaN; the
    /// held-out optimum, absent before f2893a7, reads as none.
    #[test]
    fn null_figures_read_as_nan_and_later_fields_default() {
        let text = r#"{"first_seed": 1, "max_steps": 20, "episodes": 10, "success_rate": 0.0,
            "mean_return": -40.0, "median_return": -40.0, "min_return": -40.0,
            "max_return": -40.0, "mean_steps": 20.0, "mean_steps_success": null,
            "invalid_action_rate": 0.5}"#;
        let h: HoldoutSummary = serde_json::from_str(text).unwrap();
        assert!(h.summary.mean_steps_success.is_nan());
        assert_eq!(h.optimum, None);
        assert_eq!(h.summary.episodes, 10);
    }
}
