"""One closed-loop evaluation episode as a self-contained job: what a worker needs to run episode ``seed`` of a
variant anywhere (the settings and the checkpoints themselves, packed), and the per-episode cells every
evaluation stores.

An :class:`EpisodeJob` carries its checkpoints as bytes (:func:`pack_bundle`), so a Ray worker on another machine
needs no shared filesystem: each worker process writes them once to a local cache keyed by their digest and
loads them. :func:`run_episode` is the unit of work: episode ``seed`` alone, one env, its random streams derived
from the seed (:mod:`dt_gym.seeding`), so the record is the same on any worker as in a serial run.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["EpisodeJob", "pack_bundle", "checkpoint_digests", "run_episode", "merge_episode_results", "job_for"]


def _digest_dir(path: Path) -> str:
    h = hashlib.sha1()
    for f in sorted(p for p in Path(path).iterdir() if p.is_file() and p.suffix in (".json", ".safetensors")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def checkpoint_digests(bundle) -> dict[str, str]:
    """``{component: content digest}`` of every checkpoint ``bundle`` holds (a CheckpointBundle): what an
    experiment's cells depend on, so retrained weights in the same directory never resume old cells."""
    from dt_gym.bundle import COMPONENTS

    return {c: _digest_dir(Path(getattr(bundle, c))) for c in COMPONENTS if getattr(bundle, c, None) is not None}


def pack_bundle(bundle, components: tuple[str, ...]) -> dict:
    """``{component: {"digest", "files": {name: bytes}}}`` of the checkpoints a job needs (config.json,
    model.safetensors, stats.json), read once on the driver."""
    out = {}
    for comp in components:
        path = Path(bundle.require(comp, "evaluation"))
        files = {p.name: p.read_bytes() for p in sorted(path.iterdir()) if p.is_file()
                 and p.suffix in (".json", ".safetensors")}
        out[comp] = {"digest": _digest_dir(path), "files": files}
    return out


def _unpack(packed: dict):
    """A :class:`~dt_gym.bundle.CheckpointBundle` of the packed checkpoints, written once per digest into this
    host's temporary directory."""
    from dt_gym.bundle import CheckpointBundle
    from dt_gym.safe_io import atomic_write_bytes

    paths = {}
    for comp, item in packed.items():
        d = Path(tempfile.gettempdir()) / "dt_gym_checkpoints" / f"{comp}-{item['digest']}"
        if not (d / ".complete").is_file():
            d.mkdir(parents=True, exist_ok=True)
            for name in sorted(item["files"]):
                atomic_write_bytes(d / name, item["files"][name])
            atomic_write_bytes(d / ".complete", b"")  # last: another worker reads only a whole copy
        paths[comp] = d
    return CheckpointBundle(**paths)


@dataclass(frozen=True)
class EpisodeJob:
    """Everything an episode of one variant depends on. ``key()`` names its cells: any change of settings or of
    the checkpoints' content gives other cells, so a resume never mixes two configurations."""

    env_id: str
    variant: str
    refiner: dict  # RefinerConfig.to_dict() the variant derives its refinement from
    checkpoints: dict = field(repr=False)  # pack_bundle(...) of the components the variant loads
    execute: int = 8
    env_kwargs: dict = field(default_factory=dict)
    seed: int = 0  # the policy's run seed (its noise streams derive from it and each episode's seed)
    device: str = "cpu"  # where the worker runs the policy and refiner

    def key(self) -> str:
        ident = {"env_id": self.env_id, "variant": self.variant, "refiner": self.refiner, "execute": self.execute,
                 "env_kwargs": self.env_kwargs, "seed": self.seed, "device": self.device,
                 "checkpoints": {c: v["digest"] for c, v in sorted(self.checkpoints.items())}}
        return hashlib.sha1(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:10]

    def cell(self, episode_seed: int) -> str:
        return f"{self.env_id.split('/')[-1]}__{self.variant}__{self.key()}__{episode_seed}"


def job_for(bundle, env_id: str, variant: str, refiner, execute: int = 8, env_kwargs: dict | None = None,
            seed: int = 0, device: str = "cpu") -> EpisodeJob:
    """The job of ``variant`` on ``env_id`` with the checkpoints of ``bundle`` it loads."""
    from dt_gym.variants import VARIANTS, variant_refiner

    component = VARIANTS[variant].component
    rc = variant_refiner(variant, refiner)
    comps = (component, "world_model") if rc.selection == "world_model" else (component,)
    if rc.w_verifier > 0:
        comps = (*comps, "verifier")
    return EpisodeJob(env_id, variant, refiner.to_dict(), pack_bundle(bundle, comps), execute, dict(env_kwargs or {}),
                      seed, str(device))


_POLICIES: dict = {}  # per worker process: the policy of the job last used


def _policy(job: EpisodeJob):
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig

    key = job.key()
    if key not in _POLICIES:
        _POLICIES.clear()
        _POLICIES[key] = DreamTrajectoryPolicy.from_bundle(_unpack(job.checkpoints), job.variant,
                                                           refiner=RefinerConfig.from_dict(job.refiner),
                                                           execute=job.execute, seed=job.seed, device=job.device)
    return _POLICIES[key]


def run_episode(job: EpisodeJob, episode_seed: int) -> dict:
    """Episode ``episode_seed`` of ``job`` alone (one env): ``{"episode", "timing_ms", "replans", "plan_error",
    "wall_s"}``, the episode as :class:`~dt_gym.evaluation.closed_loop.EpisodeResult` fields."""
    from dt_gym.evaluation.closed_loop import evaluate_variant

    policy = _policy(job)
    if job.variant == "oracle":
        raise ValueError("the oracle variant replays candidates in this process's simulator; run it locally")
    r = evaluate_variant(policy, job.env_id, 1, num_envs=1, env_kwargs=job.env_kwargs, progress=False,
                         seeds=[int(episode_seed)])
    return {"episode": dict(r.episodes[0].__dict__), "timing_ms": r.timing_ms, "replans": r.episodes[0].replans,
            "plan_error": r.plan_error, "wall_s": r.wall_s}


def merge_episode_results(env_id: str, variant: str, results: list[dict], wall_s: float = 0.0):
    """A :class:`~dt_gym.evaluation.closed_loop.VariantResult` from per-episode results (seed order; timing
    averaged over replans, the plan error over waypoints)."""
    import numpy as np

    from dt_gym.evaluation.closed_loop import EpisodeResult, VariantResult

    out = VariantResult(env_id, variant)
    results = sorted(results, key=lambda r: r["episode"]["seed"])
    out.episodes = [EpisodeResult(**r["episode"]) for r in results]
    timed = [r for r in results if r.get("timing_ms")]
    weights = np.array([max(r.get("replans", 1), 1) for r in timed], float)
    keys = sorted({k for r in timed for k in r["timing_ms"]})
    out.timing_ms = {k: float(np.average([r["timing_ms"].get(k, 0.0) for r in timed], weights=weights))
                     for k in keys} if timed else {}
    pe = [r["plan_error"] for r in results if r.get("plan_error", {}).get("count")]
    if pe:
        counts = np.array([p["count"] for p in pe], float)
        out.plan_error = {"mean_mm": round(float(np.average([p["mean_mm"] for p in pe], weights=counts)), 2),
                          "count": int(counts.sum())}
    out.wall_s = wall_s
    return out
