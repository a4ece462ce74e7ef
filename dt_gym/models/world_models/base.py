"""Trajectory world models: the shared base class, the observation encoder and the per-observation context.

``W(head_rgb, wrist_rgb, state, actions[H, A]) -> trajectory[H, 7]`` predicts the end-effector trajectory a
candidate action chunk would induce (paper, "Action Refinement with a Trajectory World Model"). Poses are in
the chunk-local frame ``B_t`` with the paper's one-step offset: waypoint ``h`` is the pose after executing
``a_{t+h}``. The refiner scores N = 30 candidates per observation, so the interface is split:

* :meth:`TrajectoryWorldModel.encode` runs the cameras and the state once per observation and returns a
  :class:`WorldModelContext`;
* :meth:`TrajectoryWorldModel.rollout` predicts ``(B, N, H, 7)`` for all candidates ``(B, N, H, A)`` in one
  batched call (the context is repeated over ``N``; there is no Python loop over candidates).

Actions are the env's normalized actions, standardized inside the model with training-set statistics; what
is predicted (offsets from the current EE pose, in ``B_t``) is described in :mod:`dt_gym.models.world_models.targets`.
Architectures (one module each in this package): ``gru`` (the paper's), ``transformer``, ``cross_attention``,
``diffusion``; each subclass registers itself under its ``arch`` name, and :mod:`.factory` builds or loads one.
"""

from __future__ import annotations

import abc
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import torch
from torch import nn

from dt_gym import geometry_torch as GT
from dt_gym.checkpoint import CheckpointError, PretrainedModel
from dt_gym.embodiment import Embodiment, get_embodiment
from dt_gym.models.encoders import MLP, ImageEncoder
from dt_gym.models.world_models.config import ARCHS, WorldModelConfig
from dt_gym.models.world_models.inputs import check_actions, check_obs, check_trajectory
from dt_gym.models.world_models.targets import check_stats, target_to_trajectory, trajectory_to_target
from dt_gym.models.world_models.value import ValueHead, success_to_go
from dt_gym.normalize import Normalizer

__all__ = ["CHECKPOINT_KIND", "WorldModelContext", "ObservationEncoder", "TrajectoryWorldModel", "architecture"]

CHECKPOINT_KIND = "trajectory_world_model"
_ARCHITECTURES: dict[str, type] = {}  # arch name -> subclass, filled by __init_subclass__


def architecture(arch: str) -> type:
    """The :class:`TrajectoryWorldModel` subclass registered for ``arch``."""
    try:
        return _ARCHITECTURES[arch]
    except KeyError:
        raise ValueError(f"unknown world-model arch {arch!r}; choose from {ARCHS}") from None


@dataclass
class WorldModelContext:
    """The per-observation part of a world-model forward pass (paid once, shared by all candidates).

    Attributes:
        vector: ``(B, D)`` fused observation vector (both cameras + state).
        tokens: ``(B, T, D)`` observation tokens: head-image grid, wrist-image grid, one state token
            (``None`` in a repeated context of an architecture that reads only the vector).
        ee_pose: ``(B, 7)`` current EE pose in ``B_t`` (from the state's ``ee_state`` entries).
        state: ``(B, S)`` raw state (the kinematic prior integrates the chunk from it), or ``None``.
    """

    vector: torch.Tensor
    tokens: torch.Tensor | None
    ee_pose: torch.Tensor
    state: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return int(self.vector.shape[0])

    def repeat(self, n: int, with_tokens: bool = True) -> WorldModelContext:
        """Each observation repeated ``n`` times along the batch: row ``b * n + i`` is observation ``b``."""
        tokens = self.tokens.repeat_interleave(n, dim=0) if with_tokens and self.tokens is not None else None
        state = None if self.state is None else self.state.repeat_interleave(n, dim=0)
        return WorldModelContext(self.vector.repeat_interleave(n, dim=0), tokens,
                                 self.ee_pose.repeat_interleave(n, dim=0), state)


class ObservationEncoder(nn.Module):
    """The camera views ``(B, Hi, Wi, 3)`` uint8 (one or more, named by the embodiment's ``image_keys``) and the
    standardized ``state (B, S)`` to a context.

    One :class:`~dt_gym.models.encoders.ImageEncoder` per view and a two-layer state MLP. The tokens are the views'
    image grids plus the state token; the vector fuses every view's keypoint summary, the state and a
    learned-query attention readout of the tokens (so every architecture uses the spatial tokens and no
    parameter is left without a gradient, which DDP would reject).
    """

    def __init__(self, config: WorldModelConfig, state_dim: int, views: tuple[str, ...] = ("head_rgb", "wrist_rgb")):
        super().__init__()
        D, E = config.width, config.image_encoder.out_dim
        self.views = tuple(views)
        self.encoders = nn.ModuleDict({v: ImageEncoder(config.image_encoder) for v in self.views})
        self.state_mlp = MLP(state_dim, config.state_hidden, D, depth=2)
        self.token_proj = nn.Linear(E, D)
        self.readout_query = nn.Parameter(torch.randn(1, 1, D) * 0.02)
        self.readout = nn.MultiheadAttention(D, config.num_heads, batch_first=True)
        self.fuse = nn.Sequential(MLP(len(self.views) * E + 2 * D, D, D, depth=1), nn.LayerNorm(D))

    def forward(self, images: dict[str, torch.Tensor], state_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ``(vector (B, D), tokens (B, k * grid**2 + 1, D))`` for ``k`` views."""
        grids, vecs = zip(*(self.encoders[v](images[v]) for v in self.views))
        s = self.state_mlp(state_n)
        tokens = torch.cat([*(self.token_proj(g) for g in grids), s.unsqueeze(1)], dim=1)
        query = self.readout_query.expand(tokens.shape[0], -1, -1)
        readout = self.readout(query, tokens, tokens, need_weights=False)[0][:, 0]
        return self.fuse(torch.cat([*vecs, s, readout], dim=-1)), tokens


class TrajectoryWorldModel(nn.Module, PretrainedModel, abc.ABC):
    """Base class of every learned trajectory world model (use :func:`~dt_gym.models.world_models.build_world_model`).

    Args:
        config: the model config (its ``embodiment`` names the action/state layout).
        stats: standardization statistics from :func:`compute_world_model_stats`.
        embodiment: the layout object, if not the registered one of ``config.embodiment`` (same name required).
    """

    arch: ClassVar[str] = ""  # the WorldModelConfig.arch this class implements
    uses_tokens: ClassVar[bool] = False  # whether _predict reads context.tokens (else rollout does not repeat them)
    checkpoint_kind = CHECKPOINT_KIND
    config_class = WorldModelConfig
    # what load_weights requires to match; other fields (widths, loss weights) may differ if the shapes agree
    compatible_fields = ("arch", "embodiment", "horizon", "image_size", "relative", "kinematic_prior")

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.arch:
            _ARCHITECTURES[cls.arch] = cls

    def __init__(self, config: WorldModelConfig, stats: dict, embodiment: Embodiment | None = None):
        super().__init__()
        if config.arch != self.arch:
            raise ValueError(f"{type(self).__name__} is the {self.arch!r} world model, config.arch is "
                             f"{config.arch!r} (use build_world_model)")
        emb = embodiment if embodiment is not None else get_embodiment(config.embodiment)
        if emb.name != config.embodiment:
            raise ValueError(f"embodiment {emb.name!r} does not match config.embodiment {config.embodiment!r}")
        check_stats(stats, emb, prior=config.kinematic_prior)
        self.config, self.embodiment = config, emb
        names = ("state", "actions", "trajectory") + (("prior",) if config.kinematic_prior else ())
        self.normalizer = Normalizer({k: stats[k] for k in names})
        self.kinematics = None
        if config.kinematic_prior:
            from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

            self.kinematics = AnalyticalFKModel(AnalyticalFKConfig(embodiment=emb.name, horizon=config.horizon), emb)
        self.observation = ObservationEncoder(config, emb.state_dim, emb.image_keys)
        self.register_buffer("_ee_index", torch.tensor(emb.ee_state, dtype=torch.long), persistent=False)
        self._build()
        self.value_net = ValueHead(config.width, config.horizon, emb.action_dim) if config.value_head else None
        self.checkpoint_extra: dict = {}  # measurements saved with the weights (train-wm adds val_xyz_ade_m)

    @property
    def action_input_dim(self) -> int:
        """Width of the per-step input the architectures embed: the action, plus the prior's pose offset."""
        return self.embodiment.action_dim + (7 if self.config.kinematic_prior else 0)

    def _inputs(self, state: torch.Tensor | None, ee_pose: torch.Tensor, actions: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardized per-step inputs ``(M, H, A[+7])`` and the target reference (``(M, 7)`` EE pose, or the
        ``(M, H, 7)`` FK rollout for a kinematic prior), for raw ``(M, H, A)`` actions."""
        a_n = self.normalizer.normalize("actions", actions)
        if self.kinematics is None:
            return a_n, ee_pose
        if state is None:
            raise ValueError("a kinematic-prior world model needs the raw state in its context (use encode())")
        with torch.no_grad():
            fk = self.kinematics.rollout(self.kinematics.encode({"state": state.cpu()}), actions[:, None].cpu())
        fk = fk[:, 0].to(actions)
        prior_n = self.normalizer.normalize("prior", trajectory_to_target(fk, ee_pose, True))
        return torch.cat([a_n, prior_n], -1), fk

    def _reference_relative(self) -> bool:
        return True if self.kinematics is not None else self.config.relative

    def _chunk_token_layers(self) -> None:
        """The layers every token-based architecture starts with: the observation vector as a context token
        (``context_proj``), per-step action embeddings (``action_embed``) and learned step positions
        (``step_embed``)."""
        D = self.config.width
        self.context_proj = nn.Linear(D, D)
        self.action_embed = MLP(self.action_input_dim, D, D, depth=1)
        self.step_embed = nn.Parameter(torch.randn(self.config.horizon, D) * 0.02)

    # ------------------------------------------------------------------ architecture hooks
    @abc.abstractmethod
    def _build(self) -> None:
        """Create the architecture's modules (called at the end of ``__init__``)."""

    @abc.abstractmethod
    def _predict(self, context: WorldModelContext, actions_n: torch.Tensor, **kwargs) -> torch.Tensor:
        """``(M, H, A)`` standardized actions with an ``M``-row context to ``(M, H, 7)`` standardized targets."""

    def _loss(self, context: WorldModelContext, actions_n: torch.Tensor,
              target_n: torch.Tensor) -> dict[str, torch.Tensor]:
        """Supervised regression: MSE on standardized positions + ``1 - <q, q_hat>^2`` on unit quaternions."""
        pred = self._predict(context, actions_n).float()  # fp32 loss under autocast
        position = (pred[..., :3] - target_n[..., :3]).pow(2).mean()
        q_hat = GT.quat_normalize(self._unstandardize(pred)[..., 3:])
        q = GT.quat_normalize(self._unstandardize(target_n)[..., 3:])
        rotation = GT.quat_chordal_sq(q_hat, q).mean()
        loss = self.config.position_weight * position + self.config.rotation_weight * rotation
        return {"loss": loss, "position_loss": position.detach(), "rotation_loss": rotation.detach()}

    # ------------------------------------------------------------------ public interface
    @property
    def device(self) -> torch.device:
        return self.normalizer.state_mean.device

    def num_parameters(self) -> int:
        """Number of learnable parameters (normalization statistics excluded)."""
        return sum(p.numel() for p in self.parameters())

    def encode(self, obs: dict) -> WorldModelContext:
        """Observation part of the model, run once per observation.

        Args:
            obs: the embodiment's camera views (``head_rgb``, ``wrist_rgb``) ``(B, Hi, Wi, 3)`` uint8
                (``(Hi, Wi) = config.image_size``),
                ``state`` ``(B, S)`` float raw, in the embodiment's ``state_names`` layout.

        Returns:
            A :class:`WorldModelContext` of batch ``B``.
        """
        views = self.embodiment.image_keys
        o = check_obs(obs, self.config.image_size, self.embodiment.state_dim, device=self.device, image_keys=views)
        vector, tokens = self.observation(o, self.normalizer.normalize("state", o["state"]))
        return WorldModelContext(vector, tokens, o["state"][:, self._ee_index], o["state"])

    def rollout(self, context: WorldModelContext, actions, **kwargs) -> torch.Tensor:
        """Predicted trajectories of all candidate chunks in one batched call.

        Args:
            context: from :meth:`encode`, batch ``B``.
            actions: ``(B, N, H, A)`` candidate chunks in the env's normalized action space (N >= 1).

        Returns:
            ``(B, N, H, 7)`` poses in ``B_t`` with unit quaternions.
        """
        a, _ = check_actions(actions, self.config.horizon, self.embodiment.action_dim, batch=context.batch_size,
                             device=self.device, allow_single=False)
        B, N, H, A = a.shape
        ctx = context.repeat(N, with_tokens=self.uses_tokens)
        inputs, ref = self._inputs(ctx.state, ctx.ee_pose, a.reshape(B * N, H, A))
        pred_n = self._predict(ctx, inputs, **kwargs)
        traj = target_to_trajectory(self._unstandardize(pred_n.float()), ref, self._reference_relative())
        return traj.reshape(B, N, H, 7)

    @property
    def has_value_head(self) -> bool:
        return self.value_net is not None

    def value(self, context: WorldModelContext, actions) -> torch.Tensor:
        """Success-to-go estimates in ``[0, 1]`` of all candidates: ``(B, N, H, A)`` -> ``(B, N)``."""
        if self.value_net is None:
            raise ValueError("this world model has no value head (train it with --value-head)")
        a, _ = check_actions(actions, self.config.horizon, self.embodiment.action_dim, batch=context.batch_size,
                             device=self.device, allow_single=False)
        B, N = a.shape[:2]
        vec = context.vector.repeat_interleave(N, dim=0)
        a_n = self.normalizer.normalize("actions", a.reshape(B * N, *a.shape[2:]))
        return torch.sigmoid(self.value_net(vec, a_n).float()).reshape(B, N)

    def predict(self, obs: dict, actions, **kwargs) -> torch.Tensor:
        """:meth:`encode` + :meth:`rollout`; ``actions`` ``(B, N, H, A)`` -> ``(B, N, H, 7)``, or one chunk per
        observation ``(B, H, A)`` -> ``(B, H, 7)``."""
        context = self.encode(obs)
        a, single = check_actions(actions, self.config.horizon, self.embodiment.action_dim,
                                  batch=context.batch_size, device=self.device)
        traj = self.rollout(context, a, **kwargs)
        return traj.squeeze(1) if single else traj

    def compute_loss(self, batch: dict) -> dict[str, torch.Tensor]:
        """Training loss on a batch of windows.

        Args:
            batch: ``head_rgb``, ``wrist_rgb`` ``(B, Hi, Wi, 3)`` uint8, ``state`` ``(B, S)`` raw,
                ``actions`` ``(B, H, A)`` normalized env actions, ``trajectory`` ``(B, H, 7)`` executed poses
                in ``B_t`` (``dt_gym.geometry.chunk_targets``).

        Returns:
            ``{"loss": scalar to minimise, ...}`` plus detached per-term values (names depend on the arch).
        """
        for k in ("actions", "trajectory"):
            if k not in batch:
                raise ValueError(f"compute_loss: batch is missing {k!r} (has {sorted(batch)})")
        context = self.encode(batch)
        B, H = context.batch_size, self.config.horizon
        a, single = check_actions(batch["actions"], H, self.embodiment.action_dim, batch=B, device=self.device)
        if not single:
            raise ValueError(f"compute_loss: actions must be one chunk per window (B, {H}, "
                             f"{self.embodiment.action_dim}), got {tuple(a.shape)}")
        traj = check_trajectory(batch["trajectory"], H, batch=B, device=self.device)
        inputs, ref = self._inputs(context.state, context.ee_pose, a[:, 0])
        target = trajectory_to_target(traj, ref, self._reference_relative())
        out = self._loss(context, inputs, self.normalizer.normalize("trajectory", target))
        if self.value_net is not None:
            if "steps_to_success" not in batch:
                raise ValueError("compute_loss: a value-head world model needs batch['steps_to_success'] (B,)")
            goal = success_to_go(torch.as_tensor(batch["steps_to_success"], device=self.device),
                                 self.config.value_discount)
            v_loss = ValueHead.loss(self.value_net(context.vector, self.normalizer.normalize("actions", a[:, 0])),
                                    goal)
            # checkpoints are chosen on the trajectory loss alone: the value term is larger and overfits first (on
            # PickCube its minimum came at step 500 of 3000 while the trajectory loss fell 20% more), so selecting
            # on the sum kept an undertrained trajectory model
            out["selection_loss"] = out["loss"].detach()
            out["loss"] = out["loss"] + self.config.value_weight * v_loss
            out["value_loss"] = v_loss.detach()
        return out

    def _unstandardize(self, target_n: torch.Tensor) -> torch.Tensor:
        return self.normalizer.unnormalize("trajectory", target_n)

    # ------------------------------------------------------------------ checkpoints (dt_gym.checkpoint)
    def _checkpoint_extra(self) -> dict:
        return {**self.checkpoint_extra, "num_parameters": self.num_parameters()}

    @staticmethod
    def _migrate_state_dict(state_dict: dict, meta: dict) -> dict:
        """Schema 1-2 world models named their two image encoders ``observation.head`` / ``observation.wrist``;
        they are the ``head_rgb`` / ``wrist_rgb`` views of ``observation.encoders`` now."""
        renames = {"observation.head.": "observation.encoders.head_rgb.",
                   "observation.wrist.": "observation.encoders.wrist_rgb."}
        out = {}
        for k, v in state_dict.items():
            for old, new in renames.items():
                if k.startswith(old):
                    k = new + k[len(old):]
            out[k] = v
        return out

    @classmethod
    def _from_checkpoint(cls, config: WorldModelConfig, stats: dict, embodiment: Embodiment
                         ) -> TrajectoryWorldModel:
        arch_cls = architecture(config.arch)
        if not issubclass(arch_cls, cls):
            raise CheckpointError(f"the checkpoint holds a {config.arch!r} world model, not a {cls.__name__}")
        return arch_cls(config, stats, embodiment)

    def load_pretrained(self, directory: str | Path) -> None:
        """Deprecated alias of :meth:`load_weights` (the name every dt_gym model shares)."""
        warnings.warn("TrajectoryWorldModel.load_pretrained is deprecated; use load_weights", DeprecationWarning,
                      stacklevel=2)
        self.load_weights(directory)
