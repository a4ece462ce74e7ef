"""A pre-registered confirmatory evaluation: the plan is a committed file, the run checks itself against it, the
report is whatever the data say.

    dt-gym exp confirm --prereg docs/preregistration/first_replan_consensus.md
    dt-gym exp confirm --prereg docs/preregistration/first_replan_consensus.md --analyse-only

The plan is the first fenced ``json`` block of a markdown file in ``docs/preregistration/`` (the prose around it
gives the hypothesis and the power calculation)::

    {"name": "first_replan_consensus", "code_commit": "de4a606", "task": "dt_gym/ArxLift-OpenDrawer-v0",
     "arms": ["unrefined", "policy8_consensus", ...], "baseline": "unrefined",
     "comparisons": ["policy16_consensus_first1", "policy8_consensus"], "seeds": [100100, 100499],
     "endpoint": "success", "test": "mcnemar_exact", "alpha": 0.05, "correction": "holm", "bundle": ""}

Before any episode the run refuses to start if the library's code (``dt_gym/``, ``envs/``, ``wrappers/``) differs
from ``code_commit`` or the plan is malformed; every arm is a named configuration of
:data:`dt_gym.refine.presets.NAMED_CONFIGS` run exactly as named on every seed of the range; each episode is a
cell of the output's store (resumable). The analysis: per arm k/n with its Wilson interval, per declared
comparison the paired wins / losses against the baseline, the exact McNemar p and its Holm-adjusted value, and
the verdict at ``alpha``.
"""

from __future__ import annotations

import json
import re
import subprocess
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from dt_gym.config_checks import check_numbers
from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["Preregistration", "read_preregistration", "read_plan", "check_protocol", "holm", "analyse",
           "check_code_commit", "main"]

CODE_DIRS = ("dt_gym", "envs", "wrappers")


@dataclass
class Preregistration:
    """A confirmatory run's plan (see the module docstring for the file format)."""

    name: str  # the study's name (its output directory by default)
    code_commit: str  # the commit whose library code runs every arm
    task: str  # the env id of the primary endpoint
    arms: tuple[str, ...]  # named configurations (NAMED_CONFIGS), each run on every seed
    baseline: str  # the arm every comparison is against
    comparisons: tuple[str, ...]  # the arms compared with the baseline (the Holm family)
    seeds: tuple[int, int]  # first and last episode seed, inclusive
    endpoint: str = "success"  # the per-episode outcome (only "success" is defined)
    test: str = "mcnemar_exact"  # the paired test (only the exact McNemar test is defined)
    alpha: float = 0.05  # family-wise error rate
    correction: str = "holm"  # multiplicity correction over the comparisons (only Holm is defined)
    bundle: str = ""  # checkpoint bundle ("": the shipped one)

    def __post_init__(self):
        from dt_gym.refine.presets import NAMED_CONFIGS

        self.arms, self.comparisons, self.seeds = tuple(self.arms), tuple(self.comparisons), tuple(self.seeds)
        check_numbers(self)
        unknown = [a for a in self.arms if a not in NAMED_CONFIGS]
        if unknown:
            raise ValueError(f"preregistration {self.name!r}: arms {unknown} are not named configurations")
        if self.baseline not in self.arms or not set(self.comparisons) <= set(self.arms) - {self.baseline}:
            raise ValueError(f"preregistration {self.name!r}: the baseline and every comparison must be arms, and "
                             f"no comparison the baseline")
        if not self.comparisons:
            raise ValueError(f"preregistration {self.name!r}: declare at least one comparison")
        check_protocol(self, f"preregistration {self.name!r}")

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds[0], self.seeds[1] + 1))


def check_protocol(plan, who: str) -> None:
    """The fields every registered plan shares (``seeds`` ``[first, last]``, ``alpha``, ``endpoint``, ``test``,
    ``correction``, ``code_commit``), checked the same way for each kind of plan; ``who`` starts each message."""
    if len(plan.seeds) != 2 or not 0 <= plan.seeds[0] <= plan.seeds[1]:
        raise ValueError(f"{who}: seeds must be [first, last], got {list(plan.seeds)}")
    if not 0 < plan.alpha < 1:
        raise ValueError(f"{who}: alpha must be in (0, 1), got {plan.alpha}")
    for name, value, allowed in (("endpoint", plan.endpoint, "success"), ("test", plan.test, "mcnemar_exact"),
                                 ("correction", plan.correction, "holm")):
        if value != allowed:
            raise ValueError(f"{who}: {name} {value!r} is not defined (use {allowed!r})")
    if not re.fullmatch(r"[0-9a-f]{7,40}", plan.code_commit):
        raise ValueError(f"{who}: code_commit {plan.code_commit!r} is not a commit hash")


def read_plan(path: str | Path, cls):
    """The plan of dataclass ``cls`` in the first fenced ``json`` block of the markdown file ``path`` (one error
    naming what is wrong: no file, no block, bad JSON, unknown or missing fields, or what ``cls`` refuses)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--prereg {path}: no such file")
    m = re.search(r"```json\s*\n(.*?)\n```", path.read_text(), re.DOTALL)
    if m is None:
        raise ValueError(f"{path}: no fenced json block holding the plan")
    try:
        plan = json.loads(m.group(1))
    except ValueError as e:
        raise ValueError(f"{path}: the plan is not valid JSON ({e})") from None
    extra = sorted(set(plan) - set(cls.__dataclass_fields__))
    if extra:
        raise ValueError(f"{path}: unknown plan fields {extra}")
    try:
        return cls(**plan)
    except TypeError as e:
        raise ValueError(f"{path}: {e}") from None


def read_preregistration(path: str | Path) -> Preregistration:
    """The plan in the first fenced ``json`` block of the markdown file ``path``."""
    return read_plan(path, Preregistration)


def check_code_commit(commit: str, root: Path | None = None) -> None:
    """Refuse (``RuntimeError``) if the library code here differs from ``commit`` (committed or not)."""
    import dt_gym

    root = root or Path(dt_gym.__file__).resolve().parents[1]
    run = subprocess.run(["git", "diff", "--quiet", commit, "--", *CODE_DIRS], cwd=root, capture_output=True,
                         text=True)
    if run.returncode == 1:
        raise RuntimeError(f"the library code differs from the pre-registered commit {commit} "
                           f"(git diff {commit} -- {' '.join(CODE_DIRS)}); check out that commit to run the plan")
    if run.returncode != 0:
        why = run.stderr.strip() or "not a git checkout"
        raise RuntimeError(f"cannot compare the code with commit {commit}: {why}")


def holm(pvalues: dict[str, float]) -> dict[str, float]:
    """Holm-adjusted p-values (step-down, monotone, capped at 1) of a family ``{name: p}``."""
    order = sorted(pvalues, key=pvalues.get)
    m, running, out = len(order), 0.0, {}
    for i, name in enumerate(order):
        running = max(running, min(1.0, (m - i) * pvalues[name]))
        out[name] = running
    return out


def analyse(plan: Preregistration, cells: list[dict]) -> tuple[dict, str]:
    """``(result, markdown)`` of the plan on per-(task, configuration) cells (``refiner_sweep.cells_from_store``);
    raises if an arm lacks any of the plan's seeds (a confirmatory table is complete or not reported)."""
    from dt_gym.evaluation.stats import format_rate, mcnemar_exact, paired_by_seed, paired_counts, wilson_interval

    by_arm = {c["config"]: c for c in cells if c["env_id"] == plan.task}
    seeds = set(plan.seed_list)
    for arm in plan.arms:
        have = {e["seed"] for e in by_arm.get(arm, {}).get("per_episode", [])}
        if have != seeds:
            raise ValueError(f"arm {arm!r} has {len(have & seeds)} of the plan's {len(seeds)} episodes"
                             + (f" and {len(have - seeds)} outside it" if have - seeds else ""))
    rows = {arm: {"successes": by_arm[arm]["successes"], "episodes": by_arm[arm]["episodes"],
                  "wilson95": wilson_interval(by_arm[arm]["successes"], by_arm[arm]["episodes"])}
            for arm in plan.arms}
    raw, paired = {}, {}
    for arm in plan.comparisons:
        a, b = paired_by_seed(by_arm[arm], by_arm[plan.baseline])
        paired[arm] = paired_counts(a, b)
        raw[arm] = mcnemar_exact(a, b)
    adjusted = holm(raw)
    verdicts = {arm: ("better" if paired[arm][0] > paired[arm][1] else "worse") if adjusted[arm] < plan.alpha
                else "no significant difference" for arm in plan.comparisons}
    result = {"plan": asdict(plan), "arms": rows,
              "comparisons": {arm: {"wins": paired[arm][0], "losses": paired[arm][1], "p": raw[arm],
                                    "p_holm": adjusted[arm], "verdict": verdicts[arm]} for arm in plan.comparisons}}
    n = len(seeds)
    lines = [f"Pre-registered: `{plan.name}`, code {plan.code_commit}, {plan.task}, seeds {plan.seeds[0]}.."
             f"{plan.seeds[1]} (n = {n} per arm), endpoint {plan.endpoint}, exact McNemar paired by seed, Holm over "
             f"{len(plan.comparisons)} comparisons at alpha = {plan.alpha}.", "",
             f"| arm | success [Wilson 95%] (k/n) | vs {plan.baseline}: +wins / -losses | p | p (Holm) | verdict |",
             "|---|---|---|---|---|---|"]
    for arm in plan.arms:
        r = rows[arm]
        if arm in plan.comparisons:
            c = result["comparisons"][arm]
            tail = f"+{c['wins']} / -{c['losses']} | {c['p']:.4f} | {c['p_holm']:.4f} | {c['verdict']}"
        else:
            tail = "- | - | - | " + ("baseline" if arm == plan.baseline else "not in the family")
        lines.append(f"| {arm} | {format_rate(r['successes'], r['episodes'])} | {tail} |")
    # how the episodes that did not succeed ended, per arm: descriptive, outside the tested family
    modes = sorted({e.get("failure") or "?" for arm in plan.arms for e in by_arm[arm]["per_episode"]
                    if not e["success"]})
    if modes:
        counts = {arm: Counter(e.get("failure") or "?" for e in by_arm[arm]["per_episode"] if not e["success"])
                  for arm in plan.arms}
        result["failures"] = {arm: dict(counts[arm]) for arm in plan.arms}
        lines += ["", "Failure modes (episodes per arm; descriptive, not tested):", "",
                  "| arm | " + " | ".join(modes) + " |", "|---" * (len(modes) + 1) + "|"]
        lines += [f"| {arm} | " + " | ".join(str(counts[arm][m]) for m in modes) + " |" for arm in plan.arms]
    return result, "\n".join(lines)


@dataclass
class ConfirmArgs(ExperimentArgs):
    """Flags of ``dt-gym exp confirm`` (the plan fixes everything else)."""

    out: str = "auto"  # output directory ("auto": docs/results/confirm_<plan name>)
    prereg: str = ""  # the preregistration file (docs/preregistration/<name>.md)
    analyse_only: bool = False  # only analyse the cells already run (refused unless every arm is complete)

    def __post_init__(self):
        super().__post_init__()
        if not self.prereg:
            raise ValueError("--prereg names the preregistration file")


def main(argv: list[str] | None = None) -> int:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.episode_job import checkpoint_digests
    from dt_gym.experiments.refiner_sweep import _run_group, cells_from_store

    args = parse_experiment_args(ConfirmArgs, argv, "dt-gym exp confirm", __doc__.split("\n")[0])
    plan = read_preregistration(args.prereg)
    out = Path(f"docs/results/confirm_{plan.name}" if args.out == "auto" else args.out)
    bundle = resolve_bundle(plan.bundle or None)
    output = ExperimentOutput(out, "confirm")
    store = output.store({"plan": asdict(plan), "checkpoints": checkpoint_digests(bundle)})
    if not args.analyse_only:
        check_code_commit(plan.code_commit)
        for arm in plan.arms:
            ran = _run_group(store, bundle, plan.task, arm, plan.seed_list, 1)
            print(f"{plan.task} {arm}: {ran} episodes run now", flush=True)
    result, md = analyse(plan, cells_from_store(store, seeds=plan.seed_list))
    output.write(result, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="confirm"))
