"""The index of committed results (``docs/results/README.md``), generated from the result directories themselves.

    dt-gym exp results-index            # rewrites docs/results/README.md
    dt-gym exp results-index --check    # exit 1 if the committed index is not what the directories give

One row per study directory under ``docs/results``: what it measures, the command that made it, the section of
``docs/results.md`` that discusses it, and what its files hold, read from them: how many per-episode records
(a record is a JSON object with a ``seed`` and a ``success``) over which seeds, or "no per-episode data" where a
study is a timing, an offline metric or an older table without episodes. A test keeps the committed index equal
to the generated one, so a new directory without a row, or a row whose data changed, fails CI.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from dt_gym.experiments.harness import ExperimentArgs, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["STUDIES", "episode_records", "index_markdown", "main"]

# directory -> (what it measures, command, docs/results.md anchor)
STUDIES: dict[str, tuple[str, str, str]] = {
    "experts": ("scripted-expert success (ARX 0..99, noise levels, held-out 100000+, Fetch 0..49)",
                "dt-gym exp expert-success", "scripted-experts"),
    "relabel_check_fetch": ("the Fetch set-table subtasks' state-only labels against the script (its clean path / "
                            "noisy DART states), and recoveries by them from perturbed states (switch early / at "
                            "contact; fridge_*: the door subtasks, fridge_first: their first version)",
                            "dt-gym exp relabel-check",
                            "state-only-labels-for-the-fetch-scene"),
    "policy_offline_arx": ("policy offline metrics on held-out demo windows", "dt-gym eval-policy",
                           "policy-offline-metrics"),
    "world_models_arx": ("world-model accuracy across architectures, ARX", "dt-gym exp world-models",
                         "world-model-accuracy"),
    "world_models_fetch": ("world-model accuracy, Fetch scene", "dt-gym exp world-models", "world-model-accuracy"),
    "wm_scaling_arx": ("world-model accuracy against data size", "dt-gym exp world-models",
                       "world-model-accuracy"),
    "wm_onpolicy": ("world-model accuracy on the policy's own rollouts", "dt-gym eval-wm", "world-model-accuracy"),
    "eval_wm_value": ("the world model's value head (AUC)", "dt-gym eval-wm", "world-model-accuracy"),
    "ablation_arx": ("the closed-loop ablation, ARX, shipped checkpoints, held-out seeds", "dt-gym exp ablation",
                     "closed-loop-ablation-arx-lift-analogue"),
    "ablation_arx_first_release": ("the same, the first release's checkpoints", "dt-gym exp ablation",
                                   "closed-loop-ablation-arx-lift-analogue"),
    "ablation_fetch": ("the closed-loop ablation, Fetch drawers", "bash scripts/fetch_budget.sh",
                       "fetch-set-table-scene"),
    "ablation_fetch_first_budget": ("the same at the first Fetch budget", "bash scripts/fetch_drawers.sh",
                                    "fetch-set-table-scene"),
    "fetch_budget": ("Fetch validation curve and world-model table", "bash scripts/fetch_budget.sh",
                     "fetch-set-table-scene"),
    "efficiency_arx": ("refinement overhead per replan", "dt-gym exp efficiency", "efficiency"),
    "bench_refiner": ("refiner speed benchmark", "python benchmarks/bench_refiner.py", "efficiency"),
    "bench_modular": ("one replan of the shipped modular policy against one of the image policy (raw pairs)",
                      "python benchmarks/bench_modular.py", "the-shipped-modular-policy-on-held-out-seeds"),
    "bench_training": ("training-step speed, fp32 vs bf16", "python benchmarks/bench_training.py", "efficiency"),
    "precision_curves": ("fp32 vs bf16 training loss curves", "dt-gym exp precision-curves", "efficiency"),
    "sensitivity_arx": ("refiner hyperparameter sensitivity", "dt-gym exp sensitivity", "refiner-sensitivity"),
    "plan_execution": ("how closely execution follows the plan", "dt-gym exp plan-execution",
                       "why-the-plan-was-off-plan-bias"),
    "label_noise": ("how odometry noise enters the trajectory labels", "dt-gym exp label-noise",
                    "why-the-plan-was-off-plan-bias"),
    "label_consistency": ("trajectory vs action labels of the demos", "dt-gym exp label-consistency",
                          "why-the-plan-was-off-plan-bias"),
    "budget_curve": ("success of training snapshots (validation) and the held-out check", "dt-gym exp budget-curve",
                     "training-budget"),
    "refiner_sweep": ("named refiner configurations, validation then held-out", "dt-gym exp refiner-sweep",
                      "making-refinement-help"),
    "headroom": ("candidate set vs scorer: where refinement's limit is", "dt-gym exp headroom",
                 "making-refinement-help"),
    "headroom_v2": ("the same on the retrained policy", "dt-gym exp headroom", "making-refinement-help"),
    "rescore": ("saved candidate sets re-scored offline", "dt-gym exp rescore", "making-refinement-help"),
    "confirm_first_replan_consensus": ("pre-registered: refine the first chunk vs unrefined, the default and a "
                                       "random candidate, OpenDrawer, n = 400 per arm", "dt-gym exp confirm",
                                       "confirmatory-run-refinement-helps-on-opendrawer"),
    "confirm_first_replan_consensus_pick_place": (
        "pre-registered: the confirmed first-replan refiner vs unrefined on PickPlace (issue 25's secondary tasks), "
        "n = 300 per arm", "dt-gym exp confirm", "the-secondary-tasks-pickplace-and-closedrawer"),
    "confirm_first_replan_consensus_close_drawer": (
        "pre-registered: the same on CloseDrawer, n = 300 per arm", "dt-gym exp confirm",
        "the-secondary-tasks-pickplace-and-closedrawer"),
    "dagger_traj_policy": ("pre-registered: the trajectory-guided policy after one all-task DAgger round against the "
                           "shipped one, unrefined, every ARX task, fresh seeds 103600..104099",
                           "dt-gym exp confirm-policies --prereg docs/preregistration/dagger_traj_policy.md",
                           "dagger-for-the-trajectory-guided-policy-on-every-task-pre-registered-the-candidate-"
                           "collapsed"),
    "dagger_traj_policy_diagnosis": ("300-step fine-tunes of the shipped policy on each part of that round's data "
                                     "(and on clean demos), OpenDrawer validation seeds 300000..300019",
                                     "dt-gym train-policy --init-from ... --steps 300; dt-gym eval",
                                     "dagger-for-the-trajectory-guided-policy-on-every-task-pre-registered-the-"
                                     "candidate-collapsed"),
    "dagger_recipe": ("what broke the candidate: a pure first DAgger round against a beta-0.5 one (and its labels "
                      "clipped) on OpenDrawer, the beta-0.5 round on every task at 1500 and 4500 steps, with and "
                      "without the shipped policy's demos (DAgger's D_0), validation seeds 300000..300099; the "
                      "labels' spread",
                      "dt-gym exp dagger --env-ids dt_gym/ArxLift-OpenDrawer-v0 ...; dt-gym eval; "
                      "dt-gym exp label-spread",
                      "what-broke-the-candidate-a-pure-first-round-validation-exploratory"),
    "dagger_cd_demos": ("pre-registered: the shipped trajectory-guided policy fine-tuned on one DART + one beta-0.5 "
                        "DAgger round of every ARX task with CloseDrawer's demos kept, against the shipped one, "
                        "unrefined, every ARX task, fresh seeds 104500..104999; the candidate's recipe files",
                        "dt-gym exp confirm-policies --prereg docs/preregistration/dagger_cd_demos.md",
                        "dagger-with-closedrawers-demos-kept-held-out-pre-registered-no-better-not-shipped"),
    "confirm_dagger_first_replan_consensus": ("pre-registered, stopped after 62 of 400 seeds: first-replan "
                                              "refinement on that candidate (its unrefined arm only ran)",
                                              "dt-gym exp confirm --prereg "
                                              "docs/preregistration/dagger_first_replan_consensus.md",
                                              "dagger-for-the-trajectory-guided-policy-on-every-task-pre-registered-"
                                              "the-candidate-collapsed"),
    "dagger_open_drawer": ("DAgger rounds on OpenDrawer: each round's policy, unrefined, validation seeds",
                           "dt-gym exp dagger + dt-gym eval", "dagger-on-opendrawer"),
    "labels_open_drawer": ("counterfactual candidate labels, OpenDrawer validation: where the chunk effect is",
                           "dt-gym exp label-candidates", "where-the-gain-is-the-first-chunk"),
    "labels_pick_place": ("counterfactual candidate labels, PickPlace validation at t = 0: headroom the scorers miss",
                          "dt-gym exp label-candidates", "where-the-gain-is-the-first-chunk"),
    "state_ceiling": ("vision or data: a state-only policy on the image policy's demos, ARX validation seeds",
                      "dt-gym exp state-ceiling", "vision-or-data-a-state-only-ceiling"),
    "modular_policy": ("cameras -> frozen features -> position estimator -> state policy: validation per task "
                       "and estimator round, and the PickPlace pre-registered held-out run",
                       "dt-gym exp modular-policy", "vision-or-data-a-state-only-ceiling"),
    "pixel_modular": ("PickCube, the Fetch drawers (and ARX CloseDrawer, exploratory) from pixels: CNN estimators "
                      "of the object state (ensembles) + a DART state policy (no DT), validation runs and "
                      "pre-registered held-out runs",
                      "dt-gym exp pixel-modular",
                      "a-pickcube-camera-policy-that-grasps"),
    "modular_shipped": ("the shipped modular camera policy vs the image policy, three ARX tasks, pre-registered "
                        "held-out run", "dt-gym exp modular-eval", "the-shipped-modular-policy-on-held-out-seeds"),
    "modular_shipped_2": ("pre-registered: CloseDrawer's modular policy on its own (demos-only) state policy vs "
                          "the shipped one; no difference, not shipped", "dt-gym exp modular-eval",
                          "closedrawer-on-its-own-state-policy-pre-registered-no-difference-not-shipped"),
    "modular_shipped_3": ("pre-registered: CloseDrawer's demos-only state policy with an estimator refit on its own "
                          "rollouts vs the shipped checkpoint; better (972 vs 950 of 1000), shipped",
                          "dt-gym exp modular-eval",
                          "closedrawer-with-its-estimator-refit-on-its-own-rollouts-pre-registered-shipped"),
    "modular_ensemble": ("CloseDrawer's estimator as an ensemble of fits (60 or 400 expert episodes, 1/2/5 fits) "
                         "against the shipped checkpoint, and the state policy with the true drawer state, on one "
                         "range of validation seeds", "dt-gym exp modular-policy --estimator-fits + dt-gym exp "
                         "modular-eval --compare-run", "closedrawers-estimator-as-an-ensemble-of-fits-pre-registered"),
    "modular_shipped_4": ("pre-registered: CloseDrawer's estimator as an ensemble of two float16 fits vs the shipped "
                          "checkpoint; not better (1955 vs 1947 of 2000), not shipped; state_true/: the true-state "
                          "policy on the same seeds (descriptive)", "dt-gym exp modular-eval",
                          "closedrawers-estimator-as-an-ensemble-of-fits-pre-registered"),
    "close_drawer_demos": ("CloseDrawer's state policy on 120 / 240 / 480 clean demos per task with the true drawer "
                           "state, and the 480-demo one behind the camera estimators, on validation seeds; "
                           "other_tasks/: the 480-demo network and the shared DART one on PickPlace and OpenDrawer "
                           "(descriptive)",
                           "dt-gym exp state-ceiling --demos + dt-gym exp modular-eval --task-state-policy",
                           "closedrawers-state-policy-on-more-demos-pre-registered-shipped"),
    "modular_shipped_5": ("pre-registered: the 480-demo CloseDrawer state policy behind two float16 estimator fits vs "
                          "the shipped checkpoint; 2000 vs 1948 of 2000, shipped", "dt-gym exp modular-eval",
                          "closedrawers-state-policy-on-more-demos-pre-registered-shipped"),
    "state_dagger": ("DAgger rounds for CloseDrawer's state policy (true positions, validation seeds): its "
                     "rollouts relabelled by the state-only expert, and each round's label gap",
                     "dt-gym exp state-dagger",
                     "dagger-for-closedrawers-state-policy-validation-exploratory-worse"),
    "perception_probe": ("how precisely the image policy's frozen camera features locate the object",
                         "dt-gym exp perception-probe", "vision-or-data-a-state-only-ceiling"),
    "verifier_open_drawer": ("same-state verifier vs consensus, value and the expert's chunk, OpenDrawer validation "
                             "decisions, offline", "dt-gym exp verifier-offline", "a-same-state-verifier-offline"),
    "reference_refine": ("the policy's samples picked by closeness to a reference policy's chunk: OpenDrawer "
                         "validation sweep, the other tasks' run check, the reference alone on the registered seeds",
                         "dt-gym exp refiner-sweep", "a-reference-policy-as-the-scorer"),
    "confirm_reference_refine": ("pre-registered: refine the first 6 replans toward the modular policy's chunk vs "
                                 "unrefined, the default and a random candidate, OpenDrawer, n = 400 per arm",
                                 "dt-gym exp confirm",
                                 "confirmatory-run-refining-toward-the-reference-pre-registered"),
    "confirm_reference_refine_pick_place": (
        "pre-registered: the reference refiner vs unrefined on PickPlace (secondary), n = 200 per arm",
        "dt-gym exp confirm", "confirmatory-run-refining-toward-the-reference-pre-registered"),
    "confirm_reference_refine_close_drawer": (
        "pre-registered: the same on CloseDrawer, n = 200 per arm", "dt-gym exp confirm",
        "confirmatory-run-refining-toward-the-reference-pre-registered"),
    "confirm_reference_refine_cost": (
        "pre-registered: the reference refiner on 8 candidates (the cost goal) vs unrefined, OpenDrawer, n = 400 per "
        "arm", "dt-gym exp confirm", "confirmatory-run-refining-toward-the-reference-pre-registered"),
    "reference_offline": ("a reference policy's chunk as the same-state scorer, the verifier study's OpenDrawer "
                          "decisions, offline", "dt-gym exp reference-offline", "a-reference-policy-as-the-scorer"),
    "pick_cube": ("ManiSkill PickCube through ForeignEnvAdapter", "dt-gym eval",
                  "bring-your-own-env-maniskills-pickcube"),
    "demo": ("the README's demo run", "dt-gym demo", "closed-loop-ablation-arx-lift-analogue"),
    "reproducibility": ("the same episode alone, in vector envs, batched, on Ray",
                        "bash scripts/measure_reproducibility.sh", "closed-loop-ablation-arx-lift-analogue"),
    "soak": ("memory over 1000 episodes and 500 refinements", "python benchmarks/soak_memory.py", "efficiency"),
}


_IDENTITY = ("env_id", "variant", "config", "policy", "step", "noise", "t", "arm", "task", "controller",
             "position_noise_cm")  # what tells two records of one seed apart within a study


def _ranges(seeds: list[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0..2, 5"`` (the contiguous runs, at most four shown)."""
    runs: list[list[int]] = []
    for s in seeds:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    text = [f"{a}..{b}" if b > a else str(a) for a, b in runs]
    return ", ".join(text[:4]) + (f" and {len(text) - 4} more ranges" if len(text) > 4 else "")


def episode_records(directory: Path) -> list[dict]:
    """Every per-episode record (a JSON object with ``seed`` and ``success``, or a labelled decision with ``seed``
    and ``outcomes``) in the JSON files under
    ``directory``; a record repeated in two files of one study (a merged table and its parts) counts once per
    (file stem, seed)."""
    found: dict[tuple, dict] = {}

    def walk(x, stem: str, context: str):
        if isinstance(x, dict):
            if "seed" in x and ("success" in x or "outcomes" in x) and isinstance(x["seed"], int):
                own = tuple(str(x.get(k, "")) for k in _IDENTITY)  # expert records name their env and noise
                found.setdefault((stem, context, own, x["seed"]), x)
                return
            ctx = "/".join(str(x.get(k, "")) for k in _IDENTITY)
            for v in x.values():
                walk(v, stem, ctx if ctx.strip("/") else context)
        elif isinstance(x, list):
            for v in x:
                walk(v, stem, context)

    def read(paths):
        for path in paths:
            try:
                walk(json.loads(path.read_text()), str(path.relative_to(directory).with_suffix("")), "")
            except ValueError:
                continue

    paths = sorted(directory.rglob("*.json"))
    # a cell store's cells are also in the study's merged JSON where it writes one; where it does not (a
    # pre-registered run's analysis holds only the totals), the cells are the per-episode data
    read(p for p in paths if "cells" not in p.relative_to(directory).parts)
    if not found:
        read(p for p in paths if "cells" in p.relative_to(directory).parts)
    return list(found.values())


def _describe(directory: Path) -> str:
    records = episode_records(directory)
    if not records:
        return "no per-episode data"
    decisions = [r for r in records if "outcomes" in r]  # counterfactual labels: one record per decision point
    kinds = ([f"{len(records) - len(decisions)} episodes"] if len(decisions) < len(records) else []) + (
        [f"{len(decisions)} labelled decisions"] if decisions else [])
    return f"{', '.join(kinds)}, seeds {_ranges(sorted({r['seed'] for r in records}))}"


def index_markdown(results: Path) -> str:
    """``docs/results/README.md`` for the study directories under ``results``; a directory without a
    :data:`STUDIES` entry raises (every committed study needs its row)."""
    dirs = sorted(p.name for p in results.iterdir() if p.is_dir())
    unknown = [d for d in dirs if d not in STUDIES]
    if unknown:
        raise ValueError(f"{results}: no STUDIES entry (dt_gym/experiments/results_index.py) for {unknown}")
    lines = ["# Committed results", "",
             "Generated by `dt-gym exp results-index` from the directories beside this file (a test keeps it "
             "current). Every success number in README.md and [results.md](../results.md) comes from one of "
             "these; the tables generated from per-episode data are checked against it by "
             "`tests/test_results_consistency.py`. Seeds 100000+ are the held-out range, 300000+ validation, "
             "400000+ label collection.", "",
             "| study | what it measures | command | per-episode data | discussed in |", "|---|---|---|---|---|"]
    for d in dirs:
        what, command, anchor = STUDIES[d]
        lines.append(f"| [{d}]({d}/) | {what} | `{command}` | {_describe(results / d)} | "
                     f"[results.md](../results.md#{anchor}) |")
    missing = [d for d in STUDIES if d not in dirs]
    if missing:
        raise ValueError(f"STUDIES names directories that are not under {results}: {missing}")
    return "\n".join(lines) + "\n"


@dataclass
class ResultsIndexArgs(ExperimentArgs):
    """Flags of ``dt-gym exp results-index``."""

    out: str = "docs/results"  # the results directory; its README.md is written
    check: bool = False  # only compare: exit 1 if the committed README.md differs


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(ResultsIndexArgs, argv, "dt-gym exp results-index", __doc__.split("\n")[0])
    from dt_gym.safe_io import atomic_write_text

    results = Path(args.out)
    if not results.is_dir():
        raise FileNotFoundError(f"{results} is not a directory")
    text = index_markdown(results)
    target = results / "README.md"
    if args.check:
        same = target.is_file() and target.read_text() == text
        print(f"{target}: {'current' if same else 'differs from what the directories give'}")
        return 0 if same else 1
    atomic_write_text(target, text)
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="results-index"))
