//! experiment › scale: success against the number of objects (issue 12). One preset per N
//! (fast-1obj … fast-5obj by default), each trained over its own number of seeds with the seed
//! tables' runs (finished runs read back, killed ones resumed, so the grid completes across
//! sessions), beside A*'s time per plan on the same held-out starts and the agents' time per
//! decision: where learning pays off against search (the lesson's reason 4, cheap decisions at
//! run time).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use serde::Serialize;

use super::seeds::{Worst, iqm_cells, median_of, seed_runs};
use super::{ExperimentReport, Log, json_text, load_preset_or_file};
use crate::aggregate::SeedTable;
use crate::config::EnvKind;
use crate::env::{Env, PickPlace};
use crate::eval::holdout_seeds;
use crate::plan::{Objective, Planner};
use crate::policy::Policy;
use crate::run::Agent;
use crate::stats;

/// What `pickplace experiment scale` runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleSpec {
    /// Presets (or TOML config files), one per row of the table (one per number of objects).
    pub presets: Vec<String>,
    /// Training seeds per preset (seeds 0..K), in the same order as `presets`.
    pub seeds: Vec<u64>,
    /// Held-out starts the planner and the agents are timed on (reset seeds 10⁹ + i).
    pub timing_starts: u64,
    /// Folder for the runs, results.md, results.json and scale.png.
    pub out: PathBuf,
}

/// Most training seeds per preset.
const MAX_SEEDS: u64 = 1000;

/// One number of objects: the agents' seed table, the planner's and the agents' timings.
#[derive(Serialize)]
struct ScaleRow {
    preset: String,
    objects: usize,
    locations: usize,
    seeds: usize,
    table: SeedTable,
    /// Median and mean µs per A* plan (shortest plans) over the timing starts.
    plan_us_median: f64,
    plan_us_mean: f64,
    /// Mean steps of those plans (the optimum the agents' gap divides by, on these starts).
    plan_mean_steps: f64,
    /// Median over the seeds of the agents' µs per greedy decision on the timing starts.
    decision_us: f64,
}

/// Runs the grid; `command` is the command line `results.md` names.
pub fn run(spec: &ScaleSpec, command: &str, log: Log<'_>) -> Result<ExperimentReport> {
    if spec.seeds.len() != spec.presets.len() {
        bail!(
            "--seeds {:?}: expected one count per preset ({} presets: {})",
            spec.seeds,
            spec.presets.len(),
            spec.presets.join(",")
        );
    }
    if let Some(bad) = spec
        .seeds
        .iter()
        .position(|&k| !(1..=MAX_SEEDS).contains(&k))
    {
        bail!(
            "--seeds: preset {} has {} seeds, expected 1 to {MAX_SEEDS}",
            spec.presets[bad],
            spec.seeds[bad]
        );
    }
    let configs = spec
        .presets
        .iter()
        .map(|p| load_preset_or_file(p).map_err(|e| e.context(format!("--presets {p}"))))
        .collect::<Result<Vec<_>>>()?;
    for (k, (p, c)) in spec.presets.iter().zip(&configs).enumerate() {
        if c.env.kind != EnvKind::PickPlace {
            bail!("--presets {p}: a bit-flip task, expected a PickPlace one");
        }
        // Runs live in <out>/<name>/: two configs of one name would clear each other's.
        if let Some(q) = configs[..k].iter().position(|d| d.name == c.name) {
            bail!(
                "--presets {p}: its config is named {:?}, as that of {}; expected one name per \
                 preset (set `name` in the TOML file)",
                c.name,
                spec.presets[q]
            );
        }
    }
    let mut rows = Vec::new();
    for ((preset, config), &k) in spec.presets.iter().zip(&configs).zip(&spec.seeds) {
        let seeds: Vec<u64> = (0..k).collect();
        let dir = spec.out.join(&config.name);
        let table = seed_runs(config, &seeds, &dir, log)?;
        let env = config.env.pick_place()?;
        let mut resets = env.clone();
        let timing_starts: Vec<_> = holdout_seeds(None, spec.timing_starts as usize)
            .into_iter()
            .map(|s| resets.reset(Some(s)))
            .collect();
        let planner = Planner::new(env.task, env.reward);
        let mut plan_us = Vec::with_capacity(timing_starts.len());
        let mut plan_steps = 0usize;
        for s in &timing_starts {
            let clock = Instant::now();
            let plan = planner.plan(s, Objective::Steps)?;
            plan_us.push(clock.elapsed().as_secs_f64() * 1e6);
            plan_steps += plan.steps();
        }
        let mut decision = Vec::new();
        for &seed in &seeds {
            let agent = Agent::load(&dir.join(format!("seed-{seed}")))?;
            decision.push(decision_us(&agent, &env, &timing_starts));
        }
        plan_us.sort_by(f64::total_cmp);
        decision.sort_by(f64::total_cmp);
        log(&format!(
            "{preset}: {} seeds; A* {:.1} µs per plan (median)",
            seeds.len(),
            stats::quantile_sorted(&plan_us, 0.5)
        ));
        rows.push(ScaleRow {
            preset: preset.clone(),
            objects: env.task.objects(),
            locations: env.task.locations(),
            seeds: seeds.len(),
            table,
            plan_us_median: stats::quantile_sorted(&plan_us, 0.5),
            plan_us_mean: plan_us.iter().sum::<f64>() / plan_us.len() as f64,
            plan_mean_steps: plan_steps as f64 / timing_starts.len() as f64,
            decision_us: stats::quantile_sorted(&decision, 0.5),
        });
    }
    #[cfg(feature = "report")]
    figure(&spec.out.join("scale.png"), &rows, log)?;
    Ok(ExperimentReport {
        out: spec.out.clone(),
        markdown: markdown(&rows, command),
        json: json_text(&rows)?,
    })
}

/// µs per greedy decision of `agent` from each of `starts` (its first action, the network's
/// forward pass and the mask), the median of five passes over them.
fn decision_us(agent: &Agent, env: &PickPlace, starts: &[crate::env::State]) -> f64 {
    let mut policy = agent.policy();
    let mut passes: Vec<f64> = (0..5)
        .map(|_| {
            let clock = Instant::now();
            let mut sink = 0usize;
            for s in starts {
                sink = sink.wrapping_add(policy.act(env, s, 0));
            }
            std::hint::black_box(sink);
            clock.elapsed().as_secs_f64() * 1e6 / starts.len() as f64
        })
        .collect();
    passes.sort_by(f64::total_cmp);
    passes[2]
}

fn markdown(rows: &[ScaleRow], command: &str) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Success against the number of objects\n\n`{}`\n\nAgents: each preset over training \
         seeds 0..K, held-out success and optimality gap on 1,000 held-out starts (IQM [95 % \
         bootstrap interval] over the seeds, and the worst seed), median env steps and wall time \
         to train. Planner: A* (shortest plans) from the first held-out starts, µs per plan; \
         agents: µs per greedy decision on the same starts (median over the seeds). Times on \
         this machine, as loaded as it was.\n\n| N | M | preset | seeds | held-out success (%) | \
         worst (%) | optimality gap | worst | env steps (median) | train wall (s, median) | A* µs \
         per plan (median / mean) | agent µs per decision |\n|---|---|---|---|---|---|---|---|---|---|---|---|",
        command
    );
    for r in rows {
        let [success, worst_success] = iqm_cells(&r.table, "held-out success (%)", Worst::Min);
        let [gap, worst_gap] = iqm_cells(&r.table, "optimality gap", Worst::Max);
        let _ = writeln!(
            md,
            "| {} | {} | `{}` | {} | {success} | {worst_success} | {gap} | {worst_gap} | {:.0} | \
             {:.2} | {:.1} / {:.1} | {:.2} |",
            r.objects,
            r.locations,
            r.preset,
            r.seeds,
            median_of(&r.table, |x| x.env_steps as f64),
            median_of(&r.table, |x| x.wall_seconds),
            r.plan_us_median,
            r.plan_us_mean,
            r.decision_us,
        );
    }
    for r in rows {
        let _ = write!(
            md,
            "\n### N = {} (`{}`, {} locations)\n\n{}",
            r.objects,
            r.preset,
            r.locations,
            r.table.markdown()
        );
    }
    md
}

/// `scale.png`: held-out success (IQM with its interval, and the worst seed) against N, and
/// the times on a log scale: training wall time, A* per plan, the agent per decision.
#[cfg(feature = "report")]
fn figure(path: &std::path::Path, rows: &[ScaleRow], log: Log<'_>) -> Result<()> {
    use crate::report::curves::{CurvePanel, Point, Series, draw_curves};
    let x = |r: &ScaleRow| r.objects as f64;
    let success = |worst: bool| -> Vec<Point> {
        rows.iter()
            .filter_map(|r| {
                let m = r
                    .table
                    .aggregates
                    .iter()
                    .find(|m| m.metric == "held-out success (%)")?;
                let a = &m.aggregate;
                // The aggregates hold rates (0–1); the panel shows percent.
                let pc = |v: f64| 100.0 * v;
                let (y, lo, hi) = if worst {
                    (pc(a.min), pc(a.min), pc(a.min))
                } else {
                    (pc(a.iqm), pc(a.iqm_interval.low), pc(a.iqm_interval.high))
                };
                Some(Point { x: x(r), y, lo, hi })
            })
            .collect()
    };
    let log_point = |r: &ScaleRow, seconds: f64| Point {
        x: x(r),
        y: seconds.log10(),
        lo: seconds.log10(),
        hi: seconds.log10(),
    };
    let panels = [
        CurvePanel {
            title: "held-out success".into(),
            x_label: "objects N".into(),
            y_label: "success (%)".into(),
            series: vec![
                Series {
                    label: "agent (IQM over seeds, 95 % interval)".into(),
                    points: success(false),
                },
                Series {
                    label: "agent (worst seed)".into(),
                    points: success(true),
                },
            ],
        },
        CurvePanel {
            title: "time (log scale)".into(),
            x_label: "objects N".into(),
            y_label: "log10 seconds (-6 = 1 µs)".into(),
            series: vec![
                Series {
                    label: "training (median wall)".into(),
                    points: rows
                        .iter()
                        .map(|r| log_point(r, median_of(&r.table, |x| x.wall_seconds)))
                        .collect(),
                },
                Series {
                    label: "A* per plan (median)".into(),
                    points: rows
                        .iter()
                        .map(|r| log_point(r, r.plan_us_median * 1e-6))
                        .collect(),
                },
                Series {
                    label: "agent per decision".into(),
                    points: rows
                        .iter()
                        .map(|r| log_point(r, r.decision_us * 1e-6))
                        .collect(),
                },
            ],
        },
    ];
    draw_curves(
        "Success and time against the number of objects",
        &panels,
        2,
        path,
    )?;
    log(&format!("wrote {}", path.display()));
    Ok(())
}
