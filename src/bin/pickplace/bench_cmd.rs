//! cli › bench: `pickplace bench`, the hot-path figures on this machine without cargo — env
//! steps/s, one DQN update, a greedy action — each the median of several timed blocks.

use std::hint::black_box;
use std::time::Instant;

use std::io::Write as _;

use anyhow::Result;
use clap::Args;
use pickplace_rl::config::TrainConfig;
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, Task};
use pickplace_rl::learner::dqn::Dqn;
use pickplace_rl::replay::{Batch, ReplayBuffer, TransitionRef};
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
}

#[derive(Serialize)]
struct Figures {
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
    let mut figures = Figures {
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
    let (obs, actions) = (6, 8);
    for width in [64, 256] {
        let mut config = TrainConfig::default();
        config.agent.hidden = vec![width, width];
        config.agent.optimizer.learn_rate = 5e-4;
        let settings = config.dqn_settings(obs, actions);
        let mut dqn = Dqn::new(settings, 32, &mut seed::stream(0, seed::Stream::Init));
        let mut rng = seed::stream(9, seed::Stream::Replay);
        let mut buf = ReplayBuffer::new(10_000, obs, actions, false);
        for _ in 0..10_000 {
            let o: Vec<f32> = (0..obs).map(|_| rng.random_range(0..7) as f32).collect();
            let next: Vec<f32> = (0..obs).map(|_| rng.random_range(0..7) as f32).collect();
            buf.push(TransitionRef {
                obs: &o,
                action: rng.random_range(0..actions),
                reward: -2.01,
                next_obs: &next,
                terminated: rng.random_bool(0.05),
                next_valid: None,
            });
        }
        let mut batch = Batch::default();
        let mut update = |k: usize| {
            for _ in 0..k {
                buf.sample(32, &mut rng, &mut batch);
                black_box(dqn.update(&batch));
            }
        };
        update(1000);
        let us = 1e6 * median_per_item(r, 300, || update(300));
        figures
            .update_us_batch32
            .push((format!("{obs}-{width}-{width}-{actions}"), us));

        let mut q = vec![0.0f32; actions];
        let x = [3.0, 0.0, 2.0, 5.0, 4.0, 1.0];
        let us = 1e6
            * median_per_item(r, 100_000, || {
                for _ in 0..100_000 {
                    dqn.q_values(black_box(&x), &mut q);
                }
            });
        figures
            .greedy_action_us
            .push((format!("{obs}-{width}-{width}-{actions}"), us));
    }
    if args.json {
        writeln!(std::io::stdout(), "{}", serde_json::to_string(&figures)?)?;
    } else {
        writeln!(
            std::io::stdout(),
            "medians of {r} timed blocks (single thread)"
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
