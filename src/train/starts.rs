//! train › starts: the greedy agent evaluated exactly during training (`stochastic`'s
//! recursion over every reachable state), for an exact evaluator and for start prioritisation by
//! exact regret — Prioritized Level Replay (Jiang et al., 2021) with each start's regret
//! computed instead of estimated: the optimum of the agent's own objective is known per start,
//! and so is the greedy agent's value, so training can start more often where the agent is
//! furthest from its optimum.

use rand::Rng as _;
use rustc_hash::FxHashMap as HashMap;
use serde::{Deserialize, Serialize};

use crate::config::{MAX_PRIORITIZED_STARTS, StartPrioritization, Statistic, TrainConfig};
use crate::env::pick_place::{PickPlace, State};
use crate::error::{CheckpointError, ConfigError};
use crate::learner::critic::Critic;
use crate::policy::{AgentView, Greedy, Policy as _};
use crate::seed::{self, Stream};
use crate::stochastic::{ActionSet, Objective, PolicyFigures, SolveError, StochasticSolver};

/// A run's greedy agent evaluated exactly: the lesson's task of its config (encoding, reward,
/// fully observed noise), the agent's view, the step limit.
#[derive(Clone, Debug)]
pub struct ExactGreedy {
    /// The task, for the agent's encoding.
    env: PickPlace,
    solver: StochasticSolver,
    view: AgentView,
    horizon: u32,
}

impl ExactGreedy {
    /// The exact evaluation of `config`'s agents; `field` names the config part that asked
    /// for it in the error when the solver refuses the task.
    pub fn for_config(config: &TrainConfig, field: &'static str) -> Result<Self, ConfigError> {
        let env = config.env.pick_place()?;
        let solver = StochasticSolver::new(env.task, env.noise().clone(), env.reward)
            .map_err(|e| too_large(field, e.to_string()))?;
        Ok(ExactGreedy {
            env,
            solver,
            view: config.agent_view(),
            horizon: config.training.max_steps_per_episode,
        })
    }

    /// The start of the reset seed `seed` (the environment's draw; fully observed, so the
    /// observation is the state).
    pub fn start_of(&self, seed: u64) -> State {
        use crate::env::Env as _;
        self.env.clone().reset(Some(seed))
    }

    /// The exact figures of the greedy agent of `net` (its encoding, mask and step input)
    /// from each of `starts` within the step limit, its return discounted by `gamma`.
    pub fn figures(
        &self,
        net: &Critic,
        starts: &[State],
        gamma: Option<f64>,
    ) -> Result<Vec<PolicyFigures>, SolveError> {
        let mut greedy = Greedy::with_view(net, self.view);
        let stationary = self.view.time_limit.is_none();
        let mut memo: HashMap<State, usize> = HashMap::default();
        let env = &self.env;
        self.solver
            .evaluate_policy(starts, self.horizon, gamma, &mut |s, t| {
                if stationary {
                    *memo.entry(*s).or_insert_with(|| greedy.act(env, s, t))
                } else {
                    greedy.act(env, s, t)
                }
            })
    }
}

/// The evaluator of a run with `evaluator.exact`: its starts (those of its reset seeds) and the
/// exact evaluation of the greedy agent from them.
#[derive(Clone, Debug)]
pub struct ExactEvaluator {
    exact: ExactGreedy,
    starts: Vec<State>,
}

/// An exact evaluation's figures, as the evaluation record takes them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExactEvaluation {
    /// Mean over the starts of the success probability within the step limit.
    pub success_rate: f64,
    /// Mean over the starts of E[min(τ, T)].
    pub mean_steps: f64,
    /// Mean over the starts of the expected return.
    pub mean_reward: f64,
    /// The evaluator's statistic of the starts' expected returns.
    pub statistic: f64,
}

impl ExactEvaluator {
    /// The exact evaluator of `config`'s run, if its evaluator asks for one.
    pub fn for_config(config: &TrainConfig) -> Result<Option<ExactEvaluator>, ConfigError> {
        let Some(ev) = config.evaluator.as_ref().filter(|ev| ev.exact) else {
            return Ok(None);
        };
        let exact = ExactGreedy::for_config(config, "evaluator.exact")?;
        let starts: Vec<State> = ev.seeds().into_iter().map(|s| exact.start_of(s)).collect();
        // The tables are built once here, so that a task too large is a config error.
        exact
            .figures(&Critic::zeros(&config.critic_spec()?), &starts, None)
            .map_err(|e| too_large("evaluator.exact", e.to_string()))?;
        Ok(Some(ExactEvaluator { exact, starts }))
    }

    /// The greedy agent of `net` evaluated exactly from every start of the evaluator.
    pub fn evaluate(&self, net: &Critic, statistic: Statistic) -> ExactEvaluation {
        let figures = self
            .exact
            .figures(net, &self.starts, None)
            .expect("the tables fit: for_config built the same ones");
        let n = figures.len() as f64;
        let mean = |f: fn(&PolicyFigures) -> f64| figures.iter().map(f).sum::<f64>() / n;
        let returns: Vec<f64> = figures.iter().map(|f| f.expected_return).collect();
        ExactEvaluation {
            success_rate: mean(|f| f.success_probability),
            mean_steps: mean(|f| f.expected_steps),
            mean_reward: mean(|f| f.expected_return),
            statistic: statistic.of(&returns),
        }
    }
}

/// The config error of an exact evaluation whose tables do not fit.
fn too_large(field: &'static str, detail: String) -> ConfigError {
    ConfigError::Invalid {
        field,
        value: "set".into(),
        expected: format!("a task whose exact tables fit ({detail})"),
    }
}

/// What a training state keeps of a prioritiser: its generator and the regrets of the last
/// refresh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredStarts {
    /// The generator of the replay decisions and draws.
    pub rng: seed::Rng,
    /// Each start's regret at the last refresh, in the reset law's order (empty before the
    /// first refresh).
    pub regrets: Vec<f64>,
}

/// The starts of a run's reset law, their exact regrets and the draws among them.
#[derive(Clone, Debug)]
pub struct StartPrioritizer {
    settings: StartPrioritization,
    exact: ExactGreedy,
    /// The agent's discount.
    discount: f64,
    /// Every start of the reset law.
    pool: Vec<State>,
    /// The objective's optimal value (expected discounted return within the horizon) per start.
    optimum: Vec<f64>,
    /// Running sums of the regrets (for the draws).
    cumulative: Vec<f64>,
    state: StoredStarts,
}

impl StartPrioritizer {
    /// The prioritiser of `config`'s run, if it asks for one (`[training.start_prioritization]`):
    /// every start of its reset law and its objective's exact optimal value from each, or a
    /// config error when the tables do not fit.
    pub fn for_config(config: &TrainConfig) -> Result<Option<StartPrioritizer>, ConfigError> {
        let Some(settings) = config.training.start_prioritization else {
            return Ok(None);
        };
        let field = "training.start_prioritization";
        let exact = ExactGreedy::for_config(config, field)?;
        let pool: Vec<State> = exact
            .env
            .task
            .starts(MAX_PRIORITIZED_STARTS)
            .ok_or_else(|| too_large(field, format!("more than {MAX_PRIORITIZED_STARTS} starts")))?
            .into_iter()
            .map(|(s, _)| s)
            .collect();
        let objective = Objective {
            reward: exact.env.reward,
            discount: config.agent.discount_factor,
            actions: ActionSet::of_view(exact.view),
            time_aware: config.agent.time_aware,
        };
        let optimum = exact
            .solver
            .objective_optimum(&pool, exact.horizon, &objective)
            .map_err(|e| too_large(field, e.to_string()))?
            .iter()
            .map(|f| f.expected_discounted_return)
            .collect();
        Ok(Some(StartPrioritizer {
            settings,
            discount: objective.discount,
            exact,
            pool,
            optimum,
            cumulative: Vec::new(),
            state: StoredStarts {
                rng: seed::stream(config.seed, Stream::Starts),
                regrets: Vec::new(),
            },
        }))
    }

    /// The starts of the reset law, in its order.
    pub fn pool(&self) -> &[State] {
        &self.pool
    }

    /// The regrets of the last refresh (empty before the first).
    pub fn regrets(&self) -> &[f64] {
        &self.state.regrets
    }

    /// Whether a refresh is due after `episode`.
    pub fn due(&self, episode: u64) -> bool {
        episode.is_multiple_of(self.settings.refresh_every)
    }

    /// Evaluates the greedy agent of `net` exactly from every start (its encoding, mask and own
    /// discount) and takes each start's regret: the objective's optimal value minus the agent's,
    /// at least 0 (a stationary optimum can fall a rounding or a truncation short of a policy
    /// within the horizon).
    pub fn refresh(&mut self, net: &Critic) {
        let figures = self
            .exact
            .figures(net, &self.pool, Some(self.discount))
            .expect("the tables fit: for_config built the same ones");
        self.state.regrets = figures
            .iter()
            .zip(&self.optimum)
            .map(|(f, opt)| (opt - f.expected_discounted_return).max(0.0))
            .collect();
        self.sums();
    }

    fn sums(&mut self) {
        let mut total = 0.0;
        self.cumulative = self
            .state
            .regrets
            .iter()
            .map(|r| {
                total += r;
                total
            })
            .collect();
    }

    /// The start of the next episode: with probability ρ one drawn in proportion to its regret,
    /// else `None` (a fresh draw of the reset law; always before the first refresh, or when no
    /// start has regret). One decision per episode, from the prioritiser's own stream.
    pub fn choose(&mut self) -> Option<State> {
        let rng = &mut self.state.rng;
        if rng.random::<f64>() >= self.settings.replay_probability {
            return None;
        }
        let total = *self.cumulative.last()?;
        if total <= 0.0 {
            return None;
        }
        let u = rng.random::<f64>() * total;
        let i = self.cumulative.partition_point(|&c| c <= u);
        Some(self.pool[i.min(self.pool.len() - 1)])
    }

    /// The state a training checkpoint keeps.
    pub fn stored(&self) -> &StoredStarts {
        &self.state
    }

    /// Puts back a stored state; an error when it cannot be this run's (regrets of another
    /// count, or not finite and non-negative).
    pub fn restore(&mut self, stored: StoredStarts) -> Result<(), CheckpointError> {
        let bad = |detail: String| CheckpointError::Mismatch {
            path: "the training state".into(),
            detail,
        };
        let n = stored.regrets.len();
        if n != 0 && n != self.pool.len() {
            return Err(bad(format!(
                "it holds {n} start regrets, expected 0 or the reset law's {} starts",
                self.pool.len()
            )));
        }
        if let Some(r) = stored
            .regrets
            .iter()
            .find(|r| !(r.is_finite() && **r >= 0.0))
        {
            return Err(bad(format!(
                "it holds the start regret {r}, expected a finite value of at least 0"
            )));
        }
        self.state = stored;
        self.sums();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> TrainConfig {
        let mut c = TrainConfig::preset("fast-1obj").unwrap();
        c.training.start_prioritization = Some(StartPrioritization {
            replay_probability: 1.0,
            refresh_every: 1,
        });
        c
    }

    /// An untrained agent has regret on most of (1,3)'s 12 starts; after a refresh every
    /// replayed start is one with regret, drawn about in proportion to it (4,000 draws, within
    /// 3 points of each start's share); a start of no regret is never drawn.
    #[test]
    fn draws_follow_the_exact_regrets() {
        let c = config();
        let mut p = StartPrioritizer::for_config(&c).unwrap().unwrap();
        assert_eq!(p.pool().len(), 12);
        assert_eq!(p.choose(), None, "no regrets before the first refresh");
        let net = Critic::new(
            &c.critic_spec().unwrap(),
            &mut seed::stream(5, Stream::Init),
        );
        p.refresh(&net);
        let regrets = p.regrets().to_vec();
        let total: f64 = regrets.iter().sum();
        assert!(total > 0.0, "{regrets:?}");
        let mut counts = [0usize; 12];
        for _ in 0..4000 {
            let s = p.choose().expect("ρ = 1 and some regret");
            counts[p.pool().iter().position(|x| *x == s).unwrap()] += 1;
        }
        for (i, (&c, &r)) in counts.iter().zip(&regrets).enumerate() {
            if r == 0.0 {
                assert_eq!(c, 0, "start {i} has no regret");
            }
            assert!(
                (c as f64 / 4000.0 - r / total).abs() < 0.03,
                "start {i}: {c} draws, regret share {}",
                r / total
            );
        }
    }

    /// A stored state restores to the same draws; one with regrets of another count, or a NaN
    /// regret, is refused by name.
    #[test]
    fn a_stored_state_restores_and_a_foreign_one_is_refused() {
        let c = config();
        let mut p = StartPrioritizer::for_config(&c).unwrap().unwrap();
        let net = Critic::zeros(&c.critic_spec().unwrap());
        p.refresh(&net);
        let stored = p.stored().clone();
        let mut q = StartPrioritizer::for_config(&c).unwrap().unwrap();
        q.restore(stored.clone()).unwrap();
        assert_eq!(q.choose(), p.choose());
        let e = q
            .restore(StoredStarts {
                regrets: vec![1.0; 5],
                ..stored.clone()
            })
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("5 start regrets, expected 0 or the reset law's 12"),
            "{e}"
        );
        let mut nan = stored;
        nan.regrets[0] = f64::NAN;
        let e = q.restore(nan).unwrap_err().to_string();
        assert!(e.contains("start regret NaN"), "{e}");
    }
}
