"""Training and inference throughput: fp32 against bf16 autocast (dt_gym's default), on the shipped model sizes.

For the trajectory-guided policy and the kinematic-prior GRU world model (the shipped checkpoints' configs, their
64x64 cameras) it times one optimizer step (``compute_loss`` + backward + fused AdamW) on a batch of synthetic
windows. The policy is timed three ways: ``before`` (fp32 with the tanh GELU, the training default when the
policies issue was filed), ``fp32`` (exact GELU) and ``bf16`` (exact GELU, autocast, explicit attention: today's
default), so the table shows both the whole gain and bf16's share of it. Then inference: the policy's
``sample`` (K = 10 Euler steps over the cached prefix, one observation, 1 and 8 samples; bf16 is its bf16 copy of
the action expert, as the refiner runs it) and the world model's encode + rollout of N = 30 candidates (bf16:
autocast). Every setting is timed in the same run, interleaved, so machine noise hits all of them alike; it prints
medians with interquartile ranges and the ratios, and how far bf16 inference moves the outputs (actions, planned
and predicted trajectories) from fp32.

Example::

    python benchmarks/bench_training.py --threads 1 2 --repeats 12
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from bench_world_model import machine_description  # sibling script

from dt_gym.assets import shipped_bundle
from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
from dt_gym.models.precision import autocast
from dt_gym.models.world_models import load_world_model

__all__ = ["main"]


def _windows(emb, n: int, size: tuple[int, int], seed: int = 0) -> dict:
    """``n`` synthetic training windows with the shapes and scales of real ones."""
    g = torch.Generator().manual_seed(seed)
    state = torch.randn(n, emb.state_dim, generator=g) * 0.1
    state[:, list(emb.ee_state)[3]] = 1.0  # unit EE quaternion
    traj = torch.zeros(n, 16, 7)
    traj[..., :3] = torch.randn(n, 16, 3, generator=g) * 0.05 + torch.tensor([0.4, 0.0, 0.7])
    traj[..., 3] = 1.0
    return {"head_rgb": torch.randint(0, 256, (n, *size, 3), generator=g, dtype=torch.uint8),
            "wrist_rgb": torch.randint(0, 256, (n, *size, 3), generator=g, dtype=torch.uint8),
            "state": state, "actions": torch.rand(n, 16, emb.action_dim, generator=g) * 2 - 1,
            "trajectory": traj, "instruction": ["open the drawer"] * n,
            # the value head's target: steps to the first success, -1 for an episode that never succeeds
            "steps_to_success": torch.randint(-1, 200, (n,), generator=g)}


def _with_gelu(model, approximate: str):
    """``model`` with every GELU set to ``approximate``: "tanh" (the training default when the throughput issue
    was filed; the first release's checkpoints) or "none" (the exact GELU new policies train with)."""
    for m in model.modules():
        if isinstance(m, torch.nn.GELU):
            m.approximate = approximate
    model.config.gelu = approximate
    return model


def _train_step(model, precision: str):
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)

    def step(batch):
        with autocast(precision):
            loss = model.compute_loss(batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
    return step


def _stats(ms: list[float]) -> dict:
    q = np.percentile(ms, [25, 50, 75])
    return {"median_ms": float(q[1]), "iqr_ms": [float(q[0]), float(q[2])]}


def _interleaved(fns: dict, repeats: int, warmup: int) -> dict:
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(1e3 * (time.perf_counter() - t0))
    return {k: _stats(v) for k, v in times.items()}


def measure(threads: int, repeats: int, warmup: int, batch: int) -> dict:
    torch.set_num_threads(threads)
    bundle = shipped_bundle()
    rows = {}
    # ---------------------------------------------------------------- training steps
    fns = {}
    for name, load in (("policy", lambda: TrajectoryGuidedPolicyModel.from_pretrained(bundle / "policy_traj")),
                       ("world_model", lambda: load_world_model(bundle / "world_model"))):
        probe = load()
        data = _windows(probe.embodiment, batch, probe.config.image_size)
        variants = (("before", "fp32"), ("fp32", "fp32"), ("bf16", "bf16")) if name == "policy" else \
            (("fp32", "fp32"), ("bf16", "bf16"))
        for label, precision in variants:
            model = load().train()
            if name == "policy":  # whatever the shipped checkpoint was trained with
                _with_gelu(model, "tanh" if label == "before" else "none")
            step = _train_step(model, precision)
            fns[f"train {name} {label}"] = lambda s=step, d=data: s(d)
    rows.update(_interleaved(fns, repeats, warmup))
    # ---------------------------------------------------------------- inference
    policy = TrajectoryGuidedPolicyModel.from_pretrained(bundle / "policy_traj").eval()
    wm = load_world_model(bundle / "world_model").eval()
    obs = _windows(policy.embodiment, 1, policy.config.image_size, seed=1)
    cand = torch.rand(1, 30, 16, policy.embodiment.action_dim, generator=torch.Generator().manual_seed(2)) * 2 - 1
    outputs = {}

    def infer(precision):
        def run():
            with torch.inference_mode():
                a, t = policy.sample(obs, generator=torch.Generator().manual_seed(0), num_samples=8,
                                     precision=precision)
                with autocast(precision):
                    pred = wm.rollout(wm.encode(obs), cand)
            outputs[precision] = (a.float(), t.float(), pred.float())
        return run

    fns = {}
    for precision in ("fp32", "bf16"):
        for n in (1, 8):
            fns[f"policy sample (K=10, {n} sample{'s' * (n > 1)}) {precision}"] = \
                lambda p=precision, n=n: _sample_only(policy, obs, p, n)
        fns[f"world model N=30 (autocast) {precision}"] = lambda p=precision: _wm_only(wm, obs, cand, p)
    rows.update(_interleaved(fns, repeats, warmup))
    infer("fp32")()
    infer("bf16")()
    (a32, t32, p32), (a16, t16, p16) = outputs["fp32"], outputs["bf16"]
    drift = {"actions_max_abs": float((a32 - a16).abs().max()),
             "plan_xyz_max_mm": float(1e3 * (t32[..., :3] - t16[..., :3]).norm(dim=-1).max()),
             "prediction_xyz_max_mm": float(1e3 * (p32[..., :3] - p16[..., :3]).norm(dim=-1).max()),
             "prediction_xyz_mean_mm": float(1e3 * (p32[..., :3] - p16[..., :3]).norm(dim=-1).mean())}
    return {"threads": threads, "batch": batch, "rows": rows, "bf16_drift": drift}


def _sample_only(policy, obs, precision, n):
    """The policy's ``sample``: in bf16 it runs a bf16 copy of the action expert (what the refiner's extra samples
    use), not autocast, which costs more in casts than it saves at batch 1."""
    with torch.inference_mode():
        policy.sample(obs, generator=torch.Generator().manual_seed(0), num_samples=n, precision=precision)


def _wm_only(wm, obs, cand, precision):
    with torch.inference_mode(), autocast(precision):
        wm.rollout(wm.encode(obs), cand)


def _cell(row: dict | None) -> str:
    return "-" if row is None else f"{row['median_ms']:.1f} ({row['iqr_ms'][0]:.0f}-{row['iqr_ms'][1]:.0f})"


def markdown(results: list[dict]) -> str:
    lines = ["| threads | what | before: fp32, tanh GELU ms (IQR) | fp32 ms (IQR) | bf16 ms (IQR) | before / bf16 "
             "| fp32 / bf16 |", "|---|---|---|---|---|---|---|"]
    for r in results:
        names = sorted({k.rsplit(" ", 1)[0] for k in r["rows"]})
        for n in names:
            before, a, b = (r["rows"].get(f"{n} {v}") for v in ("before", "fp32", "bf16"))
            gain = "-" if before is None else f"{before['median_ms'] / b['median_ms']:.2f}x"
            lines.append(f"| {r['threads']} | {n} | {_cell(before)} | {_cell(a)} | {_cell(b)} | {gain} "
                         f"| {a['median_ms'] / b['median_ms']:.2f}x |")
    d = results[-1]["bf16_drift"]
    lines.append("")
    lines.append(f"bf16 vs fp32 inference outputs: actions max |diff| {d['actions_max_abs']:.4f} (normalized units), "
                 f"planned trajectory max {d['plan_xyz_max_mm']:.2f} mm, world-model prediction max "
                 f"{d['prediction_xyz_max_mm']:.2f} mm (mean {d['prediction_xyz_mean_mm']:.2f} mm)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--batch", type=int, default=64, help="training batch (the shipped budgets use 64)")
    p.add_argument("--out", default=None, help="write bench_training.json / .md here")
    args = p.parse_args(argv)
    results = [measure(t, args.repeats, args.warmup, args.batch) for t in args.threads]
    md = markdown(results)
    print(machine_description(torch.device("cpu")))
    print(md)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_training.json").write_text(json.dumps({"machine": machine_description(torch.device("cpu")),
                                                             "results": results}, indent=1))
        (out / "bench_training.md").write_text(md + "\n")
    return {"results": results, "markdown": md}


if __name__ == "__main__":
    main()
