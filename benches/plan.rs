//! Benchmarks of the planner — one shortest or best-return plan (A*) from a random start — and
//! of decision time under noise (issue 11, the lesson's reason 4): µs per action of the agent's
//! greedy policy, of replanning and of the optimal policy's table, with the optimum's
//! precomputation timed apart (`solve_mixed_noise` in `benches/env.rs` is one table).
//! Run: `cargo bench --bench plan`. Divan reports the median time per plan or per decision.

use divan::{Bencher, black_box};
use pickplace_rl::env::{Encoding, Env, Noise, PickPlace, RewardKind, State, Task};
use pickplace_rl::learner::qnet::Mlp;
use pickplace_rl::plan::{Objective, Planner};
use pickplace_rl::policy::{Greedy, Policy};
use pickplace_rl::seed;
use pickplace_rl::stochastic::{OptimalPolicy, Replan, StochasticSolver};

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

/// The noise the decision benchmarks run under: noisy-2obj's mixed setting.
const MIXED: &str = "grasp=0.1,slip=0.05,move=0.1,push=0.05";

/// The step limit of a decision benchmark's episodes: 10·N + 10, as `eval`'s planners.
fn limit(n: usize) -> u32 {
    10 * n as u32 + 10
}

/// One decision of `policy` and the step it takes, through episodes under mixed noise from
/// reset seeds 0, 1, … (a new one when the last ends or reaches the step limit): the policy's
/// decision with the environment's noisy step (about 0.05 µs) beside it.
fn decisions(bencher: Bencher, n: usize, m: usize, mut policy: impl Policy<PickPlace>) {
    let task = Task::new(n, m).unwrap();
    let noise: Noise = MIXED.parse().unwrap();
    let mut env = PickPlace::with_noise(task, RewardKind::Shaped, Encoding::OneHot, noise).unwrap();
    let (mut seed, mut t) = (0u64, 0u32);
    let mut obs = env.reset(Some(seed));
    policy.reset(&env, &obs);
    bencher.bench_local(|| {
        let a = policy.act(&env, &obs, t);
        let step = env.step(a);
        obs = step.state;
        t += 1;
        if step.terminated || t >= limit(n) {
            seed += 1;
            t = 0;
            obs = env.reset(Some(seed % 64));
            policy.reset(&env, &obs);
        }
        black_box(a)
    });
}

/// Replanning (FF-Replan) per decision: mostly following its plan, an A* search whenever the
/// observation departs from it (each episode's first search included). A sample averages 100
/// consecutive decisions, so its median is the mean cost with the searches spread in.
#[divan::bench(args = [(2, 6), (3, 8), (4, 12)], sample_size = 100, sample_count = 200)]
fn replan_decision(bencher: Bencher, (n, m): (usize, usize)) {
    decisions(
        bencher,
        n,
        m,
        Replan::new(Task::new(n, m).unwrap(), RewardKind::Shaped),
    );
}

/// The agent's greedy decision: one-hot encoding, a forward pass of noisy-2obj's critic size
/// (128-128; the weights do not change the time, an untrained network is timed), the mask.
#[divan::bench(args = [(2, 6), (3, 8), (4, 12)], sample_size = 100, sample_count = 200)]
fn agent_decision(bencher: Bencher, (n, m): (usize, usize)) {
    let task = Task::new(n, m).unwrap();
    let inputs = Encoding::OneHot.len(task);
    let net = pickplace_rl::learner::critic::Critic::from(Mlp::new(
        &[inputs, 128, 128, task.num_actions()],
        &mut seed::stream(0, seed::Stream::Init),
    ));
    decisions(bencher, n, m, Greedy::new(&net, true));
}

/// The optimal policy's decision, a table lookup: tables precomputed (untimed) for the 64
/// reset starts the episodes use. (4,12) under mixed noise exceeds the solver's limits.
#[divan::bench(args = [(2, 6), (3, 8)], sample_size = 100, sample_count = 200)]
fn optimal_decision(bencher: Bencher, (n, m): (usize, usize)) {
    let task = Task::new(n, m).unwrap();
    let noise: Noise = MIXED.parse().unwrap();
    let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
    let mut env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
    let starts: Vec<State> = (0..64).map(|s| env.reset(Some(s))).collect();
    let mut policy = OptimalPolicy::new(solver, limit(n)).unwrap();
    policy.precompute(&starts).unwrap();
    decisions(bencher, n, m, policy);
}
