//! stochastic: the exact optimum of the noisy PickPlace (issue 11), beside `plan` between env
//! and train/eval — it depends on `env` (the noise model's enumerable outcomes) and on `plan`'s
//! noise-free A* for the policies that replan — and the three planning policies that act under
//! noise.
//!
//! # The optimum
//! For the fully observed noise kinds (grasp, slip, move, push) PickPlace is a finite MDP.
//! [`StochasticSolver::solve`] runs finite-horizon value iteration over the states reachable
//! from a start, for the step limit T: the optimal policy maximises the probability of success
//! within T steps, ties (within [`SUCCESS_TIE`] = 10⁻¹²) broken by fewer expected steps
//! E[min(τ, T)] (τ the step that solves the task), then by the larger expected return (which
//! decides what a policy does once success is out of reach), then by the lower action index. It
//! reports that success probability, those expected steps and the expected (undiscounted)
//! return of the same policy, and keeps the policy as a table over (state, step).
//! [`StochasticSolver::optimal_value`] is the optimal discounted value V*(s0) = max E[Σ γᵗ rₜ]
//! of the same MDP, the episode ending when the task is solved — a different objective, the one
//! the agent's Q0 estimates. Both read the true state: under sensor noise they are the fully
//! observed optimum, an upper bound on what any policy acting on observations can reach
//! ([`Solution::upper_bound`]).
//!
//! The targets never change, so a table solved from one start holds the optimal action of every
//! state it reaches, whatever the start: [`StochasticSolver::tables`] solves once per target
//! tuple, rooted at every given start with those targets ([`Tables`]), which is how `eval
//! --all-starts` gets exact figures for every start and how [`OptimalPolicy`] caches.
//!
//! The reachable states of one target tuple are at most M · (M!/(M−N)! + N · M!/(M−N+1)!)
//! (every arm location times every placement with at most one object carried), 4,032 for
//! (3,8), 205,920 for (4,12). The solver checks this bound, a bound on the transitions it would
//! store and one on its policy entries against its caps ([`SolverLimits`], an option of the
//! commands that solve) before it allocates anything, and refuses with an error naming the
//! sizes and the memory the table would need ([`StochasticSolver::memory_bound`]).
//!
//! # Policies
//! All three are [`Policy`](crate::env::policy::Policy)s acting on observations (`act(env, obs, t)`, `t` the 0-based step
//! index; [`Policy::reset`](crate::env::policy::Policy::reset) starts an episode): [`OpenLoop`] plans once from the observed start
//! with the noise-free A* and executes the plan blindly; [`Replan`] (FF-Replan) replans with A*
//! from the observation whenever it departs from the plan's prediction; [`OptimalPolicy`]
//! follows the value-iteration table of the observed start's targets (solved at the episode's
//! reset, or reused from its cache), and falls back to replanning on states off its table (an
//! observation the true dynamics cannot reach, or a step past T). [`PlanningPolicy`] is any of
//! the three, chosen by [`PolicyKind`], for the commands that take `--policy`.

mod exact;
mod policies;
mod solver;

pub use exact::{ActionSet, Objective, PolicyFigures, SplitFigures};
pub use policies::*;
pub use solver::*;

/// What the tests of both halves share.
#[cfg(test)]
mod testing {
    use super::*;
    use crate::env::pick_place::{Action, State, Task};
    use crate::env::policy::Policy;
    use crate::env::{PickPlace, RewardKind};

    /// A solver of (N, M) under `noise` (the `--noise` syntax), shaped reward.
    pub(super) fn solver(n: usize, m: usize, noise: &str) -> StochasticSolver {
        let task = Task::new(n, m).unwrap();
        StochasticSolver::new(task, noise.parse().unwrap(), RewardKind::Shaped).unwrap()
    }

    /// One action of `policy` through the `Policy` trait.
    pub(super) fn act(
        policy: &mut impl Policy<PickPlace>,
        env: &PickPlace,
        obs: &State,
        t: u32,
    ) -> Action {
        Action::from_index(policy.act(env, obs, t))
    }

    /// `a` equals `b` within 1e-12.
    pub(super) fn close(a: f64, b: f64, what: &str) {
        assert!((a - b).abs() < 1e-12, "{what}: {a} vs {b}");
    }
}
