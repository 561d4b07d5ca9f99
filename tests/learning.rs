//! Learning in CI: a small agent must solve the lesson's one-object task on held-out starts.

use pickplace_rl::config::TrainConfig;
use pickplace_rl::error::ConfigError;
use pickplace_rl::eval::{evaluate, holdout_seeds};
use pickplace_rl::policy::Greedy;
use pickplace_rl::run::Agent;
use pickplace_rl::train::{StopFlag, train};

/// `fast-1obj` (one-hot 64-64 critic, masking) trains in well under a second and solves
/// ≥ 95 % of 1,000 held-out (1,3) starts for each of three training seeds. (Measured: 100 % for
/// seeds 0–4; see the README's table.)
#[test]
fn fast_1obj_solves_held_out_starts() {
    for seed in 0..3 {
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.seed = seed;
        let outcome = train::<ConfigError>(&config, &StopFlag::new(), |_| Ok(())).unwrap();
        let agent = Agent::new(&config, outcome.agent, outcome.episodes);
        let mut env = agent.pick_place().unwrap();
        let mut policy = Greedy::new(&agent.net, agent.mask_invalid_actions());
        let s = evaluate(&mut env, &mut policy, &holdout_seeds(None, 1000), 20);
        assert!(
            s.success_rate >= 0.95,
            "seed {seed}: success {}",
            s.success_rate
        );
        // Every (1,3) start needs exactly 4 steps: move, pick, move, place.
        assert!(
            s.mean_steps_success < 4.5,
            "seed {seed}: {} steps",
            s.mean_steps_success
        );
    }
}

/// The HER paper's claim in small: on 8-bit flipping, DQN + HER (future, k = 4) solves most
/// random starts within the same budget in which plain DQN solves few. (Measured with this
/// budget: see the README's bit-flip table for the full curve.)
#[test]
fn hindsight_solves_bit_flip_where_plain_dqn_does_worse() {
    use pickplace_rl::config::bit_flip;
    use pickplace_rl::env::BitFlip;
    let success = |hindsight: bool| {
        let mut config = bit_flip(8, hindsight).unwrap();
        config.agent.hidden = vec![64];
        config.agent.mini_batch_size = 32;
        config.training.max_episodes = 600;
        config.evaluator = None;
        let outcome = train::<ConfigError>(&config, &StopFlag::new(), |_| Ok(())).unwrap();
        let mut env = BitFlip::new(8).unwrap();
        let mut policy = Greedy::new(&outcome.agent, false);
        evaluate(&mut env, &mut policy, &holdout_seeds(None, 500), 8).success_rate
    };
    let (her, dqn) = (success(true), success(false));
    eprintln!("bit-flip 8: DQN + HER {her}, DQN {dqn}");
    assert!(her >= 0.9, "DQN + HER: {her}");
    assert!(dqn + 0.2 < her, "DQN {dqn} vs DQN + HER {her}");
}

/// The object-centric critic (`agent.critic = "entity"`) trains through the same loop, saves
/// and loads as a format-3 checkpoint with its tensors named by its parts, and the loaded agent
/// acts as the trained one: `fast-1obj`'s learner on the entity encoding solves ≥ 95 % of 1,000
/// held-out (1,3) starts in the optimal 4 steps, and the same parameters read a (1,5) task
/// (a size they never saw) without error. (Measured: 100 % in 4.00 steps, seed 0.)
#[test]
fn the_entity_critic_trains_saves_and_loads() {
    use pickplace_rl::env::Encoding;
    use pickplace_rl::learner::critic::Critic;
    let mut config = TrainConfig::preset("fast-1obj").unwrap();
    config.env.encoding = Encoding::Entity;
    config.agent.critic = pickplace_rl::config::CriticKind::Entity;
    config.validate().unwrap();
    let outcome = train::<ConfigError>(&config, &StopFlag::new(), |_| Ok(())).unwrap();
    assert!(matches!(outcome.agent, Critic::Entity(_)));
    let dir = tempfile::tempdir().unwrap();
    Agent::new(&config, outcome.agent.clone(), outcome.episodes)
        .save(dir.path())
        .unwrap();
    let agent = Agent::load(dir.path()).unwrap();
    assert_eq!(agent.net, outcome.agent);
    assert_eq!(
        (agent.meta.format, agent.meta.critic.as_str()),
        (3, "entity")
    );
    let json = std::fs::read_to_string(dir.path().join("agent.json")).unwrap();
    assert!(json.contains("\"critic\": \"entity\""), "{json}");
    let mut env = agent.pick_place().unwrap();
    let mut policy = Greedy::new(&agent.net, agent.mask_invalid_actions());
    let s = evaluate(&mut env, &mut policy, &holdout_seeds(None, 1000), 20);
    assert!(s.success_rate >= 0.95, "success {}", s.success_rate);
    assert!(s.mean_steps_success < 4.5, "{} steps", s.mean_steps_success);
    // The same parameters on five locations.
    let wider = agent.net.with_locations(5).unwrap();
    let task = pickplace_rl::env::Task::new(1, 5).unwrap();
    let mut env5 = pickplace_rl::env::PickPlace::new(task, config.env.reward, Encoding::Entity);
    let mut policy = Greedy::new(&wider, true);
    let s = evaluate(&mut env5, &mut policy, &holdout_seeds(None, 100), 20);
    assert!(s.mean_steps.is_finite());
}
