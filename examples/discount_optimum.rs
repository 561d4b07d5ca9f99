//! How many steps the discount-optimal policy takes: value iteration under γ over the states
//! reachable from each of 1,000 held-out starts, the greedy policy of that V* rolled out (ties to
//! the lower action index), its steps against the shortest plan's. A DQN agent converges at
//! best to this policy, so its optimality gap can be no better than this one's.
//!
//!   cargo run --release --example discount_optimum -- 2 6 0.8
//!
//! Measured: (2,6) γ 0.8: 8.230 mean steps against 8.184 optimal (gap 1.0056, 46 of 1,000
//! starts take a longer path); γ 0.9, 0.95, 0.99: gap 1.0000. (3,8) γ 0.8: 12.279 against
//! 12.228 (1.0042, 51 starts); γ 0.9: 1.0000.

use std::collections::HashMap;

use pickplace_rl::env::pick_place::{is_done, transition};
use pickplace_rl::env::{Action, Encoding, Env, PickPlace, RewardKind, State, Task};
use pickplace_rl::eval::HOLDOUT_SEED_BASE;
use pickplace_rl::plan::{Objective, Planner};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let parsed = match args.as_slice() {
        [n, m, g] => n.parse().ok().zip(m.parse().ok()).zip(g.parse().ok()),
        _ => None,
    };
    let Some(((objects, locations), gamma)) = parsed else {
        eprintln!("usage: discount_optimum OBJECTS LOCATIONS GAMMA");
        std::process::exit(2);
    };
    let task = match Task::new(objects, locations) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    let reward = RewardKind::Shaped;
    let mut env = PickPlace::new(task, reward, Encoding::Raw);
    let planner = Planner::new(task, reward);
    let (mut optimal, mut greedy, mut longer) = (0usize, 0usize, 0usize);
    let starts = 1000u64;
    for seed in HOLDOUT_SEED_BASE..HOLDOUT_SEED_BASE + starts {
        let start = env.reset(Some(seed));
        let steps = discount_greedy_steps(task, reward, gamma, start);
        let shortest = planner
            .plan(&start, Objective::Steps)
            .expect("small task")
            .steps();
        (optimal, greedy) = (optimal + shortest, greedy + steps);
        longer += usize::from(steps > shortest);
    }
    let n = starts as f64;
    println!(
        "({objects},{locations}) γ {gamma}: shortest plans {:.3} mean steps, discount-optimal policy {:.3} (gap {:.4}); {longer} of {starts} starts take a longer path",
        optimal as f64 / n,
        greedy as f64 / n,
        greedy as f64 / optimal as f64
    );
}

/// Steps of the greedy policy of V*_γ from `start` (value iteration to 1e-12 over the states
/// reachable from it).
fn discount_greedy_steps(task: Task, reward: RewardKind, gamma: f64, start: State) -> usize {
    let actions: Vec<Action> = (0..task.num_actions()).map(Action::from_index).collect();
    let mut index = HashMap::from([(start, 0usize)]);
    let mut states = vec![start];
    let mut i = 0;
    while i < states.len() {
        let s = states[i];
        for &a in &actions {
            let next = transition(&s, a);
            if !is_done(&next) && !index.contains_key(&next) {
                index.insert(next, states.len());
                states.push(next);
            }
        }
        i += 1;
    }
    let mut v = vec![0.0f64; states.len()];
    let q = |v: &[f64], s: &State, a: Action| {
        let next = transition(s, a);
        let future = if is_done(&next) {
            0.0
        } else {
            gamma * v[index[&next]]
        };
        reward.reward(s, a, &next) + future
    };
    for _ in 0..10_000 {
        let mut delta = 0.0f64;
        for k in 0..states.len() {
            let best = actions
                .iter()
                .map(|&a| q(&v, &states[k], a))
                .fold(f64::NEG_INFINITY, f64::max);
            delta = delta.max((best - v[k]).abs());
            v[k] = best;
        }
        if delta < 1e-12 {
            break;
        }
    }
    let (mut s, mut steps) = (start, 0);
    while !is_done(&s) && steps < 1000 {
        let mut best = (f64::NEG_INFINITY, actions[0]);
        for &a in &actions {
            let value = q(&v, &s, a);
            if value > best.0 + 1e-12 {
                best = (value, a);
            }
        }
        s = transition(&s, best.1);
        steps += 1;
    }
    steps
}
