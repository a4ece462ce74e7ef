"""``dt-gym eval``: closed-loop success of policy variants, resumable, locally or on a Ray cluster.

    dt-gym eval --env dt_gym/ArxLift-OpenDrawer-v0 --variants traj,dt --episodes 100 --out runs/eval
    dt-gym eval ... --backend ray [--address HOST:PORT]

Every episode is stored as a cell the moment it ends (``OUT/cells/<task>__<variant>__<job>__<seed>.json``, the job
key covering the settings and the checkpoints' content), so a rerun of the same command continues where a stopped
one ended and never mixes configurations. Locally the episodes run in vector envs of ``--num-envs`` (one row
planned at a time unless ``--batch-inference``); with ``--backend ray`` each episode is a Ray task (one env, one
torch thread) and its record is identical to the serial run's (:mod:`dt_gym.seeding`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dt_gym.backends import BACKENDS
from dt_gym.cli_args import UsageError, check_device, json_object, nonnegative_int, output_dir, positive_int
from dt_gym.cli_args import device as device_arg
from dt_gym.config_cli import add_config_arguments, config_from_args, given_fields
from dt_gym.evaluation.closed_loop import ablation_markdown, evaluate_variant
from dt_gym.evaluation.stats import format_rate
from dt_gym.refine import RefinerConfig
from dt_gym.variants import VARIANTS, variant_refiner

__all__ = ["add_arguments", "add_refiner_arguments", "refiner_from_args", "check_variants_keep_flags", "parse_variants",
           "camera_kwargs", "run"]


def add_refiner_arguments(p: argparse.ArgumentParser) -> None:
    """One flag per :class:`RefinerConfig` field (``--num-candidates`` / ``--candidates``, ``--sigma``, ``--rho``,
    ``--lam``, ``--eta``, ..., ``--refiner-seed``); the variant sets ``predictor``."""
    group = add_config_arguments(p, RefinerConfig, exclude=("predictor",), rename={"seed": "refiner_seed"},
                                 title="refiner (RefinerConfig; defaults are dt_gym's, the paper's rule is "
                                       "--variants dt_paper)")
    group.add_argument("--candidates", dest="num_candidates", type=int, help="alias of --num-candidates")


def refiner_from_args(args: argparse.Namespace) -> RefinerConfig:
    """The :class:`RefinerConfig` of the given flags (the others keep the dataclass defaults)."""
    return config_from_args(args, RefinerConfig)


def check_variants_keep_flags(variants: list[str], args: argparse.Namespace) -> None:
    """:class:`UsageError` if a variant would replace a refiner flag the user gave (``--variants dt_paper
    --source policy``: the paper's rule has its own source), before any work; never a silently dropped flag."""
    base, given = refiner_from_args(args), given_fields(args, RefinerConfig)
    for v in variants:
        try:
            variant_refiner(v, base, given)
        except ValueError as e:
            raise UsageError(f"--variants {v}: {e}") from None


def parse_variants(text: str) -> list[str]:
    """``"action_only,traj,dt"`` -> the list; :class:`UsageError` for an empty list or an unknown name."""
    variants = [v.strip() for v in text.split(",") if v.strip()]
    if not variants:
        raise UsageError(f"--variants {text!r} names no variant; give a comma-separated subset of {tuple(VARIANTS)}")
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise UsageError(f"--variants: unknown variants {bad}; choose from {tuple(VARIANTS)}")
    return variants


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", nargs="+", required=True, help="registered env id(s)")
    p.add_argument("--policy", default=None, help="trajectory-guided policy checkpoint or bundle (default: the "
                   "shipped one)")
    p.add_argument("--action-only-policy", default=None, help="action-only checkpoint (default: the shipped one)")
    p.add_argument("--world-model", default=None, help="world-model checkpoint (default: the shipped one)")
    p.add_argument("--verifier", default=None,
                   help="same-state verifier (dt-gym train-verifier) for --w-verifier > 0 or the score_verifier "
                        "variant")
    p.add_argument("--variants", default="action_only,traj,dt", help=f"comma-separated subset of {tuple(VARIANTS)}")
    p.add_argument("--episodes", type=positive_int, default=100, help="episodes per task and variant")
    p.add_argument("--num-envs", type=positive_int, default=2, help="parallel envs (AsyncVectorEnv)")
    p.add_argument("--execute", type=positive_int, default=8, help="actions executed per chunk before replanning")
    p.add_argument("--seed", type=nonnegative_int, default=1000,
                   help="first evaluation seed (held out from training seeds)")
    p.add_argument("--env-kwargs", type=json_object, default="{}", help="JSON kwargs for gym.make")
    p.add_argument("--out", type=output_dir, default="runs/eval",
                   help="output directory (results.json, results.md, videos)")
    p.add_argument("--video", type=nonnegative_int, default=0, help="record this many episodes per task and variant")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (1 when other jobs share the CPU)")
    p.add_argument("--device", type=device_arg, default="cpu",
                   help="where the policy, world model and refiner run: cpu, cuda, cuda:N or mps (checked before any "
                        "work)")
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="where episodes run: this process (vector envs of --num-envs) or Ray tasks (one episode, one "
                        "env and one torch thread each; pip install 'dt-gym[ray]')")
    p.add_argument("--address", default=None,
                   help="the Ray cluster to use with --backend ray (`ray start --head` prints it; default: a local "
                        "instance with this machine's CPUs)")
    p.add_argument("--batch-inference", action="store_true",
                   help="plan sub-envs that replan together in one batched call (faster on a GPU; batched matmuls "
                        "round differently, so episodes may differ from a --num-envs 1 run). Default: one row at a "
                        "time, every episode identical whatever --num-envs")
    add_refiner_arguments(p)


def run(args: argparse.Namespace) -> int:
    from dt_gym.backends import make_backend
    from dt_gym.bundle import resolve_bundle
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.safe_io import atomic_write_text

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    variants = parse_variants(args.variants)
    check_variants_keep_flags(variants, args)
    refiner = refiner_from_args(args)
    check_device(args.device)  # a CUDA device on a CPU-only torch: one line now, not after the envs start
    if args.backend == "ray" and (args.video or args.batch_inference):
        raise UsageError("--video and --batch-inference need --backend local (Ray runs one episode per task)")
    bundle = resolve_bundle(args.policy, args.action_only_policy, args.world_model, args.verifier)  # paths only
    # each env made once here: an unknown id, bad kwargs or a missing backend fails before any checkpoint is loaded
    env_kwargs = {env_id: camera_kwargs(bundle, env_id, args.env_kwargs, variants) for env_id in args.env}
    backend = make_backend(args.backend, args.address)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = CellStore(out, {})  # cells are keyed by their job (settings + checkpoint digests), never mixed
    results = []
    try:
        for env_id in args.env:
            for v in variants:
                r = _evaluate(bundle, env_id, v, refiner, args, env_kwargs[env_id], store, backend)
                results.append(r.to_dict())
                pe = r.plan_error
                plan_note = "" if not pe.get("count") else f"; executed vs plan {pe['mean_mm']:.1f} mm"
                print(f"{env_id} {v}: {format_rate(r.successes, len(r.episodes))}  timing/replan {r.timing_ms}"
                      f"{plan_note}")
                atomic_write_text(out / "results.json", json.dumps(
                    {"results": results, "args": vars(args), "env_kwargs": env_kwargs, "refiner": refiner.to_dict()},
                    indent=1, default=str))
    except KeyboardInterrupt:
        raise KeyboardInterrupt(f"dt-gym eval: interrupted; {len(store.keys())} finished episodes are kept in "
                                f"{store.cells}: rerun the same command to continue") from None
    finally:
        backend.close()
    md = ablation_markdown(results)
    atomic_write_text(out / "results.md", md + "\n")
    print(md)
    return 0


def camera_kwargs(bundle, env_id: str, env_kwargs: dict, variants: list[str]) -> dict:
    """``env_kwargs`` plus ``image_size`` = the policies' camera resolution where the env takes one and none was
    given: an env rendering at its own default would hand the policy resized images, a shift every experiment
    (and the training data) avoids by rendering at the policy's size. Policies of two resolutions are refused.
    Makes the env once to check it (the user's kwargs' own error if the env refuses them)."""
    from dt_gym.envs.errors import EnvError, check_env

    if "image_size" in env_kwargs:
        check_env(env_id, env_kwargs)
        return dict(env_kwargs)
    sizes = {}
    for v in variants:
        path = getattr(bundle, VARIANTS[v].component, None)
        if path is not None and (Path(path) / "config.json").is_file():
            size = json.loads((Path(path) / "config.json").read_text()).get("config", {}).get("image_size")
            if size:
                sizes[v] = int(size[0] if isinstance(size, (list, tuple)) else size)
    if not sizes:
        check_env(env_id, env_kwargs)
        return dict(env_kwargs)
    if len(set(sizes.values())) > 1:
        raise UsageError(f"--variants {', '.join(sizes)}: the policies see {sizes} px images; evaluate them in "
                         f"separate runs or give --env-kwargs '{{\"image_size\": N}}'")
    kwargs = {**env_kwargs, "image_size": next(iter(sizes.values()))}
    try:
        check_env(env_id, kwargs)
    except EnvError:  # an env without a camera-size option renders as it does (or the user's kwargs are bad)
        check_env(env_id, env_kwargs)
        return dict(env_kwargs)
    return kwargs


def _evaluate(bundle, env_id: str, variant: str, refiner, args, env_kwargs: dict, store, backend):
    """One (task, variant) of ``dt-gym eval`` (``env_kwargs``: this env's, camera size included): the episodes the
    store lacks run on ``backend`` and are stored as they end; the result covers every requested seed."""
    import time

    from dt_gym.evaluation.episode_job import job_for, merge_episode_results, run_episode
    from dt_gym.evaluation.video import EpisodeVideoRecorder
    from dt_gym.policy import DreamTrajectoryPolicy

    job = job_for(bundle, env_id, variant, refiner, args.execute, env_kwargs, device=args.device)
    seeds = list(range(args.seed, args.seed + args.episodes))
    todo = [s for s in seeds if not store.has(job.cell(s))]
    t0 = time.perf_counter()
    fresh = None
    if todo and backend.name == "local":
        policy = DreamTrajectoryPolicy.from_bundle(bundle, variant, refiner=refiner, execute=args.execute,
                                                   device=args.device)
        rec = None
        if args.video:
            rec = EpisodeVideoRecorder(Path(args.out) / "videos" / f"{env_id.split('/')[-1]}_{variant}", args.video)
        fresh = evaluate_variant(policy, env_id, len(todo), num_envs=args.num_envs, env_kwargs=env_kwargs,
                                 recorder=rec, batch_inference=args.batch_inference, seeds=todo,
                                 on_episode=lambda ep: store.put(job.cell(ep.seed), {"episode": dict(ep.__dict__)}))
        if rec is not None:
            rec.close()
    elif todo:
        backend.run(run_episode, job, todo, lambda s, res: store.put(job.cell(s), res),
                    desc=f"{variant} {env_id.split('/')[-1]}")
    if fresh is not None and len(todo) == len(seeds):
        return fresh  # all of it ran here now: timing and plan error per waypoint as measured
    merged = merge_episode_results(env_id, fresh.variant if fresh else variant,
                                   [store.get(job.cell(s)) for s in seeds], time.perf_counter() - t0)
    if fresh is not None:  # the timing of what ran now (stored episodes carry none)
        merged.timing_ms, merged.plan_error = fresh.timing_ms, fresh.plan_error
    return merged
