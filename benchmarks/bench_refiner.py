"""Refiner latency against N, its ratio to one world-model call and to one policy call, and batching across envs.

Uses the shipped ARX LIFT checkpoints (or ``--bundle``) on a real first observation of
``dt_gym/ArxLift-OpenDrawer-v0``. For N in {1, 8, 30, 64} it times ``TrajectoryRefiner.refine`` (candidates,
one ``encode``, one batched ``rollout`` of all N, scoring) for one env, and divides by

* one world-model call: ``encode`` + ``rollout`` of the single proposed chunk;
* one policy call: ``TrajectoryGuidedPolicyModel.sample`` (K = 10 Euler steps, cached prefix).

Then it refines a batch of 8 envs in one call and compares with 8 single-env refinements (what the vector
wrapper saves). Medians of ``--repeats`` runs after warm-up, one torch thread by default.

Example::

    python benchmarks/bench_refiner.py
    python benchmarks/bench_refiner.py --ns 1 8 30 64 128 --batch-envs 16 --repeats 50
"""

from __future__ import annotations

import argparse

import torch
from bench_world_model import machine_description, time_call  # sibling script

__all__ = ["main"]


def _observation(size: int) -> tuple[dict, str]:
    import gymnasium as gym

    import dt_gym  # noqa: F401  (registers the ids)

    env = gym.make("dt_gym/ArxLift-OpenDrawer-v0", image_size=size)
    obs, info = env.reset(seed=0)
    env.close()
    return {k: torch.as_tensor(v)[None] for k, v in obs.items()}, info["instruction"]


def main(argv: list[str] | None = None) -> dict:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
    from dt_gym.models.world_models import load_world_model
    from dt_gym.refine import RefinerConfig, TrajectoryRefiner

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", default=None, help="checkpoint bundle (default: the shipped ARX LIFT one)")
    p.add_argument("--ns", nargs="+", type=int, default=[1, 8, 30, 64], help="candidates per env")
    p.add_argument("--batch-envs", type=int, default=8, help="envs refined together in the batching comparison")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: torch's default)")
    args = p.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    cpu = torch.device("cpu")
    ckpt = resolve_bundle(args.bundle)
    policy = TrajectoryGuidedPolicyModel.from_pretrained(ckpt.policy_traj).eval()
    wm = load_world_model(ckpt.world_model).eval()
    obs, instruction = _observation(wm.config.image_size[0])
    print(f"machine: {machine_description(cpu)}")
    print(f"policy {policy.num_parameters():,} params, world model {wm.config.arch} {wm.num_parameters():,} params, "
          f"images {wm.config.image_size}, median of {args.repeats} runs\n")
    gen = torch.Generator().manual_seed(0)
    pobs = {**obs, "instruction": [instruction]}
    with torch.inference_mode():
        actions, plan = policy.sample(pobs, generator=gen)
        actions = actions.clamp(-1, 1)
        policy_ms = time_call(lambda: policy.sample(pobs, generator=gen), args.repeats, args.warmup, cpu)
        wm_ms = time_call(lambda: wm.rollout(wm.encode(obs), actions[:, None]), args.repeats, args.warmup, cpu)
        rows = {}
        for n in args.ns:
            ref = TrajectoryRefiner(wm, RefinerConfig(num_candidates=n, seed=0))
            rows[n] = time_call(lambda r=ref: r.refine(obs, actions, plan), args.repeats, args.warmup, cpu)
        print(f"one policy call (sample, K=10): {policy_ms:.2f} ms; one world-model call (encode + 1 rollout): "
              f"{wm_ms:.2f} ms\n")
        print("| N | refine ms (1 env) | / world-model call | / policy call |\n|---|---|---|---|")
        for n, ms in rows.items():
            print(f"| {n} | {ms:.2f} | {ms / wm_ms:.2f}x | {ms / policy_ms:.2f}x |")
        B = args.batch_envs
        ref = TrajectoryRefiner(wm, RefinerConfig(num_candidates=30, seed=0))
        bobs = {k: v.expand(B, *v.shape[1:]).contiguous() for k, v in obs.items()}
        bact, bplan = actions.expand(B, -1, -1).contiguous(), plan.expand(B, -1, -1).contiguous()
        batched = time_call(lambda: ref.refine(bobs, bact, bplan), args.repeats, args.warmup, cpu)
        single = time_call(lambda: [ref.refine(obs, actions, plan) for _ in range(B)], args.repeats, args.warmup, cpu)
    print(f"\nN = 30, {B} envs: one batched refine {batched:.2f} ms vs {B} single refines {single:.2f} ms "
          f"({single / batched:.2f}x faster batched)")
    return {"policy_ms": policy_ms, "world_model_ms": wm_ms, "refine_ms": rows, "batched_ms": batched,
            "single_ms": single}


if __name__ == "__main__":
    main()
