//! Benchmarks of the planner: one shortest plan (A*) from a random start.
//! Run: `cargo bench --bench plan`. Divan reports the median time per plan.

use divan::{Bencher, black_box};
use pickplace_rl::env::{Encoding, Env, PickPlace, RewardKind, Task};
use pickplace_rl::plan::{Objective, Planner};

fn main() {
    divan::main();
}

/// Plans from 64 reset starts in turn (seeds 0..64), for the fewest steps and for the best
/// return.
#[divan::bench(args = [(2, 6), (3, 8), (4, 12)])]
fn shortest_plan(bencher: Bencher, (n, m): (usize, usize)) {
    plans(bencher, n, m, Objective::Steps)
}

/// See [`shortest_plan`].
#[divan::bench(args = [(2, 6), (3, 8), (4, 12)])]
fn best_return_plan(bencher: Bencher, (n, m): (usize, usize)) {
    plans(bencher, n, m, Objective::Return)
}

fn plans(bencher: Bencher, n: usize, m: usize, objective: Objective) {
    let task = Task::new(n, m).unwrap();
    let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
    let starts: Vec<_> = (0..64).map(|s| env.reset(Some(s))).collect();
    let planner = Planner::new(task, RewardKind::Shaped);
    let mut k = 0;
    bencher.bench_local(|| {
        k = (k + 1) % starts.len();
        black_box(planner.plan(&starts[k], objective).unwrap().steps())
    });
}
