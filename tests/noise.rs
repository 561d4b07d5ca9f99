//! Noisy PickPlace through hindsight relabelling: the memory stores observed transitions with
//! the true step's reward and done, and relabelling recomputes both with the pure functions —
//! on a noisy transition exactly as the step computed them when fully observed.

use pickplace_rl::env::pick_place::transition;
use pickplace_rl::env::policy::Policy;
use pickplace_rl::env::{
    Action, Encoding, Env, GoalEnv, Noise, PickPlace, RewardKind, State, Task,
};
use pickplace_rl::replay::hindsight::{HindsightConfig, StateTransition, Strategy, relabel};
use pickplace_rl::seed;
use pickplace_rl::stochastic::Replan;

/// Episodes of the replanning policy (at most 60 steps), as the training loop records them:
/// observation, action, next observation, the step's reward and terminated.
fn episodes(env: &mut PickPlace, count: u64) -> Vec<Vec<StateTransition<State>>> {
    let mut policy = Replan::new(env.task, env.reward);
    (0..count)
        .map(|seed| {
            let mut obs = env.reset(Some(seed));
            policy.reset(env, &obs);
            let mut episode = Vec::new();
            for t in 0..60 {
                let action = policy.act(env, &obs, t);
                let step = env.step(action);
                episode.push(StateTransition {
                    state: obs,
                    action,
                    next: step.state,
                    reward: step.reward,
                    terminated: step.terminated,
                });
                obs = step.state;
                if step.terminated {
                    break;
                }
            }
            episode
        })
        .collect()
}

fn env(noise: &str, reward: RewardKind) -> PickPlace {
    let task = Task::new(2, 6).unwrap();
    PickPlace::with_noise(task, reward, Encoding::Raw, noise.parse::<Noise>().unwrap()).unwrap()
}

/// Fully observed noise: relabelling a successful episode with its final achieved goal (its
/// own desired goal) gives back every transition bit for bit, slips, pushes, failed grasps and
/// noisy moves included; every copy's reward and done are the pure functions of it.
#[test]
fn relabelling_noisy_transitions_recomputes_the_steps_reward_and_done() {
    for reward in [RewardKind::Shaped, RewardKind::Sparse] {
        let mut env = env("grasp=0.2,slip=0.2,move=0.2,push=0.1", reward);
        let mut rng = seed::stream(1, seed::Stream::Hindsight);
        let (mut noisy, mut successes) = (0, 0);
        for episode in episodes(&mut env, 60) {
            noisy += episode
                .iter()
                .filter(|t| t.next != transition(&t.state, Action::from_index(t.action)))
                .count();
            let config = |strategy| HindsightConfig {
                strategy,
                num_goal_samples: 4,
                keep_carried_goals: false,
            };
            if episode.last().unwrap().terminated {
                successes += 1;
                let mut copies = Vec::new();
                relabel(
                    &env,
                    &episode,
                    &config(Strategy::Final),
                    &mut rng,
                    &mut copies,
                );
                assert_eq!(copies.len(), 4 * episode.len());
                for (k, copy) in copies.iter().enumerate() {
                    let original = &episode[k / 4];
                    assert_eq!(
                        copy.reward.to_bits(),
                        original.reward.to_bits(),
                        "{original:?}"
                    );
                    assert_eq!(copy, original);
                }
            }
            let mut copies = Vec::new();
            relabel(
                &env,
                &episode,
                &config(Strategy::Future),
                &mut rng,
                &mut copies,
            );
            for copy in &copies {
                let pure = env.reward(&copy.state, copy.action, &copy.next);
                assert_eq!(copy.reward.to_bits(), pure.to_bits());
                assert_eq!(
                    copy.terminated,
                    env.is_done(&copy.state, copy.action, &copy.next)
                );
                assert_eq!(copy.state.target_pos, copy.next.target_pos);
            }
        }
        assert!(noisy > 50, "the noise acted: {noisy} transitions");
        assert!(successes > 30, "{successes} successes");
    }
}

/// Sensor noise: the memory sees observations only. The step's reward is the true
/// transition's, but relabelled copies are computed on the observed states, like MATLAB's
/// memory, which knows nothing else.
#[test]
fn relabelling_under_sensor_noise_reads_the_observed_transitions() {
    let mut env = env("sensor=0.3,push=0.05", RewardKind::Shaped);
    let mut rng = seed::stream(2, seed::Stream::Hindsight);
    let config = HindsightConfig {
        strategy: Strategy::Episode,
        num_goal_samples: 4,
        keep_carried_goals: false,
    };
    let mut differs = 0;
    for episode in episodes(&mut env, 40) {
        for t in &episode {
            let observed = env.reward(&t.state, t.action, &t.next);
            differs += (observed.to_bits() != t.reward.to_bits()) as usize;
            assert_eq!(
                env.task.check_state(&t.state),
                Ok(()),
                "observations are states"
            );
        }
        let mut copies = Vec::new();
        relabel(&env, &episode, &config, &mut rng, &mut copies);
        for copy in &copies {
            let pure = env.reward(&copy.state, copy.action, &copy.next);
            assert_eq!(copy.reward.to_bits(), pure.to_bits());
            assert_eq!(
                copy.terminated,
                env.is_done(&copy.state, copy.action, &copy.next)
            );
        }
    }
    assert!(
        differs > 0,
        "some observed transitions misreport the true reward"
    );
}
