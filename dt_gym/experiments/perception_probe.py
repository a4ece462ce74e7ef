"""How precisely does the image policy see the object? A probe on its frozen camera features.

The state-ceiling study (:mod:`dt_gym.experiments.state_ceiling`) shows that perfect object positions turn the
image policy's demos into a working policy, and how exact those positions must be (objects misplaced by a few
centimetres). This experiment measures how exact the shipped policy's own perception is: it renders the first
observation of many episodes (``reset(seed)``: the frame from which the policy must decide where to go) with both
cameras at the policy's resolution, passes it through the policy's frozen image encoder (``(B, 16, C)`` grid tokens
+ the ``(B, C)`` spatial-softmax summary per view), and fits a small MLP probe from those features
(+ proprioception) to the object's position in the true base frame (the fruit on PickPlace, the handle on the
drawers: ``ArxLiftEnv.privileged_state()``). Probes are fitted on 4 in 5 episodes and scored on the rest, in
centimetres; the proprioception-only probe is the floor (what is known without looking).

Only first frames: along an expert episode the object's position relative to the base is predictable from the
robot's own state (the expert drives to a fixed offset from the object, then carries it), so a probe on later frames
would credit the cameras with what proprioception already says. The wrist camera sees the object closer later in an
episode; first-frame precision is where the approach is decided, not the grasp's last centimetre.

A probe reads what the features hold in a form a small network can decode; the policy could use them less well
(or, through its attention, somewhat better), so this bounds the perception error from the feature side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args

__all__ = ["PerceptionProbeArgs", "PROBES", "record_features", "fit_regressor", "predict",
           "fit_probe", "probe_table", "main"]

TASK_ENVS = {"pick_place": "dt_gym/ArxLift-PickPlace-v0", "open_drawer": "dt_gym/ArxLift-OpenDrawer-v0",
             "close_drawer": "dt_gym/ArxLift-CloseDrawer-v0"}
TARGET = {"pick_place": ("fruit", slice(3, 6)), "open_drawer": ("handle", slice(9, 12)),
          "close_drawer": ("handle", slice(9, 12))}  # the object each task must reach, in privileged_state()
PROBES = ("proprio", "head", "wrist", "both")  # what the probe reads (every camera probe reads proprio too)


@dataclass
class PerceptionProbeArgs(ExperimentArgs):
    out: str = "runs/perception_probe"  # output directory
    episodes: int = 400  # first frames per task, one per episode seed (4 in 5 fit the probe, 1 in 5 score it)
    seed: int = 30_000  # first recording seed (disjoint from demos 0+, world-model 10000+, DART 20000+)
    tasks: tuple[str, ...] = ("pick_place", "open_drawer")  # ARX LIFT tasks
    bundle: str = ""  # checkpoint bundle whose trajectory-guided policy's encoder is probed (empty: shipped)
    probe_steps: int = 3000  # optimizer steps per probe

    def __post_init__(self):
        super().__post_init__()
        bad = [t for t in self.tasks if t not in TASK_ENVS]
        if bad:
            raise ValueError(f"tasks: unknown {bad}; choose from {', '.join(TASK_ENVS)}")
        if self.episodes < 2:
            raise ValueError(f"episodes must be >= 2 (one to fit, one to score), got {self.episodes}")
        if self.probe_steps < 1:
            raise ValueError(f"probe_steps must be >= 1, got {self.probe_steps}")


def record_features(policy_model, env_id: str, seeds, task: str, progress: bool = False) -> tuple[dict, dict]:
    """The first observation of each episode seed at the policy's camera size, through the frozen encoder.

    Returns ``(record, arrays)``: ``head`` / ``wrist`` ``(N, F)`` float32 features (grid tokens flattened, then
    the pooled summary), ``state (N, 25)``, ``target (N, 3)`` (m, true base frame) and ``episode (N,)``."""
    import gymnasium as gym
    from tqdm.auto import tqdm

    from dt_gym.models.object_estimator import camera_features

    size = policy_model.config.image_size[0]
    env = gym.make(env_id, image_size=size)
    views = policy_model.embodiment.image_keys
    cols: dict[str, list] = {k: [] for k in (*views, "state", "target", "episode")}
    span = TARGET[task][1]
    try:
        for seed in tqdm(list(seeds), desc=f"record {env_id.split('/')[-1]}", disable=not progress):
            obs, _ = env.reset(seed=int(seed))
            frames = [(obs, env.unwrapped.privileged_state()[span])]
            batch = {k: np.stack([o[k] for o, _ in frames]) for k in (*views, "state")}
            for k, f in camera_features(policy_model, batch).items():
                cols[k].append(f)
            cols["state"].append(batch["state"])
            cols["target"].append(np.stack([t for _, t in frames]))
            cols["episode"].append(np.full(len(frames), int(seed)))
    finally:
        env.close()
    arrays = {k: np.concatenate(v).astype(np.int64 if k == "episode" else np.float32) for k, v in cols.items()}
    return {"kind": "data", "task": task, "episodes": len(list(seeds)), "frames": int(len(arrays["state"]))}, arrays


def fit_regressor(features: np.ndarray, target: np.ndarray, episode: np.ndarray, steps: int = 3000,
                  seed: int = 0, hidden: int = 256):
    """Fit a standardized MLP (2 x ``hidden``) ``features (N, F) -> target (N, T)`` on 4 in 5 episodes (AdamW,
    batches of 256); returns ``(net, stats, test)``: the net in eval mode, the ``x_/y_ mean/std`` it standardizes
    with, and the ``(N,)`` mask of the held-out episodes' frames. Deterministic for a ``seed``."""
    import torch

    from dt_gym.models.encoders import MLP

    rng = np.random.default_rng(seed)
    eps = np.unique(episode)
    test = np.isin(episode, rng.choice(eps, max(1, len(eps) // 5), replace=False))
    x, y = features.astype(np.float32), target.astype(np.float32)
    stats = {"x_mean": x[~test].mean(0), "x_std": x[~test].std(0) + 1e-3, "y_mean": y[~test].mean(0),
             "y_std": y[~test].std(0) + 1e-4}
    xt = torch.from_numpy((x - stats["x_mean"]) / stats["x_std"])
    yt = torch.from_numpy((y - stats["y_mean"]) / stats["y_std"])
    torch.manual_seed(seed)
    net = MLP(x.shape[1], hidden, y.shape[1], depth=2)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-2)
    train_idx = np.flatnonzero(~test)
    for _ in range(steps):
        idx = torch.from_numpy(rng.choice(train_idx, min(256, len(train_idx))))
        loss = ((net(xt[idx]) - yt[idx]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return net.eval(), stats, test


def predict(net, stats: dict, features: np.ndarray) -> np.ndarray:
    """``(N, F)`` -> ``(N, T)`` predictions of :func:`fit_regressor`'s net, in the target's units."""
    import torch

    x = torch.from_numpy(((features - stats["x_mean"]) / stats["x_std"]).astype(np.float32))
    with torch.no_grad():
        return net(x).numpy() * stats["y_std"] + stats["y_mean"]


def fit_probe(features: np.ndarray, target: np.ndarray, episode: np.ndarray, steps: int = 3000,
              seed: int = 0) -> dict:
    """Fit :func:`fit_regressor` ``features (N, F) -> target (N, 3)`` and score it on the held-out episodes; the
    errors are Euclidean distances in cm on their frames."""
    net, stats, test = fit_regressor(features, target, episode, steps, seed)
    err = 100 * np.linalg.norm(predict(net, stats, features[test]) - target[test], axis=1)
    return {"test_frames": int(test.sum()), "test_episodes": len(np.unique(episode[test])),
            "errors_cm": err.round(3).tolist()}


def probe_table(cells: list[dict]) -> str:
    """Markdown: per task and probe, the held-out error (mean, median, 90th percentile, cm) and the share of frames
    within 1 / 2 / 4 cm."""
    rows = ["| task | object | probe reads | frames (episodes) scored | mean error (cm) | median | 90th pct | "
            "within 1 cm | within 2 cm | within 4 cm |", "|---|---|---|---|---|---|---|---|---|---|"]
    probes = {(c["task"], c["probe"]): c for c in cells if c.get("kind") == "probe"}
    for task in TASK_ENVS:
        for probe in PROBES:
            c = probes.get((task, probe))
            if c is None:
                continue
            e = np.asarray(c["errors_cm"])
            within = " | ".join(f"{100 * np.mean(e <= r):.0f}%" for r in (1, 2, 4))
            reads = "proprioception" if probe == "proprio" else f"{probe} camera{'s' if probe == 'both' else ''} " \
                                                                 f"+ proprioception"
            rows.append(f"| {task} | {TARGET[task][0]} | {reads} | {c['test_frames']} ({c['test_episodes']}) | "
                        f"{e.mean():.2f} | {np.median(e):.2f} | {np.percentile(e, 90):.2f} | {within} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    args = parse_experiment_args(PerceptionProbeArgs, argv, prog="dt-gym exp perception-probe", description=__doc__)
    from dt_gym.bundle import resolve_bundle
    from dt_gym.policy import DreamTrajectoryPolicy

    output = ExperimentOutput(args.out, "perception_probe")
    settings = {k: v for k, v in args.to_dict().items() if k not in ("out", "threads", "tasks")}
    store = output.store(settings)
    model = DreamTrajectoryPolicy.from_bundle(resolve_bundle(args.bundle or None), "traj").model
    views = model.embodiment.image_keys
    for task in args.tasks:
        key = f"data_{task}"
        store.run(key, lambda task=task: record_features(model, TASK_ENVS[task], range(args.seed, args.seed +
                                                         args.episodes), task, progress=True))
        data = store.arrays(key)
        for probe in PROBES:
            def fit(probe=probe, data=data, task=task):
                parts = {"proprio": [], "head": [views[0]], "wrist": [views[-1]], "both": list(views)}[probe]
                x = np.concatenate([data[k] for k in parts] + [data["state"]], 1)
                return {"kind": "probe", "task": task, "probe": probe,
                        **fit_probe(x, data["target"], data["episode"], args.probe_steps)}, None

            store.run(f"probe_{task}_{probe}", fit)
    cells = [r for r in store.records() if r.get("kind") == "probe"]
    markdown = probe_table(cells)
    output.write({"settings": settings, "cells": cells}, markdown=markdown)
    print(markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
