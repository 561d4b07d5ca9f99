//! monitor › describe: what the page says about a run besides its records — the stop rule in
//! words, the optimum to read the curves against (V* and a shortest plan's steps, the lines
//! the training-progress plot draws, and a best plan's return), and the lesson's figure of one
//! greedy episode of an agent.

use crate::config::{Criterion, EnvKind, TrainConfig};
use crate::env::{Env, PickPlace};
use crate::eval::{HOLDOUT_SEED_BASE, holdout_seeds, run_episode};
use crate::learner::critic::Critic;
use crate::plan::{Objective, Planner};
use crate::policy::Greedy;

use super::board::{EpisodeFrames, Reference};

/// Held-out starts the figure uses without an evaluator.
const REFERENCE_STARTS: usize = 20;
/// Most states one A* search may hold for the return line (about 8 MB; larger tasks get none).
const REFERENCE_MAX_PLAN_STATES: usize = 200_000;

/// The stop rule in words, e.g. "stop when the evaluation statistic (mean) >= 1.9, checked
/// after each evaluation; else after 3000 episodes".
pub fn stop_rule(config: &TrainConfig) -> String {
    let t = &config.training;
    let v = t.stop_training_value;
    let statistic = config
        .evaluator
        .as_ref()
        .map(|e| format!(" ({:?})", e.evaluation_statistic_type).to_lowercase())
        .unwrap_or_default();
    let what = match t.stop_training_criteria {
        Criterion::None => None,
        Criterion::AverageReward => Some(format!(
            "the average reward over {} episodes >= {v}",
            t.score_averaging_window_length
        )),
        Criterion::EpisodeReward => Some(format!("an episode's reward >= {v}")),
        Criterion::AverageSteps => Some(format!(
            "the average steps over {} episodes >= {v}",
            t.score_averaging_window_length
        )),
        Criterion::GlobalStepCount => Some(format!("the total environment steps >= {v}")),
        Criterion::EpisodeCount => Some(format!("the episode count >= {v}")),
        Criterion::EvaluationStatistic => Some(format!(
            "the evaluation statistic{statistic} >= {v}, checked after each evaluation"
        )),
        Criterion::SuccessRate => Some(format!(
            "the evaluation success rate >= {v}, checked after each evaluation"
        )),
    };
    let limit = format!("after {} episodes", t.max_episodes);
    match what {
        Some(w) => format!("stop when {w}; else {limit}"),
        None => format!("stop {limit}"),
    }
}

/// The starts the reference lines and the figure use: the evaluator's seeds (at most
/// [`REFERENCE_STARTS`]), else as many held-out seeds; and how to name them.
fn reference_seeds(config: &TrainConfig) -> (Vec<u64>, String) {
    match &config.evaluator {
        Some(ev) => {
            let all = ev.seeds();
            let seeds: Vec<u64> = all.iter().copied().take(REFERENCE_STARTS).collect();
            let what = if seeds.len() == all.len() {
                format!("the evaluator's {} starts", seeds.len())
            } else {
                format!("the first {} of the evaluator's starts", seeds.len())
            };
            (seeds, what)
        }
        None => (
            holdout_seeds(None, REFERENCE_STARTS),
            format!("{REFERENCE_STARTS} held-out starts (seeds {HOLDOUT_SEED_BASE}..)"),
        ),
    }
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// The optimum the page draws its dashed lines at (PickPlace only): the lines of the
/// training-progress plot — mean V*(s₀) over the training starts at the run's discount (what
/// Episode Q0 estimates) and the mean steps of shortest plans over the evaluator's starts
/// (`optimum::reference`, the same numbers) — and the mean return of best-return plans over
/// the evaluator's starts (the evaluator's mean reward at best), which only the page shows.
pub fn reference(config: &TrainConfig) -> Option<Reference> {
    if config.env.kind != EnvKind::PickPlace {
        return None;
    }
    let lines = crate::optimum::reference::reference(config);
    let mut starts = Vec::new();
    if let Some(line) = &lines.v_star {
        starts.push(line.label.clone());
    }
    if let Some(line) = &lines.mean_steps {
        starts.push(line.label.clone());
    }
    Some(Reference {
        v_star_mean: lines.v_star.map(|l| l.value),
        optimal_mean_steps: lines.mean_steps.map(|l| l.value),
        optimal_mean_return: optimal_mean_return(config),
        starts: starts.join("; "),
    })
}

/// The mean return of best-return plans over the evaluator's starts; `None` without an
/// evaluator, or when a search outgrows [`REFERENCE_MAX_PLAN_STATES`].
fn optimal_mean_return(config: &TrainConfig) -> Option<f64> {
    let task = config.task().ok()?;
    let seeds = config.evaluator.as_ref()?.seeds();
    let mut env = PickPlace::new(task, config.env.reward, config.env.encoding);
    let planner = Planner {
        max_states: REFERENCE_MAX_PLAN_STATES,
        ..Planner::new(task, config.env.reward)
    };
    let returns = seeds
        .iter()
        .map(|&seed| {
            let plan = planner
                .plan(&env.reset(Some(seed)), Objective::Return)
                .ok()?;
            Some(plan.total_return())
        })
        .collect::<Option<Vec<f64>>>()?;
    mean(&returns)
}

/// One greedy episode of `net` from the evaluator's first start (PickPlace only), as frames
/// for the lesson's figure — what the agent evaluated after `after_episode` does.
pub fn greedy_frames(
    config: &TrainConfig,
    net: &Critic,
    after_episode: u64,
) -> Option<EpisodeFrames> {
    if config.env.kind != EnvKind::PickPlace {
        return None;
    }
    let task = config.task().ok()?;
    let mut env = PickPlace::new(task, config.env.reward, config.env.encoding);
    if net.inputs() != env.obs_len() || net.outputs() != env.num_actions() {
        return None;
    }
    let seed = reference_seeds(config).0[0];
    let mut policy = Greedy::with_view(net, config.agent_view());
    let start = env.reset(Some(seed));
    let mut frames = EpisodeFrames {
        objects: task.objects(),
        locations: task.locations(),
        seed,
        after_episode,
        states: vec![task.state_vec(&start)],
        actions: Vec::new(),
        rewards: Vec::new(),
        success: false,
    };
    let result = run_episode(
        &mut env,
        &mut policy,
        seed,
        config.training.max_steps_per_episode,
        |info| {
            frames.states.push(task.state_vec(&info.step.state));
            frames.actions.push(info.action + 1);
            frames.rewards.push(info.step.reward);
        },
    );
    frames.success = result.success;
    Some(frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::qnet::Mlp;
    use crate::seed;

    #[test]
    fn the_stop_rule_names_criterion_value_and_limit() {
        let c = TrainConfig::preset("lesson-2obj-her").unwrap();
        assert_eq!(
            stop_rule(&c),
            "stop when the evaluation statistic (mean) >= 1.9, checked after each evaluation; \
             else after 3000 episodes"
        );
        let mut c = TrainConfig::preset("fast-1obj").unwrap();
        c.training.stop_training_criteria = Criterion::None;
        assert_eq!(
            stop_rule(&c),
            format!("stop after {} episodes", c.training.max_episodes)
        );
    }

    /// Reference values from the planner's own tests (src/plan.rs), derived by hand from the
    /// lesson's reward: on (1,3) every start needs 4 steps and returns −1.0 (−1.5, −1, −0.5,
    /// +2), and V* at γ = 0.99 is −1.5 − 0.99·1 − 0.9801·0.5 + 0.970299·2 = −1.039452.
    #[test]
    fn the_reference_on_one_object_is_the_hand_derived_optimum() {
        let mut c = TrainConfig::preset("lesson-1obj-dqn").unwrap();
        c.agent.discount_factor = 0.99;
        let r = reference(&c).unwrap();
        assert_eq!(r.optimal_mean_steps, Some(4.0));
        assert!((r.optimal_mean_return.unwrap() - -1.0).abs() < 1e-12);
        assert!((r.v_star_mean.unwrap() - -1.039452).abs() < 1e-9, "{r:?}");
        assert!(
            r.starts.contains("mean over all 12 starts, exact")
                && r.starts.contains("mean over the evaluator's 10 starts"),
            "{}",
            r.starts
        );

        let mut bits = c.clone();
        bits.env.kind = EnvKind::BitFlip;
        assert_eq!(reference(&bits), None);
    }

    #[test]
    fn greedy_frames_replay_the_environment() {
        let c = TrainConfig::preset("fast-1obj").unwrap();
        let task = c.task().unwrap();
        let sizes = [c.env.encoding.len(task), 8, task.num_actions()];
        let net = Critic::from(Mlp::new(&sizes, &mut seed::stream(3, seed::Stream::Init)));
        let f = greedy_frames(&c, &net, 7).unwrap();
        assert_eq!(f.seed, c.evaluator.as_ref().unwrap().seeds()[0]);
        assert_eq!(f.after_episode, 7);
        assert_eq!(f.states.len(), f.actions.len() + 1);
        assert_eq!(f.rewards.len(), f.actions.len());
        assert!(
            !f.actions.is_empty() && f.actions.len() <= c.training.max_steps_per_episode as usize
        );
        // Each frame is the lesson's transition of the one before, with its reward.
        let mut env = PickPlace::new(task, c.env.reward, c.env.encoding);
        let mut s = env.reset(Some(f.seed));
        assert_eq!(task.state_vec(&s), f.states[0]);
        for (k, &a) in f.actions.iter().enumerate() {
            let step = env.step(a - 1);
            assert_eq!(task.state_vec(&step.state), f.states[k + 1]);
            assert_eq!(step.reward.to_bits(), f.rewards[k].to_bits());
            s = step.state;
        }
        assert_eq!(f.success, s.misplaced() == 0);
        // A network of another shape gets no figure rather than a panic.
        let other = Critic::from(Mlp::new(
            &[3, 4, 2],
            &mut seed::stream(3, seed::Stream::Init),
        ));
        assert_eq!(greedy_frames(&c, &other, 7), None);
    }
}
