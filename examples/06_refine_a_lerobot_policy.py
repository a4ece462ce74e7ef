"""Refine a LeRobot-style policy's chunks with DreamTrajectory's world model.

LeRobot's policies (ACT, Diffusion Policy, pi0 / pi0.5, SmolVLA) share one contract: ``reset()``,
``select_action(batch)``, ``predict_action_chunk(batch, noise=None) -> (B, H, A)`` on batches keyed by LeRobot
feature names. ``StandInPolicy`` below follows that contract exactly (it runs dt_gym's action-only flow-matching
checkpoint inside, so it does something sensible on the ARX tasks); a real LeRobot checkpoint plugs in the same
way (docs/lerobot.md):

    policy = PI0Policy.from_pretrained("lerobot/pi0")                        # any LeRobot policy
    pre, post = make_pre_post_processors(policy.config, dataset_stats=...)   # its normalization
    sampler = lerobot_sampler(policy, preprocess=lambda obs: pre(lerobot_batch(obs, VIEWS, instruction=task)),
                              postprocess=post)

``lerobot_sampler`` turns the policy into the refiner's ``sampler`` (n candidates of one observation: one batched
call with n noise draws, since this policy takes ``noise=``), and ``DTRefineWrapper`` scores them with the world
model (the ``fk`` planner supplies the intended motion of a policy that plans no trajectory).

    python examples/06_refine_a_lerobot_policy.py --max-chunks 4
"""

import argparse
from collections import deque
from dataclasses import dataclass

import gymnasium as gym
import torch

import dt_gym  # noqa: F401
from dt_gym.bundle import resolve_bundle
from dt_gym.models.encoders import resize_images
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.models.world_models import load_world_model
from dt_gym.refine import RefinerConfig
from dt_gym.wrappers import ChunkedActionWrapper, DTRefineWrapper, lerobot_batch, lerobot_sampler

VIEWS = {"head_rgb": "observation.images.head", "wrist_rgb": "observation.images.wrist"}  # dt_gym -> LeRobot


@dataclass
class StandInConfig:  # the fields LeRobot's flow-matching policies' configs have and lerobot_sampler reads
    chunk_size: int = 16
    n_action_steps: int = 8
    max_action_dim: int = 11


class StandInPolicy:
    """LeRobot's policy contract around a flow-matching model: batches in LeRobot's layout in, chunks out."""

    def __init__(self, model: TrajectoryGuidedPolicyModel):
        self.model, self.config = model.eval(), StandInConfig(max_action_dim=model.embodiment.action_dim)
        self._queue: deque = deque()

    def reset(self) -> None:
        self._queue.clear()

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, noise: torch.Tensor | None = None) -> torch.Tensor:
        size = self.model.config.image_size  # LeRobot policies resize in their pre-processor; so does this one
        obs = {view: resize_images((batch[key] * 255).round().to(torch.uint8).permute(0, 2, 3, 1), size)
               for view, key in VIEWS.items()}
        obs["state"], obs["instruction"] = batch["observation.state"], list(batch["task"])
        actions, _ = self.model.sample(obs, noise=None if noise is None else {"actions": noise})
        return actions.clamp(-1, 1)  # (B, H, A)

    def select_action(self, batch: dict) -> torch.Tensor:
        if not self._queue:
            self._queue.extend(self.predict_action_chunk(batch)[:, : self.config.n_action_steps].transpose(0, 1))
        return self._queue.popleft()


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="dt_gym/ArxLift-CloseDrawer-v0")
    p.add_argument("--checkpoints", default=None)
    p.add_argument("--max-chunks", type=int, default=25)
    args = p.parse_args(argv)
    ckpt = resolve_bundle(args.checkpoints)
    policy = StandInPolicy(TrajectoryGuidedPolicyModel.from_pretrained(ckpt.policy_action_only))
    world_model = load_world_model(ckpt.world_model).eval()
    episode = {}
    sampler = lerobot_sampler(policy, preprocess=lambda obs: lerobot_batch(obs, VIEWS, instruction=episode["task"]))
    env = ChunkedActionWrapper(gym.make(args.env), horizon=policy.config.chunk_size,
                               execute=policy.config.n_action_steps)
    env = DTRefineWrapper(env, world_model, planner="fk", config=RefinerConfig(), sampler=sampler)
    obs, info = env.reset(seed=200_000)
    episode["task"] = info["instruction"]
    policy.reset()
    for _ in range(args.max_chunks):
        chunk = policy.predict_action_chunk(lerobot_batch(obs, VIEWS, instruction=episode["task"]))[0]  # proposal
        obs, reward, terminated, truncated, info = env.step(chunk.numpy())
        d = info["dt_refine"]
        print(f"chose candidate {d['index']:2d}/{len(d['scores'])} (consensus gain {d['gain']:.4f})")
        if terminated or truncated:
            break
    print(f"success={info['is_success']}")
    env.close()
    return info


if __name__ == "__main__":
    main()
