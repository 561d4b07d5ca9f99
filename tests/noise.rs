//! Noisy PickPlace through hindsight relabelling: the memory stores observed transitions with
//! the true step's reward and done, and relabelling recomputes both with the pure functions —
//! on a noisy transition exactly as the step computed them when fully observed.

mod common;

use common::pickplace;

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
                    t,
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

// ---- `pickplace eval` under noise, through the binary ----

fn json(args: &[&str]) -> serde_json::Value {
    let o = pickplace(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn f(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

/// By hand, (1,3) with grasp failure p = 1/2 and T = 10: from every start the plan is move to
/// the object, pick until it holds (G picks, G ~ Geometric(1/2)), move to the target, place, so
/// τ = 3 + G and success needs G ≤ 7: probability 1 − 2⁻⁷ = 0.9921875; E[min(τ, 10)] = 3 +
/// Σ_{j<7} 2⁻ʲ = 4.984375. Rewards: move −1.5, each pick −1, move −0.5, place +2, so a success
/// returns −G; G = 8 leaves one step to move to the target (−0.5): −10; G ≥ 9 (probability
/// 2⁻⁸) spends the rest picking (the best return once success is out of reach): −1.5 − 9 =
/// −10.5. E[return] = −Σ_{g≤7} g·2⁻ᵍ − 10·2⁻⁸ − 10.5·2⁻⁸ = −(247 + 5 + 5.25)/128.
#[test]
fn eval_gives_the_optimal_policys_exact_figures_by_hand() {
    let v = json(&[
        "eval",
        "--policy",
        "optimal",
        "--objects",
        "1",
        "--locations",
        "3",
        "--noise",
        "grasp=0.5",
        "--all-starts",
        "--max-steps",
        "10",
        "--json",
        "--per-start",
    ]);
    assert_eq!(v["exact"], true);
    assert_eq!(v["episodes"], 12);
    assert_eq!(v["upper_bound"], false);
    assert!((f(&v, "success_rate") - 0.9921875).abs() < 1e-12, "{v}");
    assert!((f(&v, "mean_steps") - 4.984375).abs() < 1e-12, "{v}");
    assert!((f(&v, "mean_return") + 257.25 / 128.0).abs() < 1e-12, "{v}");
    let starts = v["starts"].as_array().unwrap();
    assert_eq!(starts.len(), 12);
    let weights: f64 = starts.iter().map(|s| f(s, "weight")).sum();
    assert!((weights - 1.0).abs() < 1e-12);
    for s in starts {
        assert!((f(s, "expected_steps") - 4.984375).abs() < 1e-12, "{s}");
    }
}

/// An agent's exact figures and gap split, by hand: the fast-1obj fixture agent (optimal on
/// every (1,3) start without noise) under grasp failure 1/2 with T = 10 picks again after a
/// failed pick — the state it fails into is the one it picked from — so it is the optimal
/// policy of the test above: success 1 − 2⁻⁷, E[min(τ, 10)] = 4.984375, every gap zero; an
/// agent evaluated under sensor noise has no exact figures, and says why.
#[test]
fn eval_gives_an_agents_exact_figures_and_gap_split_by_hand() {
    let agent = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/runs/format1-94d868a-fast-1obj"
    );
    let v = json(&[
        "eval",
        "--agent",
        agent,
        "--noise",
        "grasp=0.5",
        "--all-starts",
        "--max-steps",
        "10",
        "--json",
    ]);
    let x = &v["exact"];
    assert_eq!(x["starts"], 12, "{v}");
    assert_eq!(x["actions"], "valid");
    assert_eq!(x["objective"], "shaped reward, γ 0.99, stationary");
    for who in [
        "agent",
        "objective_optimum",
        "optimum_over_actions",
        "task_optimum",
    ] {
        assert!(
            (f(&x[who], "success_rate") - 0.9921875).abs() < 1e-12,
            "{who}: {x}"
        );
        assert!(
            (f(&x[who], "mean_steps") - 4.984375).abs() < 1e-12,
            "{who}: {x}"
        );
    }
    for gap in ["mask_gap", "objective_gap", "learning_gap"] {
        assert!(f(&x[gap], "success_points").abs() < 1e-9, "{gap}: {x}");
        assert!(f(&x[gap], "steps").abs() < 1e-9, "{gap}: {x}");
    }
    let v = json(&[
        "eval",
        "--agent",
        agent,
        "--noise",
        "sensor=0.2",
        "--episodes",
        "20",
        "--json",
    ]);
    assert!(v["exact"].is_null(), "{v}");
    assert!(
        v["exact_unavailable"]
            .as_str()
            .unwrap()
            .contains("sensor noise"),
        "{v}"
    );
}

/// The open loop under grasp failure 1/2 on (1,3) succeeds exactly when its one pick does: a
/// success probability of 1/2 per start, here sampled on 2,000 held-out starts (within 4
/// standard errors, 4·√(1/4/2000) ≈ 0.045); the reference is the stochastic optimum's exact
/// figures (above, T = 10), and the gap is mean steps ÷ its expected steps.
#[test]
fn eval_samples_a_planner_under_noise_against_the_stochastic_optimum() {
    let v = json(&[
        "eval",
        "--policy",
        "open-loop",
        "--objects",
        "1",
        "--locations",
        "3",
        "--noise",
        "grasp=0.5",
        "--episodes",
        "2000",
        "--max-steps",
        "10",
        "--json",
    ]);
    assert!((f(&v, "success_rate") - 0.5).abs() < 0.045, "{v}");
    assert!((f(&v, "optimal_success_probability") - 0.9921875).abs() < 1e-12);
    assert!((f(&v, "optimal_mean_steps") - 4.984375).abs() < 1e-12);
    assert!((f(&v, "optimality_gap") - f(&v, "mean_steps") / 4.984375).abs() < 1e-12);
    assert!((f(&v, "success_ratio") - f(&v, "success_rate") / 0.9921875).abs() < 1e-12);
    assert_eq!(v["replans_per_episode"], 0.0);
    assert_eq!(v["noise"], "grasp=0.5");
    assert!(f(&v, "us_per_decision") > 0.0);
    // The same seeds give the same episodes.
    let again = json(&[
        "eval",
        "--policy",
        "open-loop",
        "--objects",
        "1",
        "--locations",
        "3",
        "--noise",
        "grasp=0.5",
        "--episodes",
        "2000",
        "--max-steps",
        "10",
        "--json",
    ]);
    assert_eq!(v["mean_return"], again["mean_return"]);
    // Replanning picks again after a failed grasp: as good as the optimum here.
    let r = json(&[
        "eval",
        "--policy",
        "replan",
        "--objects",
        "1",
        "--locations",
        "3",
        "--noise",
        "grasp=0.5",
        "--episodes",
        "2000",
        "--max-steps",
        "10",
        "--json",
    ]);
    assert!(f(&r, "replans_per_episode") > 0.5, "{r}");
    assert!((f(&r, "success_rate") - 0.9921875).abs() < 0.01, "{r}");
}

/// Under sensor noise the optimum is the fully observed one, labelled an upper bound; a task
/// too large for exact optimisation is refused for the optimal policy (exit 2, naming the
/// sizes: (4,12) under mixed noise) and evaluated without a reference for the others.
#[test]
fn eval_labels_the_upper_bound_and_refuses_too_large_tables() {
    let v = json(&[
        "eval",
        "--policy",
        "optimal",
        "--objects",
        "1",
        "--locations",
        "3",
        "--noise",
        "grasp=0.2,sensor=0.2",
        "--all-starts",
        "--json",
    ]);
    assert_eq!(v["upper_bound"], true);
    let text = pickplace(&[
        "eval",
        "--policy",
        "replan",
        "--objects",
        "1",
        "--locations",
        "3",
        "--noise",
        "grasp=0.2,sensor=0.2",
        "--episodes",
        "50",
    ]);
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(text.contains("an upper bound under sensor noise"), "{text}");
    let o = pickplace(&[
        "eval",
        "--policy",
        "optimal",
        "--objects",
        "4",
        "--locations",
        "12",
        "--noise",
        "grasp=0.1,slip=0.05,move=0.1,push=0.02",
        "--episodes",
        "5",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("(4,12) task") && err.contains("--max-transitions"),
        "{err}"
    );
    let v = json(&[
        "eval",
        "--policy",
        "replan",
        "--objects",
        "4",
        "--locations",
        "12",
        "--noise",
        "grasp=0.1,slip=0.05,move=0.1,push=0.02",
        "--episodes",
        "5",
        "--json",
    ]);
    assert!(
        v["reference"].as_str().unwrap().starts_with("none: "),
        "{v}"
    );
    assert!(v.get("optimality_gap").is_none());
}

/// An agent trained with noise is evaluated under its noise against the stochastic optimum
/// (Q0 against V* of the true start), and with `--noise none` as before noise existed.
#[test]
fn eval_runs_a_noisy_agent_under_its_noise() {
    let dir = std::env::temp_dir().join(format!("pickplace-noise-agent-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("noisy.toml");
    std::fs::write(
        &config,
        "name = \"noisy-test\"\n[env]\nobjects = 1\nlocations = 3\nencoding = \"one-hot\"\n\
         [env.noise]\ngrasp = 0.2\n[agent]\nhidden = [32, 32]\nmask_invalid_actions = true\n\
         [training]\nmax_episodes = 30\nmax_steps_per_episode = 20\n",
    )
    .unwrap();
    let run = dir.join("run");
    let o = pickplace(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--quiet",
        "--holdout",
        "10",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let agent = run.to_str().unwrap();
    let v = json(&["eval", "--agent", agent, "--episodes", "100", "--json"]);
    assert_eq!(v["noise"], "grasp=0.2");
    assert_eq!(v["max_steps"], 20);
    let p = f(&v, "optimal_success_probability");
    assert!(p > 0.99 && p < 1.0, "{v}");
    assert!(
        (f(&v, "optimality_gap") - f(&v, "mean_steps") / f(&v, "optimal_mean_steps")).abs() < 1e-12
    );
    assert!(
        v["q0_mean"].is_number() && v["v_star_mean"].is_number(),
        "{v}"
    );
    let clean = json(&[
        "eval",
        "--agent",
        agent,
        "--episodes",
        "100",
        "--noise",
        "none",
        "--json",
    ]);
    assert!(clean.get("noise").is_none() && clean.get("optimal_share").is_some());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `plan --noise`: the optimal policy's first action (lesson numbering) and figures. By hand
/// on (1,3), arm 1, object 2, target 3, grasp 1/2, T = 10: move to 2 (action 4) first, success
/// 1 − 2⁻⁷, E[steps] 4.984375 and E[return] −257.25/128 (see above); V* under γ = 0.9 from
/// V_carry = −0.5 + 2γ, V_pick = (−1 + γ/2·V_carry)/(1 − γ/2), V* = −1.5 + γ·V_pick.
#[test]
fn plan_under_noise_gives_the_first_action_and_the_exact_figures() {
    let v = json(&[
        "plan",
        "--objects",
        "1",
        "--locations",
        "3",
        "--state",
        "1,0,2,3",
        "--noise",
        "grasp=0.5",
        "--max-steps",
        "10",
        "--discount",
        "0.9",
        "--json",
    ]);
    assert_eq!(v["first_action"], 4);
    assert!((f(&v, "success_probability") - 0.9921875).abs() < 1e-12);
    assert!((f(&v, "expected_steps") - 4.984375).abs() < 1e-12);
    assert!((f(&v, "expected_return") + 257.25 / 128.0).abs() < 1e-12);
    let gamma = 0.9;
    let carry = -0.5 + 2.0 * gamma;
    let pick = (-1.0 + gamma / 2.0 * carry) / (1.0 - gamma / 2.0);
    assert!(
        (f(&v, "optimal_value") - (-1.5 + gamma * pick)).abs() < 1e-9,
        "{v}"
    );
    assert_eq!(v["upper_bound"], false);
    // A solved state has no first action.
    let done = json(&[
        "plan",
        "--objects",
        "1",
        "--locations",
        "3",
        "--state",
        "3,0,3,3",
        "--noise",
        "push=0.2",
        "--json",
    ]);
    assert!(done["first_action"].is_null() && f(&done, "success_probability") == 1.0);
    // Beyond what fits: exit 2 with the sizes, before anything is allocated.
    let o = pickplace(&[
        "plan",
        "--objects",
        "4",
        "--locations",
        "12",
        "--seed",
        "1",
        "--noise",
        "grasp=0.1,slip=0.05,move=0.1,push=0.02",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("more than the limit"));
    for extra in [["--gif", "x.gif"], ["--objective", "return"]] {
        let mut args = vec![
            "plan",
            "--objects",
            "1",
            "--locations",
            "3",
            "--seed",
            "1",
            "--noise",
            "move=0.1",
        ];
        args.extend(extra);
        let o = pickplace(&args);
        assert_eq!(o.status.code(), Some(2), "{extra:?}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("does not apply with --noise"));
    }
}

/// `render --observed` draws what a reset under sensor noise shows a policy: for seed 0 on
/// (2,6) with sensor 0.5 (object 2 truly on 1, reported on 6, as `sim --noise sensor=...`
/// shows) a frame other than the true start's; it needs sensor noise and a reset seed.
#[test]
fn render_draws_the_observation_under_sensor_noise() {
    let dir = std::env::temp_dir().join(format!("pickplace-noise-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let draw = |name: &str, extra: &[&str]| {
        let out = dir.join(name);
        let mut args = vec![
            "render",
            "--objects",
            "2",
            "--locations",
            "6",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = pickplace(&args);
        (o, out)
    };
    let (o, truth) = draw("true.svg", &["--seed", "0"]);
    assert!(o.status.success());
    let (o, observed) = draw(
        "observed.svg",
        &["--seed", "0", "--noise", "sensor=0.5", "--observed"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_ne!(
        std::fs::read(&truth).unwrap(),
        std::fs::read(&observed).unwrap()
    );
    for bad in [
        &["--seed", "0", "--noise", "grasp=0.5", "--observed"][..],
        &[
            "--state",
            "4,0,5,1,3,5",
            "--noise",
            "sensor=0.5",
            "--observed",
        ][..],
    ] {
        let (o, _) = draw("bad.svg", bad);
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The probabilistically interesting task of preset risky-2obj: on (2,4) a held object slips
/// off with 0.8 whenever the arm leaves location 1. From the swap start 4,0,2,3,3,2 (each
/// object on the other's target; locations 1 and 4 free) a plan parks one object; the exact
/// optimum parks it on 4 and never risks a slip: exactly 12 steps, success 1 (`plan --noise`
/// agrees). The noise-free A* parks it on 1, so replanning pays: each try to carry it away
/// keeps it with 0.2 only (about 5 tries of 2 extra steps), ≈ 22.7 steps and ≈ 89 % success
/// within 40 — here over 600 episodes, whose standard error (≈ 0.4 steps) leaves the gap of
/// ~10 steps far clear of the bound asserted.
#[test]
fn replanning_pays_where_the_optimum_avoids_the_risky_location() {
    let base = [
        "eval",
        "--objects",
        "2",
        "--locations",
        "4",
        "--noise",
        "slip_at=0.8:0:0:0",
        "--state",
        "4,0,2,3,3,2",
        "--episodes",
        "600",
        "--max-steps",
        "40",
        "--json",
    ];
    let with = |policy: &str| {
        let mut args = base.to_vec();
        args.extend(["--policy", policy]);
        json(&args)
    };
    let optimal = with("optimal");
    assert_eq!(f(&optimal, "mean_steps"), 12.0);
    assert_eq!(f(&optimal, "success_rate"), 1.0);
    assert_eq!(f(&optimal, "optimal_mean_steps"), 12.0);
    let replan = with("replan");
    assert!(f(&replan, "mean_steps") > 18.0, "{replan}");
    assert!(f(&replan, "success_rate") < 0.95, "{replan}");
    assert!(f(&replan, "replans_per_episode") > 2.0, "{replan}");
    let preset = pickplace(&["train", "--preset", "risky-2obj", "--print-config"]);
    let text = String::from_utf8(preset.stdout).unwrap();
    assert!(text.contains("slip_at = [0.8, 0.0, 0.0, 0.0]"), "{text}");
}

/// `experiment robustness` on a small grid through the binary: the tables, the JSON and the
/// figure are written, the optimal row is exact (by hand, (1,3) with grasp 0.1 and T = 20:
/// 3 + (1 − 0.1¹⁷)/0.9 expected steps from every start), and a second run trains nothing
/// (its finished runs are reused) and gives the same figures.
#[test]
fn the_robustness_experiment_writes_its_tables_and_reuses_finished_runs() {
    let dir = std::env::temp_dir().join(format!("pickplace-noise-rob-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let args = [
        "experiment",
        "robustness",
        "--tasks",
        "1,3",
        "--seeds",
        "2",
        "--kinds",
        "grasp,sensor",
        "--levels",
        "0,0.1",
        "--episodes",
        "50",
        "--out",
        dir.to_str().unwrap(),
    ];
    let first = pickplace(&args);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert!(
        String::from_utf8_lossy(&first.stderr)
            .contains("training seed 1 (robustness-1x3-grasp-0.1)")
    );
    for f in ["results.md", "results.json", "robustness-1x3.png"] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let md = std::fs::read_to_string(dir.join("results.md")).unwrap();
    assert!(
        md.contains("| grasp 0.1 |") && md.contains("| sensor 0.1 |") && md.contains("(bound)")
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    let grasp = &v[0]["cells"][1];
    assert_eq!(grasp["setting"]["label"], "grasp 0.1");
    let optimal = grasp["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["policy"] == "optimal")
        .unwrap();
    let by_hand = 3.0 + (1.0 - 0.1f64.powi(17)) / 0.9;
    assert!(
        (f(&optimal["mean_steps"], "mean") - by_hand).abs() < 1e-12,
        "{optimal}"
    );
    assert_eq!(optimal["mean_steps"]["exact"], true);
    let second = pickplace(&args);
    assert!(second.status.success());
    assert!(!String::from_utf8_lossy(&second.stderr).contains("training "));
    // The same runs evaluated again give the same figures (all but the timings).
    let figures = |text: &str| {
        let a = text.find("### Success").unwrap();
        let b = text.find("### µs per decision").unwrap();
        text[a..b].to_string()
    };
    let again = std::fs::read_to_string(dir.join("results.md")).unwrap();
    assert_eq!(figures(&again), figures(&md));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `sim --policy` runs a planning policy under noise, and under sensor noise shows the true
/// state beside the observation (seed 0 on (2,6) misreports object 2 at sensor 0.3).
#[test]
fn sim_runs_planning_policies_and_shows_the_true_state() {
    let o = pickplace(&[
        "sim",
        "--objects",
        "2",
        "--locations",
        "6",
        "--policy",
        "optimal",
        "--noise",
        "grasp=0.2,sensor=0.3",
        "--episodes",
        "2",
        "--max-steps",
        "30",
        "--no-animation",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("optimal policy") && text.contains("true state (not observed)"),
        "{text}"
    );
}

/// A belief agent (`env.belief`, preset doubting-2obj) trained briefly under sensor noise:
/// `eval --agent` acts through the agent's own filter on the plain environment's readings,
/// and gives exactly the held-out figures training computed on the belief MDP (the same
/// starts, the same draws, the same decisions); `sim --agent` runs it too.
#[test]
fn a_belief_agent_evaluates_as_it_was_trained() {
    let dir = std::env::temp_dir().join(format!("pickplace-belief-agent-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = dir.join("run");
    let o = pickplace(&[
        "train",
        "--preset",
        "doubting-2obj",
        "--episodes",
        "40",
        "--out",
        run.to_str().unwrap(),
        "--quiet",
        "--holdout",
        "200",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    let holdout = &summary["holdout"];
    let agent = run.to_str().unwrap();
    let v = json(&["eval", "--agent", agent, "--episodes", "200", "--json"]);
    assert_eq!(v["noise"], "sensor=0.3");
    for key in [
        "success_rate",
        "mean_steps",
        "mean_return",
        "invalid_action_rate",
    ] {
        assert_eq!(v[key], holdout[key], "{key}: {v} vs {holdout}");
    }
    assert!(v["q0_mean"].is_number(), "{v}");
    let o = pickplace(&["sim", "--agent", agent, "--episodes", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&dir).unwrap();
}
