//! Learning in CI: a small agent must solve the lesson's one-object task on held-out starts.

use pickplace_rl::config::TrainConfig;
use pickplace_rl::error::ConfigError;
use pickplace_rl::eval::{evaluate, holdout_seeds};
use pickplace_rl::policy::Greedy;
use pickplace_rl::run::Agent;
use pickplace_rl::train::train;

/// `fast-1obj` (one-hot 64-64 critic, masking) trains in well under a second and solves
/// ≥ 95 % of 1,000 held-out (1,3) starts for each of three training seeds. (Measured: 100 % for
/// seeds 0–4; see the README's table.)
#[test]
fn fast_1obj_solves_held_out_starts() {
    for seed in 0..3 {
        let mut config = TrainConfig::preset("fast-1obj").unwrap();
        config.seed = seed;
        let outcome = train::<ConfigError>(&config, |_| Ok(())).unwrap();
        let agent = Agent::new(&config, outcome.agent, outcome.episodes);
        let mut env = agent.env();
        let mut policy = Greedy::new(&agent.net, agent.meta.mask_invalid_actions);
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
