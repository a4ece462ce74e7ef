"""The trajectory-guided flow-matching policy (paper Sec. "Trajectory-Guided Action Generation", Stage I).

Architecture (pi0-style, trained from scratch; see :mod:`dt_gym.models.policy_config` for sizes):

* **Prefix** (bidirectional, block marker 0): each camera view through :class:`~dt_gym.models.encoders.ImageEncoder`
  (one CNN shared by the views by default, ``share_image_encoder``; a learned per-view embedding tells the views
  apart): its token grid plus one spatial-softmax keypoint token per view, projected to ``d_model``; the
  standardized proprio state as one token; the instruction tokens
  (:mod:`dt_gym.models.text`, padding masked out).
* **Suffix**: ``H`` trajectory tokens (7-D poses in the chunk-local frame ``B_t``) then ``H`` action tokens
  (``A``-D whole-body actions). Each noisy input is linearly embedded, concatenated with the sinusoidal embedding
  of the flow time and mixed by an MLP (pi0's ``action_time_mlp_in/out``, shared by both streams), plus a learned
  positional embedding per stream.
* One :class:`~dt_gym.models.transformer.ExpertTransformer` over prefix + suffix with the group-causal mask
  (:mod:`dt_gym.models.attention`); linear heads give ``v_tau`` ``(B, H, 7)`` and ``v_a`` ``(B, H, A)``.
* Joint conditional flow matching: one flow time per sample for both streams, independent noise (Eq.
  ``joint_flow_interpolation``); ``loss = lambda_tau * mean|v_tau - u_tau|^2 + lambda_a * mean|v_a - u_a|^2``
  (Eq. ``vla_flow_loss``, a mean instead of a sum over dimensions), all in standardized space.

``trajectory_guidance=False`` removes the trajectory stream and leaves everything else unchanged: the paper's
"DT w/o trajectory guidance" (pi0.5 action-only) baseline.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from dt_gym.checkpoint import CheckpointError, PretrainedModel
from dt_gym.embodiment import Embodiment, get_embodiment
from dt_gym.models.attention import group_causal_markers, make_attention_mask
from dt_gym.models.encoders import MLP, ImageEncoder
from dt_gym.models.flow_matching import interpolate, sample_time_beta, time_embedding
from dt_gym.models.policy_config import PolicyModelConfig
from dt_gym.models.policy_inputs import align_trajectory_quaternions, check_labels, check_observation
from dt_gym.models.policy_sampling import integrate_chunks
from dt_gym.models.precision import inference_copy
from dt_gym.models.text import LearnedTextEncoder, TextEncoder
from dt_gym.models.transformer import ExpertTransformer
from dt_gym.normalize import Normalizer

__all__ = ["PolicyModelConfig", "TrajectoryGuidedPolicyModel", "CHECKPOINT_KIND"]

CHECKPOINT_KIND = "trajectory_guided_policy"
POSE_DIM = 7  # [x, y, z, qw, qx, qy, qz] in B_t


class TrajectoryGuidedPolicyModel(nn.Module, PretrainedModel):
    """Joint trajectory + action flow-matching policy.

    Args:
        config: the architecture and training constants.
        stats: Normalizer statistics ``{"state": S, "actions": A[, "trajectory": 7]}`` (``{"mean", "std"}``
            each; :func:`dt_gym.models.policy_inputs.policy_stats` computes them). Saved with the weights.
        text_encoder: required when ``config.text.encoder == "external"``: any :class:`TextEncoder`. An
            ``nn.Module`` encoder is registered as a submodule, so its weights are saved and trained too.
        embodiment: the robot (default: the shipped one named ``config.embodiment``); its ``image_keys`` are the
            camera views the policy reads, one or more.
    """

    checkpoint_kind = CHECKPOINT_KIND
    config_class = PolicyModelConfig

    def __init__(self, config: PolicyModelConfig, stats: Mapping, text_encoder: TextEncoder | None = None,
                 embodiment: Embodiment | None = None):
        super().__init__()
        self.config = cfg = config
        emb = embodiment if embodiment is not None else get_embodiment(cfg.embodiment)
        if emb.name != cfg.embodiment:
            raise ValueError(f"embodiment {emb.name!r} does not match config.embodiment {cfg.embodiment!r}")
        self.embodiment = emb
        A, S, D, H = emb.action_dim, emb.state_dim, cfg.d_model, cfg.horizon
        dims = {"state": S, "actions": A, **({"trajectory": POSE_DIM} if cfg.trajectory_guidance else {})}
        wrong = {k: (len(stats[k]["mean"]) if k in stats else None, d) for k, d in dims.items()
                 if k not in stats or len(stats[k]["mean"]) != d}
        if wrong:
            raise ValueError(f"stats do not fit embodiment {emb.name!r}: " + "; ".join(
                f"{k}: got {'none' if g is None else f'{g} dims'}, need {d}" for k, (g, d) in wrong.items()))
        self.normalizer = Normalizer({k: stats[k] for k in dims})
        # Vision: shared CNN (fewer parameters, views told apart by view_embed) or one CNN per view.
        views = emb.image_keys
        if cfg.share_image_encoder:
            self.image_encoder = ImageEncoder(cfg.image_encoder)
        else:
            self.image_encoders = nn.ModuleDict({k: ImageEncoder(cfg.image_encoder) for k in views})
        self.image_proj = nn.Linear(cfg.image_encoder.out_dim, D)
        self.view_embed = nn.Parameter(torch.randn(len(views), D) * 0.02)
        self.state_proj = MLP(S, D, D)
        if cfg.text.encoder == "learned":
            if text_encoder is not None:
                raise ValueError("text_encoder given but config.text.encoder is 'learned' (set it to 'external')")
            self.text_encoder = LearnedTextEncoder(cfg.text, D)
        else:
            if not isinstance(text_encoder, TextEncoder):
                raise ValueError("config.text.encoder is 'external': pass a text_encoder with out_dim and "
                                 "encode(list[str]) -> (tokens (B, L, D), pad_mask (B, L))")
            self.text_encoder = text_encoder
        self.text_proj = nn.Identity() if self.text_encoder.out_dim == D else nn.Linear(self.text_encoder.out_dim, D)
        # Suffix streams. The trajectory-only parameters are traj_in, traj_out and traj_pos.
        self.action_in, self.action_out = nn.Linear(A, D), nn.Linear(D, A)
        self.action_pos = nn.Parameter(torch.randn(H, D) * 0.02)
        if cfg.trajectory_guidance:
            self.traj_in, self.traj_out = nn.Linear(POSE_DIM, D), nn.Linear(D, POSE_DIM)
            self.traj_pos = nn.Parameter(torch.randn(H, D) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(2 * D, D), nn.SiLU(), nn.Linear(D, D))  # pi0 action_time_mlp
        self.expert = ExpertTransformer(D, cfg.num_layers, cfg.num_heads, cfg.mlp_ratio, cfg.dropout, cfg.gelu)

    # ------------------------------------------------------------------------------------------ helpers
    @property
    def device(self) -> torch.device:
        return self.action_pos.device

    @property
    def streams(self) -> tuple[str, ...]:
        """Suffix streams in token order: ``("trajectory", "actions")`` or ``("actions",)``."""
        return ("trajectory", "actions") if self.config.trajectory_guidance else ("actions",)

    def _stream_dims(self) -> dict[str, int]:
        return {"trajectory": POSE_DIM, "actions": self.embodiment.action_dim}

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def trajectory_head_parameters(self) -> int:
        """Parameters that exist only for the trajectory stream (input/output projections and positional
        embeddings), the "Trajectory head" row of the paper's efficiency table; 0 without guidance."""
        if not self.config.trajectory_guidance:
            return 0
        mods = (self.traj_in, self.traj_out)
        return sum(p.numel() for m in mods for p in m.parameters()) + self.traj_pos.numel()

    def parameter_groups(self, weight_decay: float) -> list[dict]:
        """Two optimizer groups: weights of Linear/Conv layers decay; biases, norms, embeddings and positional
        parameters (1-D, or the ``*_pos`` / ``*_embed`` / embedding tables) do not."""
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            if not p.requires_grad:
                continue
            leaf = name.rsplit(".", 1)[-1]
            skip = p.dim() < 2 or leaf.endswith(("_pos", "_embed", "position")) or ".word." in name
            (no_decay if skip else decay).append(p)
        return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]

    # ------------------------------------------------------------------------------------------ embeddings
    def embed_prefix(self, inputs: Mapping) -> tuple[torch.Tensor, torch.Tensor]:
        """Checked inputs (:func:`check_observation`) -> prefix tokens ``(B, Np, D)`` and pad mask ``(B, Np)``.

        Order: view tokens (``token_grid**2`` grid tokens + 1 keypoint token per view, embodiment ``image_keys``
        order), state token, words.
        """
        tokens, views = [], self.embodiment.image_keys
        if self.config.share_image_encoder:  # every view through the one CNN in one batch (fewer, larger kernels)
            grid, keypoints = self.image_encoder(torch.cat([inputs[k] for k in views]))
            feats = zip(grid.chunk(len(views)), keypoints.chunk(len(views)))
        else:
            feats = (self.image_encoders[k](inputs[k]) for k in views)
        for i, (grid, keypoints) in enumerate(feats):  # (B, g*g, C) tokens, (B, C) spatial-softmax summary
            # the keypoint summary rides along as one more token: precise positions the coarse grid averages out
            tokens.append(self.image_proj(torch.cat([grid, keypoints[:, None]], 1)) + self.view_embed[i])
        tokens.append(self.state_proj(self.normalizer.normalize("state", inputs["state"]))[:, None])
        B = inputs["state"].shape[0]
        text, text_mask = self.text_encoder.encode(inputs["instruction"])
        if text.dim() != 3 or text.shape[0] != B or text_mask.shape != text.shape[:2] or text_mask.dtype != torch.bool:
            raise ValueError(f"text encoder must return (B={B}, L, D) tokens and a (B, L) bool mask, got "
                             f"{tuple(text.shape)} and {tuple(text_mask.shape)} {text_mask.dtype}")
        tokens.append(self.text_proj(text.to(self.device, torch.float32)))
        n_obs = sum(t.shape[1] for t in tokens[:-1])
        pad = torch.cat([torch.ones(B, n_obs, dtype=torch.bool, device=self.device), text_mask.to(self.device)], 1)
        return torch.cat(tokens, 1), pad

    @torch.no_grad()
    def encode_observation(self, obs: Mapping) -> tuple[torch.Tensor, torch.Tensor]:
        """An observation batch -> its prefix ``(tokens (B, Np, D), pad (B, Np))``, checked and embedded once, for
        :meth:`sample`'s ``prefix=`` (several sampling calls of one replan share it)."""
        _, inputs = check_observation(obs, self.embodiment, self.config.image_size, self.device)
        return self.embed_prefix(inputs)

    def embed_suffix(self, x_t: Mapping[str, torch.Tensor], time: torch.Tensor) -> torch.Tensor:
        """Noisy standardized streams ``{"trajectory": (B, H, 7), "actions": (B, H, A)}`` at flow time ``(B,)``
        -> suffix tokens ``(B, n_streams * H, D)`` in :attr:`streams` order."""
        cfg = self.config
        t_emb = time_embedding(time.float(), cfg.d_model, cfg.time_min_period, cfg.time_max_period)
        out = []
        for s in self.streams:
            proj, pos = (self.traj_in, self.traj_pos) if s == "trajectory" else (self.action_in, self.action_pos)
            e = proj(x_t[s])
            e = self.time_mlp(torch.cat([e, t_emb[:, None].expand_as(e)], -1))
            out.append(e + pos)
        return torch.cat(out, 1)

    def _heads(self, h: torch.Tensor) -> dict[str, torch.Tensor]:
        """Suffix outputs ``(B, n_streams * H, D)`` (prefix rows removed) -> velocities per stream."""
        H = self.config.horizon
        if h.shape[1] != len(self.streams) * H:
            raise ValueError(f"_heads expects {len(self.streams) * H} suffix tokens, got {h.shape[1]}")
        v = {"actions": self.action_out(h[:, -H:])}
        if self.config.trajectory_guidance:
            v["trajectory"] = self.traj_out(h[:, :H])
        return v

    def _attention_mask(self, prefix_pad: torch.Tensor) -> torch.Tensor:
        """Group-causal ``(B, N, N)`` mask for a prefix with pad mask ``(B, Np)``."""
        B, Np = prefix_pad.shape
        markers = group_causal_markers(Np, self.config.horizon, self.config.trajectory_guidance).to(self.device)
        n_suffix = markers.numel() - Np
        pad = torch.cat([prefix_pad, torch.ones(B, n_suffix, dtype=torch.bool, device=self.device)], 1)
        return make_attention_mask(markers.expand(B, -1), pad)

    def _check_streams(self, x: Mapping, B: int, what: str) -> dict[str, torch.Tensor]:
        if not isinstance(x, Mapping) or set(x) != set(self.streams):
            raise ValueError(f"{what} must be a dict with keys {list(self.streams)}, got "
                             f"{sorted(x) if isinstance(x, Mapping) else type(x).__name__}")
        out = {}
        for s in self.streams:
            want = (B, self.config.horizon, self._stream_dims()[s])
            if not isinstance(x[s], torch.Tensor) or tuple(x[s].shape) != want:
                raise ValueError(f"{what}[{s!r}] must be a tensor {want}, got "
                                 f"{tuple(x[s].shape) if isinstance(x[s], torch.Tensor) else type(x[s]).__name__}")
            if not torch.compiler.is_compiling() and not bool(torch.isfinite(x[s]).all()):
                raise ValueError(f"{what}[{s!r}] contains NaN or inf")
            out[s] = x[s].to(self.device, torch.float32)
        return out

    # ------------------------------------------------------------------------------------------ model API
    def forward(self, obs: Mapping, x_t: Mapping[str, torch.Tensor], time: torch.Tensor) -> dict[str, torch.Tensor]:
        """Velocity fields at noisy standardized streams ``x_t`` and flow times ``time`` ``(B,)``.

        Returns:
            ``{"actions": v_a (B, H, A)[, "trajectory": v_tau (B, H, 7)]}`` in standardized space.
        """
        B, inputs = check_observation(obs, self.embodiment, self.config.image_size, self.device)
        x_t = self._check_streams(x_t, B, "x_t")
        prefix, pad = self.embed_prefix(inputs)
        h = self.expert(torch.cat([prefix, self.embed_suffix(x_t, time.to(self.device))], 1),
                        self._attention_mask(pad))
        return self._heads(h[:, prefix.shape[1]:])

    def compute_loss(self, batch: Mapping, noise: Mapping | None = None, time: torch.Tensor | None = None,
                     generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Joint flow-matching loss (Eq. ``vla_flow_loss``) on a training batch (module docstring of
        :mod:`dt_gym.models.policy_inputs` for the keys and shapes).

        Args:
            batch: observation keys plus ``actions`` ``(B, H, A)`` and ``trajectory`` ``(B, H, 7)`` (in ``B_t``;
                ignored without trajectory guidance), optionally ``valid`` ``(B, H)`` bool: steps that exist (the
                loss skips padded ones).
            noise: optional standardized-space noise ``{"trajectory": (B, H, 7), "actions": (B, H, A)}``;
                default independent ``N(0, I)`` per stream from ``generator``.
            time: optional flow times ``(B,)`` shared by both streams; default pi0's Beta sampling.
            generator: randomness for the default noise / time.

        Returns:
            ``{"loss", "loss_action"[, "loss_traj"]}`` scalars (``loss_traj`` only with trajectory guidance).
        """
        cfg, emb = self.config, self.embodiment
        B, inputs = check_observation(batch, emb, cfg.image_size, self.device)
        actions, traj = check_labels(batch, B, cfg.horizon, emb.action_dim, cfg.trajectory_guidance, self.device)
        x = {"actions": self.normalizer.normalize("actions", actions)}
        if cfg.trajectory_guidance:
            # Sign-align quaternions to the current EE orientation in B_t (state ee_state), then standardize.
            ref = inputs["state"][:, list(emb.ee_state[3:])]
            x["trajectory"] = self.normalizer.normalize("trajectory", align_trajectory_quaternions(traj, ref))
        if noise is None:
            noise = {s: torch.randn(x[s].shape, generator=generator, device=self.device) for s in self.streams}
        noise = self._check_streams(noise, B, "noise")
        if time is None:
            time = sample_time_beta(B, generator, cfg.time_beta_alpha, cfg.time_beta_beta, cfg.time_scale,
                                    cfg.time_offset, device=self.device)
        time = torch.as_tensor(time, dtype=torch.float32, device=self.device)
        if time.shape != (B,) or (not torch.compiler.is_compiling() and not bool(((time >= 0) & (time <= 1)).all())):
            raise ValueError(f"time must be ({B},) in [0, 1], got shape {tuple(time.shape)}")
        x_t, u_t = interpolate(x, noise, time)
        prefix, pad = self.embed_prefix(inputs)
        h = self.expert(torch.cat([prefix, self.embed_suffix(x_t, time)], 1), self._attention_mask(pad))
        v = {k: t.float() for k, t in self._heads(h[:, prefix.shape[1]:]).items()}  # fp32 loss under autocast
        # steps a window pads past its episode's end carry made-up labels (the last action, the last pose): the
        # loss skips them (batch["valid"], (B, H)), so plan and actions never learn to disagree there
        w = self._step_weights(batch, B)
        out = {"loss_action": self._masked_mse(v["actions"], u_t["actions"], w)}
        loss = cfg.lambda_action * out["loss_action"]
        if cfg.trajectory_guidance:
            out["loss_traj"] = self._masked_mse(v["trajectory"], u_t["trajectory"], w)
            loss = loss + cfg.lambda_traj * out["loss_traj"]
        return {"loss": loss, **out}

    def _step_weights(self, batch: Mapping, B: int) -> torch.Tensor | None:
        """``(B, H)`` float weights of the real (not padded) steps, or ``None`` when the batch has no mask."""
        if "valid" not in batch:
            return None
        valid = torch.as_tensor(batch["valid"], device=self.device)
        if valid.shape != (B, self.config.horizon) or valid.dtype != torch.bool:
            raise ValueError(f"batch['valid'] must be bool ({B}, {self.config.horizon}), got {valid.dtype} "
                             f"{tuple(valid.shape)}")
        return valid.float()

    @staticmethod
    def _masked_mse(pred: torch.Tensor, target: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
        """Mean squared error over ``(B, H, D)``, counting only steps with weight 1 when ``w`` is given."""
        sq = (pred - target).pow(2)
        if w is None:
            return sq.mean()
        return (sq * w[..., None]).sum() / (w.sum() * sq.shape[-1]).clamp_min(1.0)

    def _expert_in(self, precision: str) -> nn.Module:
        """The action expert for inference at ``precision`` (:func:`~dt_gym.models.precision.inference_copy`)."""
        return inference_copy(self, "expert", precision)

    @torch.no_grad()
    def sample(self, obs: Mapping, num_steps: int | None = None, generator: torch.Generator | None = None,
               noise: Mapping | None = None, use_cache: bool = True, num_samples: int = 1,
               init: Mapping | None = None, start_time: float = 1.0,
               precision: str = "fp32", prefix: tuple[torch.Tensor, torch.Tensor] | None = None
               ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Generate action chunks and (with guidance) planned EE trajectories.

        Both streams start from independent ``N(0, I)`` noise at ``t = 1`` and are integrated together with
        ``K`` Euler steps to ``t = 0`` (paper: "jointly integrates the learned velocity fields").

        Args:
            obs: observation batch (``head_rgb``, ``wrist_rgb``, ``state``, ``instruction``).
            num_steps: ``K`` (default ``config.num_inference_steps``).
            generator: randomness for the noise (drawn trajectory first, then actions), or one generator per
                observation row (its ``num_samples`` rows drawn from it alone: :mod:`dt_gym.seeding`).
            noise: explicit standardized-space noise ``{"trajectory": (M, H, 7), "actions": (M, H, A)}``,
                ``M = B * num_samples``.
            use_cache: True encodes the prefix through the Transformer once and reuses its keys/values at every
                step; False runs the full Transformer over prefix + suffix every step (same result to float
                tolerance; the image/text encoders run once either way).
            num_samples: samples per observation; the prefix is encoded once per observation and shared.
            init: re-sample near given chunks: ``{"actions": (M, H, A)[, "trajectory": (M, H, 7)]}`` in env units /
                ``B_t``, noised to ``x_s = s * eps + (1 - s) * x`` at ``s = start_time`` and integrated from there
                (``K * start_time`` steps, at least one).
            start_time: flow time of ``init`` in ``(0, 1]``.
            precision: ``"fp32"``, or ``"bf16"``: the action expert (the Transformer that every Euler step runs)
                uses a bf16 copy of its weights, the encoders and output heads stay fp32. Real bf16 matmuls with no
                per-op weight casts (autocast's cost at these small sizes); outputs move by about a millimetre.
            prefix: ``embed_prefix``'s ``(tokens (B, Np, D), pad (B, Np))`` of these observations, when the caller
                already has them (a replan's proposal and its extra samples share one encoding); ``obs`` is then
                not re-encoded.

        Returns:
            ``actions`` ``(B, H, A)`` in the env's normalized action space (not clipped to ``[-1, 1]``; clip in
            the env wrapper if needed) and ``trajectory`` ``(B, H, 7)`` EE poses in ``B_t`` with unit
            quaternions, or ``None`` without trajectory guidance; ``(B, n, H, ...)`` for ``num_samples = n > 1``.
            Call ``.eval()`` first if ``dropout > 0``.
        """
        return integrate_chunks(self, obs, num_steps, generator, noise, use_cache, num_samples, init, start_time,
                                precision, prefix)

    # ------------------------------------------------------------------------------------------ checkpoints
    # save_pretrained / from_pretrained(directory, embodiment=None, map_location="cpu", text_encoder=None) /
    # load_weights come from dt_gym.checkpoint.PretrainedModel, the loader every dt_gym model shares.
    _migrate_config = staticmethod(lambda config: {"gelu": "tanh", **config})  # older checkpoints: the tanh GELU
    @classmethod
    def _from_checkpoint(cls, config: PolicyModelConfig, stats: dict, embodiment: Embodiment,
                         text_encoder: TextEncoder | None = None) -> TrajectoryGuidedPolicyModel:
        if embodiment.name != config.embodiment:
            raise CheckpointError(f"the checkpoint's policy was built for embodiment {config.embodiment!r}, "
                                  f"not {embodiment.name!r}")
        return cls(config, stats, text_encoder, embodiment)
