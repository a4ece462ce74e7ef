"""``dt-gym exp reference-offline``: does a reference policy's chunk rank a state's candidates (offline)?

    dt-gym exp reference-offline --out runs/reference_offline

The validation decisions of the verifier study (``verifier_offline.json``: 63 OpenDrawer reset states, each with
16 candidates continued 3 times) hold every candidate's outcomes but not the candidates. A decision at ``t = 0``
is re-created exactly: ``env.reset(seed)`` is its state and the label protocol's candidate streams derive from
the seed (:func:`dt_gym.experiments.candidate_labels.draw_candidates`). The re-drawn set is checked against the
stored one through its consensus scores (``verifier_offline.json`` keeps them to 1e-6 m); a set that does not
reproduce them (another sampling precision, another policy) is refused by name before anything is scored.

Each decision's candidates are then ranked by their agreement with a reference policy's chunk from the same
observation (default: the shipped modular camera policy of the task, which reads the cameras and proprioception,
nothing privileged): ``reference_action`` (:func:`dt_gym.refine.score.reference_agreement`, what
``RefinerConfig(w_reference=1)`` scores) and ``reference_trajectory`` (minus the distance of the world model's
predicted EE trajectories of candidate and reference chunk). A scorer is credited with the estimated success of the
candidate it picks, against the same random candidate and split-sample ceiling as the verifier table
(:func:`dt_gym.experiments.verifier_offline.tables_from_data` regenerates both tables from the JSON).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, apply_threads, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["ReferenceOfflineArgs", "redraw_decision", "reference_scores", "main"]

STORED_DIGITS_TOL = 2e-6  # verifier_offline.json rounds scores to 6 decimals (metres)


@dataclass
class ReferenceOfflineArgs(ExperimentArgs):
    """Flags of ``dt-gym exp reference-offline`` (``--episodes`` / ``--seed`` are unused: the decisions are the
    verifier study's)."""

    out: str = "runs/reference_offline"  # output directory: cells/, reference_offline.json and .md
    decisions: str = "docs/results/verifier_open_drawer/verifier_offline.json"  # the verifier study's decisions
    reference: str = ""  # ModularCameraPolicy checkpoint ("": the shipped one)
    sample_precision: str = "fp32"  # the candidates' sampling precision (the label stores' was fp32)

    def __post_init__(self):
        super().__post_init__()
        if self.sample_precision not in ("fp32", "bf16"):
            raise ValueError(f"sample_precision must be fp32 or bf16, got {self.sample_precision!r}")
        if not Path(self.decisions).is_file():
            raise ValueError(f"decisions: no file {self.decisions!r} (a verifier-offline output)")


def redraw_decision(c: dict, seed: int, num_candidates: int) -> dict:
    """The ``t = 0`` decision of episode ``seed`` re-drawn with the label protocol's streams: ``{"obs"`` (raw),
    ``"model_obs"``, ``"candidates"`` ``(1, N, H, A)``, ``"predicted"`` ``(1, N, H, 7)``}``; ``c``:
    :func:`~dt_gym.experiments.candidate_labels.setup_labelling`'s models and env."""
    from dt_gym.experiments.candidate_labels import draw_candidates

    obs, info = c["env"].unwrapped.reset(seed=int(seed))
    c["runner"].reset(seed=int(seed))
    _, _, _, cand, _, model_obs, pred, _ = draw_candidates(c, obs, str(info["instruction"]), int(seed), 0,
                                                           num_candidates)
    return {"obs": obs, "model_obs": model_obs, "candidates": cand.float(), "predicted": pred.float()}


def reference_scores(world_model, reference, decision: dict) -> dict[str, np.ndarray]:
    """``{"reference_action": (N,), "reference_trajectory": (N,)}`` of one :func:`redraw_decision` against the
    reference policy's chunk at its observation (higher = closer)."""
    from dt_gym.refine.score import reference_agreement, trajectory_distance

    ref = torch.as_tensor(reference({k: np.asarray(v)[None] for k, v in decision["obs"].items()}),
                          dtype=torch.float32)
    with torch.no_grad():
        ref_pred = world_model.rollout(world_model.encode(decision["model_obs"]), ref[:, None]).float()
    action = reference_agreement(decision["candidates"], ref)[0]
    traj = -trajectory_distance(decision["predicted"][0], ref_pred[0])
    return {"reference_action": action.numpy(), "reference_trajectory": traj.numpy()}


def main(argv: list[str] | None = None) -> int:
    from tqdm.auto import tqdm

    from dt_gym.experiments.candidate_labels import LabelSpec, setup_labelling
    from dt_gym.experiments.verifier_offline import tables_from_data
    from dt_gym.modular_policy import reference_for_env
    from dt_gym.refine.score import consensus

    args = parse_experiment_args(ReferenceOfflineArgs, argv, "dt-gym exp reference-offline",
                                 __doc__.split("\n")[0])
    apply_threads(args.threads)
    study = json.loads(Path(args.decisions).read_text())
    decisions = study["decisions"]
    if any(d["t"] != 0 for d in decisions):
        raise ValueError(f"{args.decisions}: only t = 0 decisions can be re-created (reset states)")
    stored = np.asarray(study["scores"]["consensus"], np.float64)
    N = stored.shape[1]
    task = study["task"]
    reference = reference_for_env(task, args.reference or None)  # before any work: one error for another task
    c = setup_labelling(LabelSpec(task=task, decisions=(0,), num_candidates=N, continuations=1))
    c["runner"].refiner_config = c["runner"].refiner_config.replace(sample_precision=args.sample_precision)
    output = ExperimentOutput(args.out, "reference_offline")
    store = output.store({"decisions": args.decisions, "reference": args.reference,
                          "sample_precision": args.sample_precision})
    rows = []
    for i, d in enumerate(tqdm(decisions, desc="decisions", unit="decision")):
        def one(d=d, i=i):
            dec = redraw_decision(c, d["seed"], N)
            cons = consensus(dec["predicted"])[0].numpy()
            err = float(np.abs(cons - stored[i]).max())
            if err > STORED_DIGITS_TOL:
                raise ValueError(f"decision seed {d['seed']}: the re-drawn candidates are not the labelled ones "
                                 f"(consensus scores differ by {err:.3g} m > {STORED_DIGITS_TOL:g}); was "
                                 f"--sample-precision the label run's?")
            scores = reference_scores(c["wm"], reference, dec)
            return {"seed": d["seed"], "consensus_error": err, "consensus": cons.round(6).tolist(),
                    **{k: v.round(6).tolist() for k, v in scores.items()}}, None
        rows.append(store.run_or_wait(f"decision-{d['seed']}", one))
    names = ("reference_action", "reference_trajectory")
    # the verifier study's scorers (their picks and scores as stored) beside the reference's, one table
    data = {"decisions": decisions, "scores": {**study["scores"], **{n: [r[n] for r in rows] for n in names}},
            "picks": {**study["picks"], **{n: np.argmax([r[n] for r in rows], 1).tolist() for n in names}}}
    _, _, md = tables_from_data(data)
    result = {"task": task, "reference": args.reference or "shipped modular camera policy",
              "sample_precision": args.sample_precision,
              "max_consensus_error": max(r["consensus_error"] for r in rows), **data}
    output.write(result, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="reference-offline"))
