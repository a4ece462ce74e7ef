"""Refine the trajectory-guided policy toward a reference policy's chunk, against the same policy unrefined.

At each of an episode's first 6 replans the policy draws 16 chunks and executes the one closest to what the
shipped modular camera policy would do from the same observation (``RefinerConfig(w_reference=1)``; docs/results.md,
"A reference policy as the scorer"). Any callable ``obs_batch -> (B, H, A)`` chunks can be the reference: pass it
as ``reference=`` to ``DreamTrajectoryPolicy.from_bundle`` or to either ``DTRefineWrapper``.

    python examples/08_refine_toward_a_reference.py --episodes 4
"""

import argparse

import gymnasium as gym
import numpy as np

import dt_gym  # noqa: F401  (registers the dt_gym/* ids)
from dt_gym.modular_policy import ModularCameraPolicy
from dt_gym.policy import DreamTrajectoryPolicy


def run(policy, env, seed: int) -> bool:
    obs, info = env.reset(seed=seed)
    policy.reset(seed=seed)
    done = False
    while not done:
        action = policy.select_action(obs, instruction=info["instruction"])
        obs, _, terminated, truncated, step_info = env.step(action)
        done = terminated or truncated
    return bool(step_info["is_success"])


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--seed", type=int, default=300_000, help="first episode seed (validation seeds)")
    p.add_argument("--max-steps", type=int, default=None)
    args = p.parse_args(argv)

    reference = ModularCameraPolicy.from_pretrained(task="open_drawer").as_reference()
    arms = {"unrefined": DreamTrajectoryPolicy.from_bundle(policy="traj", refiner="unrefined"),
            "toward the reference": DreamTrajectoryPolicy.from_bundle(
                policy="traj", refiner="policy16_reference_first6", reference=reference)}
    kwargs = {"max_episode_steps": args.max_steps} if args.max_steps else {}
    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=arms["unrefined"].config.image_size[0], **kwargs)
    wins = {name: [] for name in arms}
    for ep in range(args.episodes):
        for name, policy in arms.items():  # both arms on the same seed: a paired comparison
            wins[name].append(run(policy, env, args.seed + ep))
        print(f"episode {ep} (seed {args.seed + ep}): "
              + ", ".join(f"{n} {'success' if w[-1] else 'failure'}" for n, w in wins.items()))
    env.close()
    for name, w in wins.items():
        print(f"{name}: {int(np.sum(w))}/{args.episodes} successes")
    return {n: int(np.sum(w)) for n, w in wins.items()}


if __name__ == "__main__":
    main()
