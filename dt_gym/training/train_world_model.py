"""Stage II: train a trajectory world model on interaction windows (``dt-gym train-wm``).

    dt-gym train-wm --data wm_data.h5 --arch gru --preset small --out runs/wm_gru
    torchrun --nproc_per_node 2 -m dt_gym.training.train_world_model --data ... --out ...   # DDP (gloo on CPU)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dt_gym.cli_args import positive_int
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

__all__ = ["add_arguments", "run", "train_world_model"]


def _fk_rollouts(embodiment, horizon: int, state, actions, chunk: int = 2048):
    """Open-loop FK trajectories ``(M, H, 7)`` of every training window (the kinematic prior's statistics)."""
    import numpy as np
    import torch
    from tqdm.auto import tqdm

    from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

    fk = AnalyticalFKModel(AnalyticalFKConfig(embodiment=embodiment.name, horizon=horizon), embodiment)
    out = []
    for s in tqdm(range(0, len(state), chunk), desc="FK prior", disable=not distributed_context().is_main):
        ctx = fk.encode({"state": torch.as_tensor(state[s:s + chunk])})
        out.append(fk.rollout(ctx, torch.as_tensor(actions[s:s + chunk])[:, None])[:, 0].numpy())
    return np.concatenate(out)


def heldout_xyz_ade(model, dataset, batch_size: int = 256) -> float:
    """Mean per-waypoint xyz error (m) of ``model``'s predictions of the recorded chunks of ``dataset``."""
    import torch
    from torch.utils.data import DataLoader

    total, count = 0.0, 0
    model.eval()
    with torch.no_grad():
        for batch in DataLoader(dataset, batch_size=batch_size):
            pred = model.predict(batch, batch["actions"])
            err = (pred[..., :3] - batch["trajectory"][..., :3].to(pred)).norm(dim=-1)
            valid = batch["valid"].to(err.device)
            total, count = total + float((err * valid).sum()), count + int(valid.sum())
    return total / max(count, 1)


def train_world_model(data: list[str], out: str | Path, arch: str = "gru", preset: str = "small",
                      train_config: TrainConfig | None = None, val_fraction: float = 0.1,
                      max_episodes: int | None = None, resume: bool = False, device: str = "cpu",
                      progress: bool = True, overwrite: bool = False, **config_overrides):
    """Train and save a world model; returns ``(model, TrainResult, data_summary)``.

    ``out`` is checked first (:func:`~dt_gym.training.loop.check_output_dir`): an existing run there is replaced
    only with ``overwrite`` or continued with ``resume``.
    """
    from dt_gym.cli_args import check_device
    from dt_gym.models.world_models import WorldModelConfig, build_world_model, compute_world_model_stats

    check_output_dir(out, overwrite=overwrite, resume=resume)
    check_device(device)
    tc = train_config or TrainConfig()
    seed_everything(tc.seed)
    td = load_training_data(data, horizon=config_overrides.get("horizon", 16), val_fraction=val_fraction,
                            seed=tc.seed, max_episodes=max_episodes)
    cfg = WorldModelConfig(arch=arch, preset=preset, embodiment=td.embodiment.name,
                           image_size=td.image_size or 96, **config_overrides)
    state, actions, traj = td.train.window_arrays()
    prior = _fk_rollouts(td.embodiment, cfg.horizon, state, actions) if cfg.kinematic_prior else None
    stats = compute_world_model_stats(td.embodiment, state, actions, traj, relative=cfg.relative, prior=prior)
    model = build_world_model(cfg, stats, td.embodiment)
    if distributed_context().is_main:
        print(f"world model {arch}/{preset}: {model.num_parameters():,} parameters; "
              f"{len(td.train)} train / {0 if td.val is None else len(td.val)} val windows", file=sys.stderr)
    result = train(model, td.train, td.val, tc, out, resume=resume, device=device, progress=progress)
    val_ade = None
    if distributed_context().is_main and td.val is not None:
        # the refiner's margin rule needs the model's own error: measure the saved (best) weights once, keep it
        from dt_gym.models.world_models import load_world_model

        best = load_world_model(out, td.embodiment)
        val_ade = heldout_xyz_ade(best, td.val)
        best.checkpoint_extra["val_xyz_ade_m"] = round(val_ade, 6)
        best.save_pretrained(out)
    if distributed_context().is_main:
        summary = {"arch": arch, "preset": preset, "kinematic_prior": cfg.kinematic_prior,
                   "value_head": cfg.value_head, "val_xyz_ade_m": val_ade,
                   "num_parameters": model.num_parameters(), "data": td.summary(),
                   "train": tc.__dict__, "best_val_loss": result.best_val_loss, "steps": result.steps,
                   "seconds": round(result.seconds, 1), "stopped_early": result.stopped_early,
                   "precision": result.precision}
        atomic_write_text(Path(out, "train_summary.json"), json.dumps(summary, indent=2))
    return model, result, td.summary()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", nargs="+", required=True, help="episode .h5 files (dt_gym or MS-HAB layout)")
    p.add_argument("--arch", default="gru", choices=["gru", "transformer", "cross_attention", "diffusion"])
    p.add_argument("--preset", default="small", choices=["small", "paper"])
    p.add_argument("--kinematic-prior", action="store_true",
                   help="learn the deviation from the chunk's open-loop FK rollout (a physics prior)")
    p.add_argument("--value-head", action="store_true",
                   help="also learn success-to-go from the trials' outcomes (the refiner's value score)")
    p.add_argument("--max-episodes", type=positive_int, default=None, help="use only this many training episodes")
    add_train_arguments(p, steps=4000, lr=1e-3, val_every=500, patience=4)


def run(args: argparse.Namespace) -> int:
    tc = train_config_from_args(args)
    model, result, data = train_world_model(args.data, args.out, args.arch, args.preset, tc, args.val_fraction,
                                            args.max_episodes, args.resume, args.device,
                                            overwrite=args.overwrite, kinematic_prior=args.kinematic_prior,
                                            value_head=args.value_head)
    if distributed_context().is_main:
        print(f"saved {args.out}: best val loss {result.best_val_loss:.4f} after {result.steps} steps "
              f"({result.seconds:.0f} s, {data['train_windows']} windows)")
    return 0


if __name__ == "__main__":  # torchrun -m dt_gym.training.train_world_model ...
    parser = argparse.ArgumentParser(prog="train_world_model")
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
