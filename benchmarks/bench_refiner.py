"""Refiner latency for every candidate source against N, as a ratio to one policy call, and batched across envs.

Uses the shipped ARX LIFT checkpoints (or ``--bundle``) on a real first observation of
``dt_gym/ArxLift-OpenDrawer-v0``. For each source (``perturb``: the paper's AR(1) noise; ``policy``: fresh policy
samples, at the policy's K = 10 Euler steps and at ``--sample-steps`` fewer; ``renoise``; ``cem``) and each N it
times ``TrajectoryRefiner.refine`` (drawing the candidates, one ``encode``, the batched ``rollout`` of all N,
scoring) for one env and for ``--batch-envs`` envs in one call, and divides by one policy call
(``TrajectoryGuidedPolicyModel.sample``, K = 10, cached prefix). The "replan" column is what a refined replan costs
in all (policy call + refinement) over an unrefined one. Medians of ``--repeats`` runs after warm-up (each
refinement timed right after a policy call, the ratio taken per pair), one torch
thread by default.

Example::

    python benchmarks/bench_refiner.py
    python benchmarks/bench_refiner.py --ns 4 8 16 32 --batch-envs 8 --repeats 20
    python benchmarks/bench_refiner.py --sources policy --ns 8 16 --out docs/results/bench_refiner/reference

The ``+ reference`` rows score by agreement with the shipped modular camera policy's chunk (``w_reference``;
its encoder, estimator and state policy run inside each refinement). ``--out DIR`` writes ``bench_refiner.json``
(every row's raw ``(policy call ms, refinement ms)`` pairs) and ``bench_refiner.md``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from bench_world_model import machine_description, time_call  # sibling script

__all__ = ["main", "SOURCES", "paired_ratio", "timed_pairs"]

# (label, RefinerConfig fields); the policy source at the policy's own K and at fewer Euler steps for the
# extras, each with the extras' action expert in fp32 and in bf16 (RefinerConfig.sample_precision)
_BF16 = {"sample_precision": "bf16"}
SOURCES = (("perturb", {"source": "perturb"}), ("policy K=10", {"source": "policy"}),
           ("policy K={k}", {"source": "policy"}),
           ("policy K=10 bf16", {"source": "policy", **_BF16}),
           ("policy K={k} bf16", {"source": "policy", **_BF16}),
           ("policy K=10 + reference", {"source": "policy", "w_consensus": 0.0, "w_reference": 1.0}),
           ("policy K=10 bf16 + reference", {"source": "policy", "w_consensus": 0.0, "w_reference": 1.0, **_BF16}),
           ("renoise s=0.5", {"source": "renoise"}),
           ("renoise s=0.5 bf16", {"source": "renoise", **_BF16}),
           ("cem x3", {"source": "cem"}))


def _observation(size: int) -> tuple[dict, str]:
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=size)
    obs, info = env.reset(seed=0)
    env.close()
    return {k: torch.as_tensor(v)[None] for k, v in obs.items()}, info["instruction"]


def paired_ratio(fn, reference, repeats: int, warmup: int, pairs_out: list | None = None
                 ) -> tuple[float, float, float, float]:
    """Time ``fn`` and ``reference`` alternately, ``repeats`` pairs after ``warmup``: median ms of ``fn`` and the
    median and interquartile range of the per-pair ratios ``fn / reference``. Each ratio compares two calls made
    moments apart, so load that drifts on a shared machine moves both sides of it. ``pairs_out`` receives the raw
    ``(reference ms, fn ms)`` pairs."""
    pairs = timed_pairs(fn, reference, repeats, warmup)
    if pairs_out is not None:
        pairs_out.extend(pairs)
    ratios = [b / a for a, b in pairs]
    q1, q3 = np.percentile(ratios, [25, 75])
    return statistics.median(b for _, b in pairs), statistics.median(ratios), float(q1), float(q3)


def timed_pairs(fn, reference, repeats: int, warmup: int) -> list[tuple[float, float]]:
    """``repeats`` ``(reference ms, fn ms)`` pairs, each ``fn`` call right after its ``reference`` call, after
    ``warmup`` untimed pairs."""
    for _ in range(warmup):
        fn(), reference()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        reference()
        t1 = time.perf_counter()
        fn()
        t2 = time.perf_counter()
        out.append((1e3 * (t1 - t0), 1e3 * (t2 - t1)))
    return out


def main(argv: list[str] | None = None) -> dict:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig, TrajectoryRefiner

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", default=None, help="checkpoint bundle (default: the shipped ARX LIFT one)")
    p.add_argument("--ns", nargs="+", type=int, default=[4, 8, 16, 32], help="candidates per env")
    p.add_argument("--sources", nargs="+", default=[label.split()[0] for label, _ in SOURCES],
                   help="subset of perturb, policy, renoise, cem")
    p.add_argument("--sample-steps", type=int, default=5, help="Euler steps of the cheaper policy-sample rows")
    p.add_argument("--batch-envs", type=int, default=8, help="envs refined together in one call")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: torch's default)")
    p.add_argument("--out", default="", help="directory for bench_refiner.json (raw pairs) and .md ('': none)")
    args = p.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    cpu = torch.device("cpu")
    ckpt = resolve_bundle(args.bundle)
    policy = DreamTrajectoryPolicy.from_bundle(ckpt, "traj")
    from dt_gym.models.world_models import load_world_model

    wm = load_world_model(ckpt.world_model).eval()
    obs, instruction = _observation(wm.config.image_size[0])
    print(f"machine: {machine_description(cpu)}")
    print(f"policy {policy.model.num_parameters():,} params, world model {wm.config.arch} {wm.num_parameters():,} "
          f"params, images {wm.config.image_size}, median of {args.repeats} runs\n")
    B = args.batch_envs
    obs_np = {k: v[0].numpy() for k, v in obs.items()}
    batch_np = {k: v.expand(B, *v.shape[1:]).numpy() for k, v in obs.items()}
    rows, out, raw = {}, {}, {}
    reference = None
    with torch.inference_mode():
        pobs = {**obs, "instruction": [instruction]}
        gen = torch.Generator().manual_seed(0)
        actions, plan = policy.model.sample(pobs, generator=gen)
        actions = actions.clamp(-1, 1)
        def call():
            return policy.model.sample(pobs, generator=gen)

        policy_ms = time_call(call, args.repeats, args.warmup, cpu)
        bact, bplan = actions.expand(B, -1, -1).contiguous(), plan.expand(B, -1, -1).contiguous()
        bobs = {k: v.expand(B, *v.shape[1:]).contiguous() for k, v in obs.items()}
        for label, fields in SOURCES:
            label = label.format(k=args.sample_steps)
            if label.split()[0] not in args.sources:
                continue
            steps = args.sample_steps if "K=" in label and "K=10" not in label else 0
            for n in args.ns:
                cfg = RefinerConfig(num_candidates=n, seed=0, sample_steps=steps,
                                    cem_elites=max(1, min(5, n // 4)), **fields)
                ref = TrajectoryRefiner(wm, cfg)
                if cfg.w_reference > 0:
                    from dt_gym.modular_policy import reference_for_env
                    from dt_gym.refine.refiner import attach_reference

                    reference = reference or reference_for_env("dt_gym/ArxLift-OpenDrawer-v0")
                    attach_reference(ref, reference)
                policy.refiner_config = cfg  # the sampler reads sample_steps from it
                s1, sB = policy.bind_sampler(obs_np, instruction), policy.bind_sampler(batch_np, instruction)
                raw[f"{label} N={n}"] = []
                one, ratio, q1, q3 = paired_ratio(lambda r=ref, s=s1: r.refine(obs, actions, plan, sampler=s),
                                                  call, args.repeats, args.warmup, raw[f"{label} N={n}"])
                many = time_call(lambda r=ref, s=sB: r.refine(bobs, bact, bplan, sampler=s), args.repeats,
                                 args.warmup, cpu)
                rows[(label, n)] = (one, ratio, q1, q3, many)
        # what bf16 extra samples change: the same noise through the fp32 expert and its bf16 copy
        a32, t32 = policy.model.sample(pobs, generator=torch.Generator().manual_seed(1), num_samples=16)
        a16, t16 = policy.model.sample(pobs, generator=torch.Generator().manual_seed(1), num_samples=16,
                                       precision="bf16")
        plan_mm = 1e3 * (t32[..., :3] - t16[..., :3]).norm(dim=-1)
        bf16_change = {"plan_xyz_max_mm": float(plan_mm.max()), "plan_xyz_mean_mm": float(plan_mm.mean()),
                       "action_max_abs": float((a32 - a16).abs().max())}
    lines = [f"one policy call (sample, K=10, 1 env): {policy_ms:.2f} ms (median; the ratios pair each refinement "
             f"with a policy call made just before it)\n",
             f"| source | N | refine ms, 1 env | / policy call (IQR) | replan / unrefined replan | {B} envs in one "
             f"call, ms | per env |", "|---|---|---|---|---|---|---|"]
    for (label, n), (one, ratio, q1, q3, many) in rows.items():
        lines.append(f"| {label} | {n} | {one:.1f} | {ratio:.2f}x ({q1:.2f}-{q3:.2f}) | {1 + ratio:.2f}x "
                     f"| {many:.1f} | {many / B:.1f} |")
        out[f"{label} N={n}"] = {"one_env_ms": one, "batched_ms": many, "per_policy_call": ratio,
                                 "per_policy_call_iqr": [q1, q3], "pairs_ms": raw[f"{label} N={n}"]}
    lines.append(f"\nbf16 vs fp32 extra samples on the same noise (16 samples, K=10): planned xyz max "
                 f"{bf16_change['plan_xyz_max_mm']:.2f} mm, mean {bf16_change['plan_xyz_mean_mm']:.2f} mm; action max "
                 f"|diff| {bf16_change['action_max_abs']:.4f} (normalized units)")
    print("\n".join(lines))
    result = {"machine": machine_description(cpu), "policy_ms": policy_ms, "rows": out, "bf16_change": bf16_change,
              "markdown": "\n".join(lines)}
    if args.out:
        import json
        from pathlib import Path

        from dt_gym.safe_io import atomic_write_text

        Path(args.out).mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(args.out) / "bench_refiner.json", json.dumps(result, indent=1))
        atomic_write_text(Path(args.out) / "bench_refiner.md", f"machine: {result['machine']}\n\n{lines[0]}\n"
                          + "\n".join(lines[1:]) + "\n")
    return result


if __name__ == "__main__":
    main()
