//! cli › bench: `pickplace bench`, the hot-path figures on this machine without cargo — env
//! steps/s, one DQN update, a greedy action — each the median of several timed blocks; and
//! decision time under noise (the lesson's reason 4): µs per action of the agent, replanning
//! and the optimal policy on (2,6), (3,8), (4,12), the optimum's precomputation apart. The
//! learner figures time the fixture `benches/learner.rs` times (`learner::bench`).

use std::hint::black_box;
use std::time::Instant;

use std::io::Write as _;

use anyhow::Result;
use clap::{Args, ValueEnum};
use pickplace_rl::config::TrainConfig;
use pickplace_rl::env::{Encoding, Env, Noise, PickPlace, RewardKind, State, Task};
use pickplace_rl::eval::{Timed, holdout_seeds, run_episode};
use pickplace_rl::kernels::{self, Simd};
use pickplace_rl::learner::bench::{ACTIONS, GREEDY_OBS, OBS, UpdateFixture};
use pickplace_rl::learner::critic::Critic;
use pickplace_rl::learner::qnet::Mlp;
use pickplace_rl::policy::{Greedy, Policy};
use pickplace_rl::seed;
use pickplace_rl::stochastic::{OptimalPolicy, Replan, SolveError, StochasticSolver};
use rand::Rng as _;
use serde::Serialize;

#[derive(Args)]
pub struct BenchArgs {
    /// Timed blocks per figure (the median is reported).
    #[arg(long, default_value_t = 7, value_parser = clap::value_parser!(u32).range(1..))]
    repeats: u32,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Run the learner's hand-written loops (Adam, ReLU, sums, batch-1 layers) in this version
    /// instead of the best the CPU has; one the CPU lacks is an error. The matrix products
    /// keep matrixmultiply's own choice.
    #[arg(long, value_enum)]
    simd: Option<SimdArg>,
}

/// `--simd`'s values.
#[derive(Clone, Copy, ValueEnum)]
enum SimdArg {
    Avx512,
    Avx2,
    Generic,
}

impl From<SimdArg> for Simd {
    fn from(arg: SimdArg) -> Simd {
        match arg {
            SimdArg::Avx512 => Simd::Avx512,
            SimdArg::Avx2 => Simd::Avx2,
            SimdArg::Generic => Simd::Generic,
        }
    }
}

#[derive(Serialize)]
struct Figures {
    /// The version of the hand-written loops that ran (`Avx512`, `Avx2`, `Generic`).
    simd: String,
    env_steps_per_second: Vec<(String, f64)>,
    update_us_batch32: Vec<(String, f64)>,
    greedy_action_us: Vec<(String, f64)>,
    /// Decision time under noisy-2obj's mixed noise.
    decisions: Vec<Decision>,
}

/// One policy's decision time on one task.
#[derive(Serialize)]
struct Decision {
    task: String,
    policy: &'static str,
    /// Mean µs per action over the episodes (median of the repeats); `None` when the policy
    /// cannot be built for the task.
    us_per_decision: Option<f64>,
    /// A* searches beyond each episode's first (replanning only).
    replans_per_episode: Option<f64>,
    /// The optimal policy's precomputation: tables solved and ms per table.
    tables: Option<usize>,
    precompute_ms_per_table: Option<f64>,
    /// Why there is no figure.
    note: Option<String>,
}

/// The noise decision times are measured under (noisy-2obj's).
const MIXED: &str = "grasp=0.1,slip=0.05,move=0.1,push=0.05";

/// Median over `repeats` passes of the mean µs per decision of `policy` over episodes from
/// `seeds` (at most 10·N + 10 steps each), and the searches beyond the first per episode that
/// `replans` reads off it.
fn decision_time<P: Policy<PickPlace>>(
    env: &mut PickPlace,
    policy: P,
    seeds: &[u64],
    repeats: u32,
    replans: impl Fn(&P) -> u64,
) -> (f64, f64) {
    let max_steps = 10 * env.task.objects() as u32 + 10;
    let mut timed = Timed::new(policy);
    let mut per_pass = Vec::new();
    for _ in 0..repeats {
        let (decisions, time) = (timed.decisions, timed.time);
        for &s in seeds {
            black_box(run_episode(env, &mut timed, s, max_steps, |_| {}));
        }
        let n = (timed.decisions - decisions).max(1) as f64;
        per_pass.push(1e6 * (timed.time - time).as_secs_f64() / n);
    }
    per_pass.sort_by(f64::total_cmp);
    let episodes = (seeds.len() as u64 * repeats as u64).max(1) as f64;
    (
        per_pass[per_pass.len() / 2],
        replans(&timed.inner) as f64 / episodes,
    )
}

fn decisions(repeats: u32) -> Result<Vec<Decision>> {
    let noise: Noise = MIXED.parse()?;
    let mut out = Vec::new();
    for (n, m, episodes) in [(2, 6, 200), (3, 8, 100), (4, 12, 50)] {
        let task = Task::new(n, m)?;
        let name = format!("({n},{m})");
        let mut env =
            PickPlace::with_noise(task, RewardKind::Shaped, Encoding::OneHot, noise.clone())?;
        let seeds = holdout_seeds(None, episodes);
        let net = Critic::from(Mlp::new(
            &[env.obs_len(), 128, 128, task.num_actions()],
            &mut seed::stream(0, seed::Stream::Init),
        ));
        let (us, _) = decision_time(&mut env, Greedy::new(&net, true), &seeds, repeats, |_| 0);
        out.push(Decision {
            task: name.clone(),
            policy: "agent (greedy, 128-128 critic)",
            us_per_decision: Some(us),
            replans_per_episode: None,
            tables: None,
            precompute_ms_per_table: None,
            note: None,
        });
        let replan = Replan::new(task, RewardKind::Shaped);
        let (us, replans) = decision_time(&mut env, replan, &seeds, repeats, |p| p.stats.replans);
        out.push(Decision {
            task: name.clone(),
            policy: "replan (A*)",
            us_per_decision: Some(us),
            replans_per_episode: Some(replans),
            tables: None,
            precompute_ms_per_table: None,
            note: None,
        });
        let horizon = 10 * n as u32 + 10;
        let solver = StochasticSolver::new(task, noise.clone(), RewardKind::Shaped)?;
        let optimal = match OptimalPolicy::new(solver, horizon) {
            Ok(p) => p,
            Err(e @ SolveError::TooLarge { .. }) => {
                out.push(Decision {
                    task: name,
                    policy: "optimal (table)",
                    us_per_decision: None,
                    replans_per_episode: None,
                    tables: None,
                    precompute_ms_per_table: None,
                    note: Some(e.to_string()),
                });
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        // Its tables for the episodes' starts, solved beforehand (on (3,8) for 16 of them:
        // about 0.15 s a table).
        let seeds = &seeds[..if n == 3 { 16 } else { seeds.len() }];
        let starts: Vec<State> = seeds
            .iter()
            .map(|&s| {
                env.reset(Some(s));
                env.true_state()
            })
            .collect();
        let mut optimal = optimal;
        let precompute = optimal.precompute(&starts)?;
        let tables = optimal.tables().len();
        let (us, _) = decision_time(&mut env, optimal, seeds, repeats, |p| p.stats.solves);
        out.push(Decision {
            task: name,
            policy: "optimal (table)",
            us_per_decision: Some(us),
            replans_per_episode: None,
            tables: Some(tables),
            precompute_ms_per_table: Some(1e3 * precompute.as_secs_f64() / tables.max(1) as f64),
            note: None,
        });
    }
    Ok(out)
}

/// Median seconds per item of `repeats` blocks of `items` items each.
fn median_per_item(repeats: u32, items: usize, mut block: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            block();
            t.elapsed().as_secs_f64() / items as f64
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

pub fn run(args: BenchArgs) -> Result<()> {
    let r = args.repeats;
    kernels::force_simd(args.simd.map(Simd::from))?;
    let mut figures = Figures {
        simd: format!("{:?}", kernels::active_simd()),
        env_steps_per_second: env_steps_per_second(r)?,
        update_us_batch32: Vec::new(),
        greedy_action_us: Vec::new(),
        decisions: Vec::new(),
    };
    time_learner(r, &mut figures);
    figures.decisions = decisions(r)?;
    if args.json {
        writeln!(std::io::stdout(), "{}", serde_json::to_string(&figures)?)?;
    } else {
        print_table(&figures, r)?;
    }
    Ok(())
}

/// Environment steps per second with random valid actions on (1,3), (2,6) and (3,8): the
/// median of `r` blocks of a million steps.
fn env_steps_per_second(r: u32) -> Result<Vec<(String, f64)>> {
    let mut out = Vec::new();
    for (n, m) in [(1, 3), (2, 6), (3, 8)] {
        let mut env = PickPlace::new(Task::new(n, m)?, RewardKind::Shaped, Encoding::Raw);
        let mut rng = seed::stream(1, seed::Stream::Policy);
        env.reset(Some(1));
        let steps = 1_000_000;
        let per_step = median_per_item(r, steps, || {
            let mut total = 0.0;
            for _ in 0..steps {
                let a = env.nth_valid_action(rng.random_range(0..env.valid_action_count()));
                total += env.step(a.index()).reward;
            }
            black_box(total);
        });
        out.push((format!("({n},{m})"), 1.0 / per_step));
    }
    Ok(out)
}

/// µs per DQN update (batch 32) and per greedy action of the 64- and 256-wide fixtures (the
/// median of `r` blocks), into `figures`.
fn time_learner(r: u32, figures: &mut Figures) {
    for width in [64, 256] {
        let mut config = TrainConfig::default();
        config.agent.hidden = vec![width, width];
        config.agent.optimizer.learn_rate = 5e-4;
        let mut fixture = UpdateFixture::new(config.dqn_settings(OBS, ACTIONS));
        let net = format!("{OBS}-{width}-{width}-{ACTIONS}");
        let updates = 300;
        let us = 1e6
            * median_per_item(r, updates, || {
                for _ in 0..updates {
                    black_box(fixture.update());
                }
            });
        figures.update_us_batch32.push((net.clone(), us));

        let mut q = [0.0f32; ACTIONS];
        let dqn = &mut fixture.dqn;
        let us = 1e6
            * median_per_item(r, 100_000, || {
                for _ in 0..100_000 {
                    dqn.q_values(black_box(&GREEDY_OBS), &mut q);
                }
            });
        figures.greedy_action_us.push((net, us));
    }
}

/// The figures as a table on stdout, `r` the number of timed blocks.
fn print_table(figures: &Figures, r: u32) -> Result<()> {
    writeln!(
        std::io::stdout(),
        "medians of {r} timed blocks (single thread, {} loops)",
        figures.simd
    )?;
    for (task, sps) in &figures.env_steps_per_second {
        writeln!(
            std::io::stdout(),
            "env step {task}, random valid actions: {:>7.1} M steps/s",
            sps / 1e6
        )?;
    }
    for (net, us) in &figures.update_us_batch32 {
        writeln!(
            std::io::stdout(),
            "DQN update, batch 32, {net}: {us:>8.1} µs"
        )?;
    }
    for (net, us) in &figures.greedy_action_us {
        writeln!(
            std::io::stdout(),
            "greedy action (Q-values), {net}: {us:>6.2} µs"
        )?;
    }
    writeln!(
        std::io::stdout(),
        "decision time under {MIXED} (mean µs per action, median of {r} passes):"
    )?;
    for d in &figures.decisions {
        writeln!(std::io::stdout(), "{}", decision_line(d))?;
    }
    Ok(())
}

/// One row of the decision-time table: task, policy, µs per action and what else is known.
fn decision_line(d: &Decision) -> String {
    let mut line = format!("  {:<7}{:<31}", d.task, d.policy);
    match d.us_per_decision {
        Some(us) => line.push_str(&format!("{us:>8.2} µs")),
        None => line.push_str("       —"),
    }
    if let Some(r) = d.replans_per_episode {
        line.push_str(&format!(", {r:.2} replans per episode"));
    }
    if let (Some(t), Some(ms)) = (d.tables, d.precompute_ms_per_table) {
        line.push_str(&format!(", precomputed apart: {t} tables, {ms:.1} ms each"));
    }
    if let Some(note) = &d.note {
        line.push_str(&format!(" ({note})"));
    }
    line
}
