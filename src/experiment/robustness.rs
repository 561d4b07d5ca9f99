//! experiment › robustness: the measured answer to "RL or replanning?" under noise (issue
//! 11). For each noise kind (grasp, slip, move, push, sensor) at each level, plus the presets'
//! mixed setting, on (2,6) and (1,3): the agent trained on that noise, the agent trained
//! without noise, open-loop, replan and the optimal policy, each on the same held-out starts
//! under that noise — success within the step limit, mean steps, mean return, µs per
//! decision, replans per episode. Agents are trained with the noisy presets' learners
//! (noisy-2obj, noisy-1obj) over several seeds; finished runs of the same config are read
//! back ([`super::seeds::seed_run`]), so a long grid completes across sessions.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use anyhow::{Result, bail};
use serde::Serialize;

use super::seeds::seed_run;
use super::{ExperimentReport, Log, json_text};
use crate::config::TrainConfig;
use crate::env::{Noise, PickPlace, State, Task};
use crate::eval::{EpisodeResult, EvalSummary, Timed, holdout_seeds, run_episode};
use crate::optimum::split::{ExactPoint, GapSplit, gap_split};
use crate::optimum::{Start, all_starts, exact_figures, seeded_starts};
use crate::policy::Policy;
use crate::run::Agent;
use crate::stats::{self, Estimate};
use crate::stochastic::{OpenLoop, OptimalPolicy, Replan, StochasticSolver};

/// What `pickplace experiment robustness` runs.
#[derive(Clone, Debug, PartialEq)]
pub struct RobustnessSpec {
    /// Training seeds 0..seeds per noise setting.
    pub seeds: u64,
    /// Tasks (N, M): (2,6) (agents with noisy-2obj's learner) and/or (1,3) (noisy-1obj's).
    pub tasks: Vec<(usize, usize)>,
    /// Noise kinds, each at every level.
    pub kinds: Vec<NoiseKind>,
    /// Noise levels (probabilities; 0, the noise-free task, is always included).
    pub levels: Vec<f64>,
    /// Held-out starts per sampled evaluation (reset seeds 10⁹ + i).
    pub episodes: u64,
    /// Folder for the runs, results.md, results.json and the figures.
    pub out: PathBuf,
    /// A preset whose learner trains the agents of the task it is for (its objects and
    /// locations), in place of noisy-2obj's or noisy-1obj's; its own noise is replaced by each
    /// row's (the mixed row keeps the noisy presets' mix).
    pub learner: Option<String>,
}

/// A noise kind of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseKind {
    /// A valid pick fails.
    Grasp,
    /// A carried object falls where the arm leaves.
    Slip,
    /// A move ends next to its location.
    Move,
    /// An object is pushed to a free neighbour.
    Push,
    /// An object is reported on another location.
    Sensor,
}

impl NoiseKind {
    /// Every kind, in the grid's order.
    pub const ALL: [NoiseKind; 5] = [
        NoiseKind::Grasp,
        NoiseKind::Slip,
        NoiseKind::Move,
        NoiseKind::Push,
        NoiseKind::Sensor,
    ];

    /// Its name, as `--kinds` takes it and `[env.noise]` names its field.
    pub fn name(self) -> &'static str {
        match self {
            NoiseKind::Grasp => "grasp",
            NoiseKind::Slip => "slip",
            NoiseKind::Move => "move",
            NoiseKind::Push => "push",
            NoiseKind::Sensor => "sensor",
        }
    }

    /// This kind alone at probability `p`.
    pub fn noise(self, p: f64) -> Noise {
        let mut n = Noise::default();
        match self {
            NoiseKind::Grasp => n.grasp = p,
            NoiseKind::Slip => n.slip = p,
            NoiseKind::Move => n.move_ = p,
            NoiseKind::Push => n.push = p,
            NoiseKind::Sensor => n.sensor = p,
        }
        n
    }
}

impl FromStr for NoiseKind {
    type Err = String;
    fn from_str(text: &str) -> Result<NoiseKind, String> {
        NoiseKind::ALL
            .into_iter()
            .find(|k| k.name() == text)
            .ok_or_else(|| format!("{text:?}: expected grasp, slip, move, push or sensor"))
    }
}

/// One noise setting of the grid.
#[derive(Clone, Debug, Serialize)]
struct Setting {
    /// "none", "grasp 0.1", …, "mixed (…)".
    label: String,
    /// Folder name.
    slug: String,
    /// Its kind and level (`None` for no noise and for the mixed setting).
    kind: Option<NoiseKind>,
    level: f64,
    noise: String,
    #[serde(skip)]
    model: Noise,
}

/// Bootstrap resamples of an interval over episodes (a thousand values each; the seeds'
/// intervals take `stats::BOOTSTRAP_REPS`).
const EPISODE_REPS: usize = 2_000;

/// What one policy did in one setting.
#[derive(Clone, Debug, Serialize)]
struct Row {
    policy: &'static str,
    success: Estimate,
    mean_steps: Estimate,
    mean_return: Estimate,
    us_per_decision: Estimate,
    replans_per_episode: Estimate,
    /// How the interval was obtained.
    basis: String,
}

/// One setting's rows.
#[derive(Clone, Debug, Serialize)]
struct Cell {
    setting: Setting,
    rows: Vec<Row>,
    /// The exact gap split of the agents trained on this noise over the held-out starts
    /// (fully observed noise only).
    split: Option<CellSplit>,
}

/// The agents' exact figures and their gap to the task optimum split in three
/// ([`crate::optimum::split`]), over the held-out starts: the optima are the same for every
/// seed (one objective), the agents' figures and gaps are intervals over the seeds.
#[derive(Clone, Debug, Serialize)]
struct CellSplit {
    objective: String,
    task_optimum: ExactPoint,
    optimum_over_actions: ExactPoint,
    objective_optimum: ExactPoint,
    agent_success: Estimate,
    agent_steps: Estimate,
    mask_gap_steps: f64,
    objective_gap_steps: f64,
    learning_gap_steps: Estimate,
}

/// One task's grid.
#[derive(Clone, Debug, Serialize)]
struct TaskResult {
    objects: usize,
    locations: usize,
    preset: String,
    max_steps: u32,
    seeds: u64,
    episodes: u64,
    mean_training_seconds: f64,
    cells: Vec<Cell>,
}

const AGENT: &str = "agent (trained on this noise)";
const CLEAN_AGENT: &str = "agent (trained without noise)";
const OPEN_LOOP: &str = "open-loop";
const REPLAN: &str = "replan";
const OPTIMAL: &str = "optimal";
const OPTIMAL_OBSERVED: &str = "optimal policy on observations";
const UPPER_BOUND: &str = "upper bound (fully observed optimum)";

/// Runs the grid; `command` is the command line `results.md` names.
pub fn run(spec: &RobustnessSpec, command: &str, log: Log<'_>) -> Result<ExperimentReport> {
    for &level in &spec.levels {
        if !(0.0..=1.0).contains(&level) {
            bail!("--levels {level}: expected probabilities in [0, 1]");
        }
    }
    if let Some(name) = &spec.learner {
        let env = TrainConfig::preset(name)?.env;
        if !spec.tasks.contains(&(env.objects, env.locations)) {
            bail!(
                "--learner {name}: its task ({},{}) is none of --tasks",
                env.objects,
                env.locations
            );
        }
    }
    let mut results = Vec::new();
    for &(n, m) in &spec.tasks {
        check_task(n, m)?;
        results.push(run_task(spec, n, m, log)?);
    }
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Robustness under noise\n\n`{command}`\n\nEach policy runs on the same {} held-out starts \
         (reset seeds 10⁹ + i) under the row's noise, at most T steps each; success is within T, \
         mean steps count a failure at T. Agents: greedy, mean and 95 % bootstrap interval over \
         the training seeds (one figure per seed). Open-loop and replan: mean and 95 % \
         bootstrap interval over the episodes. Optimal: exact — the value-iteration policy's \
         success probability, expected steps and expected return over every start, weighted by \
         the reset law; under sensor noise that is the fully observed optimum, an upper bound, \
         and the optimal policy acting on noisy observations is sampled as the others. µs per \
         decision: the policy's own time per action (the optimal policy's tables are solved \
         beforehand, reported apart in `pickplace bench`). Replans: A* searches beyond each \
         episode's first.\n",
        spec.episodes
    );
    for r in &results {
        task_markdown(&mut md, r);
    }
    Ok(ExperimentReport {
        out: spec.out.clone(),
        markdown: md,
        json: json_text(&results)?,
    })
}

/// Refuses a task without a noisy preset to train its agents with.
fn check_task(n: usize, m: usize) -> Result<()> {
    match (n, m) {
        (1, 3) | (2, 6) => Ok(()),
        _ => bail!(
            "--tasks {n},{m}: expected 1,3 or 2,6 (the tasks with a noisy preset to train \
             agents with)"
        ),
    }
}

fn settings(spec: &RobustnessSpec, mixed: &Noise) -> Vec<Setting> {
    let mut out = vec![Setting {
        label: "none".into(),
        slug: "none".into(),
        kind: None,
        level: 0.0,
        noise: "none".into(),
        model: Noise::default(),
    }];
    for &kind in &spec.kinds {
        for &level in spec.levels.iter().filter(|&&l| l > 0.0) {
            let model = kind.noise(level);
            out.push(Setting {
                label: format!("{} {level}", kind.name()),
                slug: format!("{}-{level}", kind.name()),
                kind: Some(kind),
                level,
                noise: model.to_string(),
                model,
            });
        }
    }
    out.push(Setting {
        label: format!("mixed ({mixed})"),
        slug: "mixed".into(),
        kind: None,
        level: f64::NAN,
        noise: mixed.to_string(),
        model: mixed.clone(),
    });
    out
}

/// The agents of one setting: trained now, or read from finished runs.
fn agents(
    base: &TrainConfig,
    setting: &Setting,
    root: &Path,
    seeds: u64,
    walls: &mut Vec<f64>,
    log: Log<'_>,
) -> Result<Vec<Agent>> {
    let mut out = Vec::new();
    for seed in 0..seeds {
        let dir = root.join(&setting.slug).join(format!("seed-{seed}"));
        let mut config = base.clone();
        config.env.noise = setting.model.clone();
        // Under sensor noise there are no exact figures: a learner that evaluates exactly
        // evaluates by sampled episodes there (the one change a row makes besides the noise).
        if config.env.noise.has_sensor()
            && let Some(ev) = config.evaluator.as_mut()
        {
            ev.exact = false;
        }
        config.seed = seed;
        config.name = format!(
            "robustness-{}x{}-{}",
            base.env.objects, base.env.locations, setting.slug
        );
        // Read back only when finished and of exactly this config (a preset changed since,
        // e.g. its encoding, makes the old run another experiment's, trained anew).
        let summary = seed_run(&config, &dir, log)?;
        walls.push(summary.wall_seconds);
        out.push(Agent::load(&dir)?);
    }
    Ok(out)
}

/// Runs `policy` from each held-out seed; the episodes and the µs per decision.
fn sample<P: Policy<PickPlace>>(
    env: &mut PickPlace,
    policy: P,
    seeds: &[u64],
    max_steps: u32,
) -> (Vec<EpisodeResult>, Timed<P>) {
    let mut timed = Timed::new(policy);
    let results = seeds
        .iter()
        .map(|&s| run_episode(env, &mut timed, s, max_steps, |_| {}))
        .collect();
    (results, timed)
}

/// A planner's row from its sampled episodes: intervals over the episodes.
fn episode_row(policy: &'static str, results: &[EpisodeResult], us: f64, replans: f64) -> Row {
    let col = |f: &dyn Fn(&EpisodeResult) -> f64| {
        Estimate::bootstrap(&results.iter().map(f).collect::<Vec<_>>(), EPISODE_REPS)
    };
    Row {
        policy,
        success: col(&|r| r.success as u8 as f64),
        mean_steps: col(&|r| r.steps as f64),
        mean_return: col(&|r| r.reward),
        us_per_decision: Estimate::plain(us),
        replans_per_episode: Estimate::plain(replans),
        basis: format!("over {} episodes", results.len()),
    }
}

/// An agent row from per-seed evaluations: intervals over the seeds.
fn seed_row(policy: &'static str, per_seed: &[(EvalSummary, f64)]) -> Row {
    let col = |f: &dyn Fn(&(EvalSummary, f64)) -> f64| {
        Estimate::bootstrap(
            &per_seed.iter().map(f).collect::<Vec<_>>(),
            stats::BOOTSTRAP_REPS,
        )
    };
    Row {
        policy,
        success: col(&|s| s.0.success_rate),
        mean_steps: col(&|s| s.0.mean_steps),
        mean_return: col(&|s| s.0.mean_return),
        us_per_decision: col(&|s| s.1),
        replans_per_episode: Estimate::plain(0.0),
        basis: format!("over {} training seeds", per_seed.len()),
    }
}

fn evaluate_agents(
    env: &mut PickPlace,
    agents: &[Agent],
    seeds: &[u64],
    max_steps: u32,
) -> Vec<(EvalSummary, f64)> {
    agents
        .iter()
        .map(|a| {
            let (results, timed) = sample(env, a.reading_policy(env), seeds, max_steps);
            (EvalSummary::new(results), timed.us_per_decision())
        })
        .collect()
}

fn run_task(spec: &RobustnessSpec, n: usize, m: usize, log: Log<'_>) -> Result<TaskResult> {
    let noisy = if n == 1 { "noisy-1obj" } else { "noisy-2obj" };
    let mixed = TrainConfig::preset(noisy)?.env.noise;
    let preset = match &spec.learner {
        Some(name) => {
            let env = TrainConfig::preset(name)?.env;
            if (env.objects, env.locations) == (n, m) {
                name.clone()
            } else {
                noisy.to_string()
            }
        }
        None => noisy.to_string(),
    };
    let base = TrainConfig::preset(&preset)?;
    let task = Task::new(n, m)?;
    let max_steps = base.training.max_steps_per_episode;
    let root = spec.out.join(format!("{n}x{m}"));
    let held_out = holdout_seeds(None, spec.episodes as usize);
    let grid = settings(spec, &mixed);
    let mut walls = Vec::new();
    let mut trained = Vec::new();
    for s in &grid {
        trained.push(agents(&base, s, &root, spec.seeds, &mut walls, log)?);
    }
    let every_start = all_starts(task, 10_000).expect("(1,3) and (2,6) starts are few");
    let mut cells = Vec::new();
    for (setting, agents) in grid.iter().zip(&trained) {
        let clock = Instant::now();
        let cell = CellInputs {
            task,
            base: &base,
            setting,
            agents,
            clean_agents: &trained[0],
            held_out: &held_out,
            every_start: &every_start,
        };
        cells.push(evaluate_setting(&cell)?);
        log(&format!(
            "({n},{m}) {}: evaluated in {:.1} s",
            setting.label,
            clock.elapsed().as_secs_f64()
        ));
    }
    let result = TaskResult {
        objects: n,
        locations: m,
        preset,
        max_steps,
        seeds: spec.seeds,
        episodes: spec.episodes,
        mean_training_seconds: walls.iter().sum::<f64>() / walls.len().max(1) as f64,
        cells,
    };
    #[cfg(feature = "report")]
    figure(&spec.out, &result, log)?;
    Ok(result)
}

/// What one cell of the grid is evaluated on.
struct CellInputs<'a> {
    task: Task,
    /// The preset whose reward, encoding and step limit the policies run with.
    base: &'a TrainConfig,
    setting: &'a Setting,
    /// The agents trained on the setting's noise.
    agents: &'a [Agent],
    /// The agents trained without noise.
    clean_agents: &'a [Agent],
    held_out: &'a [u64],
    every_start: &'a [Start],
}

/// One setting's rows: the agents (trained on its noise, and without), open-loop, replan, the
/// optimal policy (acting on observations under sensor noise) and its exact figures.
fn evaluate_setting(c: &CellInputs<'_>) -> Result<Cell> {
    let (task, base, setting, held_out) = (c.task, c.base, c.setting, c.held_out);
    let max_steps = base.training.max_steps_per_episode;
    let mut env = PickPlace::with_noise(
        task,
        base.env.reward,
        base.env.encoding,
        setting.model.clone(),
    )?;
    let noise_free = setting.slug == "none";
    let mut rows = vec![seed_row(
        if noise_free { "agent" } else { AGENT },
        &evaluate_agents(&mut env, c.agents, held_out, max_steps),
    )];
    if !noise_free {
        rows.push(seed_row(
            CLEAN_AGENT,
            &evaluate_agents(&mut env, c.clean_agents, held_out, max_steps),
        ));
    }
    let (r, t) = sample(
        &mut env,
        OpenLoop::new(task, base.env.reward),
        held_out,
        max_steps,
    );
    rows.push(episode_row(OPEN_LOOP, &r, t.us_per_decision(), 0.0));
    let (r, t) = sample(
        &mut env,
        Replan::new(task, base.env.reward),
        held_out,
        max_steps,
    );
    let replans = t.inner.stats.replans as f64 / r.len() as f64;
    rows.push(episode_row(REPLAN, &r, t.us_per_decision(), replans));
    let solver = StochasticSolver::new(task, setting.model.clone(), base.env.reward)?;
    let start_states: Vec<State> = c.every_start.iter().map(|s| s.state).collect();
    let tables = solver.tables(&start_states, max_steps, None)?;
    let exact = exact_figures(task, &tables, c.every_start).expect("every start has its table");
    let mut optimal = OptimalPolicy::new(solver, max_steps)?;
    optimal.adopt(tables);
    let (r, t) = sample(&mut env, optimal, held_out, max_steps);
    let us = t.us_per_decision();
    let replans = t.inner.fallback_stats().replans as f64 / r.len() as f64;
    if setting.model.has_sensor() {
        rows.push(episode_row(OPTIMAL_OBSERVED, &r, us, replans));
    }
    let sampled = |v: f64| Estimate::plain(if exact.upper_bound { f64::NAN } else { v });
    rows.push(Row {
        policy: if exact.upper_bound {
            UPPER_BOUND
        } else {
            OPTIMAL
        },
        success: Estimate::exact(exact.success_rate),
        mean_steps: Estimate::exact(exact.mean_steps),
        mean_return: Estimate::exact(exact.mean_return),
        us_per_decision: sampled(us),
        replans_per_episode: sampled(replans),
        basis: format!("exact over all {} starts", c.every_start.len()),
    });
    let split = if setting.model.has_sensor() {
        None
    } else {
        Some(cell_split(&mut env, c)?)
    };
    Ok(Cell {
        setting: setting.clone(),
        rows,
        split,
    })
}

/// The exact gap split of the cell's agents (trained on its noise) over the held-out starts.
fn cell_split(env: &mut PickPlace, c: &CellInputs<'_>) -> Result<CellSplit> {
    let starts = seeded_starts(env, c.held_out);
    let solver = StochasticSolver::new(c.task, c.setting.model.clone(), c.base.env.reward)?;
    let max_steps = c.base.training.max_steps_per_episode;
    let splits = c
        .agents
        .iter()
        .map(|a| {
            gap_split(
                &solver,
                env,
                &a.critic(),
                c.base.env.reward,
                &starts,
                max_steps,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let first = &splits[0];
    let over_seeds = |f: fn(&GapSplit) -> f64| {
        Estimate::bootstrap(
            &splits.iter().map(f).collect::<Vec<_>>(),
            stats::BOOTSTRAP_REPS,
        )
    };
    Ok(CellSplit {
        objective: first.objective.clone(),
        task_optimum: first.task_optimum,
        optimum_over_actions: first.optimum_over_actions,
        objective_optimum: first.objective_optimum,
        agent_success: over_seeds(|s| s.agent.success_rate),
        agent_steps: over_seeds(|s| s.agent.mean_steps),
        mask_gap_steps: first.mask_gap.steps,
        objective_gap_steps: first.objective_gap.steps,
        learning_gap_steps: over_seeds(|s| s.learning_gap.steps),
    })
}

/// The policies drawn in the figure, in legend order (the upper bound stands in for the
/// optimum under sensor noise).
#[cfg(feature = "report")]
const DRAWN: [&str; 5] = [AGENT, CLEAN_AGENT, OPEN_LOOP, REPLAN, OPTIMAL];

/// `robustness-NxM.png`: success and mean steps against the noise level, one panel per kind,
/// one line per policy (the level-0 point of every kind is the noise-free setting).
#[cfg(feature = "report")]
fn figure(out: &Path, r: &TaskResult, log: Log<'_>) -> Result<()> {
    use crate::report::curves::{CurvePanel, Point, Series, draw_curves};
    let none = r.cells.iter().find(|c| c.setting.slug == "none");
    let mut kinds: Vec<NoiseKind> = Vec::new();
    for c in &r.cells {
        if let Some(k) = c.setting.kind
            && !kinds.contains(&k)
        {
            kinds.push(k);
        }
    }
    let mut panels = Vec::new();
    for (metric, label, scale) in [
        ("success", "success within T (%)", 100.0),
        ("steps", "mean steps (failures at T)", 1.0),
    ] {
        for &kind in &kinds {
            let cells: Vec<&Cell> = none
                .into_iter()
                .chain(r.cells.iter().filter(|c| c.setting.kind == Some(kind)))
                .collect();
            let series = DRAWN
                .iter()
                .filter_map(|&policy| {
                    let points: Vec<Point> = cells
                        .iter()
                        .filter_map(|c| {
                            let row = c.rows.iter().find(|row| {
                                row.policy == policy
                                    || (policy == AGENT && row.policy == "agent")
                                    || (policy == CLEAN_AGENT && row.policy == "agent")
                                    || (policy == OPTIMAL && row.policy == UPPER_BOUND)
                            })?;
                            let v = if metric == "success" {
                                row.success
                            } else {
                                row.mean_steps
                            };
                            Some(Point {
                                x: c.setting.level,
                                y: v.mean * scale,
                                lo: v.lo * scale,
                                hi: v.hi * scale,
                            })
                        })
                        .collect();
                    (!points.is_empty()).then(|| Series {
                        label: policy.to_string(),
                        points,
                    })
                })
                .collect();
            let note = if kind == NoiseKind::Sensor {
                " (optimal: fully observed bound)"
            } else {
                ""
            };
            panels.push(CurvePanel {
                title: format!("{}{note}", kind.name()),
                x_label: format!("{} probability", kind.name()),
                y_label: label.into(),
                series,
            });
        }
    }
    let path = out.join(format!("robustness-{}x{}.png", r.objects, r.locations));
    draw_curves(
        &format!(
            "({},{}): success and mean steps under noise, T = {} (agents: {} seeds, 95 % intervals)",
            r.objects, r.locations, r.max_steps, r.seeds
        ),
        &panels,
        kinds.len().max(1),
        &path,
    )?;
    log(&format!("wrote {}", path.display()));
    Ok(())
}

fn task_markdown(md: &mut String, r: &TaskResult) {
    let _ = writeln!(
        md,
        "## ({},{}), T = {}\n\nAgents: preset `{}` with the row's noise, {} seeds (mean training \
         wall time {:.2} s per run on this shared machine). Figure: \
         `robustness-{}x{}.png`.\n",
        r.objects,
        r.locations,
        r.max_steps,
        r.preset,
        r.seeds,
        r.mean_training_seconds,
        r.objects,
        r.locations
    );
    // Columns in a fixed order; the noise-free agent shares the first, the fully observed
    // bound the optimum's (marked).
    let column = |row: &Row| match row.policy {
        "agent" => AGENT,
        UPPER_BOUND => OPTIMAL,
        other => other,
    };
    let policies: Vec<&'static str> = [
        AGENT,
        CLEAN_AGENT,
        OPEN_LOOP,
        REPLAN,
        OPTIMAL_OBSERVED,
        OPTIMAL,
    ]
    .into_iter()
    .filter(|&p| {
        r.cells
            .iter()
            .any(|c| c.rows.iter().any(|row| column(row) == p))
    })
    .collect();
    type Pick = fn(&Row) -> Estimate;
    let tables: [(&str, Pick, f64, usize); 5] = [
        ("Success within T (%)", |r| r.success, 100.0, 1),
        ("Mean steps (failures at T)", |r| r.mean_steps, 1.0, 2),
        ("Mean return", |r| r.mean_return, 1.0, 2),
        ("µs per decision", |r| r.us_per_decision, 1.0, 2),
        ("Replans per episode", |r| r.replans_per_episode, 1.0, 3),
    ];
    for (title, pick, scale, digits) in tables {
        let _ = writeln!(md, "### {title}\n");
        let heads: Vec<String> = policies
            .iter()
            .map(|&p| {
                if p == OPTIMAL {
                    "optimal (sensor: fully observed upper bound)".to_string()
                } else {
                    p.to_string()
                }
            })
            .collect();
        let _ = writeln!(md, "| noise | {} |", heads.join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(policies.len()));
        for c in &r.cells {
            let _ = write!(md, "| {} |", c.setting.label);
            for &p in &policies {
                let row = c.rows.iter().find(|row| column(row) == p);
                let text = row.map_or("—".to_string(), |row| {
                    let v = pick(row);
                    if row.policy == UPPER_BOUND && v.mean.is_finite() {
                        format!("{:.digits$} (bound)", v.mean * scale)
                    } else {
                        v.show(scale, digits)
                    }
                });
                let _ = write!(md, " {text} |");
            }
            md.push('\n');
        }
        md.push('\n');
    }
    split_markdown(md, r);
}

/// The exact gap split of the agents trained on each fully observed noise.
fn split_markdown(md: &mut String, r: &TaskResult) {
    let cells: Vec<(&Cell, &CellSplit)> = r
        .cells
        .iter()
        .filter_map(|c| c.split.as_ref().map(|s| (c, s)))
        .collect();
    let Some((_, first)) = cells.first() else {
        return;
    };
    let _ = writeln!(
        md,
        "### Exact gap split of the agents trained on the noise

Every state reachable from \
         the held-out starts, no sampling (`pickplace eval --agent` gives one agent's): the \
         agents' success within T (%) and expected steps, mean and interval over the seeds; the \
         task optimum, the task optimum over the agents' action set and the optimum of their \
         own objective ({}), success (%) · expected steps; the gap in steps, split into mask, \
         objective and learning.\n",
        first.objective
    );
    let _ = writeln!(
        md,
        "| noise | agents' success | agents' steps | task optimum | over their actions | \
         their objective's optimum | mask gap | objective gap | learning gap |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    let point = |p: &ExactPoint| format!("{:.2} · {:.3}", 100.0 * p.success_rate, p.mean_steps);
    for (c, s) in cells {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {:+.3} | {:+.3} | {} |",
            c.setting.label,
            s.agent_success.show(100.0, 2),
            s.agent_steps.show(1.0, 3),
            point(&s.task_optimum),
            point(&s.optimum_over_actions),
            point(&s.objective_optimum),
            s.mask_gap_steps,
            s.objective_gap_steps,
            s.learning_gap_steps.show(1.0, 3)
        );
    }
    md.push('\n');
}
