"""``dt-gym exp NAME ...``: every experiment behind one command, with the CLI's one-line errors.

Each experiment is a module with ``main(argv) -> int`` (its own flags: ``dt-gym exp NAME --help``). Adding one is
one module and one line in :data:`EXPERIMENTS`. ``python -m dt_gym.experiments.<module>`` still works and goes
through the same error handling (:func:`run_experiment_main`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["EXPERIMENTS", "add_arguments", "run", "run_experiment_main"]

# name -> (module, what it measures)
EXPERIMENTS: dict[str, tuple[str, str]] = {
    "ablation": ("dt_gym.experiments.ablation", "the paper's closed-loop ablation table (variants x tasks)"),
    "budget-curve": ("dt_gym.experiments.budget_curve", "success of training snapshots on validation seeds"),
    "confirm": ("dt_gym.experiments.preregistered", "run and analyse a pre-registered confirmatory evaluation"),
    "confirm-policies": ("dt_gym.experiments.policy_confirm",
                         "run and analyse a pre-registered comparison of policy checkpoints over tasks"),
    "dagger": ("dt_gym.experiments.dagger", "DART + DAgger rounds: relabelled policy rollouts, fine-tuning"),
    "efficiency": ("dt_gym.experiments.efficiency", "refinement overhead per replan against the policy alone"),
    "expert-success": ("dt_gym.experiments.expert_success",
                       "scripted-expert success per task and noise level (--suite arx | fetch)"),
    "headroom": ("dt_gym.experiments.headroom", "is the refinement limit the candidate set or the scorer?"),
    "label-candidates": ("dt_gym.experiments.candidate_labels",
                         "success probability of each candidate at a state, from repeated rollouts"),
    "label-references": ("dt_gym.experiments.reference_labels",
                         "cheap same-state labels: each candidate's distance to the scripted expert's chunk"),
    "label-spread": ("dt_gym.experiments.label_spread",
                     "how far labelled data lie outside a policy's action normalization (before fine-tuning)"),
    "label-consistency": ("dt_gym.experiments.label_consistency", "trajectory vs action labels of the demos"),
    "label-noise": ("dt_gym.experiments.label_noise", "how odometry noise enters the trajectory labels"),
    "modular-curve": ("dt_gym.experiments.modular_curve",
                      "the modular policy's validation success against estimator rounds, per task (table + plot)"),
    "modular-eval": ("dt_gym.experiments.modular_eval",
                     "a ModularCameraPolicy checkpoint (default: shipped) vs the image policy, paired by seed"),
    "modular-policy": ("dt_gym.experiments.modular_policy",
                       "cameras -> frozen features -> position estimator -> state policy, closed loop"),
    "pixel-modular": ("dt_gym.experiments.pixel_modular",
                      "any env with a privileged state and a state-only expert: pixel estimator + state policy"),
    "perception-probe": ("dt_gym.experiments.perception_probe",
                         "how precisely the image policy's frozen camera features locate the object (cm)"),
    "plan-execution": ("dt_gym.experiments.plan_execution", "how closely execution follows the policy's plan"),
    "precision-curves": ("dt_gym.experiments.precision_curves", "fp32 vs bf16 training loss curves"),
    "reference-offline": ("dt_gym.experiments.reference_offline",
                          "rank a state's labelled candidates by a reference policy's chunk (offline)"),
    "refiner-sweep": ("dt_gym.experiments.refiner_sweep", "named refiner configurations, paired by seed"),
    "relabel-check": ("dt_gym.experiments.relabel_check",
                      "state-only expert labels: agreement with the expert, recovery from perturbed states"),
    "results-index": ("dt_gym.experiments.results_index", "regenerate docs/results/README.md from the result dirs"),
    "rescore": ("dt_gym.experiments.rescore", "re-score saved candidate sets with other scorers offline"),
    "sensitivity": ("dt_gym.experiments.sensitivity", "sensitivity of DT to its refiner hyperparameters"),
    "state-ceiling": ("dt_gym.experiments.state_ceiling",
                      "vision or data? a state-only policy on the image policy's demos, paired on validation seeds"),
    "state-dagger": ("dt_gym.experiments.state_dagger",
                     "DAgger rounds for one ARX task's state policy: its rollouts relabelled by the expert"),
    "verifier-offline": ("dt_gym.experiments.verifier_offline",
                         "same-state verifier vs consensus, value and expert-distance picks; its learning curve"),
    "world-models": ("dt_gym.experiments.world_models", "world-model accuracy table across architectures"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    width = max(map(len, EXPERIMENTS))
    p.description = "run an experiment (dt-gym exp NAME --help for its flags):\n\n" + "\n".join(
        f"  {n:<{width}}  {h}" for n, (_, h) in EXPERIMENTS.items())
    p.add_argument("name", choices=sorted(EXPERIMENTS), metavar="NAME",
                   help="one of: " + ", ".join(sorted(EXPERIMENTS)) + " (dt-gym exp NAME --help for its flags)")
    p.add_argument("args", nargs=argparse.REMAINDER, help="the experiment's own flags")


def run(args: argparse.Namespace) -> int:
    module = importlib.import_module(EXPERIMENTS[args.name][0])
    out = module.main(list(args.args))
    return out if isinstance(out, int) else 0


def run_experiment_main(main, argv: list[str] | None = None, name: str | None = None) -> int:
    """Run an experiment module's ``main`` as ``python -m`` runs it, with ``dt-gym``'s error handling: a user
    error is one line and exit 2 (``DT_GYM_DEBUG=1`` shows the traceback)."""
    from dt_gym.cli import handle_errors

    label = f"exp {name}" if name else "exp"

    def call():
        out = main(sys.argv[1:] if argv is None else argv)
        return out if isinstance(out, int) else 0

    return handle_errors(label, call)
