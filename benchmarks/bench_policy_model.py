"""Sampling latency and parameter counts of the trajectory-guided policy (paper Sec. "Computational Efficiency").

For each preset it builds the trajectory-guided model and the action-only model of the same size and reports
the median over interleaved rounds (so load changes on a shared machine hit every variant alike) of:

* sampling latency with and without the prefix KV cache, and the speedup;
* total parameters, trajectory-head parameters (the parameters only the trajectory stream has) and their share;
* the latency the trajectory stream adds (guided vs action-only, both cached);
* optionally (``--train-batch``) the time of one training step (``compute_loss``, backward, AdamW) of the guided
  model, to size CPU training runs.

Weights are freshly initialised and the normalizer statistics are identity (latency does not depend on them).

Usage::

    nice -n 10 .venv/bin/python benchmarks/bench_policy_model.py --presets small --rounds 21 --threads 1 \
        --train-batch 32
    nice -n 10 .venv/bin/python benchmarks/bench_policy_model.py --presets paper --rounds 3 --threads 1

On a shared 2-core machine use ``--threads 1``: with two intra-op threads a busy second core stalls every
OpenMP barrier and the medians mostly measure the other jobs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np
import torch
from tqdm import tqdm

from dt_gym.embodiment import get_embodiment
from dt_gym.models.policy_inputs import check_observation
from dt_gym.models.policy_model import PolicyModelConfig, TrajectoryGuidedPolicyModel
from dt_gym.models.text import TextConfig, build_vocabulary

__all__ = ["machine_info", "build_models", "benchmark_preset", "main"]

INSTRUCTION = "pick up the red cube from the table and place it in the open drawer"


def machine_info() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"cpu": cpu, "logical_cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
            "torch": torch.__version__, "python": platform.python_version(), "platform": platform.platform(),
            "load_avg_1min": round(os.getloadavg()[0], 2)}  # other jobs on a shared machine skew latencies


def build_models(preset: str, embodiment: str, horizon: int, steps: int) -> dict[str, TrajectoryGuidedPolicyModel]:
    """Guided and action-only models of ``preset`` with identity statistics, in eval mode."""
    emb = get_embodiment(embodiment)
    stats = {"state": emb.state_dim, "actions": emb.action_dim, "trajectory": 7}
    stats = {k: {"mean": [0.0] * d, "std": [1.0] * d} for k, d in stats.items()}
    models = {}
    for name, guided in (("guided", True), ("action_only", False)):
        torch.manual_seed(0)
        cfg = PolicyModelConfig.preset(preset, embodiment=embodiment, horizon=horizon, num_inference_steps=steps,
                                       trajectory_guidance=guided,
                                       text=TextConfig(vocabulary=build_vocabulary([INSTRUCTION])))
        models[name] = TrajectoryGuidedPolicyModel(cfg, stats).eval()
    return models


def _train_step_ms(model: TrajectoryGuidedPolicyModel, batch: int, steps: int) -> float:
    """Median time of ``compute_loss`` + backward + AdamW step on random data (``steps`` timed after one warm-up)."""
    g = np.random.default_rng(1)
    H, A = model.config.horizon, model.embodiment.action_dim
    data = _obs(model, batch)
    data["actions"] = g.uniform(-1, 1, (batch, H, A)).astype(np.float32)
    data["trajectory"] = g.normal(size=(batch, H, 7)).astype(np.float32)
    model.train()
    opt = torch.optim.AdamW(model.parameter_groups(0.01), lr=1e-4)
    gen, times = torch.Generator().manual_seed(0), []
    for i in tqdm(range(steps + 1), desc="train steps", leave=False):
        t0 = time.perf_counter()
        loss = model.compute_loss(data, generator=gen)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i:
            times.append(1e3 * (time.perf_counter() - t0))
    model.eval()
    return statistics.median(times)


def _obs(model: TrajectoryGuidedPolicyModel, batch: int) -> dict:
    g = np.random.default_rng(0)
    h, w = model.config.image_size
    obs = {k: g.integers(0, 256, (batch, h, w, 3), dtype=np.uint8) for k in model.embodiment.image_keys}
    obs["state"] = g.normal(size=(batch, model.embodiment.state_dim)).astype(np.float32)
    obs["instruction"] = [INSTRUCTION] * batch
    return obs


def _prefix_tokens(model: TrajectoryGuidedPolicyModel, obs: dict) -> int:
    _, inputs = check_observation(obs, model.embodiment, model.config.image_size)
    with torch.inference_mode():
        return int(model.embed_prefix(inputs)[0].shape[1])


def _time_ms(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - t0)


def benchmark_preset(preset: str, embodiment: str = "arx_lift_analogue", horizon: int = 16, steps: int = 10,
                     batch: int = 1, rounds: int = 7, warmup: int = 1, train_batch: int = 0,
                     train_steps: int = 5) -> dict:
    """Measure one preset; returns a dict of medians (ms) and parameter counts."""
    models = build_models(preset, embodiment, horizon, steps)
    obs = _obs(models["guided"], batch)
    variants = {f"{name}_{'cache' if c else 'nocache'}": (m, c) for name, m in models.items() for c in (True, False)}
    samples: dict[str, list[float]] = {k: [] for k in variants}
    with torch.inference_mode():
        for r in tqdm(range(warmup + rounds), desc=f"{preset}: rounds", leave=False):
            for key, (model, cache) in variants.items():  # interleaved: drift hits every variant alike
                gen = torch.Generator().manual_seed(r)
                ms = _time_ms(lambda m=model, c=cache, g=gen: m.sample(obs, generator=g, use_cache=c))
                if r >= warmup:
                    samples[key].append(ms)
    med = {k: statistics.median(v) for k, v in samples.items()}
    guided = models["guided"]
    train_ms = _train_step_ms(guided, train_batch, train_steps) if train_batch > 0 else None
    total, head = guided.num_parameters(), guided.trajectory_head_parameters()
    return {
        "preset": preset, "embodiment": embodiment, "horizon": horizon, "steps": steps, "batch": batch,
        "rounds": rounds, "prefix_tokens": _prefix_tokens(guided, obs),
        "params_total": total, "params_action_only": models["action_only"].num_parameters(),
        "params_traj_head": head, "traj_head_share_pct": 100.0 * head / total,
        "ms": med, "ms_iqr": {k: (float(np.percentile(v, 25)), float(np.percentile(v, 75))) for k, v in
                              samples.items()},
        "cache_speedup_guided": med["guided_nocache"] / med["guided_cache"],
        "cache_speedup_action_only": med["action_only_nocache"] / med["action_only_cache"],
        "traj_added_ms": med["guided_cache"] - med["action_only_cache"],
        "traj_added_pct": 100.0 * (med["guided_cache"] / med["action_only_cache"] - 1.0),
        "train_batch": train_batch, "train_step_ms": train_ms,
    }


def _report(r: dict) -> str:
    ms = r["ms"]
    lines = [
        f"== preset {r['preset']} ({r['embodiment']}, H={r['horizon']}, K={r['steps']} Euler steps, batch "
        f"{r['batch']}, {r['prefix_tokens']} prefix tokens, median of {r['rounds']} rounds)",
        f"parameters: total {r['params_total']:,} | action-only model {r['params_action_only']:,} | "
        f"trajectory head {r['params_traj_head']:,} ({r['traj_head_share_pct']:.3f}% of total)",
    ]
    iqr = {k: f"[{lo:.1f}, {hi:.1f}]" for k, (lo, hi) in r["ms_iqr"].items()}
    for name in ("guided", "action_only"):
        c, n = ms[f"{name}_cache"], ms[f"{name}_nocache"]
        lines.append(f"{name:12s} sample(): with prefix KV cache {c:9.2f} ms IQR {iqr[name + '_cache']} | without "
                     f"{n:9.2f} ms IQR {iqr[name + '_nocache']} | speedup x{n / c:.2f}")
    lines.append(f"trajectory stream adds {r['traj_added_ms']:.2f} ms ({r['traj_added_pct']:+.1f}%) per sample() "
                 f"(guided vs action-only, both cached)")
    if r["train_step_ms"] is not None:
        lines.append(f"training step (guided, batch {r['train_batch']}, loss + backward + AdamW): "
                     f"{r['train_step_ms']:.1f} ms median")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", nargs="+", default=["small"], choices=["small", "paper"])
    p.add_argument("--embodiment", default="arx_lift_analogue")
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--steps", type=int, default=10, help="Euler steps K")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--rounds", type=int, default=7, help="timed rounds per variant (after one warm-up round)")
    p.add_argument("--train-batch", type=int, default=0, help="also time a training step at this batch size")
    p.add_argument("--train-steps", type=int, default=5, help="timed training steps (after one warm-up step)")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    info = machine_info()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()))
    results = []
    for preset in args.presets:
        r = benchmark_preset(preset, args.embodiment, args.horizon, args.steps, args.batch, args.rounds,
                             train_batch=args.train_batch, train_steps=args.train_steps)
        print(_report(r), flush=True)
        results.append(r)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "results": results}, f, indent=2)
    return results


if __name__ == "__main__":
    main()
