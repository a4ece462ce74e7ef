"""Latency of the trajectory world models' ``encode`` and batched ``rollout``, and of the FK baseline.

For every architecture (and preset) it builds the model with statistics of random windows, then times, for one
observation (``--batch``), ``encode`` once and ``rollout`` for N candidates in {1, 8, 30, 64, 128} (the refiner
uses N = 30), reporting the median of ``--repeats`` timed runs after warm-up, under ``torch.inference_mode``.
Optionally (``--train``) it times one optimizer step on a batch of windows, to size small-preset training.

Example::

    python benchmarks/bench_world_model.py                       # small preset, CPU
    python benchmarks/bench_world_model.py --presets small paper --repeats 5 --train
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch
from tqdm import tqdm

from dt_gym.embodiment import get_embodiment
from dt_gym.models.precision import BF16_CPU_FLAGS, cpu_bf16_flags, resolve_precision
from dt_gym.models.world_models import ARCHS, WorldModelConfig, build_world_model, compute_world_model_stats

__all__ = ["main", "time_call", "machine_description"]


def machine_description(device: torch.device) -> str:
    """One line: CPU model, cores, torch threads, load average, torch version (and the GPU if used)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    load = "/".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    gpu = f", GPU {torch.cuda.get_device_name(device)}" if device.type == "cuda" else ""
    # whether bf16 is native here decides whether the bf16 rows are fast or emulated (11x slower on one AMD EPYC)
    flags = cpu_bf16_flags()
    bf16 = (f"bf16 CPU flags: {', '.join(flags) if flags else 'none of ' + ', '.join(BF16_CPU_FLAGS)} "
            f"(precision auto -> {resolve_precision('auto', device)})")
    return (f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__} with {torch.get_num_threads()} threads, "
            f"load average {load}{gpu}; {bf16}")


def time_call(fn, repeats: int, warmup: int, device: torch.device) -> float:
    """Median wall time of ``fn()`` in milliseconds."""
    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times)


def synthetic_inputs(embodiment_name: str, horizon: int, image_size: int, n: int, seed: int = 0) -> dict:
    """Random windows in the embodiment's layout (valid EE quaternions), for statistics and timing only."""
    emb = get_embodiment(embodiment_name)
    rng = np.random.default_rng(seed)
    state = rng.normal(size=(n, emb.state_dim)).astype(np.float32)
    q = rng.normal(size=(n, 4))
    state[:, list(emb.ee_state)[3:]] = q / np.linalg.norm(q, axis=1, keepdims=True)
    traj = np.concatenate([rng.normal(size=(n, horizon, 3)), np.tile([1.0, 0, 0, 0], (n, horizon, 1))], -1)
    return {"state": state, "actions": rng.uniform(-1, 1, (n, horizon, emb.action_dim)).astype(np.float32),
            "trajectory": traj.astype(np.float32),
            "head_rgb": rng.integers(0, 256, (n, image_size, image_size, 3), dtype=np.uint8),
            "wrist_rgb": rng.integers(0, 256, (n, image_size, image_size, 3), dtype=np.uint8)}


def bench_model(model, inputs: dict, ns: list[int], batch: int, repeats: int, warmup: int,
                device: torch.device) -> tuple[float, dict[int, float]]:
    """``(encode_ms, {N: rollout_ms})`` for ``batch`` observations."""
    obs = {k: torch.as_tensor(inputs[k][:batch]).to(device) for k in ("head_rgb", "wrist_rgb", "state")}
    rng = np.random.default_rng(1)
    H, A = inputs["actions"].shape[1:]
    with torch.inference_mode():
        encode_ms = time_call(lambda: model.encode(obs), repeats, warmup, device)
        context = model.encode(obs)
        rollout_ms = {}
        for n in ns:
            cand = torch.as_tensor(rng.uniform(-1, 1, (batch, n, H, A)), dtype=torch.float32).to(device)
            rollout_ms[n] = time_call(lambda c=cand: model.rollout(context, c), repeats, warmup, device)
    return encode_ms, rollout_ms


def bench_train_step(model, inputs: dict, batch: int, repeats: int, device: torch.device) -> float:
    """Median milliseconds of one Adam step (loss, backward, update) on ``batch`` windows."""
    data = {k: torch.as_tensor(v[:batch]).to(device) for k, v in inputs.items()}
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    model.train()

    def step():
        opt.zero_grad(set_to_none=True)
        model.compute_loss(data)["loss"].backward()
        opt.step()

    ms = time_call(step, repeats, 1, device)
    model.eval()
    return ms


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--archs", nargs="+", default=list(ARCHS), choices=ARCHS)
    p.add_argument("--presets", nargs="+", default=["small"], choices=["small", "paper"])
    p.add_argument("--embodiment", default="arx_lift_analogue")
    p.add_argument("--ns", nargs="+", type=int, default=[1, 8, 30, 64, 128], help="candidates per observation")
    p.add_argument("--batch", type=int, default=1, help="observations per call")
    p.add_argument("--image-size", type=int, default=96)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    # One thread by default: on a small shared CPU, intra-op threads of these small ops mostly contend (measured
    # 10-50x slower medians with 2 threads under a load average of 2 on 2 cores); pass --threads to override.
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: torch's default)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--fk", action="store_true", help="also time the analytical FK baseline")
    p.add_argument("--train", action="store_true", help="also time one training step")
    p.add_argument("--train-batch", type=int, default=64)
    args = p.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    print(f"machine: {machine_description(device)}")
    print(f"embodiment {args.embodiment}, H = 16, images {args.image_size}x{args.image_size}, batch {args.batch} "
          f"observation(s), median of {args.repeats} runs after {args.warmup} warm-up\n")
    n_data = max(args.batch, args.train_batch if args.train else 0, 64)
    inputs = synthetic_inputs(args.embodiment, 16, args.image_size, n_data)
    stats = compute_world_model_stats(get_embodiment(args.embodiment), inputs["state"], inputs["actions"],
                                      inputs["trajectory"])
    header = ("| arch | preset | params | encode ms | " + " | ".join(f"rollout N={n} ms" for n in args.ns)
              + (" | train step ms (samples/s)" if args.train else "") + " |")
    rows = []
    jobs = [(a, pr) for pr in args.presets for a in args.archs]
    for arch, preset in tqdm(jobs, desc="models", disable=len(jobs) < 2):
        config = WorldModelConfig(arch=arch, preset=preset, embodiment=args.embodiment, image_size=args.image_size)
        model = build_world_model(config, stats).to(device).eval()
        enc, roll = bench_model(model, inputs, args.ns, args.batch, args.repeats, args.warmup, device)
        row = f"| {arch} | {preset} | {model.num_parameters():,} | {enc:.2f} | " + " | ".join(
            f"{roll[n]:.2f}" for n in args.ns)
        if args.train:
            ms = bench_train_step(model, inputs, args.train_batch, max(3, args.repeats // 4), device)
            row += f" | {ms:.0f} ({1e3 * args.train_batch / ms:.0f})"
        rows.append(row + " |")
        del model
    if args.fk:
        rows.append(bench_fk(args, inputs))
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    print("\n".join(rows))


def bench_fk(args, inputs: dict) -> str:
    """Table row of the analytical FK baseline (CPU, numpy + Pinocchio)."""
    from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

    model = AnalyticalFKModel(AnalyticalFKConfig(embodiment=args.embodiment))
    cpu = torch.device("cpu")
    enc, roll = bench_model(model, inputs, args.ns, args.batch, args.repeats, args.warmup, cpu)
    return f"| analytical FK | - | 0 | {enc:.2f} | " + " | ".join(f"{roll[n]:.2f}" for n in args.ns) + (
        " | - |" if args.train else " |")


if __name__ == "__main__":
    main()
