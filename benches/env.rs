//! Benchmarks of the env stage: steps per second under uniformly random valid actions.
//! Run: `cargo bench --bench env`. Divan reports the median time per step and items/s. The
//! noise-free step must stay at or above 50 M steps/s; the noisy step and the exact solve
//! under noise are measured beside it.

use divan::{Bencher, black_box, counter::ItemsCount};
use pickplace_rl::env::{Encoding, Env, Noise, PickPlace, RewardKind, Task};
use pickplace_rl::seed;
use pickplace_rl::stochastic::StochasticSolver;
use rand::Rng as _;

fn main() {
    divan::main();
}

const STEPS: usize = 10_000;

/// STEPS consecutive steps without resets (stepping on from a solved state is allowed), each a
/// uniformly random valid action drawn with ChaCha8 — the draw is part of the measured cost.
#[divan::bench(args = [(1, 3), (2, 6), (3, 8)], sample_count = 200)]
fn step_random_valid(bencher: Bencher, (n, m): (usize, usize)) {
    let task = Task::new(n, m).unwrap();
    let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
    let mut rng = seed::stream(1, seed::Stream::Policy);
    env.reset(Some(1));
    bencher.counter(ItemsCount::new(STEPS)).bench_local(|| {
        let mut total = 0.0;
        for _ in 0..STEPS {
            let k = rng.random_range(0..env.valid_action_count());
            let a = env.nth_valid_action(k);
            total += env.step(a.index()).reward;
        }
        black_box(total)
    });
}

/// A reset with a fresh seed (reseeding ChaCha8 plus the lesson's draws).
#[divan::bench(args = [(1, 3), (2, 6), (3, 8)])]
fn reset_seeded(bencher: Bencher, (n, m): (usize, usize)) {
    let task = Task::new(n, m).unwrap();
    let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
    let mut seed = 0u64;
    bencher.bench_local(|| {
        seed += 1;
        black_box(env.reset(Some(seed)))
    });
}

/// The step alone: STEPS steps replaying pre-drawn uniformly random actions (valid or not), so
/// no random draw is measured.
#[divan::bench(args = [(1, 3), (2, 6), (3, 8)], sample_count = 200)]
fn step_pre_drawn(bencher: Bencher, (n, m): (usize, usize)) {
    let task = Task::new(n, m).unwrap();
    let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
    let mut rng = seed::stream(2, seed::Stream::Policy);
    let actions: Vec<usize> = (0..STEPS)
        .map(|_| rng.random_range(0..task.num_actions()))
        .collect();
    env.reset(Some(2));
    bencher.counter(ItemsCount::new(STEPS)).bench_local(|| {
        let mut total = 0.0;
        for &a in &actions {
            total += env.step(a).reward;
        }
        black_box(total)
    });
}

/// The noisy step (issue 11): STEPS steps of pre-drawn actions under mixed noise, the outcome
/// drawn from its enumeration — without sensor noise, then with it.
#[divan::bench(args = [(2, 6), (3, 8)], sample_count = 50)]
fn step_noisy(bencher: Bencher, (n, m): (usize, usize)) {
    noisy_steps(bencher, (n, m), "grasp=0.1,slip=0.05,move=0.1,push=0.02");
}

/// As `step_noisy`, with sensor noise 0.05 as well.
#[divan::bench(args = [(2, 6), (3, 8)], sample_count = 50)]
fn step_noisy_sensor(bencher: Bencher, (n, m): (usize, usize)) {
    noisy_steps(
        bencher,
        (n, m),
        "grasp=0.1,slip=0.05,move=0.1,push=0.02,sensor=0.05",
    );
}

fn noisy_steps(bencher: Bencher, (n, m): (usize, usize), noise: &str) {
    let task = Task::new(n, m).unwrap();
    let noise: Noise = noise.parse().unwrap();
    let mut env = PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise).unwrap();
    let mut rng = seed::stream(2, seed::Stream::Policy);
    let actions: Vec<usize> = (0..STEPS)
        .map(|_| rng.random_range(0..task.num_actions()))
        .collect();
    env.reset(Some(2));
    bencher.counter(ItemsCount::new(STEPS)).bench_local(|| {
        let mut total = 0.0;
        for &a in &actions {
            total += env.step(a).reward;
        }
        black_box(total)
    });
}

/// The exact optimum under mixed noise from one start (seed 1's), T = 45: enumeration of the
/// reachable states and finite-horizon value iteration.
#[divan::bench(args = [(2, 6), (3, 8)], sample_count = 10)]
fn solve_mixed_noise(bencher: Bencher, (n, m): (usize, usize)) {
    let task = Task::new(n, m).unwrap();
    let noise: Noise = "grasp=0.1,slip=0.05,move=0.1,push=0.02".parse().unwrap();
    let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
    let start = env.reset(Some(1));
    let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
    bencher.bench_local(|| black_box(solver.solve(&start, 45).unwrap().success_probability));
}
