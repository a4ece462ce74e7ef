"""``dt-gym exp dagger``: DART then DAgger rounds for the ARX LIFT policies, resumable round by round.

    dt-gym exp dagger --out runs/dagger --init-policy dt_gym/assets/checkpoints/arx_lift/policy_traj --rounds 3 \\
        --episodes 20 --dart-episodes 20 --steps 2000 --threads 1

* **Round 0 (DART)**: noise-injected expert demonstrations per task (``dt-gym collect``'s expert with the
  ``--dart-noise`` preset, recorded past success), or ``--demos FILE ...`` (existing files, used in place). The
  collector's states are labelled with the clean expert's chunk (DART as its authors train it: noise in the
  data, not in the labels; the shipped policy's loss on them is 1.28 against 3.98 on the noisy actions);
  ``--no-dart-labels`` trains on the noisy actions the collector executed.
  Without ``--init-policy`` a policy is trained on them from scratch; with it, that checkpoint is round 0's policy.
* **Round r >= 1 (DAgger)**: round r - 1's policy runs every task (``--episodes`` seeds each); at each step the
  expert's action is executed with probability ``beta_r`` (``--beta0 * --beta-decay ** (r - 1)``; the last
  ``--pure-rounds`` rounds run the policy alone), and every visited state is labelled with the expert's chunk
  (:mod:`dt_gym.experiments.relabel`). Round r's policy is round r - 1's fine-tuned (``train-policy
  --init-from``: weights only, fresh optimizer) on every round's data so far. Keep a beta-mixed round before
  the pure ones: a pure first round of the shipped ARX policy took OpenDrawer from 56 to 7 of 100, the same
  round after a beta-0.5 one left it at 63 (docs/results.md, "What broke the candidate"); each round's
  ``label_spread`` (:mod:`dt_gym.data.label_spread`) measures how far its labels lie from the demos, and a
  warning says when more than half of them are far out. ``--base-data FILE ...``: files in every round's
  aggregate (DAgger's D_0, e.g. the demos ``--init-policy`` was trained on).

Output: ``OUT/round_NN/`` holds the round's episode files (``dart_<task>.h5`` / ``dagger_<task>.h5``, each
episode's provenance in its meta: ``source``, ``round``, ``beta``, ``labelled`` and the unlabelable steps it
skipped), ``policy/`` and ``summary.json`` (episodes, steps, labelled and unlabelable steps by reason, the
rollouts' success, the aggregate's provenance counts, the labels' spread, training). Resuming goes through the
experiment cell store (``OUT/cells/``): the cell ``round_NN_data`` marks a round's data as complete and
``round_NN`` the whole round; a rerun skips finished rounds, goes on training a round whose data is complete (from
its ``policy/train_state.pt`` where one was written), and starts any other round over. A second process on the
same ``OUT`` is refused.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from tqdm.auto import tqdm

from dt_gym.cli_args import OneLineParser, UsageError
from dt_gym.config_checks import check_numbers
from dt_gym.evaluation.stats import format_rate
from dt_gym.experiments.cell_store import CellBusy, CellStore, StoreMismatch
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.safe_io import atomic_write_text

__all__ = ["DaggerConfig", "run_dagger", "round_dir", "main", "DEFAULT_IDS"]

DEFAULT_IDS = ("dt_gym/ArxLift-PickPlace-v0", "dt_gym/ArxLift-OpenDrawer-v0", "dt_gym/ArxLift-CloseDrawer-v0")
ROUND_SEEDS = 1000  # seeds of round r: seed + ROUND_SEEDS * r + i (disjoint rounds, below the validation seeds)


@dataclass
class DaggerConfig:
    env_ids: tuple[str, ...] = DEFAULT_IDS  # tasks (env ids with a state-only labeller)
    rounds: int = 3  # DAgger rounds after round 0
    episodes: int = 10  # rollouts per task and round
    beta0: float = 0.5  # round 1's probability of executing the expert's action
    beta_decay: float = 0.5  # beta_r = beta0 * beta_decay ** (r - 1)
    pure_rounds: int = 1  # the last rounds run the policy alone (beta 0)
    dart_noise: str = "low"  # ExpertNoise preset of round 0's demonstrations
    dart_episodes: int = 10  # round 0 demonstrations per task (without --demos)
    dart_labels: bool = True  # label round 0's states with the clean expert's chunks (DART; else: the noisy actions)
    demos: tuple[str, ...] = ()  # existing demonstration files: round 0's data instead of DART
    base_data: tuple[str, ...] = ()  # files in every round's aggregate (DAgger's D_0: --init-policy's own demos)
    init_policy: str | None = None  # round 0's policy checkpoint (None: one is trained on round 0's data)
    trajectory_guidance: bool = True  # trajectory-guided policy (else action-only); must match --init-policy
    preset: str = "small"  # architecture of a policy trained from scratch
    seed: int = 200_000  # first episode seed (evaluation uses 100000+ and 300000+)
    image_size: int = 64  # camera size of every recording (the shipped policies see 64x64)
    execute: int = 8  # actions executed per policy chunk
    max_steps: int = 0  # cap on a rollout's (and a labelled DART episode's) length (0: the env's own limit)
    steps: int = 1000  # optimizer steps per round
    batch_size: int = 64  # training batch size
    lr: float = 1e-4  # fine-tuning peak learning rate
    val_fraction: float = 0.1  # episodes held out for validation
    threads: int | None = 1  # torch CPU threads (1: other jobs share the cores; None: torch's default)
    device: str = "cpu"  # where rollouts and training run
    policy_seed: int = 0  # seed of the policy's sampling noise during rollouts

    def __post_init__(self):
        self.env_ids, self.demos = tuple(self.env_ids), tuple(str(d) for d in self.demos)
        self.base_data = tuple(str(d) for d in self.base_data)
        check_numbers(self)
        from dt_gym.experts import ExpertNoise

        ExpertNoise.preset(self.dart_noise)  # a bad preset name fails here, not after round 0's setup
        for name in ("rounds", "pure_rounds", "max_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"DaggerConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("episodes", "dart_episodes", "steps", "batch_size", "execute", "image_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"DaggerConfig.{name} must be >= 1, got {getattr(self, name)}")
        if max(self.episodes, self.dart_episodes) > ROUND_SEEDS:
            raise ValueError(f"DaggerConfig: at most {ROUND_SEEDS} episodes per task and round (seed blocks)")
        if not (0.0 <= self.beta0 <= 1.0 and 0.0 <= self.beta_decay <= 1.0):
            raise ValueError(f"DaggerConfig: beta0 and beta_decay must be in [0, 1], got {self.beta0}, "
                             f"{self.beta_decay}")
        if not 0.0 <= self.val_fraction < 1.0 or self.lr <= 0:
            raise ValueError("DaggerConfig: val_fraction in [0, 1) and lr > 0 required")
        if not self.env_ids:
            raise ValueError("DaggerConfig.env_ids: give at least one env id")

    def beta(self, r: int) -> float:
        """Probability of executing the expert's action in round ``r`` (round 0: the expert alone)."""
        if r == 0:
            return 1.0
        return 0.0 if r > self.rounds - self.pure_rounds else self.beta0 * self.beta_decay ** (r - 1)

    def to_dict(self) -> dict:  # without an empty base_data, so runs from before it existed continue
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()
                if k != "base_data" or v}


def round_dir(out: str | Path, r: int) -> Path:
    return Path(out) / f"round_{r:02d}"


def _task(env_id: str) -> str:
    return env_id.split("/")[-1].removesuffix("-v0")


def _store(out: Path, cfg: DaggerConfig):
    """The run's cell store: ``round_NN_data`` (a round's episodes are complete) and ``round_NN`` (the round is
    done) cells. A rerun into ``out`` continues it: its config must be the one it started with (``rounds`` may
    grow; where it runs, ``threads`` / ``device``, may change)."""
    legacy = out / "dagger_config.json"  # a run from before the cell store kept its config here
    if legacy.is_file() and not (out / "store.json").is_file():
        saved, mine = json.loads(legacy.read_text()), cfg.to_dict()
        diff = sorted(k for k in mine if k not in _VOLATILE and saved.get(k) != mine[k])
        if diff:
            raise UsageError(f"{out} was started with another DAgger config (differs in {', '.join(diff)}); use "
                             f"those settings to continue it, or another --out")
    try:
        return CellStore(out, cfg.to_dict(), volatile=_VOLATILE)
    except StoreMismatch as e:
        raise UsageError(f"{e} (a DAgger run continues only with the config it started with)") from None


_VOLATILE = ("rounds", "threads", "device")


def _adopt_legacy_markers(store, d: Path, key: str) -> None:
    """A round finished before the cell store left ``rollouts.json`` / ``DONE`` files: take them as its cells."""
    for name, cell in (("rollouts.json", f"{key}_data"), ("DONE", key)):
        if (d / name).is_file() and not store.has(cell):
            store.put(cell, json.loads((d / name).read_text()))


def _collect_round0(cfg: DaggerConfig, d: Path, progress: bool) -> list[str]:
    from dt_gym.data.collect import collect_episodes
    from dt_gym.experts import ExpertNoise

    files = []
    noise = ExpertNoise.preset(cfg.dart_noise)
    meta = {"source": "dart" if not noise.is_clean else "demo", "round": 0, "beta": 1.0,
            "labelled": cfg.dart_labels}
    for env_id in cfg.env_ids:
        path = d / f"dart_{_task(env_id)}.h5"
        if cfg.dart_labels:
            _labelled_dart(cfg, env_id, path, noise, meta, progress)
        else:
            collect_episodes(env_id, cfg.dart_episodes, path, noise=noise, seed=cfg.seed, progress=progress,
                             env_kwargs={"image_size": cfg.image_size}, past_success=True, meta=meta)
        files.append(str(path))
    return files


def _labelled_dart(cfg: DaggerConfig, env_id: str, path: Path, noise, meta: dict, progress: bool) -> None:
    """Round 0 with clean labels: the noisy expert acts, every visited state gets the clean expert's chunk."""
    from dt_gym.data.hdf5 import EpisodeWriter
    from dt_gym.envs.errors import make_env
    from dt_gym.experiments.relabel import ExpertActor, make_labeller, relabelled_episode

    horizon = 16  # the policies' chunk length (a checkpoint's own, where round 0 starts from one)
    if cfg.init_policy:
        from dt_gym.checkpoint import read_checkpoint_config
        from dt_gym.models.policy_model import CHECKPOINT_KIND

        horizon = int(read_checkpoint_config(cfg.init_policy, CHECKPOINT_KIND)["config"].get("horizon", 16))
    env = make_env(env_id, {"image_size": cfg.image_size})
    try:
        info = {"env_id": env_id, "env_kwargs": {"image_size": cfg.image_size},
                "max_episode_steps": getattr(env.spec, "max_episode_steps", None)}
        labeller, actor = make_labeller(env), ExpertActor(env, None if noise.is_clean else noise)
        with EpisodeWriter(path, info, env.unwrapped.embodiment.to_json()) as writer:
            for i in tqdm(range(cfg.dart_episodes), desc=f"round 0 {_task(env_id)}", disable=not progress):
                writer.add(relabelled_episode(env, labeller, actor, cfg.seed + i, 0.0, horizon,
                                              meta={**meta, "noise": noise.to_dict(), "env_id": env_id},
                                              max_steps=cfg.max_steps or None))
    finally:
        env.close()


def _rollouts(cfg: DaggerConfig, r: int, policy_dir: str, d: Path, progress: bool, on_episode) -> dict:
    """Round ``r``'s relabelled rollouts of ``policy_dir``, one file per task; returns the round's data stats."""
    import numpy as np

    from dt_gym.data.episode import DataFormatError
    from dt_gym.data.hdf5 import EpisodeWriter
    from dt_gym.envs.errors import make_env
    from dt_gym.experiments.relabel import make_labeller, relabelled_episode
    from dt_gym.policy import DreamTrajectoryPolicy

    if cfg.threads:
        import torch

        torch.set_num_threads(cfg.threads)  # the rollouts share the CPU with other jobs, as training does
    beta = cfg.beta(r)
    policy = DreamTrajectoryPolicy.from_pretrained(policy_dir, execute=cfg.execute, seed=cfg.policy_seed,
                                                   device=cfg.device)
    horizon = policy.config.horizon
    stats = {"files": [], "episodes": 0, "steps": 0, "labelled_steps": 0, "unlabelable_steps": 0,
             "expert_steps": 0, "unlabelable_reasons": Counter(), "success": {}}
    for env_id in cfg.env_ids:
        env = make_env(env_id, {"image_size": cfg.image_size})
        path = d / f"dagger_{_task(env_id)}.h5"
        try:
            labeller = make_labeller(env)
            spec = env.spec
            info = {"env_id": env_id, "env_kwargs": {"image_size": cfg.image_size},
                    "max_episode_steps": getattr(spec, "max_episode_steps", None)}
            successes = 0
            with EpisodeWriter(path, info, env.unwrapped.embodiment.to_json()) as writer:
                bar = tqdm(range(cfg.episodes), desc=f"round {r} {_task(env_id)} beta={beta:.2f}",
                           disable=not progress, unit="ep")
                for i in bar:
                    seed = cfg.seed + ROUND_SEEDS * r + i
                    meta = {"source": "dagger", "round": r, "beta": beta, "policy": str(policy_dir),
                            "env_id": env_id}
                    ep = relabelled_episode(env, labeller, policy, seed, beta, horizon, meta=meta,
                                            max_steps=cfg.max_steps or None,
                                            rng=np.random.default_rng([cfg.seed, r, seed]))
                    if ep.labels.labelled_steps == 0:
                        raise DataFormatError(f"round {r}: episode seed {seed} of {env_id} has no labelled state")
                    writer.add(ep)
                    successes += ep.is_success
                    m = ep.meta
                    stats["steps"] += ep.num_steps
                    for k in ("labelled_steps", "unlabelable_steps", "expert_steps"):
                        stats[k] += m[k]
                    stats["unlabelable_reasons"].update(m["unlabelable_reasons"])
                    bar.set_postfix(success=f"{successes}/{i + 1}", unlabelable=stats["unlabelable_steps"])
                    if on_episode is not None:
                        on_episode(r, env_id, i)
        finally:
            env.close()
        stats["episodes"] += cfg.episodes
        stats["success"][env_id] = {"successes": successes, "episodes": cfg.episodes,
                                    "rate": format_rate(successes, cfg.episodes)}
        stats["files"].append(str(path))
    stats["unlabelable_reasons"] = dict(sorted(stats["unlabelable_reasons"].items()))
    return stats


def _train(cfg: DaggerConfig, files: list[str], out: Path, init_from: str | None, progress: bool) -> dict:
    from dt_gym.training.loop import TrainConfig
    from dt_gym.training.train_policy import train_policy

    tc = TrainConfig(steps=cfg.steps, batch_size=cfg.batch_size, lr=cfg.lr, threads=cfg.threads,
                     val_every=max(1, min(500, cfg.steps)), warmup_steps=min(100, cfg.steps))
    # A round killed while training continues from its last train_state.pt (written at each validation)
    # rather than starting the round's fine-tuning over.
    resume = any((out / name).is_file() for name in ("train_state.pt", "train_state.prev.pt"))
    _, result, data = train_policy(files, out, cfg.trajectory_guidance, cfg.preset, tc, cfg.val_fraction,
                                   resume=resume, device=cfg.device, progress=progress, overwrite=not resume,
                                   init_from=init_from)
    return {"steps": result.steps, "best_val_loss": result.best_val_loss, "seconds": round(result.seconds, 1),
            "init_from": init_from, "train_windows": data["train_windows"]}


def _spread(files: list[str], policy: str | None, r: int) -> dict:
    """``{"label_spread": ...}`` of a round's data against the normalization of the policy about to be fine-tuned
    on it (none when round 0 trains one from scratch: its statistics come from these data), with a warning on
    stderr when the labels lie far outside it (:mod:`dt_gym.data.label_spread`)."""
    if policy is None:
        return {}
    from dt_gym.checkpoint import read_stats
    from dt_gym.data.label_spread import label_spread, spread_warning

    names = json.loads((Path(policy) / "config.json").read_text())["embodiment"].get("action_names")
    spread = label_spread(files, read_stats(policy)["actions"], channel_names=names)
    warning = spread_warning(spread, f"round {r}")
    if warning:
        print(f"warning: {warning}", file=sys.stderr, flush=True)
    return {"label_spread": spread}


def _episode_stats(files: list[str]) -> dict:
    """Episodes, steps and (for labelled episodes) labelled / unlabelable steps of files, from their sidecars."""
    from dt_gym.data.hdf5 import EpisodeFile

    out = {"episodes": 0, "steps": 0, "labelled_steps": 0, "unlabelable_steps": 0}
    reasons: Counter = Counter()
    for path in files:
        with EpisodeFile(path) as f:
            out["episodes"] += len(f)
            for e in f.meta.get("episodes") or []:
                out["steps"] += int(e.get("elapsed_steps", 0))
                out["labelled_steps"] += int(e.get("labelled_steps", 0))
                out["unlabelable_steps"] += int(e.get("unlabelable_steps", 0))
                reasons.update(e.get("unlabelable_reasons") or {})
    return {**out, "unlabelable_reasons": dict(sorted(reasons.items()))}


def run_dagger(cfg: DaggerConfig, out: str | Path, progress: bool = True,
               on_episode: Callable[[int, str, int], None] | None = None) -> list[dict]:
    """Run (or continue) every round into ``out``; returns the rounds' summaries. ``on_episode(round, env_id, i)``
    is called after each rollout episode is written (tests interrupt a round there)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    missing = [p for p in (*cfg.demos, *cfg.base_data, *([cfg.init_policy] if cfg.init_policy else []))
               if not Path(p).exists()]
    if missing:
        raise UsageError(f"dagger: {missing} do not exist")
    store = _store(out, cfg)
    summaries, files, policy = [], list(cfg.base_data), cfg.init_policy
    for r in range(cfg.rounds + 1):
        d, key = round_dir(out, r), f"round_{r:02d}"
        _adopt_legacy_markers(store, d, key)
        if store.has(key):  # finished in an earlier run: reuse it as it is
            summary = _record(store.get(key))
            summaries.append(summary)
            files, policy = summary["aggregate"]["files"], summary["policy"]
            continue
        try:
            with store.claim(key):
                summary = _run_round(cfg, store, r, d, key, files, policy, progress, on_episode)
        except CellBusy:
            raise UsageError(f"{out}: round {r} is being run by another process; wait for it or use another "
                             f"--out") from None
        summaries.append(summary)
        files, policy = summary["aggregate"]["files"], summary["policy"]
    return summaries


def _record(cell: dict) -> dict:
    return {k: v for k, v in cell.items() if k != "code"}


def _run_round(cfg: DaggerConfig, store, r: int, d: Path, key: str, files: list[str], policy: str | None,
               progress: bool, on_episode) -> dict:
    from dt_gym.experiments.relabel import count_provenance

    t0 = time.time()
    if store.has(f"{key}_data"):  # the data is complete; only training was interrupted
        stats = _record(store.get(f"{key}_data"))
    else:
        if d.exists():
            shutil.rmtree(d)  # a round interrupted while recording starts over
        d.mkdir(parents=True)
        if r == 0:
            round_files = list(cfg.demos) or _collect_round0(cfg, d, progress)
            stats = {"files": round_files, **_episode_stats(round_files), "source": "demo" if cfg.demos else "dart"}
        else:
            stats = {**_rollouts(cfg, r, policy, d, progress, on_episode), "source": "dagger"}
        stats["seconds"] = round(time.time() - t0, 1)
        store.put(f"{key}_data", stats)
    files = [*files, *stats["files"]]
    spread = _spread(stats["files"], policy, r)
    if r == 0 and cfg.init_policy:
        train = {"skipped": f"round 0's policy is --init-policy {cfg.init_policy}"}
    else:
        train = _train(cfg, files, d / "policy", policy, progress)
        policy = str(d / "policy")
    summary = {"round": r, "beta": cfg.beta(r), **stats, **spread, "policy": policy, "train": train,
               "aggregate": {"files": files, "provenance": count_provenance(files)},
               "round_seconds": round(time.time() - t0, 1)}
    atomic_write_text(d / "summary.json", json.dumps(summary, indent=1))
    store.put(key, summary)
    return summary


def main(argv: list[str] | None = None) -> int:
    from dt_gym.config_cli import add_config_arguments, config_from_args

    p = OneLineParser(prog="dt-gym exp dagger", description=__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (a rerun continues it)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_config_arguments(p, DaggerConfig, title="DAgger settings (defaults: DaggerConfig's)")
    args = p.parse_args(argv)
    try:
        cfg = config_from_args(args, DaggerConfig)
    except (TypeError, ValueError) as e:
        p.error(str(e))
    for s in run_dagger(cfg, args.out, progress=not args.quiet):
        rates = "; ".join(f"{_task(k)} {v['rate']}" for k, v in s.get("success", {}).items())
        print(f"round {s['round']} ({s['source']}, beta {s['beta']:.2f}): {s['episodes']} episodes, "
              f"{s['steps']} steps, {s.get('unlabelable_steps', 0)} unlabelable"
              + (f"; rollout success {rates}" if rates else "") + f"; policy {s['policy']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="dagger"))
