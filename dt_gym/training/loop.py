"""The one training loop both stages use: AdamW + warmup/cosine, EMA weights, validation, early stopping,
resumable state, tqdm progress, and DDP through ``torchrun`` (gloo on CPU, nccl on GPU).

A model plugs in by providing ``compute_loss(batch) -> {"loss": scalar, ...}`` and ``save_pretrained(dir)``.
The loop never looks inside the batch except to move tensors to the device and to apply image augmentation.
"""

from __future__ import annotations

import copy
import json
import math
import os
import random
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset
from tqdm.auto import tqdm

from dt_gym.cli_args import device as device_arg
from dt_gym.cli_args import nonnegative_int, positive_int
from dt_gym.config_checks import check_numbers
from dt_gym.config_cli import add_config_arguments, config_from_args
from dt_gym.models.precision import (
    PRECISION_CHOICES,
    autocast,
    check_precision,
    describe_precision,
    resolve_precision,
)
from dt_gym.training.train_state import TrainStateError, load_train_state, previous_state, save_train_state  # noqa: F401

__all__ = ["TrainConfig", "TrainResult", "train", "seed_everything", "random_shift", "distributed_context",
           "add_train_arguments", "train_config_from_args", "check_output_dir", "load_train_state",
           "save_train_state", "TrainStateError"]


@dataclass
class TrainConfig:
    steps: int = 2000  # optimizer steps (the budget; identical across ablation variants)
    batch_size: int = 64  # global batch size (split across DDP ranks)
    lr: float = 3e-4  # peak learning rate
    weight_decay: float = 1e-4  # AdamW weight decay
    warmup_steps: int = 100  # linear warmup, then cosine decay to lr * min_lr_ratio
    min_lr_ratio: float = 0.05  # the cosine decay ends at lr * min_lr_ratio
    grad_clip: float = 1.0  # global grad-norm clip (0 disables)
    ema_decay: float = 0.995  # EMA of the weights, used for validation and saving (0 disables)
    val_every: int = 200  # validate (and maybe checkpoint) every this many steps
    patience: int = 0  # early stopping: stop after this many validations without improvement (0 = never)
    image_shift: int = 4  # random-shift augmentation in pixels (DrQ-style pad + crop); 0 disables
    seed: int = 0  # seed of the weights' init, the batches and the augmentation
    num_workers: int = 0  # DataLoader workers (0 is fastest for in-memory windows on 2 cores)
    log_every: int = 20  # print the training loss every this many steps
    threads: int | None = None  # torch intra-op threads; 1 avoids oversubscription when other jobs share the CPU
    precision: str = "auto"  # forward pass: auto (bf16 where the device computes it natively, else fp32) | fp32 |
    # bf16 (autocast, fp32 weights and loss; emulated and up to 11x slower on CPUs without AMX / AVX-512 BF16)
    compile: bool = False  # torch.compile the loss (fuses casts and elementwise ops; compiling takes minutes)
    save_every: int = 0  # also keep the EMA weights every this many steps in OUT/step_<N>/ (0: only the best)

    def __post_init__(self):
        check_numbers(self)  # every number finite (a NaN passes comparisons), ints ints
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("TrainConfig: steps and batch_size must be >= 1")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"TrainConfig.ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.lr <= 0 or self.val_every < 1 or self.image_shift < 0:
            raise ValueError("TrainConfig: lr > 0, val_every >= 1, image_shift >= 0 required")
        check_precision(self.precision, "TrainConfig.precision", PRECISION_CHOICES)
        if self.save_every < 0:
            raise ValueError(f"TrainConfig.save_every must be >= 0, got {self.save_every}")
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int)
                                         or self.threads < 1):
            raise ValueError(f"TrainConfig.threads must be None (torch's default) or an int >= 1, got "
                             f"{self.threads!r}")
        if self.patience < 0 or self.num_workers < 0:
            raise ValueError(f"TrainConfig: patience and num_workers must be >= 0, got {self.patience}, "
                             f"{self.num_workers}")


# what a training run writes into its --out directory
_RUN_FILES = ("config.json", "model.safetensors", "stats.json", "train_state.pt", "train_state.prev.pt",
              "metrics.jsonl", "train_summary.json")


def check_output_dir(out: str | Path, overwrite: bool = False, resume: bool = False) -> Path:
    """Check ``out`` before any work: a file is an error, and so is a directory that already holds a checkpoint
    or a run, unless ``overwrite`` (replace it) or ``resume`` (continue it from ``train_state.pt``).

    Without this, a run into the shipped checkpoint directory would silently replace the shipped model, and a
    run into a file would train for its whole budget and then fail at the first save.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file; a checkpoint is a directory: give a new directory path")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise NotADirectoryError(f"--out {out}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(f"--out {out}: no write permission for {parent}")
    if resume:
        if not (out / "train_state.pt").is_file() and not (out / "train_state.prev.pt").is_file():
            raise FileNotFoundError(f"--resume: {out / 'train_state.pt'} does not exist (nothing to continue); "
                                    f"drop --resume to start a new run")
        return out
    present = [f for f in _RUN_FILES if (out / f).exists()]
    if present and not overwrite:
        raise FileExistsError(f"--out {out} already holds a run ({', '.join(present)}); pass --overwrite to replace "
                              f"it, --resume to continue it, or choose another directory")
    return out


# TrainConfig fields whose flag takes a validating type (the one-line errors name the flag)
_FLAG_TYPES = {"steps": positive_int, "batch_size": positive_int, "val_every": positive_int,
               "patience": nonnegative_int, "seed": nonnegative_int, "threads": positive_int,
               "save_every": nonnegative_int, "warmup_steps": nonnegative_int, "num_workers": nonnegative_int,
               "log_every": positive_int, "image_shift": nonnegative_int}


def add_train_arguments(p, steps: int, lr: float, val_every: int, patience: int = 0) -> None:
    """The command-line flags both training commands share: one per :class:`TrainConfig` field (generated, so
    the dataclass is the one source of defaults and help), with this stage's ``steps`` / ``lr`` / ``val_every`` /
    ``patience`` defaults, plus the run's ``--out``, ``--overwrite``, ``--resume``, ``--val-fraction`` and
    ``--device``."""
    p.add_argument("--out", required=True, help="checkpoint directory (new, or an existing run with --overwrite / "
                   "--resume)")
    p.add_argument("--overwrite", action="store_true", help="replace the checkpoint and logs already in --out")
    p.add_argument("--resume", action="store_true", help="continue from OUT/train_state.pt")
    p.add_argument("--val-fraction", type=float, default=0.1, help="episodes held out for validation")
    p.add_argument("--device", type=device_arg, default="cpu", help="cpu, cuda, cuda:N or mps")
    stage = {"steps": steps, "lr": lr, "val_every": val_every, "patience": patience}
    add_config_arguments(p, TrainConfig, title="training (TrainConfig)", types=_FLAG_TYPES, defaults=stage,
                         choices={"precision": PRECISION_CHOICES})
    p.set_defaults(_stage_defaults=stage)


def train_config_from_args(args) -> TrainConfig:
    """The :class:`TrainConfig` of the given flags; the others keep this stage's defaults, then the dataclass's."""
    stage = {k: v for k, v in getattr(args, "_stage_defaults", {}).items() if getattr(args, k, None) is None}
    return config_from_args(args, TrainConfig, **stage)


@dataclass
class TrainResult:
    steps: int
    best_val_loss: float  # of the selection criterion: the model's "selection_loss" where it reports one, else "loss"
    final_train_loss: float
    history: list[dict]
    seconds: float  # training wall time of the whole run: a resumed run adds the time its saved state had logged
    stopped_early: bool
    precision: str = "fp32"  # what the forward pass ran in (TrainConfig.precision resolved for the device)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (third-party code may still use the legacy global RNG)
    torch.manual_seed(seed)


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Random translation by up to ``pad`` pixels of ``(B, H, W, C)`` images (DrQ's edge-replicate pad + crop).

    The batch is padded once by clamped index selection, in its own dtype, and each image cropped by slicing: the
    same result bit for bit as padding in float and gathering, 4x faster for a uint8 batch."""
    if pad <= 0:
        return images
    B, H, W, _ = images.shape
    dx = torch.randint(0, 2 * pad + 1, (B,), generator=generator).tolist()
    dy = torch.randint(0, 2 * pad + 1, (B,), generator=generator).tolist()
    padded = images.index_select(1, torch.arange(-pad, H + pad).clamp_(0, H - 1))
    padded = padded.index_select(2, torch.arange(-pad, W + pad).clamp_(0, W - 1))  # (B, H + 2 pad, W + 2 pad, C)
    return torch.stack([padded[b, dy[b]:dy[b] + H, dx[b]:dx[b] + W] for b in range(B)])


@dataclass
class _Dist:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def distributed_context() -> _Dist:
    """Initialise torch.distributed when launched by ``torchrun`` (WORLD_SIZE > 1); gloo on CPU."""
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    if ws <= 1:
        return _Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return _Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


class _LossModule(nn.Module):
    """Wrap ``model.compute_loss`` as ``forward`` so DDP's gradient hooks see the call."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, batch: dict) -> dict:
        return self.model.compute_loss(batch)


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def _lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))


@torch.no_grad()
def _validate(model: nn.Module, loader: DataLoader, device: torch.device) -> dict[str, float]:
    model.eval()
    sums: dict[str, float] = {}
    n = 0
    gen = torch.Generator().manual_seed(1234)  # fixed noise/time draws: comparable across validations
    state = torch.get_rng_state()
    torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=gen)))
    for batch in loader:
        out = model.compute_loss(_to_device(batch, device))
        b = len(batch["state"])
        for k, v in out.items():
            sums[k] = sums.get(k, 0.0) + float(v) * b
        n += b
    torch.set_rng_state(state)
    model.train()
    return {k: v / max(n, 1) for k, v in sums.items()}


def train(model: nn.Module, train_set: Dataset, val_set: Dataset | None, cfg: TrainConfig, out_dir: str | Path,
          resume: bool = False, device: str | torch.device = "cpu", progress: bool = True,
          on_validate: Callable[[int, dict], None] | None = None) -> TrainResult:
    """Train ``model`` and save its best (EMA) weights to ``out_dir`` with ``model.save_pretrained``.

    ``out_dir/train_state.pt`` holds optimizer, schedule, EMA and RNG state; ``resume=True`` continues from it.
    ``out_dir/metrics.jsonl`` logs every validation; its ``seconds`` count the run's training time across resumes
    (time since the last save of an interrupted piece is lost with it). Under ``torchrun`` only rank 0 writes.
    """
    from dt_gym.cli_args import check_device

    dist_ctx = distributed_context()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = check_device(device)
    precision = resolve_precision(cfg.precision, device)
    if progress and dist_ctx.is_main:
        print(f"train: {describe_precision(cfg.precision, precision, device)}", file=sys.stderr)
    out = Path(out_dir)
    seed_everything(cfg.seed + dist_ctx.rank)
    model.to(device).train()
    ema = copy.deepcopy(model).eval() if cfg.ema_decay > 0 else model
    for p in ema.parameters():
        p.requires_grad_(False)
    wrapped: nn.Module = _LossModule(model)
    if cfg.compile:
        wrapped = torch.compile(wrapped)
    if dist_ctx.enabled:
        wrapped = nn.parallel.DistributedDataParallel(wrapped)
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (no_decay if p.ndim < 2 or "pos" in name or "embed" in name else decay).append(p)
    # the fused AdamW kernel does the whole update in one pass (measurably cheaper than the per-tensor loop on CPU)
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr, fused=True)
    sampler = None
    per_rank = max(1, cfg.batch_size // dist_ctx.world_size)
    if dist_ctx.enabled:
        sampler = torch.utils.data.DistributedSampler(train_set, seed=cfg.seed, drop_last=True)
    gen = torch.Generator().manual_seed(cfg.seed)
    loader = DataLoader(train_set, batch_size=per_rank, shuffle=sampler is None, sampler=sampler, drop_last=True,
                        num_workers=cfg.num_workers, generator=gen)
    if len(loader) == 0:
        raise ValueError(f"train: {len(train_set)} training windows are fewer than one batch of {per_rank}")
    val_loader = DataLoader(val_set, batch_size=per_rank, shuffle=False) if val_set is not None else None
    step, best, bad_vals, history, elapsed = 0, math.inf, 0, [], 0.0
    state_path = out / "train_state.pt"
    if not resume and dist_ctx.is_main:  # a new run into an --overwrite directory: nothing of the old run's
        for stale in (out / "metrics.jsonl", previous_state(state_path)):  # log, nor its state as a fallback
            if stale.is_file():
                stale.unlink()
    if resume and (state_path.is_file() or previous_state(state_path).is_file()):
        st = load_train_state(state_path)
        model.load_state_dict(st["model"])
        ema.load_state_dict(st["ema"])
        opt.load_state_dict(st["opt"])
        step, best, bad_vals, history = st["step"], st["best"], st["bad_vals"], st["history"]
        torch.set_rng_state(st["torch_rng"])
        # training time of the pieces before this one (states saved before the field: unknown, 0)
        elapsed = float(st.get("seconds", 0.0))
    aug_gen = torch.Generator().manual_seed(cfg.seed + 7919 * (dist_ctx.rank + 1) + step)
    t0, last_loss, stopped = time.time(), math.nan, False
    bar = tqdm(total=cfg.steps, initial=step, desc="train", disable=not (progress and dist_ctx.is_main))
    # Each epoch's order comes from (seed, epoch) alone, so a resumed run replays the same batches exactly.
    epoch, skip = divmod(step, len(loader))
    while step < cfg.steps and not stopped:
        gen.manual_seed(cfg.seed * 1_000_003 + epoch)
        if sampler is not None:
            sampler.set_epoch(epoch)
        epoch += 1
        for batch in loader:
            if skip:
                skip -= 1
                continue
            if step >= cfg.steps:
                break
            if cfg.image_shift:  # every camera view: the (B, H, W, 3) uint8 entries of the batch
                for k, v in batch.items():
                    if torch.is_tensor(v) and v.dtype == torch.uint8 and v.dim() == 4 and v.shape[-1] == 3:
                        batch[k] = random_shift(v, cfg.image_shift, aug_gen)
            for g in opt.param_groups:
                g["lr"] = _lr_at(step, cfg)
            with autocast(precision, device):
                losses = wrapped(_to_device(batch, device))
            loss = losses["loss"]
            if not torch.isfinite(loss):
                raise FloatingPointError(f"train: non-finite loss {float(loss)} at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            if ema is not model:
                with torch.no_grad():
                    d = min(cfg.ema_decay, (1 + step) / (10 + step))  # fast EMA start
                    for pe, pm in zip(ema.parameters(), model.parameters()):
                        pe.lerp_(pm, 1 - d)
                    for be, bm in zip(ema.buffers(), model.buffers()):
                        be.copy_(bm)
            step += 1
            last_loss = float(loss.detach())
            bar.update(1)
            if step % cfg.log_every == 0:
                bar.set_postfix(loss=f"{last_loss:.4f}")
            if cfg.save_every and step % cfg.save_every == 0 and dist_ctx.is_main:
                ema.save_pretrained(out / f"step_{step}")  # the budget curve evaluates these snapshots
            if step % cfg.val_every == 0 or step == cfg.steps:
                val = _validate(ema, val_loader, device) if val_loader is not None else {"loss": last_loss}
                rec = {"step": step, "train_loss": last_loss, **{f"val_{k}": v for k, v in val.items()},
                       "lr": _lr_at(step - 1, cfg), "seconds": round(elapsed + time.time() - t0, 1),
                       "precision": precision}
                history.append(rec)
                # a model may name the part of its loss that checkpoint selection and early stopping should use
                chosen = val.get("selection_loss", val["loss"])
                improved = chosen < best
                if improved:
                    best, bad_vals = chosen, 0
                else:
                    bad_vals += 1
                if dist_ctx.is_main:
                    out.mkdir(parents=True, exist_ok=True)
                    with open(out / "metrics.jsonl", "a") as f:  # one line per validation (readers skip a
                        f.write(json.dumps(rec) + "\n")       # torn last line, see read_metrics)
                    if improved:
                        ema.save_pretrained(out)
                    save_train_state(state_path, {
                        "model": model.state_dict(), "ema": ema.state_dict(), "opt": opt.state_dict(), "step": step,
                        "best": best, "bad_vals": bad_vals, "history": history, "torch_rng": torch.get_rng_state(),
                        "seconds": rec["seconds"], "config": asdict(cfg), "precision": precision})
                if on_validate is not None:
                    on_validate(step, rec)
                if cfg.patience and bad_vals >= cfg.patience:
                    stopped = True
                    break
    bar.close()
    if dist_ctx.enabled:
        import torch.distributed as dist

        dist.barrier()
    return TrainResult(step, best, last_loss, history, elapsed + time.time() - t0, stopped, precision)
