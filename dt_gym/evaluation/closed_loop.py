"""Closed-loop evaluation of policy variants (``dt-gym eval``), laid out like the paper's ablation table.

    dt-gym eval --env dt_gym/ArxLift-OpenDrawer-v0 --policy CKPT/policy_traj --world-model CKPT/world_model \\
                --action-only-policy CKPT/policy_action_only --variants action_only,traj,dt --episodes 100

Every variant runs the same seeds (episode ``i`` of a task uses ``seed + i``), so differences are paired. Envs run
in a gymnasium vector env (``AsyncVectorEnv`` with ``--num-envs > 1``; the ``oracle`` variant needs in-process
envs and uses ``SyncVectorEnv``); envs that need a new chunk at the same step replan in one batched policy +
refiner call. Success rates come with Wilson 95% intervals; per-stage timing is reported per replanning step.

Reproducibility: each episode's random streams derive from its own seed (:mod:`dt_gym.seeding`), and by default
sub-envs that replan together are planned one row at a time (``batch_inference=False``), so an episode's record
(outcome, steps, the digest of every action it executed) is the same with any ``--num-envs``, in any shard of the
seeds, and on any worker with the same thread count. ``batch_inference=True`` (``--batch-inference``) shares one
batched call instead: faster on a GPU, but batched matmuls round differently and can change outcomes.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field

import numpy as np

from dt_gym.evaluation.failures import EpisodeTrace, classify_failure
from dt_gym.evaluation.plan_error import PlanErrorTracker
from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_by_seed, wilson_interval
from dt_gym.variants import VARIANTS, variant_label

__all__ = ["VARIANTS", "EpisodeResult", "VariantResult", "evaluate_variant", "ablation_markdown"]

# the table labels live with the variants (dt_gym.variants); kept under this name for older callers
VARIANT_LABELS = {name: v.label for name, v in VARIANTS.items()}


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int
    replans: int
    failure: str = ""  # dt_gym.evaluation.failures.classify_failure ("" for a success)
    collisions: int = 0  # steps with a robot-scene collision
    actions_digest: str = ""  # BLAKE2b of every action executed (float32): equal digests, identical episodes


@dataclass
class VariantResult:
    env_id: str
    variant: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    # mean per replanning step: policy, world_model, oracle_replay (the oracle's simulator replays), refiner, env
    timing_ms: dict = field(default_factory=dict)
    wall_s: float = 0.0
    plan_error: dict = field(default_factory=dict)  # executed vs planned EE position per waypoint (PlanErrorTracker)

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    def failure_counts(self) -> dict[str, int]:
        """How many failed episodes fell into each failure mode."""
        counts: dict[str, int] = {}
        for e in self.episodes:
            if not e.success:
                counts[e.failure] = counts.get(e.failure, 0) + 1
        return counts

    def to_dict(self) -> dict:
        n = len(self.episodes)
        lo, hi = wilson_interval(self.successes, n)
        return {"env_id": self.env_id, "variant": self.variant, "episodes": n, "successes": self.successes,
                "success_rate": self.successes / max(n, 1), "wilson95": [lo, hi],
                "mean_steps": float(np.mean([e.steps for e in self.episodes])) if n else None,
                "timing_ms_per_replan": self.timing_ms, "wall_s": round(self.wall_s, 1),
                "plan_error": self.plan_error, "failures": self.failure_counts(),
                "per_episode": [e.__dict__ for e in self.episodes]}


def _make_vec_env(env_id: str, num_envs: int, env_kwargs: dict, sync: bool):
    import gymnasium as gym

    def factory():
        import dt_gym  # noqa: F401  (registers ids in async workers)
        from dt_gym.envs.errors import make_env

        return make_env(env_id, env_kwargs)

    cls = gym.vector.SyncVectorEnv if sync or num_envs == 1 else gym.vector.AsyncVectorEnv
    kwargs = {"autoreset_mode": gym.vector.AutoresetMode.DISABLED}
    if cls is gym.vector.AsyncVectorEnv:
        kwargs["context"] = "forkserver"
    return cls([factory] * num_envs, **kwargs)


def _instructions(info: dict, n: int) -> list[str]:
    texts = info.get("instruction")
    if texts is None:
        raise ValueError("eval: env did not report info['instruction'] at reset")
    return [str(t) for t in texts][:n]


def _env_info(info: dict, i: int) -> dict:
    """Sub-env ``i``'s entries of a vector env's merged info dict."""
    return {k: v[i] for k, v in info.items() if not k.startswith("_") and hasattr(v, "__getitem__")
            and not isinstance(v, (str, dict))}


def evaluate_variant(policy, env_id: str, episodes: int, seed: int = 0, num_envs: int = 1,
                     env_kwargs: dict | None = None, progress: bool = True, recorder=None,
                     batch_inference: bool = False, seeds=None, on_episode=None) -> VariantResult:
    """Run ``episodes`` episodes (seeds ``seed .. seed + episodes - 1``) of ``policy`` on ``env_id``.

    ``policy`` is a :class:`dt_gym.policy.DreamTrajectoryPolicy`, reset with ``seed`` first; for the oracle
    variant its oracle is bound to the vector env's sub-envs here. ``recorder`` (optional, e.g.
    :class:`dt_gym.evaluation.video.EpisodeVideoRecorder`) gets every step of sub-env 0. ``batch_inference``:
    see the module docstring (the policy's own setting is restored afterwards). ``seeds``: run exactly these
    episode seeds instead of ``seed .. seed + episodes - 1`` (e.g. the ones a resumed run still lacks);
    ``on_episode(EpisodeResult)`` is called as each episode finishes (to store it at once).
    """
    from tqdm.auto import tqdm

    from dt_gym.envs.errors import check_env_id

    for name, value in (("episodes", episodes), ("num_envs", num_envs)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"evaluate_variant: {name} must be an int >= 1, got {value!r}")
    check_env_id(env_id)  # here, not in a vector env's worker process, where it would fail with a traceback
    if seeds is not None:
        seeds = [int(s) for s in seeds]
        if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
            raise ValueError(f"evaluate_variant: seeds must be distinct ints >= 0, got {seeds[:5]}")
        episodes = len(seeds)
    oracle_mode = policy.refiner_config.selection == "oracle"
    num_envs = max(1, min(num_envs, episodes))
    venv = _make_vec_env(env_id, num_envs, dict(env_kwargs or {}), sync=oracle_mode)
    result = VariantResult(env_id, policy.variant)
    seeds = list(range(seed, seed + episodes)) if seeds is None else seeds
    next_seed = iter(seeds)
    active = [next(next_seed) for _ in range(num_envs)]  # seed of each sub-env's running episode (None: idle)
    steps = np.zeros(num_envs, int)
    replans = np.zeros(num_envs, int)
    timing = {"policy": [], "world_model": [], "oracle_replay": [], "refiner": [], "env": []}
    if oracle_mode:
        policy.set_oracle(venv.envs)  # B_t of a replayed chunk: each sub-env's current base pose
    t_start = time.perf_counter()
    batched_before, policy.batch_inference = policy.batch_inference, batch_inference
    digests = [hashlib.blake2b(digest_size=6) for _ in range(num_envs)]
    obs, info = venv.reset(seed=active)
    texts = _instructions(info, num_envs)
    policy.reset()
    for i, s in enumerate(active):  # each episode's random streams derive from its own seed (dt_gym.seeding), so
        policy.reset(i, seed=s)     # its outcome does not depend on --num-envs or on which episodes ran beside it
    tracker = PlanErrorTracker(policy.config.horizon)
    traces = [EpisodeTrace() for _ in range(num_envs)]
    anchors = [np.asarray(b) for b in info["base_pose"]]  # base pose at each env's latest observation (B_t)
    bar = tqdm(total=episodes, desc=f"{policy.variant} {env_id.split('/')[-1]}", disable=not progress, unit="ep")
    try:
        while any(s is not None for s in active):
            live = np.array([s is not None for s in active])
            actions, _ = policy.predict(obs, instruction=texts)
            replanned = [i for i in policy.last_replanned if live[i]]
            for i in replanned:
                tracker.start(i, anchors[i], policy.last_plan[i]["trajectory"])
            if replanned:
                for k in timing.keys() - {"env"}:  # the policy's stages
                    timing[k].append(policy.last_timing.get(f"{k}_ms", 0.0))
                replans[replanned] += 1
            for i in np.flatnonzero(live):
                digests[i].update(np.ascontiguousarray(actions[i], np.float32).tobytes())
            t0 = time.perf_counter()
            obs, _, term, trunc, info = venv.step(actions)
            timing["env"].append(1e3 * (time.perf_counter() - t0))
            steps[live] += 1
            for i in np.flatnonzero(live):
                tracker.step(i, info["ee_pose_base"][i], info["base_pose"][i])
                traces[i].update(_env_info(info, i))
            anchors = [np.asarray(b) for b in info["base_pose"]]
            if recorder is not None and live[0]:
                recorder.step({k: v[0] for k, v in obs.items()}, _env_info(info, 0), policy,
                              replanned=0 in replanned, done=bool(term[0] or trunc[0]))
            done = live & (np.asarray(term) | np.asarray(trunc))
            for i in np.flatnonzero(done):
                success = bool(np.asarray(info["is_success"])[i])
                result.episodes.append(EpisodeResult(int(active[i]), success, int(steps[i]), int(replans[i]),
                                                     classify_failure(traces[i], success), traces[i].collisions,
                                                     digests[i].hexdigest()))
                if on_episode is not None:
                    on_episode(result.episodes[-1])
                traces[i] = EpisodeTrace()
                digests[i] = hashlib.blake2b(digest_size=6)
                bar.update(1)
                bar.set_postfix(success=f"{result.successes}/{len(result.episodes)}")
                active[i] = next(next_seed, None)
                steps[i] = replans[i] = 0
                tracker.stop(i)
            if done.any():
                mask = np.array([d and a is not None for d, a in zip(done, active)])
                if mask.any():
                    obs, rinfo = venv.reset(seed=[s if s is not None else 0 for s in active],
                                            options={"reset_mask": mask})
                    for i in np.flatnonzero(mask):
                        texts[i] = str(rinfo["instruction"][i])
                        anchors[i] = np.asarray(rinfo["base_pose"][i])
                        policy.reset(int(i), seed=int(active[i]))
    finally:
        bar.close()
        venv.close()
        policy.batch_inference = batched_before
    result.wall_s = time.perf_counter() - t_start
    # per replanning step: env time is per action, a replanning step executes `execute` actions
    result.timing_ms = {k: float(np.mean(v)) if v else 0.0 for k, v in timing.items() if k != "env"}
    result.timing_ms["env_per_chunk"] = float(np.mean(timing["env"])) * policy.execute if timing["env"] else 0.0
    result.episodes.sort(key=lambda e: e.seed)
    result.plan_error = tracker.summary()
    return result


def _paired_p(result: dict, base: dict | None) -> float | None:
    """Exact McNemar p of ``result`` against ``base`` over the seeds both ran (None without common seeds)."""
    if base is None:
        return None
    a, b = paired_by_seed(result, base)
    return mcnemar_exact(a, b) if a else None


def ablation_markdown(results: list[dict], task_names: dict[str, str] | None = None, baseline: str = "traj") -> str:
    """Rows: variants; columns: tasks + average; cells: ``rate [Wilson 95%] (k/n)``, and for every other variant
    ``p`` of the exact McNemar test against ``baseline`` (the unrefined policy by default), paired by seed."""
    envs = list(dict.fromkeys(r["env_id"] for r in results))
    variants = [v for v in VARIANTS if any(r["variant"] == v for r in results)]
    names = task_names or {e: e.split("/")[-1].removesuffix("-v0") for e in envs}
    head = "| Method | " + " | ".join(names[e] for e in envs) + " | Avg. |"
    lines = [head, "|" + "---|" * (len(envs) + 2)]
    tested = False
    for v in variants:
        cells, rates = [], []
        for e in envs:
            r = next((x for x in results if x["env_id"] == e and x["variant"] == v), None)
            if r is None:
                cells.append("-")
                continue
            base = next((x for x in results if x["env_id"] == e and x["variant"] == baseline), None)
            p = _paired_p(r, base) if v != baseline else None
            cells.append(format_rate(r["successes"], r["episodes"]) + ("" if p is None else f", p = {p:.2g}"))
            tested |= p is not None
            rates.append(r["success_rate"])
        avg = f"{100 * np.mean(rates):.1f}%" if rates else "-"
        lines.append(f"| {variant_label(v)} | " + " | ".join(cells) + f" | {avg} |")
    if tested:
        lines.append(f"\np: exact two-sided McNemar test against {variant_label(baseline)}, paired by "
                     "seed.")
    return "\n".join(lines)
