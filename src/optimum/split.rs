//! optimum › split: an agent's gap to the task optimum split exactly in three, over a set of
//! starts of a fully observed task whose tables fit — the **mask gap** (the task optimum over
//! every action against the task optimum over the agent's own action set), the **objective
//! gap** (that against the optimal policy of the agent's own reward and discount over its
//! action set: stationary for an agent that bootstraps at T, time-indexed for a time-aware one)
//! and the **learning gap** (that against the agent's greedy policy, itself evaluated exactly
//! over every reachable state: its argmax through its own encoding and mask). Every figure is
//! exact: success within T and expected steps E[min(τ, T)], weighted by the starts' weights.

use rustc_hash::FxHashMap as HashMap;

use serde::{Deserialize, Serialize};

use super::{Critic, Start};
use crate::env::{PickPlace, RewardKind, State};
use crate::policy::{Greedy, Policy};
use crate::stochastic::{
    ActionSet, Objective, PolicyFigures, SolveError, SolverLimits, SplitFigures, StochasticSolver,
};

/// A policy's exact figures over a set of starts (weighted means).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ExactPoint {
    /// Probability of success within T.
    pub success_rate: f64,
    /// E[min(τ, T)]: a failure counts T.
    pub mean_steps: f64,
}

/// What one step of the split costs: the better policy's success minus the worse one's, in
/// percentage points, and the worse one's expected steps minus the better one's.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Gap {
    /// Percentage points of success lost.
    pub success_points: f64,
    /// Expected steps added.
    pub steps: f64,
}

impl Gap {
    fn between(better: ExactPoint, worse: ExactPoint) -> Gap {
        Gap {
            success_points: 100.0 * (better.success_rate - worse.success_rate),
            steps: worse.mean_steps - better.mean_steps,
        }
    }
}

/// An agent's gap to the task optimum, split exactly in three (see the module).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GapSplit {
    /// Number of starts.
    pub starts: usize,
    /// The agent's greedy policy.
    pub agent: ExactPoint,
    /// The task optimum over every action.
    pub task_optimum: ExactPoint,
    /// The task optimum over the agent's action set.
    pub optimum_over_actions: ExactPoint,
    /// The optimal policy of the agent's objective over its action set.
    pub objective_optimum: ExactPoint,
    /// The agent's action set.
    pub actions: ActionSet,
    /// The agent's objective, in words ("shaped reward, γ 0.99, stationary").
    pub objective: String,
    /// Task optimum → optimum over the agent's actions.
    pub mask_gap: Gap,
    /// Optimum over the agent's actions → its objective's optimum.
    pub objective_gap: Gap,
    /// Its objective's optimum → the agent.
    pub learning_gap: Gap,
}

/// The action set of an agent's view.
pub fn action_set(view: crate::policy::AgentView) -> ActionSet {
    ActionSet::of_view(view)
}

/// The objective an agent with `critic` trained on `reward` optimises.
pub fn objective_of(critic: &Critic<'_>, reward: RewardKind) -> Objective {
    Objective {
        reward,
        discount: critic.discount,
        actions: action_set(critic.view),
        time_aware: critic.view.time_limit.is_some(),
    }
}

fn describe(o: &Objective, potential_shaping: f64) -> String {
    let reward = match o.reward {
        RewardKind::Shaped => "shaped reward",
        RewardKind::Sparse => "sparse reward",
    };
    let horizon = if o.time_aware {
        "finite-horizon, time-indexed"
    } else {
        "stationary"
    };
    let shaping = if potential_shaping > 0.0 {
        format!(" + potential shaping {potential_shaping} (the same optimum)")
    } else {
        String::new()
    };
    format!("{reward}{shaping}, γ {}, {horizon}", o.discount)
}

/// The weighted means of `figures` over `starts`.
fn point(starts: &[Start], figures: &[PolicyFigures]) -> ExactPoint {
    let total: f64 = starts.iter().map(|s| s.weight).sum();
    let mean = |f: fn(&PolicyFigures) -> f64| {
        starts
            .iter()
            .zip(figures)
            .map(|(s, x)| s.weight * f(x))
            .sum::<f64>()
            / total
    };
    ExactPoint {
        success_rate: mean(|x| x.success_probability),
        mean_steps: mean(|x| x.expected_steps),
    }
}

/// An agent's exact figures and its gap to the task optimum split in three
/// ([`crate::optimum::split`]), when they could be computed.
#[derive(Clone, Debug, PartialEq)]
pub enum ExactSplit {
    /// Not an agent of PickPlace, or not asked for.
    NotAsked,
    /// Every reachable state evaluated, no sampling.
    Split(GapSplit),
    /// Why not (sensor noise, or a task too large for the tables).
    Unavailable(String),
}

/// The exact figures and gap split of `critic` over `starts` in `env` (its encoding and
/// reward, the noise of `env`), or why there are none: under sensor noise the agent acts on
/// readings the exact figures do not model, and a task may be too large for the tables. The
/// one definition `eval --agent`, the experiments and a run's `summary.json` share.
pub fn exact_split(
    env: &PickPlace,
    critic: &Critic<'_>,
    starts: &[Start],
    max_steps: u32,
) -> Result<ExactSplit, SolveError> {
    exact_split_within(env, critic, starts, max_steps, SolverLimits::DEFAULT)
}

/// [`exact_split`] with the solver's caps `limits` (`eval --max-transitions`): a task beyond
/// them has no split, and says why.
pub fn exact_split_within(
    env: &PickPlace,
    critic: &Critic<'_>,
    starts: &[Start],
    max_steps: u32,
    limits: SolverLimits,
) -> Result<ExactSplit, SolveError> {
    if env.noise().has_sensor() {
        return Ok(ExactSplit::Unavailable(
            "sensor noise: the agent acts on observations the exact figures do not model"
                .to_string(),
        ));
    }
    let solver =
        StochasticSolver::new(env.task, env.noise().clone(), env.reward)?.with_limits(limits);
    match gap_split(&solver, env, critic, env.reward, starts, max_steps) {
        Ok(s) => Ok(ExactSplit::Split(s)),
        Err(e @ SolveError::TooLarge { .. }) => Ok(ExactSplit::Unavailable(e.to_string())),
        Err(e) => Err(e),
    }
}

/// The split of the agent `critic` (trained on `reward`, seeing states through `env`'s
/// encoding, fully observed) over `starts` within `horizon` steps, under `solver`'s noise
/// (sensor noise is the solver's to ignore, so callers refuse it). The agent's greedy policy
/// is asked once per reachable state when stationary, once per state and step when
/// time-aware.
pub fn gap_split(
    solver: &StochasticSolver,
    env: &PickPlace,
    critic: &Critic<'_>,
    reward: RewardKind,
    starts: &[Start],
    horizon: u32,
) -> Result<GapSplit, SolveError> {
    let states: Vec<State> = starts.iter().map(|s| s.state).collect();
    let objective = objective_of(critic, reward);
    let mut greedy = Greedy::with_view(critic.net, critic.view);
    let stationary = critic.view.time_limit.is_none();
    let mut memo: HashMap<State, usize> = HashMap::default();
    let figures = solver.split_figures(&states, horizon, &objective, &mut |s, t| {
        if stationary {
            *memo.entry(*s).or_insert_with(|| greedy.act(env, s, t))
        } else {
            greedy.act(env, s, t)
        }
    })?;
    let of = |f: fn(&SplitFigures) -> PolicyFigures| {
        point(starts, &figures.iter().map(f).collect::<Vec<_>>())
    };
    let agent = of(|f| f.policy);
    let task_optimum = of(|f| f.task_optimum);
    let optimum_over_actions = of(|f| f.optimum_over_actions);
    let objective_optimum = of(|f| f.objective_optimum);
    Ok(GapSplit {
        starts: starts.len(),
        agent,
        task_optimum,
        optimum_over_actions,
        objective_optimum,
        actions: objective.actions,
        objective: describe(&objective, critic.potential_shaping),
        mask_gap: Gap::between(task_optimum, optimum_over_actions),
        objective_gap: Gap::between(optimum_over_actions, objective_optimum),
        learning_gap: Gap::between(objective_optimum, agent),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Encoding, Noise, Task};
    use crate::learner::qnet::Mlp;
    use crate::policy::AgentView;
    use crate::seed;

    /// The three gaps add up to the whole gap between the task optimum and the agent, whatever
    /// the agent (here an untrained network, masking, under grasp noise on (1,3)): the split is
    /// an identity, and the agent's exact figures are those of its own episodes when the noise
    /// is zero (a deterministic world: one episode per start is the exact figure).
    #[test]
    fn the_three_gaps_add_up_and_match_episodes_without_noise() {
        let task = Task::new(1, 3).unwrap();
        let mut rng = seed::stream(7, seed::Stream::Init);
        let env = PickPlace::new(task, RewardKind::Shaped, Encoding::Raw);
        let net: crate::learner::critic::Critic =
            Mlp::new(&[env_obs(&env), 16, task.num_actions()], &mut rng).into();
        let critic = Critic {
            net: &net,
            view: AgentView {
                mask_invalid: true,
                ..AgentView::default()
            },
            discount: 0.99,
            potential_shaping: 0.0,
            belief: false,
        };
        let starts = super::super::all_starts(task, 100).unwrap();
        for noise in ["grasp=0.3", "none"] {
            let noise: Noise = noise.parse().unwrap();
            let solver = StochasticSolver::new(task, noise.clone(), RewardKind::Shaped).unwrap();
            let s = gap_split(&solver, &env, &critic, RewardKind::Shaped, &starts, 20).unwrap();
            let whole = Gap::between(s.task_optimum, s.agent);
            let sum = s.mask_gap.success_points
                + s.objective_gap.success_points
                + s.learning_gap.success_points;
            assert!((sum - whole.success_points).abs() < 1e-9, "{s:?}");
            let sum = s.mask_gap.steps + s.objective_gap.steps + s.learning_gap.steps;
            assert!((sum - whole.steps).abs() < 1e-9, "{s:?}");
            assert_eq!(s.objective, "shaped reward, γ 0.99, stationary");
            if noise.is_zero() {
                let mut env =
                    PickPlace::with_noise(task, RewardKind::Shaped, Encoding::Raw, noise).unwrap();
                let mut greedy = Greedy::with_view(&net, critic.view);
                let (mut success, mut steps, mut total) = (0.0, 0.0, 0.0);
                for st in &starts {
                    let e = crate::eval::run_episode_with(
                        &mut env,
                        &mut greedy,
                        st.id,
                        |env| {
                            env.set_state(st.state).unwrap();
                            st.state
                        },
                        20,
                        |_| {},
                    );
                    success += st.weight * f64::from(u8::from(e.success));
                    steps += st.weight * f64::from(e.steps);
                    total += st.weight;
                }
                assert!((s.agent.success_rate - success / total).abs() < 1e-12);
                assert!((s.agent.mean_steps - steps / total).abs() < 1e-12);
            }
        }
    }

    /// By hand: from the better (100 %, 8 steps) to the worse (75 %, 10.5 steps) is 25
    /// percentage points and 2.5 steps (binary fractions, so exact).
    #[test]
    fn a_gap_is_points_lost_and_steps_added() {
        let better = ExactPoint {
            success_rate: 1.0,
            mean_steps: 8.0,
        };
        let worse = ExactPoint {
            success_rate: 0.75,
            mean_steps: 10.5,
        };
        assert_eq!(
            Gap::between(better, worse),
            Gap {
                success_points: 25.0,
                steps: 2.5
            }
        );
    }

    /// By hand from the view's two flags: no mask is every action, a mask the valid ones, a
    /// mask keeping the wait those and the no-op.
    #[test]
    fn the_action_set_is_read_off_the_view() {
        let view = |mask_invalid, keep_wait| AgentView {
            mask_invalid,
            keep_wait,
            ..AgentView::default()
        };
        assert_eq!(action_set(view(false, false)), ActionSet::All);
        assert_eq!(action_set(view(false, true)), ActionSet::All);
        assert_eq!(action_set(view(true, false)), ActionSet::Valid);
        assert_eq!(action_set(view(true, true)), ActionSet::ValidAndWait);
    }

    /// The words for the other branches than the gap test's: sparse reward, potential
    /// shaping named when k > 0, a time-aware objective.
    #[test]
    fn an_objective_is_described_with_its_shaping_and_horizon() {
        let o = Objective {
            reward: RewardKind::Sparse,
            discount: 0.9,
            actions: ActionSet::Valid,
            time_aware: true,
        };
        assert_eq!(
            describe(&o, 0.5),
            "sparse reward + potential shaping 0.5 (the same optimum), γ 0.9, \
             finite-horizon, time-indexed"
        );
    }

    /// Weighted means divide by the total weight: two seeded starts (weight 1 each) with
    /// success 1 and 0 and 4 and 10 expected steps average to 0.5 and 7, by hand.
    #[test]
    fn a_point_is_the_weighted_mean_over_the_starts() {
        let start = |id| Start {
            id,
            state: State::default(),
            weight: 1.0,
        };
        let figures = |p, steps| PolicyFigures {
            success_probability: p,
            expected_steps: steps,
            ..PolicyFigures::default()
        };
        assert_eq!(
            point(
                &[start(1), start(2)],
                &[figures(1.0, 4.0), figures(0.0, 10.0)]
            ),
            ExactPoint {
                success_rate: 0.5,
                mean_steps: 7.0
            }
        );
    }

    fn env_obs(env: &PickPlace) -> usize {
        use crate::env::Env;
        env.obs_len()
    }
}
