"""Tiny untrained models for tests that need a real policy object but not a trained one (imported by tests;
pytest puts tests/ on the path)."""

import torch

from dt_gym.embodiment import ARX_LIFT
from dt_gym.models.policy_config import PolicyModelConfig
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.models.text import TextConfig

ENV, IMG = "dt_gym/ArxLift-OpenDrawer-v0", 32


def tiny_policy_model():
    torch.manual_seed(0)
    cfg = PolicyModelConfig(image_size=IMG, d_model=32, num_layers=1, num_heads=2, num_inference_steps=2,
                            image_encoder={"channels": [8, 16], "out_dim": 32, "token_grid": 2, "num_keypoints": 4},
                            text=TextConfig(vocabulary=("open", "the", "drawer")))
    S, A = ARX_LIFT.state_dim, ARX_LIFT.action_dim
    stats = {"state": {"mean": [0.0] * S, "std": [1.0] * S}, "actions": {"mean": [0.0] * A, "std": [0.3] * A},
             "trajectory": {"mean": [0.4, 0.0, 0.7, 0.5, 0.0, 0.5, 0.0], "std": [0.1] * 7}}
    return TrajectoryGuidedPolicyModel(cfg, stats)
