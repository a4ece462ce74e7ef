"""A trajectory-guided policy's image encoder saved on its own: what a model built on the policy's *frozen* camera
features (the modular policy's object estimators) needs, so that the policy itself can be retrained and shipped
without changing those features.

A frozen-encoder directory is a policy checkpoint (``config.json`` of the policy's kind, ``stats.json``,
``model.safetensors``) whose weights are only the image encoder's tensors (``image_encoder.*`` or
``image_encoders.*``) and the normalizer's buffers, about a quarter of the policy's bytes; ``config.json``'s
``extra.source_sha256`` is the SHA-256 of the ``model.safetensors`` it was cut from. :func:`load_frozen_encoder`
builds the policy's architecture from the config, loads those tensors (every one of them, nothing else) and
returns the model in eval mode: its :func:`~dt_gym.models.object_estimator.camera_features` are bit-identical to
the source policy's; its other modules are untrained and must not be used to act.
"""

from __future__ import annotations

from pathlib import Path

from dt_gym.checkpoint import CheckpointError, load_state_dict, read_stats, save_checkpoint

__all__ = ["save_frozen_encoder", "load_frozen_encoder", "ENCODER_PREFIXES"]

ENCODER_PREFIXES = ("image_encoder.", "image_encoders.", "normalizer.")  # the tensors a frozen encoder keeps


def _kept(state_dict: dict) -> dict:
    return {k: v for k, v in state_dict.items() if k.startswith(ENCODER_PREFIXES)}


def save_frozen_encoder(policy_model, source_sha256: str, directory: str | Path) -> Path:
    """Write ``policy_model``'s image encoder (and normalizer) to ``directory``; ``source_sha256``: the SHA-256 of
    the policy's ``model.safetensors`` (what the features' consumers record)."""
    dtype = getattr(policy_model, "stored_weights_dtype", "float32")
    return save_checkpoint(directory, policy_model.checkpoint_kind, policy_model.config.to_dict(),
                           policy_model.embodiment.to_json(), _kept(policy_model.state_dict()),
                           stats=policy_model.normalizer.stats_dict(),
                           extra={"frozen_image_encoder": True, "source_sha256": source_sha256},
                           weights_dtype=dtype, parameters={k for k, _ in policy_model.named_parameters()})


def load_frozen_encoder(directory: str | Path):
    """``(model, source_sha256)``: a :class:`~dt_gym.models.policy_model.TrajectoryGuidedPolicyModel` of the
    directory's architecture with its image encoder loaded (see the module docstring), and the SHA-256 of the
    policy it was cut from. Raises :class:`CheckpointError` if the directory is not a frozen encoder or its tensors
    are not exactly the encoder's."""
    import torch

    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

    d = Path(directory)
    meta, config, emb = TrajectoryGuidedPolicyModel._read(d)
    extra = meta.get("extra") or {}
    if not extra.get("frozen_image_encoder") or not isinstance(extra.get("source_sha256"), str):
        raise CheckpointError(f"{d} is not a frozen image encoder (config.json extra.frozen_image_encoder / "
                              f"source_sha256 missing); save one with save_frozen_encoder")
    model = TrajectoryGuidedPolicyModel._from_checkpoint(config, read_stats(d), emb)

    class _Encoder(torch.nn.Module):  # the policy's tensors a frozen encoder holds, named as in the policy
        def __init__(self):
            super().__init__()
            for name, child in model.named_children():
                if any(p.startswith(name + ".") for p in ENCODER_PREFIXES):
                    self.add_module(name, child)

    load_state_dict(d, _Encoder())  # strict: every encoder tensor, nothing else
    model.checkpoint_extra = dict(extra)
    model.stored_weights_dtype = meta.get("weights_dtype", "float32")
    return model.eval(), extra["source_sha256"]
