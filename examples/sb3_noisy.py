"""examples › sb3_noisy: Stable-Baselines3's DQN in the uncertain world — ``pushy-2obj``'s task
((2,6), an object pushed to a free neighbour with probability 0.3 per step, 30 steps) with its
learner's settings where SB3 has them — then a greedy evaluation on the 1,000 held-out starts
under the same noise, beside the replanner's and the exact optimum's figures that
``pickplace eval`` prints for those starts.

    pip install ./python torch stable-baselines3
    python examples/sb3_noisy.py [--noise push=0.3] [--timesteps 200000]

The observation is the relational encoding and the mask is not SB3's to use (plain DQN has
none): invalid actions are left to the agent, which learns to avoid them; waiting (the move to
the arm's own location) is open to it, as it is to the optimum. The noise is the env's
``noise=`` argument, the CLI's ``--noise`` syntax or a dict, with the draws of ``pickplace env
serve --noise`` for the same seed.

Not part of CI (it needs torch).
"""

from __future__ import annotations

import argparse
import time

import stable_baselines3
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.utils import set_random_seed

import pickplace_rl

HOLDOUT_SEED = 10**9  # held-out starts, as `pickplace train --holdout` uses: seeds 1e9 + i


def evaluate(model, env, episodes: int) -> tuple[float, float]:
    """Greedy episodes from reset seeds HOLDOUT_SEED + i under the env's noise: success rate
    and mean steps (a failure counted at the step limit)."""
    successes, steps = 0, 0
    for i in range(episodes):
        obs, _ = env.reset(seed=HOLDOUT_SEED + i)
        for t in range(env.max_steps):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(int(action))
            if terminated or truncated:
                break
        successes += int(terminated)
        steps += t + 1
    return successes / episodes, steps / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--noise", default="push=0.3")
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    # Figures depend on torch's thread count (82.6 % with two threads, 100 % with one, seed 0):
    # one thread and every generator seeded make a run repeatable.
    torch.set_num_threads(1)
    set_random_seed(args.seed)
    make = lambda: pickplace_rl.PickPlaceEnv(  # noqa: E731
        objects=2, locations=6, max_steps=30, observation="relational", noise=args.noise
    )
    model = DQN(
        "MlpPolicy",
        make(),
        learning_rate=5e-4,
        buffer_size=200_000,
        learning_starts=64,
        batch_size=64,
        tau=0.01,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        exploration_fraction=0.1,
        exploration_final_eps=0.02,
        policy_kwargs=dict(net_arch=[128, 128]),
        seed=args.seed,
        verbose=0,
    )
    clock = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    seconds = time.perf_counter() - clock
    success, mean_steps = evaluate(model, make(), 1000)
    print(f"torch {torch.__version__}, stable-baselines3 {stable_baselines3.__version__}, one thread")
    print(
        f"SB3 DQN, noise {args.noise}, {args.timesteps} steps in {seconds:.0f} s: "
        f"held-out success {100 * success:.1f} %, mean steps {mean_steps:.2f}"
    )
    print(
        "compare: pickplace eval --policy replan --objects 2 --locations 6 "
        f"--noise {args.noise} --max-steps 30   (and --policy optimal)"
    )


if __name__ == "__main__":
    main()
