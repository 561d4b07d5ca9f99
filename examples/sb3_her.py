"""examples › sb3_her: Stable-Baselines3's DQN with its HerReplayBuffer on the goal-conditioned
pick-and-place environment (``pickplace_rl.PickPlaceGoalEnv``), then a greedy evaluation on
held-out starts measured against the exact optimal planner.

    pip install ./python torch stable-baselines3
    python examples/sb3_her.py [--objects 1 --locations 3] [--reward sparse] [--timesteps 20000]

Hindsight relabelling calls the env's ``compute_reward`` on batches of stored transitions:
the step's ``info`` carries the state before the step and the action, so the relabelled reward
is the lesson's own function of (State, Action, NextState), shaped or sparse. SB3's "future"
strategy may relabel to a goal achieved while the arm held an object (a position 0); such a
goal counts as reached when the object is carried again, a goal the task never asks for (the
Rust trainer skips those goals by default; SB3 has no such filter).

Not part of CI (it needs torch).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.utils import set_random_seed, HerReplayBuffer

import pickplace_rl

HOLDOUT_SEED = 10**9  # held-out starts, as `pickplace train --holdout` uses: seeds 1e9 + i


def evaluate(model, env, episodes: int) -> dict:
    """Greedy episodes from reset seeds HOLDOUT_SEED + i: success rate, mean steps of the
    successful ones, and their ratio to the optimal plan's steps."""
    successes, steps, optimal = 0, [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=HOLDOUT_SEED + i)
        start = env.state
        for t in range(env.max_steps):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(int(action))
            if terminated or truncated:
                break
        if terminated:
            successes += 1
            steps.append(t + 1)
            optimal.append(pickplace_rl.plan(start, env.objects, env.locations).steps)
    return {
        "success_rate": successes / episodes,
        "mean_steps": float(np.mean(steps)) if steps else float("nan"),
        "optimality_gap": float(np.sum(steps) / np.sum(optimal)) if steps else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", type=int, default=1)
    parser.add_argument("--locations", type=int, default=3)
    parser.add_argument("--reward", default="sparse", choices=["shaped", "sparse"])
    parser.add_argument("--max-steps", type=int, default=20)
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=1000)
    args = parser.parse_args()
    # Figures depend on torch's thread count (82.6 % with two threads, 100 % with one, seed 0):
    # one thread and every generator seeded make a run repeatable.
    torch.set_num_threads(1)
    set_random_seed(args.seed)

    def make():
        return pickplace_rl.PickPlaceGoalEnv(
            objects=args.objects, locations=args.locations, reward=args.reward,
            max_steps=args.max_steps, observation="one-hot",
        )

    env = make()
    model = DQN(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        # copy_info_dict: compute_reward needs each stored step's info (state before, action).
        replay_buffer_kwargs=dict(
            n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=True
        ),
        learning_rate=1e-3,
        buffer_size=100_000,
        learning_starts=1_000,
        batch_size=64,
        gamma=0.9,
        tau=0.01,
        target_update_interval=1,
        train_freq=1,
        exploration_fraction=0.3,
        exploration_final_eps=0.02,
        policy_kwargs=dict(net_arch=[128, 128]),
        seed=args.seed,
        verbose=0,
    )
    t = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    wall = time.perf_counter() - t
    result = evaluate(model, make(), args.eval_episodes)
    print(f"torch {torch.__version__}, stable-baselines3 {stable_baselines3.__version__}, one thread")
    print(
        f"({args.objects},{args.locations}) {args.reward} reward, DQN + HER (future, k=4), "
        f"{args.timesteps} steps in {wall:.0f} s; greedy on {args.eval_episodes} held-out starts: "
        f"success {100 * result['success_rate']:.1f} %, mean steps {result['mean_steps']:.2f}, "
        f"optimality gap {result['optimality_gap']:.3f}"
    )


if __name__ == "__main__":
    main()
