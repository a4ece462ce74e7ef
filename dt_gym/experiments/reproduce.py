"""``dt-gym reproduce``: regenerate the shipped ARX LIFT checkpoints from scratch, end to end.

    dt-gym reproduce --out runs/reproduce            # full scale (hours on 2 CPU cores), resumable
    dt-gym reproduce --out runs/repro_ci --scale ci  # minutes: the pipeline test in CI
    dt-gym reproduce --out runs/reproduce --ship     # also copy the checkpoints into dt_gym/assets
    dt-gym reproduce --suite fetch --out runs/reproduce_fetch   # the Fetch set-table scene (ManiSkill)

Stages (each is skipped when its output already exists, so an interrupted run resumes):

1. Stage I demonstrations: clean privileged experts on every ARX LIFT task (seeds from 0).
2. Stage II interaction data: noise-injected experts (low / medium / high presets) that succeed *and* fail,
   plus the clean demos (paper, "Stage II: World Model Training").
3. Held-out interaction data (disjoint seeds) for the world-model accuracy table.
4. The trajectory-guided policy and its action-only ablation: same data, steps, batch and seed.
5. The GRU trajectory world model, with the kinematic prior (it learns the deviation from the chunk's open-loop
   FK rollout; ``dt_gym.models.world_models.targets``), which is more accurate on held-out data than the pure GRU.

Images are recorded at 64x64 (the env default is 96x96; the policy and wrappers resize): on 2 CPU cores this
halves rendering and more than halves training time.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

from dt_gym.cli_args import UsageError, output_dir, positive_int

__all__ = ["Scale", "SCALES", "TASKS", "reproduce", "add_arguments", "run", "ship"]

SUITES = {
    "arx_lift": {"pick_place": "dt_gym/ArxLift-PickPlace-v0", "open_drawer": "dt_gym/ArxLift-OpenDrawer-v0",
                 "close_drawer": "dt_gym/ArxLift-CloseDrawer-v0"},
    # the synthetic MS-HAB-compatible Fetch set-table scene (ManiSkill 3; see dt_gym.envs.maniskill)
    "fetch": {t: f"dt_gym/FetchSetTable-{n}-v0" for t, n in (
        ("pick_apple", "PickApple"), ("pick_bowl", "PickBowl"), ("open_fridge", "OpenFridge"),
        ("close_fridge", "CloseFridge"), ("open_drawer", "OpenDrawer"), ("close_drawer", "CloseDrawer"))},
}
TASKS = SUITES["arx_lift"]
IMAGE_SIZE = 64
# seed ranges: demos [0, 10k), interaction data [10k, 40k), held-out [50k, 60k), closed-loop evaluation >= 100k
SEEDS = {"demos": 0, "wm": 10_000, "heldout": 50_000}
NOISE_LEVELS = ("low", "medium", "high")


@dataclass
class Scale:
    demos: dict  # clean expert episodes per task (Stage I)
    wm_per_noise: int  # noisy-expert episodes per task and noise level (Stage II)
    heldout_per_noise: int  # held-out episodes per task and noise level (accuracy table)
    policy_steps: int
    policy_batch: int
    wm_steps: int
    wm_batch: int
    val_every: int


SCALES = {
    ("arx_lift", "full"): Scale({"pick_place": 240, "open_drawer": 120, "close_drawer": 120}, 40, 8, 6000, 64, 4000,
                                64, 500),
    ("arx_lift", "ci"): Scale({t: 2 for t in SUITES["arx_lift"]}, 1, 1, 4, 8, 4, 8, 2),
    # Fetch episodes last up to 200 steps at ~10 rendered steps/s on a CPU: a reduced scale (see docs/results.md)
    ("fetch", "full"): Scale({t: 40 for t in SUITES["fetch"]}, 8, 2, 4000, 64, 3000, 64, 500),
    ("fetch", "ci"): Scale({t: 1 for t in SUITES["fetch"]}, 1, 1, 2, 4, 2, 4, 1),
}


def _collect(env_id: str, n: int, out: Path, noise: str, seed: int, workers: int) -> Path:
    from dt_gym.data.collect import collect_episodes
    from dt_gym.experts import ExpertNoise

    if out.is_file() and out.with_suffix(".json").is_file():
        return out
    tmp = out.with_name(out.stem + ".partial.h5")
    collect_episodes(env_id, n, tmp, ExpertNoise.preset(noise), seed=seed, env_kwargs={"image_size": IMAGE_SIZE},
                     workers=workers, overwrite=True)
    tmp.replace(out)
    tmp.with_suffix(".json").replace(out.with_suffix(".json"))
    return out


def _done(ckpt: Path) -> bool:
    return (ckpt / "train_summary.json").is_file()


def reproduce(out: str | Path, scale: str = "full", workers: int = 1, progress: bool = True,
              threads: int | None = None, suite: str = "arx_lift", tasks: list[str] | None = None,
              data_only: bool = False) -> dict:
    """Run every stage; returns ``{"demos": [...], "wm_data": [...], "heldout": [...], checkpoint paths}``.

    ``tasks`` restricts the suite to some of its tasks (e.g. one Fetch subtask for a small end-to-end run);
    a task's files are the same whichever other tasks run (seeds are per task). ``data_only`` stops after
    collection (for custom training budgets), leaving ``checkpoints`` empty in the summary.
    """
    from dt_gym.training.loop import TrainConfig
    from dt_gym.training.train_policy import train_policy
    from dt_gym.training.train_world_model import train_world_model

    if (suite, scale) not in SCALES:
        raise ValueError(f"unknown suite/scale {suite}/{scale}; known: {sorted(SCALES)}")
    sc = SCALES[(suite, scale)]
    suite_tasks = {t: e for t, e in SUITES[suite].items() if tasks is None or t in tasks}
    if not suite_tasks:
        raise ValueError(f"no task of suite {suite!r} matches {tasks}; tasks: {sorted(SUITES[suite])}")
    out = Path(out)
    data = out / "data"
    data.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    demos = [_collect(env, sc.demos[task], data / f"demos_{task}.h5", "none", SEEDS["demos"], workers)
             for task, env in suite_tasks.items()]
    wm_data, heldout = [], []
    for k, noise in enumerate(NOISE_LEVELS):
        for task, env in sorted(suite_tasks.items()):  # file order fixes the seeded train/val split
            wm_data.append(_collect(env, sc.wm_per_noise, data / f"wm_{task}_{noise}.h5", noise,
                                    SEEDS["wm"] + 10_000 * k, workers))
            heldout.append(_collect(env, sc.heldout_per_noise, data / f"heldout_{task}_{noise}.h5", noise,
                                    SEEDS["heldout"] + 1_000 * k, workers))
    t_data = time.time() - t0
    ckpts = {"policy_traj": out / "policy_traj", "policy_action_only": out / "policy_action_only",
             "world_model": out / "world_model"}
    if data_only:
        ckpts = {}
    ptc = TrainConfig(steps=sc.policy_steps, batch_size=sc.policy_batch, lr=3e-4, val_every=sc.val_every,
                      threads=threads)
    for name, guided in (("policy_traj", True), ("policy_action_only", False)):
        if not data_only and not _done(ckpts[name]):
            # no train_summary.json: a run that was interrupted; start it again (what "resumable" means here)
            train_policy([str(p) for p in demos], ckpts[name], trajectory_guidance=guided, train_config=ptc,
                         progress=progress, overwrite=True)
    if not data_only and not _done(ckpts["world_model"]):
        wtc = TrainConfig(steps=sc.wm_steps, batch_size=sc.wm_batch, lr=1e-3, val_every=sc.val_every, patience=4,
                          threads=threads)
        train_world_model([str(p) for p in wm_data + demos], ckpts["world_model"], "gru", "small", wtc,
                          progress=progress, overwrite=True, kinematic_prior=True)
    summary = {"suite": suite, "tasks": suite_tasks, "scale": asdict(sc), "image_size": IMAGE_SIZE,
               "demos": [str(p) for p in demos],
               "wm_data": [str(p) for p in wm_data], "heldout": [str(p) for p in heldout],
               "checkpoints": {k: str(v) for k, v in ckpts.items()}, "data_seconds": round(t_data, 1),
               "total_seconds": round(time.time() - t0, 1)}
    (out / "reproduce_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


SHIP_FILES = ("config.json", "model.safetensors", "stats.json", "train_summary.json", "metrics.jsonl")


def ship(run_dir: str | Path, name: str = "arx_lift") -> Path:
    """Copy a reproduce run's checkpoints (weights + configs + training logs, no optimizer state) into the
    package's ``dt_gym/assets/checkpoints/<name>``."""
    dest = Path(str(resources.files("dt_gym.assets"))) / "checkpoints" / name
    for ck in ("policy_traj", "policy_action_only", "world_model"):
        src = Path(run_dir) / ck
        if not (src / "model.safetensors").is_file():
            raise FileNotFoundError(f"{src} has no trained checkpoint; run `dt-gym reproduce` first")
        (dest / ck).mkdir(parents=True, exist_ok=True)
        for f in SHIP_FILES:
            if (src / f).is_file():
                shutil.copy2(src / f, dest / ck / f)
    return dest


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=output_dir, default="runs/reproduce", help="run directory (data/ and the checkpoints)")
    p.add_argument("--suite", default="arx_lift", choices=sorted(SUITES))
    p.add_argument("--scale", default="full", choices=["full", "ci"])
    p.add_argument("--tasks", nargs="+", default=None, help="only these tasks of the suite")
    p.add_argument("--workers", type=positive_int, default=2, help="parallel collection processes")
    p.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads for training")
    p.add_argument("--ship", action="store_true", help="copy the checkpoints into dt_gym/assets/checkpoints")
    p.add_argument("--data-only", action="store_true", help="collect the datasets, train nothing")


def run(args: argparse.Namespace) -> int:
    if args.ship and args.data_only:
        raise UsageError("--ship needs trained checkpoints; drop --data-only")
    summary = reproduce(args.out, args.scale, args.workers, threads=args.threads, suite=args.suite, tasks=args.tasks,
                        data_only=args.data_only)
    print(json.dumps(summary["checkpoints"], indent=2))
    if args.ship:
        print(f"shipped to {ship(args.out, args.suite)}")
    return 0
