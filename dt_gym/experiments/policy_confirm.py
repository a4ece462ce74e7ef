"""A pre-registered comparison of policy checkpoints on several tasks, paired by seed: is a retrained policy better
than the shipped one, and worse nowhere?

    dt-gym exp confirm-policies --prereg docs/preregistration/dagger_traj_policy.md
    dt-gym exp confirm-policies --prereg docs/preregistration/dagger_traj_policy.md --analyse-only

The plan is the first fenced ``json`` block of the markdown file (the prose around it gives the hypothesis, the
candidate's recipe and the power)::

    {"name": "dagger_traj_policy", "code_commit": "a5547c6",
     "tasks": ["dt_gym/ArxLift-OpenDrawer-v0", ...], "primary": "dt_gym/ArxLift-OpenDrawer-v0",
     "arms": {"shipped": "dt_gym/assets/checkpoints/arx_lift/policy_traj", "dagger": "runs/.../policy"},
     "shipped_digest": "37734509da4398da", "baseline": "shipped", "variant": "traj", "seeds": [103600, 104099],
     "endpoint": "success", "test": "mcnemar_exact", "alpha": 0.05, "correction": "holm"}

Every arm runs, per task, ``dt-gym eval --env TASK --policy CHECKPOINT --variants VARIANT --episodes n --seed
FIRST --num-envs 1 --out RUNS/ARM/TASKNAME`` at the registered library code (refused otherwise); those cells are
keyed by the checkpoint's content, so a resume or a second process never mixes two checkpoints. The analysis takes
only the cells of each arm's own checkpoint (its digest, from the checkpoint when it is here), refuses an arm that
lacks a seed, checks the baseline's digest against the registered one, and gives per task k/n [Wilson 95%], the
paired wins / losses against the baseline, the exact McNemar p, Holm over every (task, comparison), the failure
modes and the decision the plan fixed: H1 holds if the primary task is better after Holm; the candidate replaces
the baseline only if H1 holds and no task is worse. It writes ``--out`` (default docs/results/<name>/): the
episodes (``cells/<arm>/<TASKNAME>/<seed>.json``), ``arms.json`` (per arm its checkpoint, digest and cell keys),
``confirm_policies.json`` and ``confirm_policies.md``; ``--analyse-only`` without the runs reads that directory back.

A run that outlives a session: ``--partial`` writes the episodes the runs hold so far (``cells/``, ``arms.json``
and ``partial.json`` with the counts; no analysis: a partial table decides nothing), to be committed; a later run
on a fresh machine first restores those committed episodes into its dt-gym eval stores (only for an arm whose
checkpoint here has the committed digest and the plan's cell key), so only the missing episodes run.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dt_gym.config_checks import check_numbers
from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.preregistered import check_code_commit, check_protocol, holm, read_plan
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.safe_io import atomic_write_text

__all__ = ["PolicyPlan", "read_policy_plan", "task_name", "collect_runs", "write_episodes", "read_episodes",
           "write_partial", "restore_runs", "analyse_policies", "main"]

NAME = "confirm_policies"


@dataclass
class PolicyPlan:
    """A policy comparison's plan (see the module docstring for the file format)."""

    name: str  # the study's name (its results directory by default)
    code_commit: str  # the commit whose library code runs every arm
    tasks: tuple[str, ...]  # env ids, each run by every arm on every seed
    primary: str  # the task of the primary hypothesis (one of tasks)
    arms: dict = field(default_factory=dict)  # {arm name: checkpoint directory}
    baseline: str = ""  # the arm every other arm is compared with
    variant: str = "traj"  # the policy variant of dt-gym eval every arm runs (unrefined: traj / action_only)
    seeds: tuple[int, int] = (0, 0)  # first and last episode seed, inclusive, per task
    shipped_digest: str = ""  # the baseline checkpoint's content digest at registration ("": not registered)
    endpoint: str = "success"  # the per-episode outcome (only "success" is defined)
    test: str = "mcnemar_exact"  # the paired test (only the exact McNemar test is defined)
    alpha: float = 0.05  # family-wise error rate
    correction: str = "holm"  # over every (task, compared arm) (only Holm is defined)

    def __post_init__(self):
        from dt_gym.variants import VARIANTS

        self.tasks, self.seeds, self.arms = tuple(self.tasks), tuple(self.seeds), dict(self.arms)
        check_numbers(self)
        who = f"plan {self.name!r}"
        if not self.tasks or self.primary not in self.tasks or len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"{who}: tasks must be distinct env ids and include the primary {self.primary!r}")
        if len(self.arms) < 2 or self.baseline not in self.arms:
            raise ValueError(f"{who}: arms must name >= 2 checkpoints, the baseline {self.baseline!r} among them")
        traj = [v for v, spec in VARIANTS.items() if spec.component == "policy_traj"]
        if self.variant not in traj:  # each arm's checkpoint is dt-gym eval's --policy, a trajectory-guided one
            raise ValueError(f"{who}: variant {self.variant!r} is not one of the trajectory-guided variants {traj}")
        check_protocol(self, who)

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds[0], self.seeds[1] + 1))

    @property
    def compared(self) -> list[str]:
        return [a for a in self.arms if a != self.baseline]


def read_policy_plan(path: str | Path) -> PolicyPlan:
    """The plan in the first fenced ``json`` block of the markdown file ``path`` (one error naming what is wrong)."""
    return read_plan(path, PolicyPlan)


def task_name(env_id: str) -> str:
    """``dt_gym/ArxLift-OpenDrawer-v0`` -> ``ArxLift-OpenDrawer``: a task's directory and table name (the id
    without its namespace and version)."""
    return re.sub(r"-v\d+$", "", env_id.split("/")[-1])


def _eval_argv(plan: PolicyPlan, arm: str, env_id: str, runs: Path, threads: int) -> list[str]:
    first, last = plan.seeds
    return ["--env", env_id, "--policy", plan.arms[arm], "--variants", plan.variant, "--episodes",
            str(last - first + 1), "--seed", str(first), "--num-envs", "1", "--threads", str(threads or 1),
            "--out", str(runs / arm / task_name(env_id))]


def _eval_args(plan: PolicyPlan, arm: str, env_id: str, runs: Path, threads: int):
    """The parsed ``dt-gym eval`` flags of the plan's argv for (arm, task)."""
    from dt_gym.cli_args import OneLineParser
    from dt_gym.evaluation import eval_cli

    parser = OneLineParser(prog="dt-gym eval")
    eval_cli.add_arguments(parser)
    return parser.parse_args(_eval_argv(plan, arm, env_id, runs, threads))


def _plan_job(plan: PolicyPlan, arm: str, env_id: str, runs: Path):
    """The dt-gym eval job the plan's own argv runs for (arm, task): built as ``dt-gym eval`` builds it, so its
    cell keys are the ones that run writes (while it runs, too: no results.json needed)."""
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation import eval_cli
    from dt_gym.evaluation.episode_job import job_for

    args = _eval_args(plan, arm, env_id, runs, 1)
    bundle = resolve_bundle(args.policy, args.action_only_policy, args.world_model, args.verifier)
    env_kwargs = eval_cli.camera_kwargs(bundle, env_id, args.env_kwargs, [plan.variant])
    return job_for(bundle, env_id, plan.variant, eval_cli.refiner_from_args(args), args.execute, env_kwargs,
                   device=args.device)


def collect_runs(plan: PolicyPlan, runs: Path) -> dict:
    """``{arm: {"checkpoint", "digest", "tasks": {env_id: {"key", "episodes": {seed: episode}}}}}`` from the
    dt-gym eval stores under ``runs``: per arm and task the plan's seeds that have a cell of the plan's own job
    (that arm's checkpoint, by its digest in the key), so far; none where an arm has not started. Completeness is
    :func:`analyse_policies`' check, so a run still going (``--partial``) is collected the same way."""
    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.variants import VARIANTS

    out = {}
    for arm, checkpoint in plan.arms.items():
        if not Path(checkpoint).is_dir():
            raise FileNotFoundError(f"arm {arm!r}: checkpoint {checkpoint} is not here")
        entry = {"checkpoint": checkpoint, "digest": None, "tasks": {}}
        for env_id in plan.tasks:
            job = _plan_job(plan, arm, env_id, runs)
            entry["digest"] = job.checkpoints[VARIANTS[plan.variant].component]["digest"]
            run_dir, episodes = runs / arm / task_name(env_id), {}
            if (run_dir / "cells").is_dir():
                store = CellStore(run_dir, {})
                for s in plan.seed_list:
                    if store.has(job.cell(s)):
                        cell = store.get(job.cell(s))
                        episodes[s] = {**cell["episode"], "code": cell.get("code", "")}
            entry["tasks"][env_id] = {"key": job.key(), "episodes": episodes}
        out[arm] = entry
    return out


def write_episodes(collected: dict, out: Path, seeds: list[int]) -> None:
    """The plan's episodes of every arm and task under ``out/cells/<arm>/<TASKNAME>/`` plus ``out/arms.json``."""
    arms = {}
    for arm, entry in collected.items():
        arms[arm] = {"checkpoint": entry["checkpoint"], "digest": entry["digest"],
                     "keys": {t: v["key"] for t, v in entry["tasks"].items()}}
        for env_id, task in entry["tasks"].items():
            d = out / "cells" / arm / task_name(env_id)
            d.mkdir(parents=True, exist_ok=True)
            for s in seeds:
                if s in task["episodes"]:
                    atomic_write_text(d / f"{s}.json", json.dumps(task["episodes"][s], indent=1))
    atomic_write_text(out / "arms.json", json.dumps(arms, indent=1))


def read_episodes(out: Path) -> dict:
    """What :func:`write_episodes` wrote, in :func:`collect_runs`'s form."""
    arms = json.loads((out / "arms.json").read_text())
    collected = {}
    for arm, a in arms.items():
        tasks = {}
        for env_id, key in a["keys"].items():
            eps = [json.loads(p.read_text()) for p in (out / "cells" / arm / task_name(env_id)).glob("*.json")]
            tasks[env_id] = {"key": key, "episodes": {int(e["seed"]): e for e in eps}}
        collected[arm] = {"checkpoint": a["checkpoint"], "digest": a["digest"], "tasks": tasks}
    return collected


def write_partial(plan: PolicyPlan, runs: Path, out: Path) -> dict:
    """``--partial``: the episodes so far under ``out`` (as :func:`write_episodes`) and ``out/partial.json``
    (``{arm: {TASKNAME: episodes}}``); returns those counts."""
    collected = collect_runs(plan, runs)
    write_episodes(collected, out, plan.seed_list)
    counts = {arm: {task_name(t): len(v["episodes"]) for t, v in e["tasks"].items()} for arm, e in collected.items()}
    atomic_write_text(out / "partial.json", json.dumps({"seeds": list(plan.seeds), "episodes": counts}, indent=1))
    return counts


def restore_runs(plan: PolicyPlan, out: Path, runs: Path) -> int:
    """Put the episodes committed under ``out`` back into the arms' dt-gym eval stores under ``runs`` (where an
    arm's checkpoint here has the committed digest and the plan's job the committed cell key; other arms are left
    to run from scratch); returns how many cells were restored."""
    from dt_gym.experiments.cell_store import CellStore

    if not (out / "arms.json").is_file():
        return 0
    restored, committed = 0, read_episodes(out)
    for arm, entry in committed.items():
        if arm not in plan.arms or not Path(plan.arms[arm]).is_dir():
            continue
        for env_id, task in entry["tasks"].items():
            job = _plan_job(plan, arm, env_id, runs)
            if task["key"] != job.key():  # another checkpoint (its digest is in the key) or other settings
                continue
            store = CellStore(runs / arm / task_name(env_id), {})
            for s, ep in task["episodes"].items():
                if s in plan.seed_list and not store.has(job.cell(s)):
                    episode = {k: v for k, v in ep.items() if k != "code"}
                    store.put(job.cell(s), {"episode": episode, "code": ep.get("code", "")})
                    restored += 1
    return restored


def analyse_policies(plan: PolicyPlan, collected: dict) -> tuple[dict, str]:
    """``(result, markdown)`` of the plan on ``collected`` episodes; raises if an arm lacks a seed of a task or the
    baseline's checkpoint is not the registered one (a confirmatory table is complete or not reported)."""
    from dt_gym.evaluation.stats import format_rate, mcnemar_exact, wilson_interval

    seeds = plan.seed_list
    if set(collected) != set(plan.arms):
        raise ValueError(f"the run has arms {sorted(collected)}, the plan {sorted(plan.arms)}")
    if plan.shipped_digest and collected[plan.baseline]["digest"] != plan.shipped_digest:
        raise ValueError(f"baseline {plan.baseline!r} ran checkpoint {collected[plan.baseline]['digest']}, the plan "
                         f"registered {plan.shipped_digest}")
    outcome = {}
    for arm in plan.arms:
        for env_id in plan.tasks:
            eps = collected[arm]["tasks"].get(env_id, {}).get("episodes", {})
            missing = [s for s in seeds if s not in eps]
            if missing:
                raise ValueError(f"arm {arm!r} on {env_id} lacks {len(missing)} of the plan's {len(seeds)} seeds "
                                 f"(first: {missing[0]})")
            outcome[arm, env_id] = [bool(eps[s]["success"]) for s in seeds]
    raw = {}
    for env_id in plan.tasks:
        for arm in plan.compared:
            raw[f"{arm} @ {env_id}"] = mcnemar_exact(outcome[arm, env_id], outcome[plan.baseline, env_id])
    adjusted = holm(raw)
    result = {"plan": asdict(plan), "digests": {a: collected[a]["digest"] for a in plan.arms}, "tasks": {}}
    lines = [f"Pre-registered: `{plan.name}`, code {plan.code_commit}, variant `{plan.variant}`, seeds {seeds[0]}.."
             f"{seeds[-1]} (n = {len(seeds)} per task and arm), endpoint {plan.endpoint}, exact McNemar paired by "
             f"seed, Holm over {len(raw)} comparisons at alpha = {plan.alpha}.", "",
             "| task | arm | success [Wilson 95%] (k/n) | vs " + plan.baseline + ": +wins / -losses | p | p (Holm) "
             "| verdict |", "|---|---|---|---|---|---|---|"]
    for env_id in plan.tasks:
        base = outcome[plan.baseline, env_id]
        task = {}
        for arm in plan.arms:
            k, n = sum(outcome[arm, env_id]), len(seeds)
            row = {"successes": k, "episodes": n, "wilson95": wilson_interval(k, n)}
            tail = "- | - | - | baseline"
            if arm != plan.baseline:
                a = outcome[arm, env_id]
                wins = sum(x and not y for x, y in zip(a, base))
                losses = sum(y and not x for x, y in zip(a, base))
                name = f"{arm} @ {env_id}"
                verdict = (("better" if wins > losses else "worse") if adjusted[name] < plan.alpha
                           else "no significant difference")
                row.update(wins=wins, losses=losses, p=raw[name], p_holm=adjusted[name], verdict=verdict)
                tail = f"+{wins} / -{losses} | {_p(raw[name])} | {_p(adjusted[name])} | {verdict}"
            task[arm] = row
            lines.append(f"| {task_name(env_id)} | {arm} | {format_rate(k, n)} | {tail} |")
        result["tasks"][env_id] = task
    decisions = {}
    for arm in plan.compared:
        h1 = result["tasks"][plan.primary][arm]["verdict"] == "better"
        worse = [t for t in plan.tasks if result["tasks"][t][arm]["verdict"] == "worse"]
        decisions[arm] = {"h1": h1, "worse": worse, "replaces_baseline": h1 and not worse}
        lines += ["", f"`{arm}`: H1 ({task_name(plan.primary)} better after Holm) "
                  f"{'holds' if h1 else 'does not hold'}; worse on {', '.join(map(task_name, worse)) or 'no task'}; "
                  f"so it {'replaces' if h1 and not worse else 'does not replace'} `{plan.baseline}`."]
    result["decisions"] = decisions
    modes = sorted({e.get("failure") or "?" for arm in plan.arms for t in plan.tasks
                    for s, e in collected[arm]["tasks"][t]["episodes"].items() if s in set(seeds) and not e["success"]})
    if modes:  # how the episodes that failed ended: descriptive, outside the tested family
        lines += ["", "Failure modes (episodes; descriptive, not tested):", "",
                  "| task | arm | " + " | ".join(modes) + " |", "|---" * (len(modes) + 2) + "|"]
        for env_id in plan.tasks:
            for arm in plan.arms:
                eps = collected[arm]["tasks"][env_id]["episodes"]
                c = Counter(eps[s].get("failure") or "?" for s in seeds if not eps[s]["success"])
                result["tasks"][env_id][arm]["failures"] = dict(c)
                lines.append(f"| {task_name(env_id)} | {arm} | " + " | ".join(str(c[m]) for m in modes) + " |")
    return result, "\n".join(lines)


def _p(p: float) -> str:
    """A p-value for the table: four decimals, or two significant digits below 1e-4 (never a bare 0.0000)."""
    return f"{p:.4f}" if p >= 1e-4 else f"{p:.1e}"


@dataclass
class ConfirmPoliciesArgs(ExperimentArgs):
    """Flags of ``dt-gym exp confirm-policies`` (the plan fixes everything else)."""

    out: str = "auto"  # results directory ("auto": docs/results/<plan name>)
    prereg: str = ""  # the preregistration file (docs/preregistration/<name>.md)
    runs: str = "auto"  # where the arms' dt-gym eval outputs are ("auto": runs/<plan name>)
    analyse_only: bool = False  # analyse without running (the runs if here, else the results directory)
    partial: bool = False  # write the episodes so far (no analysis) to commit a run that has not finished
    threads: int = 1  # torch CPU threads of the evaluations

    def __post_init__(self):
        super().__post_init__()
        if not self.prereg:
            raise ValueError("--prereg names the preregistration file")


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(ConfirmPoliciesArgs, argv, "dt-gym exp confirm-policies", __doc__.split("\n")[0])
    plan = read_policy_plan(args.prereg)
    out = Path(f"docs/results/{plan.name}" if args.out == "auto" else args.out)
    runs = Path(f"runs/{plan.name}" if args.runs == "auto" else args.runs)
    if args.partial:
        counts = write_partial(plan, runs, out)
        done = sum(n for c in counts.values() for n in c.values())
        print(f"{done} of {len(plan.seed_list) * len(plan.tasks) * len(plan.arms)} episodes written to {out} "
              f"(partial: no analysis): {counts}")
        return 0
    if not args.analyse_only:
        from dt_gym.evaluation import eval_cli

        check_code_commit(plan.code_commit)
        missing = [f"{a} ({c})" for a, c in plan.arms.items() if not Path(c).is_dir()]
        if missing:
            raise FileNotFoundError(f"arms without their checkpoint here: {', '.join(missing)}")
        restored = restore_runs(plan, out, runs)
        if restored:
            print(f"restored {restored} committed episodes from {out} into {runs}", flush=True)
        for arm in plan.arms:
            for env_id in plan.tasks:
                print(f"{arm} on {env_id}:", flush=True)
                eval_cli.run(_eval_args(plan, arm, env_id, runs, args.threads))
    output = ExperimentOutput(out, NAME)
    if runs.is_dir() and all(Path(c).is_dir() for c in plan.arms.values()):
        collected = collect_runs(plan, runs)
        result, md = analyse_policies(plan, collected)  # complete before anything is written
        write_episodes(collected, out, plan.seed_list)
    else:
        result, md = analyse_policies(plan, read_episodes(out))
    output.write(result, md)
    (out / "partial.json").unlink(missing_ok=True)  # complete now
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name=NAME))
