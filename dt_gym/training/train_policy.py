"""Stage I: train the trajectory-guided (or action-only) flow-matching policy (``dt-gym train-policy``).

    dt-gym train-policy --data demos_*.h5 --out runs/policy_traj
    dt-gym train-policy --data demos_*.h5 --out runs/policy_action_only --no-trajectory-guidance
    dt-gym train-policy --data demos_*.h5 dagger_*.h5 --out runs/policy_ft --init-from runs/policy_traj   # fine-tune
    torchrun --nproc_per_node 2 -m dt_gym.training.train_policy --data ... --out ...   # DDP

Multi-task: every task's demonstrations go into one model; the instruction is the task signal (the vocabulary
is built from the training instructions and stored in the checkpoint). Both ablation variants use the same
data, steps, batch size and seed, so the comparison is at equal budget (paper, "Baselines and variants").

Relabelled (DAgger) episodes train on the expert's chunk at each visited state (:mod:`dt_gym.data.labels`).
``--init-from CHECKPOINT`` starts from a trained policy's weights and normalization statistics (its architecture
and vocabulary too) with a fresh optimizer and schedule: fine-tuning on aggregated data, as each DAgger round does.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dt_gym.safe_io import atomic_write_text
from dt_gym.training.datasets import load_training_data
from dt_gym.training.loop import (
    TrainConfig,
    add_train_arguments,
    check_output_dir,
    distributed_context,
    seed_everything,
    train,
    train_config_from_args,
)

__all__ = ["add_arguments", "run", "train_policy"]


def train_policy(data: list[str], out: str | Path, trajectory_guidance: bool = True, preset: str = "small",
                 train_config: TrainConfig | None = None, val_fraction: float = 0.1, resume: bool = False,
                 device: str = "cpu", progress: bool = True, overwrite: bool = False,
                 init_from: str | Path | None = None, **config_overrides):
    """Train and save a policy; returns ``(model, TrainResult, data_summary)``.

    ``init_from``: a policy checkpoint to start from (weights and statistics only; the optimizer starts fresh);
    its config is the architecture (``preset`` is ignored, ``config_overrides`` must not be given).

    ``out`` is checked first (:func:`~dt_gym.training.loop.check_output_dir`): an existing run there is replaced
    only with ``overwrite`` or continued with ``resume``.
    """
    from dt_gym.cli_args import check_device
    from dt_gym.models.policy_config import PolicyModelConfig
    from dt_gym.models.policy_inputs import policy_stats
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
    from dt_gym.models.text import TextConfig, build_vocabulary

    check_output_dir(out, overwrite=overwrite, resume=resume)
    check_device(device)
    tc = train_config or TrainConfig()
    seed_everything(tc.seed)
    init = _initial_model(init_from, trajectory_guidance, config_overrides) if init_from is not None else None
    horizon = init.config.horizon if init is not None else config_overrides.get("horizon", 16)
    # Windows near an episode's end are padded (last action / pose repeated): the final approach before success
    # is where a policy most needs data.
    td = load_training_data(data, horizon=horizon, val_fraction=val_fraction, seed=tc.seed, pad_end=True,
                            labels=True)
    if init is not None:
        return _train(_fits_data(init, td, init_from), td, tc, out, trajectory_guidance, "from checkpoint",
                      resume, device, progress, {"init_from": str(init_from)})
    size = td.image_size or 96
    saved = _saved_config(out) if resume else None
    if saved is not None and "gelu" not in config_overrides:
        config_overrides["gelu"] = saved.gelu  # a resumed run keeps the activation it started with
    cfg = PolicyModelConfig.preset(preset, embodiment=td.embodiment.name, trajectory_guidance=trajectory_guidance,
                                   image_size=(size, size),
                                   text=TextConfig(vocabulary=build_vocabulary(td.train.vocabulary_text)),
                                   **config_overrides)
    if saved is not None and cfg.diff(saved):
        raise ValueError(f"--resume: the run in {out} was started with another policy config (differs in "
                         f"{', '.join(cfg.diff(saved))}); resume it with the data and flags it was started with")
    state, actions, traj = td.train.window_arrays()
    stats = policy_stats(td.embodiment, state, actions, traj if trajectory_guidance else None)
    model = TrajectoryGuidedPolicyModel(cfg, stats, embodiment=td.embodiment)  # the robot the data was recorded on
    return _train(model, td, tc, out, trajectory_guidance, preset, resume, device, progress)


def _train(model, td, tc: TrainConfig, out, trajectory_guidance: bool, preset: str, resume: bool, device: str,
           progress: bool, extra: dict | None = None):
    if distributed_context().is_main:
        print(f"policy ({'trajectory-guided' if trajectory_guidance else 'action-only'}, {preset}): "
              f"{model.num_parameters():,} parameters ({model.trajectory_head_parameters():,} trajectory head); "
              f"{len(td.train)} train windows", file=sys.stderr)
    result = train(model, td.train, td.val, tc, out, resume=resume, device=device, progress=progress)
    if distributed_context().is_main:
        summary = {"trajectory_guidance": trajectory_guidance, "preset": preset,
                   "num_parameters": model.num_parameters(),
                   "trajectory_head_parameters": model.trajectory_head_parameters(), "data": td.summary(),
                   "train": tc.__dict__, "best_val_loss": result.best_val_loss, "steps": result.steps,
                   "seconds": round(result.seconds, 1), "stopped_early": result.stopped_early,
                   "precision": result.precision, **(extra or {})}
        atomic_write_text(Path(out, "train_summary.json"), json.dumps(summary, indent=2))
    return model, result, td.summary()


def _fits_data(model, td, init_from):
    """The checkpoint a fine-tuning run starts from, checked against the loaded data."""
    from dt_gym.models.text import split_words

    cfg = model.config
    if td.image_size is not None and tuple(cfg.image_size) != (td.image_size, td.image_size):
        raise ValueError(f"--init-from {init_from}: the checkpoint sees {tuple(cfg.image_size)} images, the data "
                         f"holds {td.image_size}x{td.image_size}; record the data at the checkpoint's image size")
    model.embodiment.check_same(td.embodiment, what=f"--init-from {init_from} vs the data")
    unknown = sorted({w for text in td.train.vocabulary_text for w in split_words(text)} - set(cfg.text.vocabulary))
    if unknown and distributed_context().is_main:
        print(f"train-policy --init-from: instruction words {unknown} are not in the checkpoint's vocabulary (they "
              f"read as [UNK])", file=sys.stderr)
    return model


def _initial_model(init_from, trajectory_guidance: bool, config_overrides: dict):
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

    if config_overrides:
        raise ValueError(f"--init-from: the architecture comes from the checkpoint; drop {sorted(config_overrides)}")
    model = TrajectoryGuidedPolicyModel.from_pretrained(init_from)
    if model.config.trajectory_guidance != trajectory_guidance:
        kind = "trajectory-guided" if model.config.trajectory_guidance else "action-only"
        raise ValueError(f"--init-from {init_from}: that checkpoint is {kind}; pass --no-trajectory-guidance "
                         f"exactly when it is action-only")
    return model


def _saved_config(out: str | Path):
    """The (migrated) config of the checkpoint a run in ``out`` has saved, or ``None`` before its first save."""
    from dt_gym.checkpoint import read_checkpoint_config
    from dt_gym.models.policy_config import PolicyModelConfig
    from dt_gym.models.policy_model import CHECKPOINT_KIND, TrajectoryGuidedPolicyModel

    if not (Path(out) / "config.json").is_file():
        return None
    meta = read_checkpoint_config(out, CHECKPOINT_KIND)
    return PolicyModelConfig.from_dict(TrajectoryGuidedPolicyModel._migrate_config(dict(meta["config"])))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", nargs="+", required=True, help="expert demonstration .h5 files (all tasks)")
    p.add_argument("--no-trajectory-guidance", action="store_true",
                   help="the action-only ablation (paper: DT w/o trajectory guidance)")
    p.add_argument("--preset", default="small", choices=["small", "paper"])
    p.add_argument("--init-from", default=None, metavar="CHECKPOINT_DIR",
                   help="start from this policy checkpoint's weights and statistics (fresh optimizer): fine-tuning")
    add_train_arguments(p, steps=6000, lr=3e-4, val_every=500)


def run(args: argparse.Namespace) -> int:
    tc = train_config_from_args(args)
    model, result, data = train_policy(args.data, args.out, not args.no_trajectory_guidance, args.preset, tc,
                                       args.val_fraction, args.resume, args.device, overwrite=args.overwrite,
                                       init_from=args.init_from)
    if distributed_context().is_main:
        print(f"saved {args.out}: best val loss {result.best_val_loss:.4f} after {result.steps} steps "
              f"({result.seconds:.0f} s)")
    return 0


if __name__ == "__main__":  # torchrun -m dt_gym.training.train_policy ...
    parser = argparse.ArgumentParser(prog="train_policy")
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
