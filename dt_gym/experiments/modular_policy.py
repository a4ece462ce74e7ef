"""A modular camera policy: a position estimator on the image policy's frozen features drives the state policy.

The state-ceiling study says the demos suffice once the object positions are known, and the perception probe that
the image policy's features hold those positions only coarsely at the first frame. This experiment builds the
obvious consequence and measures it closed loop: an MLP **estimator** from the shipped policy's frozen camera
features (both views; no proprioception, so it cannot lean on where the expert's motion put the robot) to the
task's object state in the base frame (fruit and bowl; or handle, drawer direction and opening), fit on frames of
noise-injected expert episodes (DART-style variety, seeds 35000+), and at every replan the trained
:class:`~dt_gym.models.state_policy.StateChunkPolicy` reads proprioception + the *estimated* object state. No
privileged input at run time: it sees what the image policy sees.

``--estimator-rounds R`` refits the estimator on its own mistakes (DAgger for perception): round ``r`` rolls the
modular policy with estimator ``r - 1`` out on ``record_episodes`` fresh seeds (36000+), labels every frame it
visits with ``privileged_state()``, adds them to the expert frames and refits. The expert frames never show the
arm in the wrong place or the fruit already in the gripper; the rollouts do. ``--export DIR`` writes the result
as a :class:`~dt_gym.modular_policy.ModularCameraPolicy` checkpoint (one estimator per task, added to ``DIR``).

``--estimator-fits K`` fits the last round's frames K times (seeds 0 .. K-1, each with its own held-out episodes)
and the policy averages the K estimates (an ensemble, as ``dt-gym exp pixel-modular --estimator-fits`` does for
PickCube). The rounds' rollouts run fit 0 whatever K is, so one store serves every K and K = 1 is the plain run.

Logged per episode besides success: the estimator's error (cm) on the manipulated object at the first replan and
over all replans, so a failure can be put on perception or on control. The image policy and the state policy with
true positions are the baselines, read from a state-ceiling run's committed cells on the same seeds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.modular_policy import TASK_ENVS

__all__ = ["ModularPolicyArgs", "ESTIMATED", "record_frames", "fit_estimator", "estimator_model", "run_modular",
           "table", "main"]

# the privileged_state() entries the estimator replaces, and the manipulated object's position among them
ESTIMATED = {"pick_place": (slice(3, 9), slice(0, 3)), "open_drawer": (slice(9, 15), slice(0, 3)),
             "close_drawer": (slice(9, 15), slice(0, 3))}


@dataclass
class ModularPolicyArgs(ExperimentArgs):
    out: str = "runs/modular_policy"  # output directory
    episodes: int = 100  # closed-loop episodes (seeds seed .. seed + episodes - 1)
    seed: int = 300_000  # first evaluation seed (validation)
    task: str = "pick_place"  # ARX LIFT task
    state_policy: str = "runs/state_ceiling/models/state_dart"  # StateChunkPolicy checkpoint (dt-gym exp state-ceiling)
    baseline: str = "docs/results/state_ceiling/state_ceiling.json"  # state-ceiling output with the paired baselines
    bundle: str = ""  # checkpoint bundle whose trajectory-guided policy's frozen encoder is read (empty: shipped)
    record_episodes: int = 60  # noise-injected expert episodes whose frames fit the estimator
    record_noise: str = "medium"  # their ExpertNoise preset
    estimator_steps: int = 4000  # optimizer steps of the estimator
    estimator_rounds: int = 0  # rounds of on-policy frames: roll the modular policy out, label its frames, refit
    estimator_fits: int = 1  # fits of the last round's frames (seeds 0..K-1) whose estimates the policy averages
    estimator_hidden: int = 256  # the estimator MLP's width (every round's fits)
    execute: int = 8  # actions run per chunk
    max_steps: int = 0  # cut every episode at this many steps (0: the task's limit; CI only)
    export: str = ""  # also write the policy as a ModularCameraPolicy checkpoint here (adds this task's estimator)
    export_state_policy_dtype: str = "float32"  # precision --export stores a state policy's weights at
    export_estimator_dtype: str = "float32"  # precision --export stores the estimator fits' weights at

    def __post_init__(self):
        super().__post_init__()
        from dt_gym.experts import ExpertNoise

        if self.task not in TASK_ENVS:
            raise ValueError(f"task: unknown {self.task!r}; choose from {', '.join(TASK_ENVS)}")
        if self.record_episodes < 2 or self.estimator_steps < 1 or self.max_steps < 0 or self.estimator_rounds < 0 \
                or self.estimator_fits < 1 or self.estimator_hidden < 1:
            raise ValueError("record_episodes must be >= 2, estimator_steps, estimator_fits and estimator_hidden "
                             ">= 1, max_steps and estimator_rounds >= 0")
        if not 1 <= self.execute <= 16:
            raise ValueError(f"execute must be in [1, 16], got {self.execute}")
        if not (Path(self.state_policy) / "config.json").is_file():
            raise ValueError(f"state_policy: no checkpoint at {self.state_policy} (run dt-gym exp state-ceiling)")
        ExpertNoise.preset(self.record_noise)
        from dt_gym.checkpoint import WEIGHT_DTYPES

        for name in ("export_state_policy_dtype", "export_estimator_dtype"):
            if getattr(self, name) not in WEIGHT_DTYPES:
                raise ValueError(f"{name}: unknown {getattr(self, name)!r}; choose from {', '.join(WEIGHT_DTYPES)}")


def record_frames(policy_model, env_id: str, seeds, noise: str, max_steps: int = 0,
                  progress: bool = False) -> tuple[dict, dict]:
    """Frames of noise-injected expert episodes: ``features (N, F)`` (both views, frozen encoder),
    ``target (N, 15)`` (``privileged_state()``) and ``episode (N,)``."""
    import gymnasium as gym
    from tqdm.auto import tqdm

    from dt_gym.experts import ExpertNoise
    from dt_gym.models.object_estimator import feature_rows

    env = gym.make(env_id, image_size=policy_model.config.image_size[0],
                   **({"max_episode_steps": max_steps} if max_steps else {}))
    feats, targets, episode = [], [], []
    try:
        for seed in tqdm(list(seeds), desc=f"frames {env_id.split('/')[-1]}", disable=not progress):
            obs, info = env.reset(seed=int(seed))
            expert = env.unwrapped.make_expert(noise=ExpertNoise.preset(noise), seed=int(seed))
            while True:
                feats.append(feature_rows(policy_model, obs)[0])
                targets.append(env.unwrapped.privileged_state())
                episode.append(int(seed))
                obs, _, _, truncated, info = env.step(expert.act(obs, info))
                if truncated or expert.done:
                    break
    finally:
        env.close()
    arrays = {"features": np.stack(feats).astype(np.float32), "target": np.stack(targets).astype(np.float32),
              "episode": np.asarray(episode, np.int64)}
    return {"kind": "frames", "episodes": len(list(seeds)), "frames": len(feats)}, arrays


def estimator_model(arrays: dict, task: str, encoder_sha256: str = "", provenance: dict | None = None):
    """The :class:`~dt_gym.models.object_estimator.ObjectEstimator` of :func:`fit_estimator`'s arrays for
    ``task`` (its outputs: the task's :data:`ESTIMATED` entries)."""
    from dt_gym.models.object_estimator import ObjectEstimator, ObjectEstimatorConfig
    from dt_gym.modular_policy import PRIVILEGED_ORDER

    layers = sorted(int(k.split(".")[1]) for k in arrays if k.startswith("net.") and k.endswith(".weight"))
    config = ObjectEstimatorConfig(feature_dim=int(arrays["x_mean"].shape[0]),
                                   outputs=PRIVILEGED_ORDER[ESTIMATED[task][0]], task=task,
                                   hidden=int(arrays[f"net.{layers[0]}.weight"].shape[0]), depth=len(layers) - 1,
                                   encoder_sha256=encoder_sha256)
    return ObjectEstimator.from_arrays(arrays, config, provenance)


def fit_estimator(features: np.ndarray, target: np.ndarray, episode: np.ndarray, steps: int = 4000,
                  seed: int = 0, hidden: int = 256) -> tuple[dict, dict]:
    """Fit on 4 in 5 episodes (:func:`~dt_gym.experiments.perception_probe.fit_regressor`, ``hidden`` wide);
    ``(record, arrays)`` with the held-out frames' position error (cm) of the first three targets and the
    estimator's weights."""
    from dt_gym.experiments.perception_probe import fit_regressor, predict

    net, stats, test = fit_regressor(features, target, episode, steps, seed, hidden)
    err = 100 * np.linalg.norm(predict(net, stats, features[test])[:, :3] - target[test, :3], axis=1)
    arrays = {**{k: v.astype(np.float32) for k, v in stats.items()},
              **{f"net.{k}": v.detach().numpy() for k, v in net.state_dict().items()}}
    return {"kind": "estimator", "test_frames": int(test.sum()), "median_error_cm": float(np.median(err)),
            "mean_error_cm": float(err.mean())}, arrays


def run_modular(policy, env_id: str, task: str, seeds, max_steps: int = 0, progress: bool = False,
                record: dict | None = None) -> list[dict]:
    """Closed loop of a :class:`~dt_gym.modular_policy.ModularCameraPolicy`: each replan reads the cameras through
    the frozen encoder, the estimator fills the object entries of the state input, the state policy gives the
    chunk. Per episode ``{seed, success, steps, failure, first_error_cm, mean_error_cm}`` (the manipulated object's
    estimate, at each replan, against the truth).

    ``record``: a dict of lists ``features`` / ``target`` / ``episode`` that gets every step's frame (features,
    ``privileged_state()``, seed), as :func:`record_frames` does along expert episodes: the estimator's training
    frames from the states its own errors lead to (DAgger for the estimator)."""
    import gymnasium as gym
    from tqdm.auto import tqdm

    from dt_gym.evaluation.failures import EpisodeTrace, classify_failure

    span, obj = ESTIMATED[task]
    env = gym.make(env_id, image_size=policy.encoder_model.config.image_size[0],
                   **({"max_episode_steps": max_steps} if max_steps else {}))
    out = []
    try:
        for seed in tqdm(list(seeds), desc=f"modular {env_id.split('/')[-1]}", disable=not progress):
            obs, info = env.reset(seed=int(seed))
            policy.reset()
            trace, done, errors = EpisodeTrace(), False, []
            while not done:
                replan = policy.needs_replan()
                truth = env.unwrapped.privileged_state() if (replan or record is not None) else None
                if record is not None:
                    record["features"].append(policy.features(obs)[0])
                    record["target"].append(truth)
                    record["episode"].append(int(seed))
                action = policy.select_action(obs, task)
                if replan:
                    est = np.asarray(list(policy.last_estimate.values()), np.float32)[obj]
                    errors.append(100 * float(np.linalg.norm(est - truth[span][obj])))
                obs, _, terminated, truncated, info = env.step(action)
                trace.update(info)
                done = terminated or truncated
            ok = bool(info["is_success"])
            out.append({"seed": int(seed), "success": ok, "steps": trace.steps, "failure": classify_failure(trace, ok),
                        "first_error_cm": round(errors[0], 3), "mean_error_cm": round(float(np.mean(errors)), 3)})
    finally:
        env.close()
    return out


def _onpolicy_frames(policy, env_id: str, args, seeds) -> tuple[dict, dict]:
    rec: dict = {"features": [], "target": [], "episode": []}
    eps = run_modular(policy, env_id, args.task, seeds, args.max_steps, progress=True, record=rec)
    arrays = {"features": np.stack(rec["features"]).astype(np.float32),
              "target": np.stack(rec["target"]).astype(np.float32), "episode": np.asarray(rec["episode"], np.int64)}
    return {"kind": "frames", "episodes": len(eps), "frames": len(rec["features"]),
            "success": sum(e["success"] for e in eps)}, arrays


def table(cells: list[dict], baselines: list[dict], task: str, rounds: int = 0, fits: int = 1) -> str:
    """Markdown: the modular policy (its estimator refit over ``rounds`` rounds of its own rollouts, an ensemble of
    ``fits``) against the baselines' cells of the same task (paired by seed)."""
    from dt_gym.evaluation.failures import count_failures, format_failures
    from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_by_seed, paired_counts

    run = next(c for c in cells if c.get("kind") == "eval")
    image = next((b for b in baselines if (b["arm"], b["task"]) == ("image_policy", task)), None)
    rows = ["| task | policy | success [Wilson 95%] (k/n) | vs image policy: +wins / -losses | McNemar p | "
            "estimate error at the first replan (cm, median) | failures |", "|---|---|---|---|---|---|---|"]
    entries = [(f"{b['arm']} (true positions)" if b["arm"] != "image_policy" else "image_policy", b)
               for b in baselines if b["task"] == task and not b.get("position_noise_cm")]
    what = ", ".join(([f"{rounds} rounds on its rollouts"] if rounds else []) + ([f"ensemble of {fits}"] if fits > 1
                                                                                   else []))
    label = f"modular: estimator{f' ({what})' if what else ''} + state_policy"
    for name, c in entries + [(label, run)]:
        eps = c["per_episode"]
        k = sum(e["success"] for e in eps)
        vs, p = "-", "-"
        if image is not None and c is not image:
            a, b = paired_by_seed(c, image)
            w, l_ = paired_counts(a, b)
            vs, p = f"+{w} / -{l_}", f"{mcnemar_exact(a, b):.3g}"
        err = f"{np.median([e['first_error_cm'] for e in eps]):.2f}" if "first_error_cm" in eps[0] else "-"
        f = format_failures(count_failures(eps))
        rows.append(f"| {task} | {name} | {format_rate(k, len(eps))} | {vs} | {p} | {err} | {f} |")
    return "\n".join(rows)


def _same_weights(a, b) -> bool:
    # tensors, not file digests: safetensors writes its metadata in no fixed order
    import torch

    theirs, mine = a.state_dict(), b.state_dict()
    return theirs.keys() == mine.keys() and all(torch.equal(theirs[k], mine[k]) for k in mine)


def export_policy(directory: str | Path, policy, task: str, state_policy_dtype: str = "float32",
                  estimator_dtype: str = "float32") -> Path:
    """Add ``policy``'s estimator (every fit of its ensemble, weights at ``estimator_dtype``) for ``task`` to the
    ModularCameraPolicy checkpoint at ``directory`` (a new one if there is none). The tasks already there are kept if
    they share the encoder; if ``policy``'s state policy is not the checkpoint's shared one, it is stored as
    ``task``'s own (``state_policy_<task>/``, weights at ``state_policy_dtype``; a copy of the same weights already
    there is left as it is). Only the parts this task adds and ``modular.json`` are written: the other files stay
    byte-identical (safetensors orders its header freely, so a re-save could change a digest a plan names)."""
    import shutil

    from dt_gym.modular_policy import ModularCameraPolicy, estimator_dir, load_estimators

    d = Path(directory)
    estimators = {task: policy.estimator_fits[task]}
    fit_dtypes = {estimator_dir(task, i): estimator_dtype for i in range(len(estimators[task]))}
    if not (d / "modular.json").is_file():
        return ModularCameraPolicy(policy.encoder_model, estimators, policy.state_policy, policy.execute,
                                   encoder_sha256=policy.encoder_sha256
                                   ).save_pretrained(d, weights_dtype={"state_policy": state_policy_dtype,
                                                                       **fit_dtypes})
    from dt_gym.models.state_policy import StateChunkPolicy

    old = json.loads((d / "modular.json").read_text())
    if old.get("encoder_sha256") != policy.encoder_sha256:
        raise ValueError(f"export: {d} holds a modular policy of another encoder; export to a new directory")
    shared = StateChunkPolicy.from_pretrained(d / "state_policy")
    same = _same_weights(shared, policy.state_policy)
    estimators = {**load_estimators(d, old), **estimators}
    # the other tasks' own state policies stay; this task's is the exported one unless that is the shared one
    own = {t: StateChunkPolicy.from_pretrained(d / f"state_policy_{t}") for t in old.get("task_state_policies", [])}
    kept = task in own and _same_weights(own[task], policy.state_policy)  # already this task's own: left as it is
    own.pop(task, None)
    parts = tuple(fit_dtypes)
    for stale in d.glob(f"estimator_{task}_fit*"):  # a larger ensemble exported before: no longer listed, not shipped
        if stale.name not in parts:
            shutil.rmtree(stale)
    if not same:
        own[task] = policy.state_policy
        parts += () if kept else (f"state_policy_{task}",)
    elif (d / f"state_policy_{task}").is_dir():
        shutil.rmtree(d / f"state_policy_{task}")  # no longer listed in modular.json: do not ship it
    return ModularCameraPolicy(policy.encoder_model, estimators, shared, policy.execute,
                               encoder_sha256=policy.encoder_sha256, task_state_policies=own
                               ).save_pretrained(d, parts=parts, weights_dtype={
                                   **fit_dtypes, **({f"state_policy_{task}": state_policy_dtype} if not same else {})})


def main(argv=None) -> int:
    args = parse_experiment_args(ModularPolicyArgs, argv, prog="dt-gym exp modular-policy", description=__doc__)
    from dt_gym.bundle import resolve_bundle
    from dt_gym.models.object_estimator import file_sha256
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel
    from dt_gym.models.state_policy import StateChunkPolicy
    from dt_gym.modular_policy import ModularCameraPolicy

    output = ExperimentOutput(args.out, "modular_policy")
    settings = {k: v for k, v in args.to_dict().items() if k not in ("out", "threads")}
    if settings["estimator_hidden"] == 256:  # the width every store before this option had: those stores stay open
        del settings["estimator_hidden"]
    # the estimator does not depend on the evaluation seeds: one run directory evaluates it on several ranges;
    # round r's cells depend only on the rounds before it, so a run with more rounds extends the same directory
    store = output.store(settings, volatile=("seed", "episodes", "baseline", "estimator_rounds", "estimator_fits",
                                             "export", "export_state_policy_dtype", "export_estimator_dtype"))
    policy_dir = resolve_bundle(args.bundle or None).require("policy_traj", "the modular policy's camera encoder")
    model = TrajectoryGuidedPolicyModel.from_pretrained(policy_dir)
    digest = file_sha256(Path(policy_dir) / "model.safetensors")
    state_policy = StateChunkPolicy.from_pretrained(args.state_policy)

    def policy_of(keys: list[str], rounds: int) -> ModularCameraPolicy:
        fits = [estimator_model(store.arrays(key), args.task, digest, provenance={
            "fit": {k: v for k, v in store.get(key).items() if k != "code"}, "record_episodes": args.record_episodes,
            "estimator_rounds": rounds, "estimator_fit": i, "state_policy_sha256": file_sha256(
                Path(args.state_policy) / "model.safetensors")}) for i, key in enumerate(keys)]
        return ModularCameraPolicy(model, {args.task: fits}, state_policy, args.execute, task=args.task,
                                   encoder_sha256=digest)

    env_id = TASK_ENVS[args.task]
    store.run("frames", lambda: record_frames(model, env_id, range(35_000, 35_000 + args.record_episodes),
                                              args.record_noise, args.max_steps, progress=True))
    span = ESTIMATED[args.task][0]

    def fit(r: int, seed: int = 0) -> tuple[dict, dict]:
        # the expert frames + rounds 1..r's rollout frames, loaded only when a fit is missing (GBs at 400 episodes)
        parts = [store.arrays("frames")] + [store.arrays(f"frames_onpolicy_{i}") for i in range(1, r + 1)]
        j = {k: np.concatenate([p[k] for p in parts]) for k in ("features", "target", "episode")}
        return fit_estimator(j["features"], j["target"][:, span], j["episode"], args.estimator_steps, seed=seed,
                             hidden=args.estimator_hidden)

    store.run("estimator", lambda: fit(0))
    policy = policy_of(["estimator"], 0)
    for r in range(1, args.estimator_rounds + 1):
        # round r: the modular policy with estimator r-1 on fresh seeds, its frames labelled, added, refit
        start = 36_000 + (r - 1) * args.record_episodes
        store.run(f"frames_onpolicy_{r}", lambda p=policy, s0=start: _onpolicy_frames(
            p, env_id, args, range(s0, s0 + args.record_episodes)))
        store.run(f"estimator_{r}", lambda r=r: fit(r))
        policy = policy_of([f"estimator_{r}"], r)
    last = f"estimator_{args.estimator_rounds}" if args.estimator_rounds else "estimator"
    fit_keys = [last] + [f"{last}_fit{i}" for i in range(1, args.estimator_fits)]
    for i, key in enumerate(fit_keys[1:], start=1):  # the ensemble's other fits, on the same frames
        store.run(key, lambda s=i: fit(args.estimator_rounds, s))
    if args.estimator_fits > 1:
        policy = policy_of(fit_keys, args.estimator_rounds)
    seeds = list(range(args.seed, args.seed + args.episodes))
    key = ("eval_" + (f"r{args.estimator_rounds}_" if args.estimator_rounds else "")
           + (f"x{args.estimator_fits}_" if args.estimator_fits > 1 else "") + f"{seeds[0]}-{seeds[-1]}")
    store.run(key, lambda: ({"kind": "eval", "task": args.task, "per_episode": run_modular(
        policy, env_id, args.task, seeds, args.max_steps, progress=True)}, None))
    if args.export:
        written = export_policy(args.export, policy, args.task, args.export_state_policy_dtype,
                                args.export_estimator_dtype)
        print(f"exported the policy to {written}")
    base_path = Path(args.baseline)
    baselines = [c for c in json.loads(base_path.read_text())["cells"]] if base_path.is_file() else []
    baselines = [{**b, "per_episode": [e for e in b["per_episode"] if e["seed"] in set(seeds)]} for b in baselines]
    baselines = [b for b in baselines if b["per_episode"]]  # a baseline run on other seeds pairs with nothing here
    # the rounds' rollouts (their success with the estimator before them), the estimator that ran, its episodes
    records = [{**store.get(f"frames_onpolicy_{r}"), "round": r} for r in range(1, args.estimator_rounds + 1)] + [
        {**store.get(k), "fit": i} for i, k in enumerate(fit_keys)] + [store.get(key)]
    markdown = table(records, baselines, args.task, args.estimator_rounds, args.estimator_fits)
    output.write({"settings": settings, "cells": records}, markdown=markdown)
    print(markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
