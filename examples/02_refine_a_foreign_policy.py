"""Wrap an existing env and a *foreign* chunked policy that plans no trajectory with DTRefineWrapper.

The foreign policy here is any callable ``obs -> (H, A)`` chunk (an ACT / Diffusion Policy stand-in: dt_gym's
action-only checkpoint). It plans no EE trajectory, so the wrapper takes the intended motion from the ``fk``
planner (the open-loop kinematics of the proposed chunk). The policy is stochastic, so the wrapper gets a
``sampler`` (n more chunks for the same observation) and refines with dt_gym's default: the proposal plus 7 fresh
samples, of which the world model picks the one whose *predicted* trajectory agrees most with the others'
(consensus). A policy that cannot be sampled again leaves ``sampler`` out and gets the same scoring over AR(1)
perturbations of its chunk.

    python examples/02_refine_a_foreign_policy.py --episodes 1
"""

import argparse

import gymnasium as gym
import numpy as np

import dt_gym  # noqa: F401
from dt_gym.bundle import resolve_bundle
from dt_gym.models.world_models import load_world_model
from dt_gym.policy import DreamTrajectoryPolicy
from dt_gym.refine import RefinerConfig
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="dt_gym/ArxLift-CloseDrawer-v0")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--checkpoints", default=None)
    p.add_argument("--max-chunks", type=int, default=25)
    args = p.parse_args(argv)
    ckpt = resolve_bundle(args.checkpoints)

    foreign = DreamTrajectoryPolicy.from_pretrained(ckpt.policy_action_only)  # "someone else's" chunked policy
    world_model = load_world_model(ckpt.world_model).eval()

    env = gym.make(args.env)  # an existing env ...
    env = ChunkedActionWrapper(env, horizon=16, execute=8)  # ... whose action becomes a (16, 11) chunk
    episode = {}

    def sampler(obs, n):  # n more chunks of the foreign policy for this observation: (n, 16, 11)
        return np.stack([foreign.predict_action_chunk(obs, instruction=episode["instruction"]) for _ in range(n)])

    env = DTRefineWrapper(env, world_model, planner="fk", config=RefinerConfig(), sampler=sampler)

    for ep in range(args.episodes):
        obs, info = env.reset(seed=200_000 + ep)
        instruction = episode["instruction"] = info["instruction"]
        for _ in range(args.max_chunks):
            chunk = foreign.predict_action_chunk(obs, instruction=instruction)  # (16, 11), no trajectory
            obs, reward, terminated, truncated, info = env.step(chunk)
            d = info["dt_refine"]
            print(f"chose candidate {d['index']:2d}/{len(d['scores'])}, score gain {d['gain']:.4f}, "
                  f"world model {d['timing_ms']['predict']:.1f} ms")
            if terminated or truncated:
                break
        print(f"episode {ep}: success={info['is_success']}")
    env.close()


if __name__ == "__main__":
    main()
