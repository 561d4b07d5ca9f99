//! cli › bench: `pickplace bench`, the hot-path figures on this machine without cargo — env
//! steps/s, one DQN update, a greedy action — each the median of several timed blocks. The
//! learner figures time the fixture `benches/learner.rs` times (`learner::bench`).

use std::hint::black_box;
use std::time::Instant;

use std::io::Write as _;

use anyhow::Result;
use clap::{Args, ValueEnum};
use pickplace_rl::config::TrainConfig;
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, Task};
use pickplace_rl::learner::bench::{ACTIONS, GREEDY_OBS, OBS, UpdateFixture};
use pickplace_rl::learner::qnet::{self, Simd};
use pickplace_rl::seed;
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
    qnet::force_simd(args.simd.map(Simd::from))?;
    let mut figures = Figures {
        simd: format!("{:?}", qnet::active_simd()),
        env_steps_per_second: Vec::new(),
        update_us_batch32: Vec::new(),
        greedy_action_us: Vec::new(),
    };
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
        figures
            .env_steps_per_second
            .push((format!("({n},{m})"), 1.0 / per_step));
    }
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
    if args.json {
        writeln!(std::io::stdout(), "{}", serde_json::to_string(&figures)?)?;
    } else {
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
    }
    Ok(())
}
