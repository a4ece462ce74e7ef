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
import subprocess
import time
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

from dt_gym.backends import BACKENDS, make_backend
from dt_gym.cli_args import UsageError, output_dir, positive_int

__all__ = ["Scale", "SCALES", "TASKS", "reproduce", "add_arguments", "run", "ship"]

SUITES = {
    "arx_lift": {"pick_place": "dt_gym/ArxLift-PickPlace-v0", "open_drawer": "dt_gym/ArxLift-OpenDrawer-v0",
                 "close_drawer": "dt_gym/ArxLift-CloseDrawer-v0"},
    # the synthetic MS-HAB-compatible Fetch set-table scene (ManiSkill 3; see dt_gym.envs.maniskill)
    "fetch": {t: f"dt_gym/FetchSetTable-{n}-v0" for t, n in (
        ("pick_apple", "PickApple"), ("pick_bowl", "PickBowl"), ("open_fridge", "OpenFridge"),
        ("close_fridge", "CloseFridge"), ("open_drawer", "OpenDrawer"), ("close_drawer", "CloseDrawer"))},
    # ManiSkill's own PickCube-v1 through ForeignEnvAdapter, one suite per action layout (an embodiment each)
    "pick_cube_joint": {"pick_cube": "dt_gym/PickCube-JointDelta-v0"},
    "pick_cube_ee": {"pick_cube": "dt_gym/PickCube-EEDelta-v0"},
}
TASKS = SUITES["arx_lift"]
IMAGE_SIZE = 64
# seed ranges: demos [0, 10k), interaction data [10k, 40k), held-out [50k, 60k), closed-loop evaluation >= 100k
SEEDS = {"demos": 0, "wm": 10_000, "heldout": 50_000}
NOISE_LEVELS = ("low", "medium", "high")


@dataclass
class Scale:
    demos: dict  # clean expert episodes per task (Stage I), recorded past success
    wm_per_noise: int  # noisy-expert episodes per task and noise level (Stage II)
    heldout_per_noise: int  # held-out episodes per task and noise level (accuracy table)
    policy_steps: int
    policy_batch: int
    wm_steps: int
    wm_batch: int
    val_every: int
    save_every: int = 0  # policy snapshots every this many steps (the budget curve evaluates them)
    compile: bool = False  # torch.compile the training losses (pays off on long runs)
    max_episode_steps: int | None = None  # cut episodes short (CI: a run through every stage, not a dataset)


SCALES = {
    # shipped: 4x the first release's policy budget (24000 x 64 samples, bf16); a snapshot every 3000 steps
    ("arx_lift", "shipped"): Scale({"pick_place": 240, "open_drawer": 120, "close_drawer": 120}, 40, 8, 24000, 64,
                                   4000, 64, 1000, save_every=3000),
    ("arx_lift", "ci"): Scale({t: 2 for t in SUITES["arx_lift"]}, 1, 1, 4, 8, 4, 8, 2, max_episode_steps=60),
    # what a user with one GPU would run, set from the budget curves (docs/results.md "What a bigger budget buys"):
    # 4x the demos; policy samples in proportion to the data (the shipped demos' curve is flat past ~0.8 M samples:
    # 15000 x 256 = 3.8 M, 4.8x that point for 4x the demos) with a snapshot every 2500 steps for the curve; the
    # world model 20x its samples (its data-scaling run was still improving at the shipped budget). Not run here:
    # no GPU was available to this project.
    ("arx_lift", "gpu"): Scale({"pick_place": 960, "open_drawer": 480, "close_drawer": 480}, 160, 8, 15000, 256,
                               20000, 256, 2000, save_every=2500),
    # Fetch episodes last up to 200 steps at ~10 rendered steps/s on a CPU: a reduced scale (see docs/results.md)
    ("fetch", "shipped"): Scale({t: 40 for t in SUITES["fetch"]}, 8, 2, 4000, 64, 3000, 64, 500),
    # Fetch expert episodes run up to 200 rendered steps (~30 s each on a CPU): cut at 60 in CI
    ("fetch", "ci"): Scale({t: 1 for t in SUITES["fetch"]}, 1, 1, 2, 4, 2, 4, 1, max_episode_steps=60),
    # PickCube (one 64x64 view): ~0.3 s per policy step on one core, so one layout's whole run fits ~100 min
    **{(suite, "shipped"): Scale({"pick_cube": 200}, 30, 4, 5000, 64, 3000, 64, 500, save_every=2500)
       for suite in ("pick_cube_joint", "pick_cube_ee")},
    **{(suite, "ci"): Scale({"pick_cube": 2}, 1, 1, 4, 8, 4, 8, 2, max_episode_steps=40)
       for suite in ("pick_cube_joint", "pick_cube_ee")},
    # Fetch's curve was still rising at its last snapshot (768 k samples, 40 demos per subtask): 5x the demos and
    # 13x the samples, a snapshot every 5000 steps
    ("fetch", "gpu"): Scale({t: 200 for t in SUITES["fetch"]}, 40, 4, 40000, 256, 20000, 256, 2000,
                            save_every=5000),
}
BUDGETS = ("ci", "shipped", "gpu")
_ALIASES = {"full": "shipped"}  # the first release called the shipped scale "full"


def _recorded_past_success(path: Path) -> bool:
    episodes = json.loads(path.with_suffix(".json").read_text()).get("episodes", [])
    return bool(episodes) and all(e.get("past_success", False) for e in episodes)


def _collect(env_id: str, n: int, out: Path, noise: str, seed: int, workers: int, past_success: bool = False,
             backend=None, max_episode_steps: int | None = None) -> Path:
    from dt_gym.data.collect import collect_episodes
    from dt_gym.experts import ExpertNoise

    if out.is_file() and out.with_suffix(".json").is_file():
        if _recorded_past_success(out) == past_success:
            return out
        print(f"re-recording {out}: it was recorded with past_success={not past_success}")
    tmp = out.with_name(out.stem + ".partial.h5")
    kwargs = {"image_size": IMAGE_SIZE, **({"max_episode_steps": max_episode_steps} if max_episode_steps else {})}
    collect_episodes(env_id, n, tmp, ExpertNoise.preset(noise), seed=seed, env_kwargs=kwargs,
                     workers=workers, overwrite=True, past_success=past_success, backend=backend)
    tmp.replace(out)
    tmp.with_suffix(".json").replace(out.with_suffix(".json"))
    return out


def _done(ckpt: Path) -> bool:
    return (ckpt / "train_summary.json").is_file()


def _resume_or_overwrite(ckpt: Path) -> dict:
    """An interrupted run continues from its train_state.pt; a run that never saved one starts over."""
    return {"resume": True} if (ckpt / "train_state.pt").is_file() else {"overwrite": True}


def _train_policies_in_parallel(todo: list[tuple[str, bool]], demos: list[Path], ckpts: dict, tc) -> None:
    """``dt-gym train-policy`` once per policy, concurrently, each with one torch thread; raises if one fails.

    The children die with this process (:mod:`dt_gym.child_process`): a SIGKILL of ``reproduce`` leaves no
    orphaned training behind, and an error or Ctrl-C here stops them (each resumes from its last save)."""
    import sys

    from dt_gym.child_process import spawn_tied, stop_children

    procs = []
    for name, guided in todo:
        cmd = [sys.executable, "-m", "dt_gym.cli", "train-policy", "--data", *map(str, demos), "--out",
               str(ckpts[name]), "--steps", str(tc.steps), "--batch-size", str(tc.batch_size), "--lr", str(tc.lr),
               "--val-every", str(tc.val_every), "--save-every", str(tc.save_every), "--threads", "1",
               "--precision", tc.precision, *(["--compile"] if tc.compile else []),
               *(["--no-trajectory-guidance"] if not guided else []),
               *(["--resume"] if _resume_or_overwrite(ckpts[name]).get("resume") else ["--overwrite"])]
        log = open(ckpts[name].parent / f"{name}.log", "a")
        procs.append((name, spawn_tied(cmd, stdout=log, stderr=subprocess.STDOUT), log))
    failed = []
    try:
        for name, proc, _ in procs:
            if proc.wait() != 0:
                failed.append(name)
    finally:
        stop_children([p for _, p, _ in procs])
        for _, _, log in procs:
            log.close()
    if failed:
        raise RuntimeError(f"training {failed} failed; see {[str(ckpts[n].parent / f'{n}.log') for n in failed]}")


def reproduce(out: str | Path, scale: str = "shipped", workers: int = 1, progress: bool = True,
              threads: int | None = None, suite: str = "arx_lift", tasks: list[str] | None = None,
              data_only: bool = False, jobs: int = 1, policies: tuple[str, ...] = ("traj", "action_only"),
              backend=None) -> dict:
    """Run every stage; returns ``{"demos": [...], "wm_data": [...], "heldout": [...], checkpoint paths}``.

    ``tasks`` restricts the suite to some of its tasks (e.g. one Fetch subtask for a small end-to-end run);
    a task's files are the same whichever other tasks run (seeds are per task). ``data_only`` stops after
    collection (for custom training budgets), leaving ``checkpoints`` empty in the summary. ``policies`` picks which
    of the two policies to train (``"traj"``: trajectory-guided, ``"action_only"``: the ablation).
    """
    from dt_gym.training.loop import TrainConfig
    from dt_gym.training.train_policy import train_policy
    from dt_gym.training.train_world_model import train_world_model

    scale = _ALIASES.get(scale, scale)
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
    # Stage I demos run past success until the expert's script ends: a success is declared mid-motion (a drawer is
    # "open" while the pull goes on), and windows padded past a cut episode teach the plan to stop while the action
    # labels keep moving (docs/results.md, "Why the plan was off")
    demos = [_collect(env, sc.demos[task], data / f"demos_{task}.h5", "none", SEEDS["demos"], workers,
                      past_success=True, backend=backend, max_episode_steps=sc.max_episode_steps)
             for task, env in suite_tasks.items()]
    wm_data, heldout = [], []
    for k, noise in enumerate(NOISE_LEVELS):
        for task, env in sorted(suite_tasks.items()):  # file order fixes the seeded train/val split
            wm_data.append(_collect(env, sc.wm_per_noise, data / f"wm_{task}_{noise}.h5", noise,
                                    SEEDS["wm"] + 10_000 * k, workers, backend=backend,
                                    max_episode_steps=sc.max_episode_steps))
            heldout.append(_collect(env, sc.heldout_per_noise, data / f"heldout_{task}_{noise}.h5", noise,
                                    SEEDS["heldout"] + 1_000 * k, workers, backend=backend,
                                    max_episode_steps=sc.max_episode_steps))
    t_data = time.time() - t0
    ckpts = {"policy_traj": out / "policy_traj", "policy_action_only": out / "policy_action_only",
             "world_model": out / "world_model"}
    if data_only:
        ckpts = {}
    # the world model first: the cheapest stage, and with the trajectory-guided policy all a refined evaluation
    # needs, so an evaluation can start while the action-only policy still trains
    if not data_only and not _done(ckpts["world_model"]):
        wtc = TrainConfig(steps=sc.wm_steps, batch_size=sc.wm_batch, lr=1e-3, val_every=min(sc.val_every, 500),
                          patience=4, threads=threads)
        train_world_model([str(p) for p in wm_data + demos], ckpts["world_model"], "gru", "small", wtc,
                          progress=progress, kinematic_prior=True, value_head=True,
                          **_resume_or_overwrite(ckpts["world_model"]))
    ptc = TrainConfig(steps=sc.policy_steps, batch_size=sc.policy_batch, lr=3e-4, val_every=sc.val_every,
                      threads=threads, save_every=sc.save_every, compile=sc.compile)
    bad = sorted(set(policies) - {"traj", "action_only"})
    if bad or not policies:
        raise ValueError(f"reproduce: policies must be a non-empty subset of ('traj', 'action_only'), got {policies}")
    todo = [(n, g) for n, g in (("policy_traj", True), ("policy_action_only", False))
            if not data_only and n.removeprefix("policy_") in policies and not _done(ckpts[n])]
    if jobs > 1 and len(todo) > 1:  # both policies side by side, one thread each (two cores: no oversubscription)
        _train_policies_in_parallel(todo, demos, ckpts, ptc)
    for name, guided in todo:
        if not _done(ckpts[name]):
            train_policy([str(p) for p in demos], ckpts[name], trajectory_guidance=guided, train_config=ptc,
                         progress=progress, **_resume_or_overwrite(ckpts[name]))
    summary = {"suite": suite, "tasks": suite_tasks, "scale": asdict(sc), "image_size": IMAGE_SIZE,
               "demos": [str(p) for p in demos],
               "wm_data": [str(p) for p in wm_data], "heldout": [str(p) for p in heldout],
               "checkpoints": {k: str(v) for k, v in ckpts.items()
                               if k == "world_model" or k.removeprefix("policy_") in policies},
               # this call's times (a resumed or ship-only call skips finished stages and is short) ...
               "data_seconds": round(t_data, 1),
               "total_seconds": round(time.time() - t0, 1),
               # ... and each checkpoint's own training time, summed over the calls that resumed it
               "training_seconds": {k: json.loads((v / "train_summary.json").read_text()).get("seconds")
                                    for k, v in ckpts.items() if _done(v)}}
    (out / "reproduce_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


SHIP_FILES = ("config.json", "model.safetensors", "stats.json", "train_summary.json", "metrics.jsonl")


SHIPPABLE = ("policy_traj", "policy_action_only", "world_model")


def ship(run_dir: str | Path, name: str = "arx_lift", components: tuple[str, ...] = SHIPPABLE) -> Path:
    """Copy a reproduce run's checkpoints (weights + configs + training logs, no optimizer state) into the
    package's ``dt_gym/assets/checkpoints/<name>``: all three, or only ``components`` (e.g. a retrained world
    model next to the policies already shipped)."""
    bad = sorted(set(components) - set(SHIPPABLE))
    if bad or not components:
        raise ValueError(f"ship: components must be a non-empty subset of {SHIPPABLE}, got {list(components)}")
    dest = Path(str(resources.files("dt_gym.assets"))) / "checkpoints" / name
    for ck in components:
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
    p.add_argument("--budget", "--scale", dest="scale", default="shipped", choices=[*BUDGETS, *_ALIASES],
                   help="ci: minutes (the pipeline test); shipped: the shipped checkpoints (about 6 h on 2 CPU cores); "
                        "gpu: what a user with one GPU would run (days on a CPU)")
    p.add_argument("--tasks", nargs="+", default=None, help="only these tasks of the suite")
    p.add_argument("--workers", type=positive_int, default=2, help="parallel collection processes")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="where the data stage's episodes run: local (--workers processes) or ray (one episode per "
                        "task; the same files)")
    p.add_argument("--address", default=None, help="Ray cluster address (--backend ray; default: a local instance)")
    p.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads for training")
    p.add_argument("--ship", action="store_true", help="copy the checkpoints into dt_gym/assets/checkpoints")
    p.add_argument("--ship-components", nargs="+", default=list(SHIPPABLE), choices=SHIPPABLE,
                   help="with --ship: only these checkpoints (default: all three)")
    p.add_argument("--data-only", action="store_true", help="collect the datasets, train nothing")
    p.add_argument("--policies", nargs="+", default=["traj", "action_only"], choices=["traj", "action_only"],
                   help="which policies to train (the action-only one is the trajectory-guidance ablation)")
    p.add_argument("--jobs", type=int, default=1, choices=[1, 2],
                   help="2: train the two policies at the same time, one torch thread each (for 2 cores)")


def run(args: argparse.Namespace) -> int:
    if args.ship and args.data_only:
        raise UsageError("--ship needs trained checkpoints; drop --data-only")
    backend = make_backend(args.backend, args.address)
    try:
        summary = reproduce(args.out, args.scale, args.workers, threads=args.threads, suite=args.suite,
                            tasks=args.tasks, data_only=args.data_only, jobs=args.jobs, policies=tuple(args.policies),
                            backend=backend)
    finally:
        backend.close()
    print(json.dumps(summary["checkpoints"], indent=2))
    if args.ship:
        print(f"shipped {', '.join(args.ship_components)} to {ship(args.out, args.suite, tuple(args.ship_components))}")
    return 0
