//! cli › experiment › scale: `pickplace experiment scale`, success against the number of objects
//! (issue 12). One preset per N (fast-1obj … fast-5obj by default), each trained over its own
//! number of seeds with the seed tables' runs (finished runs read back, killed ones resumed, so
//! the grid completes across sessions), beside A*'s time per plan on the same held-out starts
//! and the agents' time per decision: where learning pays off against search (the lesson's
//! reason 4, cheap decisions at run time).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use pickplace_rl::aggregate::SeedTable;
use pickplace_rl::config::{EnvKind, TrainConfig};
use pickplace_rl::env::{Env, PickPlace};
use pickplace_rl::eval::holdout_seeds;
use pickplace_rl::plan::{Objective, Planner};
use pickplace_rl::policy::{Greedy, Policy};
use pickplace_rl::report::curves::{CurvePanel, Point, Series, draw_curves};
use pickplace_rl::run::Agent;
use pickplace_rl::stats;
use serde::Serialize;

use crate::seeds_cmd::{Worst, iqm_cells, median_of, seed_runs};
use crate::train_cmd::load_config;

#[derive(Args)]
pub struct ScaleArgs {
    /// Presets (or TOML config files), one per row of the table (one per number of objects).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "fast-1obj,fast-2obj,fast-3obj,fast-4obj,fast-5obj"
    )]
    presets: Vec<String>,
    /// Training seeds per preset (seeds 0..K), in the same order as --presets.
    #[arg(long, value_delimiter = ',', default_value = "10,10,5,3,1")]
    seeds: Vec<u64>,
    /// Held-out starts the planner and the agents are timed on (reset seeds 10⁹ + i).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    timing_starts: u64,
    /// Folder for the runs, results.md, results.json and scale.png.
    #[arg(long, default_value = "runs/experiments/scale")]
    out: PathBuf,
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

fn load(source: &str) -> Result<TrainConfig> {
    if source.ends_with(".toml") {
        load_config(None, Some(&PathBuf::from(source)))
    } else {
        load_config(Some(source), None)
    }
    .with_context(|| format!("--presets {source}"))
}

/// Runs the grid; returns `results.md`'s text and the folder it belongs in.
pub fn run(args: ScaleArgs) -> Result<(String, PathBuf)> {
    if args.seeds.len() != args.presets.len() {
        bail!(
            "--seeds {:?}: expected one count per preset ({} presets: {})",
            args.seeds,
            args.presets.len(),
            args.presets.join(",")
        );
    }
    if let Some(bad) = args
        .seeds
        .iter()
        .position(|&k| !(1..=MAX_SEEDS).contains(&k))
    {
        bail!(
            "--seeds: preset {} has {} seeds, expected 1 to {MAX_SEEDS}",
            args.presets[bad],
            args.seeds[bad]
        );
    }
    let configs = args
        .presets
        .iter()
        .map(|p| load(p))
        .collect::<Result<Vec<_>>>()?;
    for (k, (p, c)) in args.presets.iter().zip(&configs).enumerate() {
        if c.env.kind != EnvKind::PickPlace {
            bail!("--presets {p}: a bit-flip task, expected a PickPlace one");
        }
        // Runs live in <out>/<name>/: two configs of one name would clear each other's.
        if let Some(q) = configs[..k].iter().position(|d| d.name == c.name) {
            bail!(
                "--presets {p}: its config is named {:?}, as that of {}; expected one name per \
                 preset (set `name` in the TOML file)",
                c.name,
                args.presets[q]
            );
        }
    }
    let mut rows = Vec::new();
    for ((preset, config), &k) in args.presets.iter().zip(&configs).zip(&args.seeds) {
        let seeds: Vec<u64> = (0..k).collect();
        let dir = args.out.join(&config.name);
        let table = seed_runs(config, &seeds, &dir)?;
        let env = config.env.pick_place()?;
        let mut resets = env.clone();
        let timing_starts: Vec<_> = holdout_seeds(None, args.timing_starts as usize)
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
        eprintln!(
            "{preset}: {} seeds; A* {:.1} µs per plan (median)",
            seeds.len(),
            stats::quantile_sorted(&plan_us, 0.5)
        );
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
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let json = serde_json::to_string_pretty(&rows)?;
    pickplace_rl::run::write_atomic(&args.out.join("results.json"), json.as_bytes())?;
    figure(&args.out.join("scale.png"), &rows)?;
    Ok((markdown(&rows), args.out))
}

/// µs per greedy decision of `agent` from each of `starts` (its first action, the network's
/// forward pass and the mask), the median of five passes over them.
fn decision_us(agent: &Agent, env: &PickPlace, starts: &[pickplace_rl::env::State]) -> f64 {
    let mut policy = Greedy::new(&agent.net, agent.mask_invalid_actions());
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

fn markdown(rows: &[ScaleRow]) -> String {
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
        crate::experiment_cmd::command_line()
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
fn figure(path: &Path, rows: &[ScaleRow]) -> Result<()> {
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
    eprintln!("wrote {}", path.display());
    Ok(())
}
