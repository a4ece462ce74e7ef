"""Efficiency table (paper, "Computational Efficiency"): added parameters and added latency per replanning step.

    dt-gym exp efficiency --presets small paper --out docs/results/efficiency

Rows, per preset: the action-only policy (the baseline's own cost), the trajectory head (trajectory-guided
minus action-only policy at equal size: parameters and sampling latency), the trajectory world model + refiner
(GRU ``encode`` once + ``rollout`` of N = 30 perturbed candidates + scoring: the paper's refiner,
:meth:`RefinerConfig.paper`, through :class:`TrajectoryRefiner`) and the complete DT. Latency is the median
of repeated runs for one observation (batch 1), on this machine's CPU (and on CUDA when available). Weights are
random: latency does not depend on their values.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from dataclasses import dataclass

import torch

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["EfficiencyArgs", "measure", "main"]


def _median_ms(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        ts.append(1e3 * (time.perf_counter() - t))
    return statistics.median(ts)


def _obs(emb, size: int, device: str) -> dict:
    g = torch.Generator().manual_seed(0)
    obs = {k: torch.randint(0, 255, (1, size, size, 3), dtype=torch.uint8, generator=g).to(device)
           for k in emb.image_keys}
    state = torch.zeros(1, emb.state_dim)
    state[0, emb.ee_state[3]] = 1.0  # a unit EE quaternion
    obs["state"] = state.to(device)
    return obs


def measure(preset: str, device: str = "cpu", repeats: int = 20, num_candidates: int = 30,
            image_size: int | None = None) -> dict:
    """Parameters and latencies (ms) of one preset; see the module docstring."""
    from dt_gym.embodiment import ARX_LIFT
    from dt_gym.models.policy_config import PolicyModelConfig
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
    from dt_gym.models.text import TextConfig
    from dt_gym.models.world_models import WorldModelConfig, build_world_model
    from dt_gym.refine import RefinerConfig, TrajectoryRefiner

    emb = ARX_LIFT
    S, A = emb.state_dim, emb.action_dim
    pstats = {"state": {"mean": [0.0] * S, "std": [1.0] * S}, "actions": {"mean": [0.0] * A, "std": [1.0] * A},
              "trajectory": {"mean": [0.0] * 7, "std": [1.0] * 7}}
    base_cfg = PolicyModelConfig.preset(preset, text=TextConfig(vocabulary=("open", "the", "drawer")))
    size = image_size or base_cfg.image_size[0]
    policies = {}
    for guided in (False, True):
        cfg = PolicyModelConfig.preset(preset, trajectory_guidance=guided, image_size=(size, size),
                                       text=TextConfig(vocabulary=("open", "the", "drawer")))
        policies[guided] = TrajectoryGuidedPolicyModel(cfg, pstats).to(device).eval()
    wm_cfg = WorldModelConfig(arch="gru", preset=preset, image_size=size)
    wstats = {"state": pstats["state"], "actions": pstats["actions"], "trajectory": pstats["trajectory"]}
    wm = build_world_model(wm_cfg, wstats).to(device).eval()
    # the paper's refiner (AR(1) perturbations of the proposal, no policy sampler): the cost the paper's table
    # reports, pinned so that a change of dt_gym's default cannot change what this row measures
    refiner = TrajectoryRefiner(wm, RefinerConfig.paper(num_candidates=num_candidates))
    obs = _obs(emb, size, device)
    obs_p = {**obs, "instruction": ["open the drawer"]}
    with torch.no_grad():
        lat_ao = _median_ms(lambda: policies[False].sample(obs_p), repeats)
        lat_tg = _median_ms(lambda: policies[True].sample(obs_p), repeats)
        actions, plan = policies[True].sample(obs_p)
        lat_ref = _median_ms(lambda: refiner.refine(obs, actions.clamp(-1, 1).cpu(), plan.cpu()), repeats)
    p_ao = policies[False].num_parameters()
    p_tg = policies[True].num_parameters()
    return {
        "preset": preset, "device": device, "image_size": size, "num_candidates": num_candidates,
        "policy_params": p_ao, "policy_latency_ms": lat_ao,
        "trajectory_head_params": policies[True].trajectory_head_parameters(),
        "trajectory_head_params_vs_param_difference": p_tg - p_ao,
        "trajectory_head_latency_ms": lat_tg - lat_ao,
        "world_model_params": wm.num_parameters(), "world_model_refiner_latency_ms": lat_ref,
        "complete_dt_params_added": policies[True].trajectory_head_parameters() + wm.num_parameters(),
        "complete_dt_latency_added_ms": lat_tg - lat_ao + lat_ref,
    }


def _markdown(rows: list[dict]) -> str:
    lines = ["| preset | device | component | added params (share of policy) | "
             "added latency / replan (ratio to policy) |",
             "|---|---|---|---|---|"]
    for r in rows:
        base_p, base_t = r["policy_params"], r["policy_latency_ms"]
        lines.append(f"| {r['preset']} | {r['device']} | action-only policy (baseline) | {base_p:,} | "
                     f"{base_t:.1f} ms |")
        for name, p, t in (("trajectory head", r["trajectory_head_params"], r["trajectory_head_latency_ms"]),
                           (f"world model + refiner (N={r['num_candidates']})", r["world_model_params"],
                            r["world_model_refiner_latency_ms"]),
                           ("complete DT", r["complete_dt_params_added"], r["complete_dt_latency_added_ms"])):
            lines.append(f"| {r['preset']} | {r['device']} | {name} | {p:,} ({100 * p / base_p:.2f}%) | "
                         f"{t:.1f} ms ({t / base_t:.2f}x) |")
    return "\n".join(lines)


@dataclass
class EfficiencyArgs(ExperimentArgs):
    """Flags of ``dt-gym exp efficiency``."""

    out: str = "docs/results/efficiency"  # output directory: efficiency.json and .md
    presets: tuple[str, ...] = ("small", "paper")  # model presets
    repeats: int = 20  # timed runs per latency (the median is reported)
    candidates: int = 30  # candidates the refiner scores
    image_size: int = 0  # camera resolution (0: the presets')

    def __post_init__(self):
        super().__post_init__()
        if self.repeats < 1 or self.candidates < 1 or self.image_size < 0:
            raise ValueError("repeats and candidates must be >= 1, image_size >= 0")


def main(argv: list[str] | None = None) -> int:
    # No cell store on purpose: latencies are compared as ratios measured in one run under one machine load, so a
    # resumed run would pair numbers measured under different loads. Every row is measured again.
    args = parse_experiment_args(EfficiencyArgs, argv, "dt-gym exp efficiency", __doc__.split("\n")[0])
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    rows = [measure(pr, d, args.repeats, args.candidates, args.image_size or None)
            for pr in args.presets for d in devices]
    machine = {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
               "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
               "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
    md = _markdown(rows)
    ExperimentOutput(args.out, "efficiency").write({"machine": machine, "rows": rows}, md + f"\n\nMachine: {machine}")
    print(md)
    print(machine)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="efficiency"))
