//! Benchmarks of the env stage: steps per second under uniformly random valid actions.
//! Run: `cargo bench --bench env`. Divan reports the median time per step and items/s.

use divan::{Bencher, black_box, counter::ItemsCount};
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, Task};
use pickplace_rl::seed;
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
