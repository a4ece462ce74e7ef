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


def tiny_world_model(image_size: int = IMG):
    """A tiny untrained GRU world model on the ARX LIFT embodiment (default: at the tiny policy's image size)."""
    import numpy as np

    from dt_gym.models.encoders import ImageEncoderConfig
    from dt_gym.models.world_models import WorldModelConfig, build_world_model, compute_world_model_stats

    S, A, H = ARX_LIFT.state_dim, ARX_LIFT.action_dim, 16
    rng = np.random.default_rng(0)
    state = rng.normal(size=(8, S)).astype(np.float32)
    state[:, list(ARX_LIFT.ee_state)] = [0.4, 0, 0.5, 1, 0, 0, 0]
    traj = np.tile(np.array([0.4, 0, 0.5, 1, 0, 0, 0], np.float32), (8, H, 1))
    stats = compute_world_model_stats(ARX_LIFT, state, rng.uniform(-1, 1, (8, H, A)).astype(np.float32), traj)
    cfg = WorldModelConfig(arch="gru", horizon=H, image_size=image_size, width=16, depth=1, num_heads=2,
                           state_hidden=16,
                           image_encoder=ImageEncoderConfig(channels=(4,), out_dim=8, token_grid=1, num_keypoints=2))
    torch.manual_seed(0)
    return build_world_model(cfg, stats)
