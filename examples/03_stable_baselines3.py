"""stable-baselines3 composition: ``evaluate_policy`` on a VecEnv with our policy object, and
``make_vec_env(wrapper_class=...)`` building a refine-wrapped vector env.

    python examples/03_stable_baselines3.py --episodes 2
"""

import argparse

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

import dt_gym  # noqa: F401
from dt_gym.bundle import resolve_bundle
from dt_gym.models.world_models import load_world_model
from dt_gym.policy import DreamTrajectoryPolicy
from dt_gym.refine import RefinerConfig
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper, InstructionObservation


def chunked_dt_refine(env, world_model=None, num_candidates=30):
    """A wrapper_class for make_vec_env: chunk execution + world-model refinement with the FK planner."""
    return DTRefineWrapper(ChunkedActionWrapper(env, 16, 8), world_model, planner="fk",
                           config=RefinerConfig.without_sampler(num_candidates=num_candidates))


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="dt_gym/ArxLift-OpenDrawer-v0")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--checkpoints", default=None)
    p.add_argument("--max-steps", type=int, default=200)
    args = p.parse_args(argv)
    ckpt = resolve_bundle(args.checkpoints)

    # 1. evaluate_policy: DreamTrajectoryPolicy implements SB3's predict(obs, state, episode_start, deterministic)
    # SB3 passes only observations: InstructionObservation puts each episode's instruction into them
    policy = DreamTrajectoryPolicy.from_bundle(ckpt, "dt")
    venv = make_vec_env(args.env, n_envs=2, wrapper_class=InstructionObservation,
                        env_kwargs={"max_episode_steps": args.max_steps})
    rewards, lengths = evaluate_policy(policy, venv, n_eval_episodes=args.episodes, return_episode_rewards=True)
    print(f"evaluate_policy: success {np.mean(np.asarray(rewards) > 0):.2f} over {len(rewards)} episodes, "
          f"lengths {lengths}")
    venv.close()

    # 2. make_vec_env with the refine stack as wrapper_class: every sub-env refines its own chunks
    wm = load_world_model(ckpt.world_model).eval()
    venv = make_vec_env(args.env, n_envs=2, wrapper_class=chunked_dt_refine,
                        wrapper_kwargs={"world_model": wm, "num_candidates": 8})
    obs = venv.reset()
    actions = np.zeros((2, 16, 11), np.float32)  # any chunked policy's output goes here
    obs, rewards, dones, infos = venv.step(actions)
    print("make_vec_env(wrapper_class=...): refined chunk indices", [i["dt_refine"]["index"] for i in infos])
    venv.close()
    return rewards


if __name__ == "__main__":
    main()
