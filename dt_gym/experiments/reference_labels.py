"""``dt-gym exp label-references``: cheap same-state labels from the scripted expert, for training a verifier.

    dt-gym exp label-references --task dt_gym/ArxLift-OpenDrawer-v0 --episodes 1000 --seed 410000 \\
        --out runs/labels/open_drawer_reference

Counterfactual labels (:mod:`dt_gym.experiments.candidate_labels`) cost ``N x R`` rollouts per decision (minutes
on a CPU). The expert's own chunk at the same state costs one short simulation: each candidate is scored by its
distance to it (:mod:`dt_gym.evaluation.expert_distance`; RoboMonkey builds its preference pairs the same way,
from the distance to a reference action). On the validation decisions that distance picks better candidates than
consensus does (``dt-gym exp verifier-offline``), but it reads the simulator's privileged state; a verifier
trained to reproduce its ranking from the observation (``dt-gym train-verifier --target expert_trajectory``) needs
none at deployment.

Per episode seed: the reset state (``t = 0``, where chunks differ beyond luck), the policy's proposal + ``N - 1``
fresh samples drawn as the counterfactual labels draw them (:func:`~dt_gym.experiments.candidate_labels.
draw_candidates`), the world model's predictions, the expert's chunk and trajectory in ``B_t``, and both distance
scores. One cell per seed, run by :func:`~dt_gym.experiments.candidate_labels.run_labels` (resumable, lockable);
the arrays are the label cells' layout without outcomes, so
:func:`dt_gym.experiments.train_verifier.load_decisions` reads both.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dt_gym.experiments.candidate_labels import LabelSpec, draw_candidates, run_labels, setup_labelling
from dt_gym.experiments.harness import ExperimentArgs, apply_threads, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["ReferenceLabelsArgs", "reference_episode", "main"]


def reference_episode(spec: LabelSpec, seed: int) -> tuple[dict, dict[str, np.ndarray]]:
    """One cell: the reset state of episode ``seed``, its candidates and their expert-distance scores."""
    from dt_gym.evaluation.expert_distance import expert_distance_scores, reference_here

    c = setup_labelling(spec)
    env, runner, wm = c["env"], c["runner"], c["wm"]
    base = env.unwrapped
    t0 = time.time()
    obs, info = base.reset(seed=seed)
    instruction = str(info["instruction"])
    runner.reset(seed=seed)
    _, _, _, cand, plans, _, pred, value = draw_candidates(c, obs, instruction, seed, 0, spec.num_candidates)
    cand_np, pred_np = cand[0].numpy(), pred[0].numpy()
    ref = reference_here(base, info["base_pose"], cand_np.shape[1])  # this env, at this state: nothing to re-create
    scores = expert_distance_scores(cand_np, pred_np, ref, wm.normalizer)
    row = {"candidates": cand_np, "plans": plans[0].numpy(), "predicted": pred_np,
           "value": np.full(len(cand_np), np.nan, np.float32) if value is None else value[0].numpy(),
           "state": np.asarray(obs["state"], np.float32), "t": np.int32(0), "seed": np.int64(seed),
           "expert_actions": ref["actions"], "expert_trajectory": ref["trajectory"],
           **{f"ref_{k}": v.astype(np.float32) for k, v in scores.items()},
           **{f"obs_{k}": np.asarray(obs[k]) for k in c["dt"].embodiment.image_keys}}
    record = {"seed": seed, "instruction": instruction, "expert_steps": int(len(ref["actions"])),
              "picks": {k: int(np.argmax(v)) for k, v in scores.items()}, "wall_s": round(time.time() - t0, 2)}
    return record, {k: np.asarray(v)[None] for k, v in row.items()}


@dataclass
class ReferenceLabelsArgs(ExperimentArgs):
    """Flags of ``dt-gym exp label-references``."""

    out: str = "runs/labels/reference"  # output directory: cells/ (one per seed)
    episodes: int = 200  # episodes (seeds), one t = 0 decision each
    seed: int = 410_000  # first seed (label seeds: 400000+, disjoint from validation 300000+ and held-out 100000+)
    threads: int = 1  # torch CPU threads
    task: str = "dt_gym/ArxLift-OpenDrawer-v0"  # env id (needs save/restore and a state-only expert labeller)
    bundle: str = ""  # checkpoint bundle ("": the shipped one)
    candidates: int = 16  # candidates per decision (the proposal + fresh policy samples)

    def __post_init__(self):
        super().__post_init__()
        if self.candidates < 2:
            raise ValueError(f"candidates must be >= 2, got {self.candidates}")


def main(argv: list[str] | None = None) -> int:
    from dt_gym.env_attrs import env_attr
    from dt_gym.envs.errors import check_env_id

    args = parse_experiment_args(ReferenceLabelsArgs, argv, "dt-gym exp label-references", __doc__.split("\n")[0])
    check_env_id(args.task)
    apply_threads(args.threads)
    spec = LabelSpec(args.task, args.bundle or None, (0,), args.candidates, 1)
    c = setup_labelling(spec)  # checks save/restore before any work; the labeller is checked here
    if env_attr(c["env"], "make_labeller") is None:
        raise ValueError(f"{args.task}: reference labels need a state-only expert labeller (env.unwrapped."
                         f"make_labeller)")
    seeds = list(range(args.seed, args.seed + args.episodes))
    done = run_labels(spec, seeds, args.out, episode=reference_episode)
    print(f"{len(done)} of {args.episodes} decisions labelled in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="label-references"))
