"""A camera policy for any env with a privileged object state and a state-only expert: the modular recipe end to end.

The ARX study found what makes a camera policy grasp here: a state policy on clean demos + DART data reaches the
expert's success once the object positions are known, and an estimator of those positions, refit on the frames of
its own rollouts, gets close to it (docs/results.md, "A camera policy from these findings"). This experiment runs
that recipe on one env id from scratch, with no DreamTrajectory checkpoint (the estimator owns its CNN):

1. ``data_demos`` / ``data_dart``: clean expert demos (seeds 0+) and noise-injected expert episodes (seeds 20000+)
   whose every ``dart_label_every``-th state is labelled with the clean expert's chunk from that state (the env's
   ``make_labeller()``), recorded without rendering (``obs_mode="state"``);
2. ``model_state``: a :class:`~dt_gym.models.state_policy.StateChunkPolicy` on proprioception + the true
   ``privileged_state()``; ``--control-rounds R``: DAgger, each round rolls the latest one out on fresh seeds
   (37000+), labels what it visits with the expert (:mod:`~dt_gym.experiments.state_dagger`) and retrains on all;
3. ``frames_expert``: camera frames of noise-injected expert episodes (seeds 35000+), each labelled with
   ``privileged_state()``; ``estimator_0``: a :class:`~dt_gym.models.pixel_estimator.PixelObjectEstimator` on them;
4. ``--estimator-rounds R``: round ``r`` rolls the :class:`~dt_gym.pixel_modular_policy.PixelModularPolicy` with
   estimator ``r - 1`` out on ``round_episodes`` fresh seeds (36000+), labels the frames it visits, refits on all;
   ``--estimator-fits K`` fits K estimators per round (seeds 0..K-1) and the policy averages them;
5. arms on the evaluation seeds, paired by seed: ``state_true`` (the state policy with true object state: the
   ceiling) and ``modular`` (cameras only); ``--export DIR`` writes the policy as a checkpoint. ``--arms
   state_true`` alone (or ``--stage control``) stops after the ceiling and writes its table, fitting no estimator.

Logged per modular episode: the estimate's position error (cm; the worst of the named ``<obj>_x/_y/_z`` objects)
at the first replan and over all replans, so a failure can be put on perception or on control. Every cell resumes
through the cell store, and a cell another process is computing is waited for, so the same command run in two
processes shares the work (the ensemble's fits split between them); the env must define ``privileged_state()``,
``make_expert`` and ``make_labeller()`` (PickCube's adapter, the ARX envs and the Fetch drawers do; the Fetch
camera policy's DART data used ``--dart-labels intended``, docs/results.md "A Fetch camera policy for the drawers").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.pixel_modular_cells import (
    control_tag,
    estimator_key,
    model_digests,
    position_error,
    position_triples,
    suffix,
)
from dt_gym.experiments.pixel_modular_table import ARMS, table

__all__ = ["PixelModularArgs", "ARMS", "env_embodiment", "rollouts", "model_digests", "position_error",
           "position_triples", "table", "main"]

STAGES = ("all", "perception", "control")  # the two independent halves can run side by side, one per core
DART_SEED, FRAME_SEED, ROUND_SEED, CONTROL_SEED = 20_000, 35_000, 36_000, 37_000


@dataclass
class PixelModularArgs(ExperimentArgs):
    out: str = "runs/pixel_modular"  # output directory (cells/, models/, pixel_modular.{json,md})
    env_id: str = "dt_gym/PickCube-EEDelta-v0"  # an env with privileged_state(), make_expert and make_labeller()
    image_size: int = 128  # camera resolution the env renders and the estimator reads
    episodes: int = 50  # evaluation episodes per arm (seeds seed .. seed + episodes - 1)
    seed: int = 300_000  # first evaluation seed (validation)
    arms: tuple[str, ...] = ARMS  # state_true, modular
    demos: int = 200  # clean expert demos (seeds 0..)
    dart_episodes: int = 100  # noise-injected expert episodes labelled by the state-only expert
    dart_noise: str = "medium"  # their ExpertNoise preset
    dart_label_every: int = 2  # label every this-many-th visited state (a label costs 16 simulated steps)
    # "labeller": the env's make_labeller() chunk at a state; "intended": the actions the closed-loop expert meant
    # along its noisy path (an env without a state-only labeller; a noise without waypoint offsets: "actuation")
    dart_labels: str = "labeller"
    train_steps: int = 20_000  # optimizer steps of the state policy
    # std of the Gaussian noise added to each privileged entry of the state policy's training inputs (empty: none);
    # the policy then reads estimates without leaning on what they get wrong (PickCube: 0.01 0.01 0.05 0.5 0.5)
    policy_input_noise: tuple[float, ...] = ()
    batch_size: int = 256  # its windows per step
    record_episodes: int = 60  # noise-injected expert episodes whose frames fit the first estimator
    record_noise: str = "medium"  # their ExpertNoise preset
    frame_every: int = 2  # keep every this-many-th frame of a recorded episode
    estimator_steps: int = 3000  # optimizer steps per estimator fit
    estimator_batch: int = 64  # its frames per step
    estimator_rounds: int = 0  # rounds of on-policy frames: roll the camera policy out, label its frames, refit
    estimator_fits: int = 1  # estimators fitted per round (seeds 0..K-1); the camera policy averages their estimates
    round_episodes: int = 40  # rollouts per round
    execute: int = 8  # actions run per chunk
    max_steps: int = 0  # cut every episode at this many steps (0: the env's limit; CI only)
    export: str = ""  # also write the camera policy as a PixelModularPolicy checkpoint here
    # DAgger rounds of the state policy (make_labeller() needed): roll it out with the true privileged state on
    # control_episodes fresh seeds (37000+), label every control_label_every-th state it visits with the expert's
    # chunk, retrain on demos + DART + every round's windows (the camera half then drives the last one)
    control_rounds: int = 0
    control_episodes: int = 100
    control_label_every: int = 4
    control_beta: float = 0.0  # the chance per chunk that the expert's chunk runs instead (DAgger's beta)
    control_labels: str = "chunk"  # "chunk": the expert's simulated chunk; "path" / "step": state_dagger's labels
    # "perception": expert frames + the first estimator(s) only; "control": state data + state policy + ceiling
    stage: str = "all"

    def __post_init__(self):
        super().__post_init__()
        from dt_gym.envs.errors import check_env_id
        from dt_gym.experts import ExpertNoise

        check_env_id(self.env_id)
        if self.stage not in STAGES:
            raise ValueError(f"stage: unknown {self.stage!r}; choose from {', '.join(STAGES)}")
        bad = [a for a in self.arms if a not in ARMS]
        if bad:
            raise ValueError(f"arms: unknown {bad}; choose from {', '.join(ARMS)}")
        for k in ("demos", "dart_episodes", "max_steps", "estimator_rounds", "control_rounds"):
            if getattr(self, k) < 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(self, k)}")
        for k in ("image_size", "train_steps", "batch_size", "estimator_steps", "estimator_batch", "frame_every",
                  "dart_label_every", "episodes", "round_episodes", "estimator_fits", "control_episodes",
                  "control_label_every"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k} must be >= 1, got {getattr(self, k)}")
        if self.record_episodes < 2:
            raise ValueError(f"record_episodes must be >= 2 (the estimator validates on whole episodes), got "
                             f"{self.record_episodes}")
        if self.demos + self.dart_episodes < 1:
            raise ValueError("demos + dart_episodes must be >= 1")
        if not 0.0 <= self.control_beta <= 1.0:
            raise ValueError(f"control_beta must be in [0, 1], got {self.control_beta}")
        from dt_gym.experiments.state_dagger import LABELS

        if self.control_labels not in LABELS:
            raise ValueError(f"control_labels: unknown {self.control_labels!r}; choose from {', '.join(LABELS)}")
        if not 1 <= self.execute <= 16:
            raise ValueError(f"execute must be in [1, 16], got {self.execute}")
        from dt_gym.experiments.state_ceiling import DART_LABELS

        if self.dart_labels not in DART_LABELS:
            raise ValueError(f"dart_labels: unknown {self.dart_labels!r}; choose from {', '.join(DART_LABELS)}")
        if self.dart_labels == "intended" and self.dart_episodes and ExpertNoise.preset(self.dart_noise).waypoint_std:
            raise ValueError(f"dart_labels 'intended' needs a dart_noise without waypoint offsets (e.g. 'actuation'), "
                             f"got {self.dart_noise!r}")
        ExpertNoise.preset(self.dart_noise)
        ExpertNoise.preset(self.record_noise)
        if any(not (np.isfinite(v) and v >= 0) for v in self.policy_input_noise):
            raise ValueError(f"policy_input_noise must be finite stds >= 0, got {list(self.policy_input_noise)}")


def _make(env_id: str, max_steps: int, **kwargs):
    import gymnasium as gym

    return gym.make(env_id, **kwargs, **({"max_episode_steps": max_steps} if max_steps else {}))


def env_embodiment(env_id: str, labeller: bool = True):
    """``(embodiment, privileged names)`` of an env id (its ``privileged_names``, else ``privileged_0..``);
    ``TypeError`` naming what it lacks (``make_labeller`` only with ``labeller``)."""
    from dt_gym.env_attrs import env_attr

    env = _make(env_id, 0, obs_mode="state")
    try:
        missing = [a for a in ("embodiment", "privileged_state", "make_expert", "make_labeller")[:4 if labeller else 3]
                   if env_attr(env, a) is None]
        if missing:
            raise TypeError(f"{env_id}: the pixel modular recipe needs {missing} on the env (see ForeignEnvAdapter's "
                            f"make_expert / make_labeller / privileged_state)")
        names = env_attr(env, "privileged_names")
        if names is None:
            names = tuple(f"privileged_{i}" for i in range(len(env_attr(env, "privileged_state")())))
        return env_attr(env, "embodiment"), tuple(names)
    finally:
        env.close()


def rollouts(env_id: str, image_size: int, seeds, policy=None, noise: str = "medium", record_every: int = 0,
             max_steps: int = 0, progress: bool = False, on_demand: bool = True) -> tuple[list[dict], dict]:
    """Rendered episodes driven by ``policy`` (a :class:`PixelModularPolicy`) or, if ``None``, by the env's
    ``noise``-injected expert (until its script ends). Returns per episode ``{seed, success, steps, failure}``
    (+ ``first_error_cm`` / ``mean_error_cm`` of the policy's position estimate at its replans) and, with
    ``record_every``, every that-many-th frame: ``{view: (N, S, S, 3) uint8, "target": (N, P), "episode": (N,)}``.

    With ``on_demand`` and an env that renders on demand (``render_views``), it steps without rendering and
    renders only where pixels are read: the recorded frames and the policy's replans (the policy reads the
    cameras only there). The same pixels, so the same episodes, at a fraction of the cost (tested)."""
    from tqdm.auto import tqdm

    from dt_gym.env_attrs import env_attr
    from dt_gym.evaluation.failures import EpisodeTrace, classify_failure
    from dt_gym.experts import ExpertNoise

    env = _make(env_id, max_steps, image_size=image_size, **({"obs_mode": "state"} if on_demand else {}))
    render = env_attr(env, "render_views") if on_demand else None
    if on_demand and render is None:  # the env renders only at every step
        env.close()
        env = _make(env_id, max_steps, image_size=image_size)
    views = env_attr(env, "embodiment").image_keys
    privileged, make_expert = env_attr(env, "privileged_state"), env_attr(env, "make_expert")
    frames: dict[str, list] = {**{v: [] for v in views}, "target": [], "episode": []}
    triples = position_triples(policy.outputs) if policy is not None else []
    out = []
    try:
        for seed in tqdm(list(seeds), desc=f"{'policy' if policy else 'expert'} {env_id.split('/')[-1]}",
                         disable=not progress):
            obs, info = env.reset(seed=int(seed))
            expert = make_expert(noise=ExpertNoise.preset(noise), seed=int(seed)) if policy is None else None
            if policy is not None:
                policy.reset()
            trace, errors, t = EpisodeTrace(), [], 0
            while True:
                if record_every and t % record_every == 0:
                    seen = render() if render is not None else obs
                    for v in views:
                        frames[v].append(seen[v])
                    frames["target"].append(privileged())
                    frames["episode"].append(int(seed))
                if policy is None:
                    action = expert.act(obs, info)
                else:
                    replan = policy.needs_replan()
                    action = policy.select_action({**obs, **render()} if replan and render is not None else obs)
                    if replan and triples:  # the estimate's position error against the truth of the same state
                        est = np.asarray(list(policy.last_estimate.values()))
                        errors.append(100 * position_error(est, privileged(), triples))
                obs, _, terminated, truncated, info = env.step(action)
                trace.update(info)
                t += 1
                if truncated or (expert.done if policy is None else terminated):
                    break
            ok = bool(info["is_success"])
            ep = {"seed": int(seed), "success": ok, "steps": trace.steps, "failure": classify_failure(trace, ok)}
            if errors:
                ep.update(first_error_cm=round(errors[0], 3), mean_error_cm=round(float(np.mean(errors)), 3))
            out.append(ep)
    finally:
        env.close()
    arrays = {}
    if record_every:
        arrays = {**{v: np.stack(frames[v]).astype(np.uint8) for v in views},
                  "target": np.stack(frames["target"]).astype(np.float32),
                  "episode": np.asarray(frames["episode"], np.int64)}
    return out, arrays


def main(argv=None) -> int:
    args = parse_experiment_args(PixelModularArgs, argv, prog="dt-gym exp pixel-modular", description=__doc__)
    from dt_gym.experiments.state_ceiling import join_windows, record_windows, run_state_policy
    from dt_gym.experiments.state_dagger import policy_windows
    from dt_gym.models.pixel_estimator import PixelEstimatorConfig, PixelObjectEstimator
    from dt_gym.models.state_policy import StateChunkPolicy, StatePolicyConfig
    from dt_gym.pixel_modular_policy import PixelModularPolicy
    from dt_gym.training.pixel_estimator import fit_pixel_estimator
    from dt_gym.training.state_policy import fit_state_policy

    output = ExperimentOutput(args.out, "pixel_modular")
    settings = {k: v for k, v in args.to_dict().items() if k not in ("out", "threads")}
    if settings["dart_labels"] == "labeller":  # the default: the settings of stores from before the option
        del settings["dart_labels"]
    Rc = args.control_rounds
    ctag = control_tag(Rc, args.control_episodes, args.control_label_every, args.control_beta, args.control_labels)
    # the DAgger rounds' settings are in the names of the cells they change (control_tag): a store from before them
    # serves a run with them
    stored = {k: v for k, v in settings.items() if not k.startswith("control_")}
    # round r depends only on the rounds before it and the evaluation on nothing upstream: one store serves them
    # and the ensemble's size is in the name of every cell it changes (estimator_key)
    store = output.store(stored, volatile=("seed", "episodes", "arms", "estimator_rounds", "estimator_fits",
                                           "export", "stage"))
    K = args.estimator_fits

    def ekey(r: int, fit: int) -> str:  # a refit's frames come from rollouts of the (DAgger-trained) state policy
        return estimator_key(r, fit, K) + (ctag if r else "")

    models = Path(args.out) / "models"
    emb, names = env_embodiment(args.env_id, labeller=(args.dart_labels == "labeller" and args.dart_episodes > 0)
                                or Rc > 0)
    if not names and (args.stage == "perception" or (args.stage == "all" and "modular" in args.arms)):
        raise ValueError(f"{args.env_id}: privileged_state() is empty (its observation already holds the object "
                         f"state), so there is nothing for a camera estimator to learn; run --arms state_true")
    if args.policy_input_noise and len(args.policy_input_noise) != len(names):
        raise ValueError(f"policy_input_noise: {len(args.policy_input_noise)} stds for the {len(names)} privileged "
                         f"entries {list(names)} of {args.env_id}")

    def frames(key: str, seeds, policy=None):
        def work():
            eps, arrays = rollouts(args.env_id, args.image_size, seeds, policy, args.record_noise, args.frame_every,
                                   args.max_steps, progress=True)
            return {"kind": "frames", "episodes": len(eps), "frames": len(arrays["target"]),
                    "success": sum(e["success"] for e in eps)}, arrays

        store.run_or_wait(key, work)
        return store.arrays(key)

    def fit_work(r: int, k: int, parts: list[dict]):
        """The cell work that fits round ``r``'s estimator ``k`` on the frames ``parts``."""
        key = ekey(r, k)

        def fit():
            joined = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            cfg = PixelEstimatorConfig(outputs=names, image_keys=emb.image_keys, image_size=args.image_size,
                                       channels=(16, 32, 64, 64), embodiment=emb.name)
            model, history = fit_pixel_estimator({v: joined[v] for v in emb.image_keys}, joined["target"],
                                                 joined["episode"], cfg, emb, steps=args.estimator_steps,
                                                 batch_size=args.estimator_batch, seed=k, provenance={
                                                     "env_id": args.env_id, "rounds": r, "fit": k,
                                                     "frames": int(len(joined["target"]))})
            model.save_pretrained(models / key)
            return {"kind": "estimator", "round": r, "fit": k, "frames": int(len(joined["target"])),
                    "history": history}, None

        return fit

    def estimators(r: int, parts: list[dict]) -> list[PixelObjectEstimator]:
        # fits another process is running are waited for after this one's own: two processes split an ensemble
        works = [fit_work(r, k, parts) for k in range(K)]
        busy = [k for k in range(K) if store.run(ekey(r, k), works[k]) is None]
        for k in busy:
            store.run_or_wait(ekey(r, k), works[k])
        return [PixelObjectEstimator.from_pretrained(models / ekey(r, k), embodiment=emb)
                for k in range(K)]

    # the expert frames and the first estimator need no state policy: --stage perception fits them on one core
    # while --stage control records the state data and trains the state policy on the other
    if args.stage == "perception":
        estimators(0, [frames("frames_expert", range(FRAME_SEED, FRAME_SEED + args.record_episodes))])
        for k in range(K):
            mae = store.get(ekey(0, k))["history"]["val_mae"]
            print(f"perception stage done; {ekey(0, k)}'s validation error (target units): {mae}")
        return 0

    def windows(source: str) -> dict:
        n, first, noise = (args.demos, 0, "none") if source == "demos" else \
            (args.dart_episodes, DART_SEED, args.dart_noise)
        store.run_or_wait(f"data_{source}", lambda: record_windows(
            args.env_id, range(first, first + n), noise=noise, max_steps=args.max_steps,
            label_every=args.dart_label_every, progress=True,
            **({"labels": args.dart_labels} if source == "dart" and args.dart_labels != "labeller" else {})))
        return store.arrays(f"data_{source}")

    def train_state(parts: list[dict], name: str):
        data = join_windows(parts)
        cfg = StatePolicyConfig(input_dim=data["inputs"].shape[1], horizon=data["targets"].shape[1],
                                embodiment=emb.name)
        noise = None
        if args.policy_input_noise:
            noise = np.zeros(cfg.input_dim, np.float32)
            noise[emb.state_dim:] = args.policy_input_noise
        model, history = fit_state_policy(data["inputs"], data["targets"], data["mask"], data["episode"], cfg,
                                          steps=args.train_steps, batch_size=args.batch_size, embodiment=emb,
                                          input_noise=noise)
        model.save_pretrained(models / name)
        return {"kind": "model", "windows": int(len(data["inputs"])), "history": history}, None

    parts = [windows(s) for s, n in (("demos", args.demos), ("dart", args.dart_episodes)) if n]
    store.run_or_wait("model_state", lambda: train_state(parts, "state_policy"))
    state_policy = StateChunkPolicy.from_pretrained(models / "state_policy")
    dagger = []
    for r in range(1, Rc + 1):  # round r rolls out the policy of round r - 1 and retrains on everything so far
        tag = control_tag(r, args.control_episodes, args.control_label_every, args.control_beta, args.control_labels)
        start = CONTROL_SEED + (r - 1) * args.control_episodes
        store.run_or_wait(f"data_dagger{tag}", lambda start=start, model=state_policy: policy_windows(
            model, args.env_id, range(start, start + args.control_episodes), execute=args.execute,
            label_every=args.control_label_every, beta=args.control_beta, max_steps=args.max_steps, progress=True,
            labels=args.control_labels))
        parts.append(store.arrays(f"data_dagger{tag}"))
        dagger.append({**store.get(f"data_dagger{tag}"), "round": r})
        store.run_or_wait(f"model_state{tag}", lambda tag=tag, used=list(parts): train_state(used,
                                                                                             f"state_policy{tag}"))
        state_policy = StateChunkPolicy.from_pretrained(models / f"state_policy{tag}")
    seeds = list(range(args.seed, args.seed + args.episodes))
    span = f"{seeds[0]}-{seeds[-1]}"
    true_key = f"eval_state_true{ctag}_{span}"
    if "state_true" in args.arms:  # the ceiling first: it needs no camera and tells at once what to expect
        store.run_or_wait(true_key, lambda: (
            {"kind": "eval", "arm": "state_true", "env_id": args.env_id, **({"control_rounds": Rc} if Rc else {}),
             "models_sha256": model_digests(models, None, f"state_policy{ctag}"),
             "per_episode": run_state_policy(state_policy, args.env_id, seeds, args.execute, args.max_steps,
                                             progress=True)}, None))
    if args.stage == "control" or (args.arms == ("state_true",) and not args.export):
        # the state half alone (no camera needed): its table is the output, written as a full run's would be
        if not store.has(true_key):
            print("control stage done (no state_true evaluation asked for)")
            return 0
        cells = [store.get(true_key)]
        markdown, summary = table(cells)
        output.write({"settings": settings, "summary": summary, "estimators": [], "rounds": [],
                      **({"dagger": dagger} if dagger else {}), "cells": cells}, markdown=markdown)
        print(markdown)
        return 0
    parts = [frames("frames_expert", range(FRAME_SEED, FRAME_SEED + args.record_episodes))]
    policy = PixelModularPolicy(estimators(0, parts), state_policy, args.execute)
    for r in range(1, args.estimator_rounds + 1):
        start = ROUND_SEED + (r - 1) * args.round_episodes
        parts.append(frames(f"frames_round_{r}{suffix(K)}{ctag}", range(start, start + args.round_episodes), policy))
        policy = PixelModularPolicy(estimators(r, parts), state_policy, args.execute)
    R = args.estimator_rounds
    eval_key = f"eval_modular_r{R}{suffix(K)}{ctag}_{span}"
    if "modular" in args.arms:
        store.run_or_wait(eval_key, lambda: (
            {"kind": "eval", "arm": "modular", "rounds": R, **({"fits": K} if K > 1 else {}), "env_id": args.env_id,
             **({"control_rounds": Rc} if Rc else {}),
             "models_sha256": model_digests(models, [ekey(R, k) for k in range(K)], f"state_policy{ctag}"),
             "per_episode": rollouts(args.env_id, args.image_size, seeds, policy, max_steps=args.max_steps,
                                     progress=True)[0]}, None))
    if args.export:
        print(f"exported the camera policy to {policy.save_pretrained(args.export)}")
    cells = [store.get(k) for k in (true_key, eval_key) if store.has(k)]
    markdown, summary = table(cells)
    fits = [{k: v for k, v in store.get(ekey(r, f)).items() if k != "history"} |
            {"val_mae": store.get(ekey(r, f))["history"].get("val_mae")}
            for r in range(R + 1) for f in range(K)]
    rounds = [{**store.get(f"frames_round_{r}{suffix(K)}{ctag}"), "round": r} for r in range(1, R + 1)]
    output.write({"settings": settings, "summary": summary, "estimators": fits, "rounds": rounds,
                  **({"dagger": dagger} if dagger else {}), "cells": cells}, markdown=markdown)
    print(markdown)
    print(json.dumps({"estimator_val_mae": fits[-1]["val_mae"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
