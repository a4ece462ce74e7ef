"""Offline policy metrics (``dt-gym eval-policy``): sampled chunks vs held-out demonstrations.

    dt-gym eval-policy --data heldout_demos_*.h5 --policies runs/policy_traj runs/policy_action_only \\
                       --windows 1024 --out runs/policy_offline

For each window of the held-out demos (episodes never used in training), the policy samples a chunk from the
window's observation (``K`` Euler steps, seeded) and is scored against what the expert did:

* **action MSE**: mean over the ``H x A`` entries of ``(a_hat - a)^2``, in the env's normalized action units;
  also the MSE of the first ``execute`` steps (what actually runs before replanning);
* **trajectory xyz ADE / FDE** (m) and **angular ADE** (deg) of the planned trajectory against the executed EE
  poses in ``B_t`` (trajectory-guided policies only; quaternions sign-aligned as in ``eval-wm``).

These are offline numbers: closed-loop success is ``dt-gym eval``'s job. Writes ``policy_offline.md`` and
``policy_offline.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from dt_gym.cli_args import UsageError, nonnegative_int, output_dir, positive_int
from dt_gym.evaluation.trajectory_metrics import trajectory_errors

__all__ = ["add_arguments", "run", "evaluate_policy_offline"]


@torch.no_grad()
def evaluate_policy_offline(model, ds, idx: np.ndarray, execute: int = 8, batch_size: int = 64, seed: int = 0,
                            num_steps: int | None = None, progress: bool = True) -> dict[str, float]:
    """Mean offline metrics of ``model`` (a ``TrajectoryGuidedPolicyModel``) over windows ``idx`` of ``ds``."""
    if not 1 <= execute <= model.config.horizon:
        raise ValueError(f"evaluate_policy_offline: execute must be in [1, {model.config.horizon}], got {execute}")
    gen = torch.Generator().manual_seed(seed)
    sq, sq_exec, traj_err = [], [], {}
    for s in tqdm(range(0, len(idx), batch_size), desc="eval-policy", disable=not progress):
        items = [ds[int(i)] for i in idx[s:s + batch_size]]
        batch = {k: torch.stack([it[k] for it in items]) for k in (*ds.views, "state", "actions", "trajectory",
                                                                    "valid")}
        batch["instruction"] = [it["instruction"] for it in items]
        actions, traj = model.sample(batch, num_steps=num_steps, generator=gen)
        valid = batch["valid"].to(actions.dtype)  # (B, H): windows are dense, so all True unless padded
        err = (actions.clamp(-1, 1) - batch["actions"]).pow(2).mean(-1)  # (B, H)
        sq.append(((err * valid).sum(-1) / valid.sum(-1)).numpy())
        sq_exec.append(err[:, :execute].mean(-1).numpy())
        if traj is not None:
            for m, v in trajectory_errors(traj.double(), batch["trajectory"].double()).items():
                traj_err.setdefault(m, []).append(v.numpy())
    out = {"action_mse": float(np.concatenate(sq).mean()), "action_mse_executed": float(np.concatenate(sq_exec).mean()),
           "windows": int(len(idx))}
    out.update({m: float(np.concatenate(v).mean()) for m, v in traj_err.items()})
    return out


def markdown_table(rows: dict[str, dict]) -> str:
    lines = ["| Policy | action MSE (H=16) | action MSE (first 8) | traj xyz ADE (m) | traj xyz FDE (m) | "
             "traj angular ADE (deg) |", "|---|---|---|---|---|---|"]
    for name, r in rows.items():
        t = [f"{r[k]:.4f}" if k in r else "-" for k in ("xyz_ade", "xyz_fde")]
        ang = f"{r['angular_ade']:.2f}" if "angular_ade" in r else "-"
        lines.append(f"| {name} | {r['action_mse']:.4f} | {r['action_mse_executed']:.4f} | {t[0]} | {t[1]} | {ang} |")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", nargs="+", required=True, help="held-out demonstration files (never used in training)")
    p.add_argument("--policies", nargs="+", required=True, help="policy checkpoint directories")
    p.add_argument("--windows", type=positive_int, default=1024, help="held-out windows to evaluate (random subset)")
    p.add_argument("--execute", type=positive_int, default=8, help="steps of a chunk executed before replanning")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--out", type=output_dir, required=True, help="output directory (policy_offline.md / .json)")


def run(args: argparse.Namespace) -> int:
    from dt_gym.data.hdf5 import file_embodiment
    from dt_gym.evaluation.world_model_accuracy import heldout_windows
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

    resolved = [Path(d).resolve() for d in args.policies]
    twice = sorted({str(d) for d, r in zip(args.policies, resolved) if resolved.count(r) > 1})
    if twice:
        raise UsageError(f"--policies names {', '.join(twice)} more than once")
    emb = file_embodiment(Path(args.data[0]))
    ds, idx, n_eps = heldout_windows(args.data, max_windows=args.windows, seed=args.seed, command="eval-policy")
    rows = {}
    names = [Path(d).name for d in args.policies]
    for d, short in zip(args.policies, names):
        model = TrajectoryGuidedPolicyModel.from_pretrained(d, embodiment=emb).eval()
        # checkpoints of two runs are often both called policy_traj: then the row names the path given
        label = short if names.count(short) == 1 else str(d)
        name = f"{label} ({'trajectory-guided' if model.config.trajectory_guidance else 'action-only'})"
        rows[name] = {"checkpoint": str(d), **evaluate_policy_offline(model, ds, idx, args.execute, seed=args.seed)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"data": args.data, "episodes": n_eps, "windows": int(len(idx))}
    (out / "policy_offline.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    md = markdown_table(rows)
    (out / "policy_offline.md").write_text(md + f"\n\n{len(idx)} held-out windows from {n_eps} episodes.\n")
    print(md)
    return 0
