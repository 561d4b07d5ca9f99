//! aggregate: many runs in one table, from their `summary.json` (typed: `run::RunSummary`) —
//! after session in the flow (session → aggregate → experiment, python). `pickplace experiment seeds` and the Python Ray
//! sweep both end with [`SeedTable::markdown`], so their tables come from the same code: a row
//! per run, then mean, IQM with its 95 % bootstrap interval, min and max over the runs
//! (`stats`).

use std::fmt::Write as _;

use serde::Serialize;

use crate::run::RunSummary;
use crate::stats::Aggregate;

/// One run's figures, as its `summary.json` holds them.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunRow {
    /// The config's name.
    pub name: String,
    /// The run seed.
    pub seed: u64,
    /// Held-out success rate (NaN without a held-out evaluation).
    pub success_rate: f64,
    /// Held-out mean steps, failures counted at the step limit.
    pub mean_steps: f64,
    /// Held-out optimality gap (NaN where the summary has none: noisy or bit-flip tasks).
    pub optimality_gap: f64,
    /// Environment steps of training.
    pub env_steps: u64,
    /// Training episodes.
    pub episodes: u64,
    /// Wall time of training.
    pub wall_seconds: f64,
    /// Why training stopped (`summary.json`'s `stop.kind`).
    pub stop: String,
}

impl RunRow {
    /// The row of a run's `summary.json`.
    pub fn from_summary(summary: &RunSummary) -> RunRow {
        let holdout = summary.holdout.as_ref();
        RunRow {
            name: summary.name.clone(),
            seed: summary.seed,
            success_rate: holdout.map_or(f64::NAN, |h| h.summary.success_rate),
            mean_steps: holdout.map_or(f64::NAN, |h| h.summary.mean_steps),
            optimality_gap: holdout
                .and_then(|h| h.optimum)
                .map_or(f64::NAN, |o| o.optimality_gap),
            env_steps: summary.total_steps,
            episodes: summary.episodes,
            wall_seconds: summary.wall_seconds,
            stop: summary.stop.kind().to_string(),
        }
    }
}

/// A figure a table aggregates.
struct Metric {
    label: &'static str,
    pick: fn(&RunRow) -> f64,
    /// Shown as `scale` × the value…
    scale: f64,
    /// …with this many decimals…
    digits: usize,
    /// …rounded down (success rates: a table never shows 100.0 % for less than 100 %).
    floor: bool,
}

const METRICS: [Metric; 5] = [
    Metric {
        label: "held-out success (%)",
        pick: |r| r.success_rate,
        scale: 100.0,
        digits: 1,
        floor: true,
    },
    Metric {
        label: "mean steps",
        pick: |r| r.mean_steps,
        scale: 1.0,
        digits: 3,
        floor: false,
    },
    Metric {
        label: "optimality gap",
        pick: |r| r.optimality_gap,
        scale: 1.0,
        digits: 4,
        floor: false,
    },
    Metric {
        label: "env steps",
        pick: |r| r.env_steps as f64,
        scale: 1.0,
        digits: 0,
        floor: false,
    },
    Metric {
        label: "wall time (s)",
        pick: |r| r.wall_seconds,
        scale: 1.0,
        digits: 2,
        floor: false,
    },
];

impl Metric {
    fn show(&self, x: f64) -> String {
        let x = x * self.scale;
        if self.floor {
            let unit = 10f64.powi(self.digits as i32);
            // The product can land a hair below an exact value (0.995·100·10 = 994.999…):
            // round down only what is more than 1e-9 below the next step.
            fixed(((x * unit) + 1e-9).floor() / unit, self.digits)
        } else {
            fixed(x, self.digits)
        }
    }
}

/// One aggregated figure of a table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MetricAggregate {
    /// Its label.
    pub metric: &'static str,
    /// Mean, IQM and interval, min and max, in the row's units (success as a rate 0–1).
    #[serde(flatten)]
    pub aggregate: Aggregate,
}

impl MetricAggregate {
    /// `x`, a value of this figure, as the tables show it (its scale and decimals; success
    /// rates rounded down).
    pub fn show(&self, x: f64) -> String {
        METRICS
            .iter()
            .find(|m| m.label == self.metric)
            .expect("aggregates come from METRICS")
            .show(x)
    }
}

/// Runs and their aggregates.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedTable {
    /// One row per run, in seed order.
    pub rows: Vec<RunRow>,
    /// One per figure that at least one run has.
    pub aggregates: Vec<MetricAggregate>,
}

impl SeedTable {
    /// The table of `rows` (sorted by seed).
    pub fn new(mut rows: Vec<RunRow>) -> SeedTable {
        rows.sort_by_key(|r| r.seed);
        let aggregates = METRICS
            .iter()
            .filter_map(|m| {
                let xs: Vec<f64> = rows.iter().map(m.pick).collect();
                Aggregate::of(&xs).map(|aggregate| MetricAggregate {
                    metric: m.label,
                    aggregate,
                })
            })
            .collect();
        SeedTable { rows, aggregates }
    }

    /// The table of runs' `summary.json`s.
    pub fn from_summaries(summaries: &[RunSummary]) -> SeedTable {
        SeedTable::new(summaries.iter().map(RunRow::from_summary).collect())
    }

    /// Markdown: the runs, then the aggregates over them.
    pub fn markdown(&self) -> String {
        let mut t = String::new();
        let _ = writeln!(
            t,
            "| seed | held-out success | mean steps | optimality gap | env steps | episodes | wall time (s) | stop |\n|---|---|---|---|---|---|---|---|"
        );
        for r in &self.rows {
            let _ = writeln!(
                t,
                "| {} | {} % | {} | {} | {} | {} | {:.2} | {} |",
                r.seed,
                METRICS[0].show(r.success_rate),
                METRICS[1].show(r.mean_steps),
                METRICS[2].show(r.optimality_gap),
                r.env_steps,
                r.episodes,
                r.wall_seconds,
                r.stop
            );
        }
        let n = self.rows.len();
        let _ = writeln!(
            t,
            "\nOver {n} runs (IQM: interquartile mean; its 95 % percentile-bootstrap interval, {} resamples):\n\n| figure | mean | IQM [95 % interval] | min | max |\n|---|---|---|---|---|",
            crate::stats::BOOTSTRAP_REPS
        );
        for m in &self.aggregates {
            let a = &m.aggregate;
            let f = |x: f64| m.show(x);
            let _ = writeln!(
                t,
                "| {} | {} | {} [{}, {}] | {} | {} |",
                m.metric,
                f(a.mean),
                f(a.iqm),
                f(a.iqm_interval.low),
                f(a.iqm_interval.high),
                f(a.min),
                f(a.max)
            );
        }
        t
    }
}

/// `x` with `digits` decimals, "—" for a missing figure.
fn fixed(x: f64, digits: usize) -> String {
    if x.is_nan() {
        return "—".into();
    }
    format!("{x:.digits$}")
}

/// A rate as a percentage with one decimal, rounded down, so that it never shows 100 % for
/// less than 100 % (0.9995 is "99.9", not "100.0").
pub fn percent(rate: f64) -> String {
    format!("{:.1}", (rate * 1000.0).floor() / 10.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentages_never_round_up_to_a_whole() {
        assert_eq!(percent(0.9995), "99.9");
        assert_eq!(percent(0.995), "99.5");
        assert_eq!(percent(1.0), "100.0");
        assert_eq!(percent(0.0), "0.0");
    }

    /// The JSON of a run summary with these held-out figures.
    fn summary_json(seed: u64, success: f64, gap: Option<f64>) -> serde_json::Value {
        let mut holdout = serde_json::json!({
            "first_seed": 1000000000u64, "max_steps": 30, "episodes": 1000,
            "success_rate": success, "mean_return": -9.0, "median_return": -9.0,
            "min_return": -9.0, "max_return": -9.0, "mean_steps": 8.25,
            "mean_steps_success": 8.25, "invalid_action_rate": 0.0,
        });
        if let Some(g) = gap {
            holdout["optimal_mean_steps"] = 8.16.into();
            holdout["optimality_gap"] = g.into();
        }
        serde_json::json!({
            "name": "fast-2obj", "seed": seed, "episodes": 900, "total_steps": 40_000,
            "updates": 80_000, "stop": { "kind": "criterion", "criterion": "success-rate",
            "value": 1.0 }, "wall_seconds": 9.5, "update_seconds": 8.0, "mean_update_us": 100.0,
            "env_steps_per_second": 4000.0, "wall_over_update_time": 1.2,
            "last_evaluation": null, "stop_bound": null, "warning": null,
            "agent": { "kind": "best", "episode": 900, "success_rate": 1.0, "statistic": -9.0 },
            "holdout": holdout,
        })
    }

    fn summary(seed: u64, success: f64, gap: Option<f64>) -> RunSummary {
        serde_json::from_value(summary_json(seed, success, gap)).unwrap()
    }

    #[test]
    fn rows_come_from_summaries_and_aggregates_skip_missing_figures() {
        let table =
            SeedTable::from_summaries(&[summary(3, 0.995, Some(1.01)), summary(1, 1.0, None)]);
        assert_eq!(table.rows[0].seed, 1, "sorted by seed");
        assert!(table.rows[0].optimality_gap.is_nan());
        let gap = table
            .aggregates
            .iter()
            .find(|m| m.metric == "optimality gap")
            .unwrap();
        assert_eq!(gap.aggregate.n, 1);
        let success = &table.aggregates[0].aggregate;
        assert_eq!((success.n, success.min, success.max), (2, 0.995, 1.0));
        let md = table.markdown();
        assert!(md.contains("| 3 | 99.5 % | 8.250 | 1.0100 | 40000 | 900 | 9.50 | criterion |"));
        assert!(md.contains("| 1 | 100.0 % | 8.250 | — |"), "{md}");
        // Mean 0.9975 shows rounded down: 99.7, not 99.8.
        assert!(md.contains("| held-out success (%) | 99.7 |"), "{md}");
        let nearly = SeedTable::from_summaries(&[summary(0, 0.9999, None)]);
        assert!(nearly.markdown().contains("| 0 | 99.9 % |"));
    }

    #[test]
    fn a_summary_without_a_field_is_refused_by_name() {
        let mut s = summary_json(0, 1.0, None);
        s.as_object_mut().unwrap().remove("total_steps");
        let err = serde_json::from_value::<RunSummary>(s)
            .unwrap_err()
            .to_string();
        assert!(err.contains("total_steps"), "{err}");
    }
}
