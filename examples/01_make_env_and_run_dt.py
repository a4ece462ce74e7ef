"""gym.make a registered ARX LIFT task and run full DreamTrajectory (policy + world-model refiner) on it.

    python examples/01_make_env_and_run_dt.py --env dt_gym/ArxLift-OpenDrawer-v0 --episodes 2
"""

import argparse

import gymnasium as gym

import dt_gym  # noqa: F401  (registers the dt_gym/* ids)
from dt_gym.policy import DreamTrajectoryPolicy


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="dt_gym/ArxLift-OpenDrawer-v0")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--checkpoints", default=None, help="bundle with policy_traj/ and world_model/ (default: shipped)")
    p.add_argument("--max-steps", type=int, default=None)
    args = p.parse_args(argv)

    policy = DreamTrajectoryPolicy.from_bundle(args.checkpoints, "dt")  # trajectory-guided + refiner
    env = gym.make(args.env, max_episode_steps=args.max_steps) if args.max_steps else gym.make(args.env)
    successes = 0
    for ep in range(args.episodes):
        obs, info = env.reset(seed=100_000 + ep)
        policy.reset()
        done = False
        while not done:
            action = policy.select_action(obs, instruction=info["instruction"])  # replans every 8 steps
            obs, reward, terminated, truncated, step_info = env.step(action)
            done = terminated or truncated
        successes += bool(step_info["is_success"])
        print(f"episode {ep}: success={step_info['is_success']}  ({policy.last_timing})")
    print(f"{successes}/{args.episodes} successes on {args.env}")
    env.close()
    return successes


if __name__ == "__main__":
    main()
