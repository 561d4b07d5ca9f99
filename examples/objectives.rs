//! The exact figures of candidate training objectives against the task optimum, over every
//! start of the reset law (weighted by its probability): which objective's optimum is the
//! task's. `cargo run --release --example objectives -- 2 4 slip_at=0.8:0:0:0 40`
//! (N, M, noise, T). Prints, per objective, success probability and expected steps.

use pickplace_rl::env::{RewardKind, Task};
use pickplace_rl::stochastic::{ActionSet, Objective, PolicyFigures, StochasticSolver};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().map_or(2, |a| a.parse().unwrap());
    let m: usize = args.get(1).map_or(6, |a| a.parse().unwrap());
    let noise = args
        .get(2)
        .map_or("push=0.3", String::as_str)
        .parse()
        .unwrap();
    let horizon: u32 = args.get(3).map_or(30, |a| a.parse().unwrap());
    let task = Task::new(n, m).unwrap();
    let solver = StochasticSolver::new(task, noise, RewardKind::Shaped).unwrap();
    let starts = task.starts(1_000_000).unwrap();
    let states: Vec<_> = starts.iter().map(|(s, _)| *s).collect();
    let weights: Vec<f64> = starts.iter().map(|(_, p)| *p).collect();
    let mean = |v: &[PolicyFigures]| {
        let p: f64 = v
            .iter()
            .zip(&weights)
            .map(|(f, w)| w * f.success_probability)
            .sum();
        let s: f64 = v
            .iter()
            .zip(&weights)
            .map(|(f, w)| w * f.expected_steps)
            .sum();
        (100.0 * p, s)
    };
    let show = |label: &str, v: &[PolicyFigures]| {
        let (p, s) = mean(v);
        println!("{label:<60} {p:>9.4} % {s:>8.4} steps");
    };
    println!(
        "({n},{m}) {} T = {horizon}, {} starts",
        args.get(2).map_or("push=0.3", String::as_str),
        states.len()
    );
    for set in [ActionSet::All, ActionSet::ValidAndWait, ActionSet::Valid] {
        show(
            &format!("task optimum over {set:?}"),
            &solver.optimum_over(&states, horizon, set).unwrap(),
        );
    }
    for reward in [RewardKind::Shaped, RewardKind::Sparse] {
        for set in [ActionSet::Valid, ActionSet::ValidAndWait, ActionSet::All] {
            for time_aware in [false, true] {
                for gamma in [0.8, 0.9, 0.99, 0.999] {
                    let o = Objective {
                        reward,
                        discount: gamma,
                        actions: set,
                        time_aware,
                    };
                    match solver.objective_optimum(&states, horizon, &o) {
                        Ok(v) => show(
                            &format!("{reward} γ {gamma} {set:?} time-aware {time_aware}"),
                            &v,
                        ),
                        Err(e) => println!("{reward} γ {gamma} {set:?} {time_aware}: {e}"),
                    }
                }
            }
        }
    }
}
