"""Score candidate sets offline: which scorer (and weights, rule) would have picked chunks that succeed?

    dt-gym exp rescore --runs runs/headroom/open_policy runs/headroom/close_policy --out runs/rescore

Reads the ``decisions.npz`` the headroom diagnostic saved (:mod:`dt_gym.experiments.headroom`: per decision the
candidates, their world-model predictions and value estimates, the plan, the previous action and chunk remainder,
and whether each candidate succeeded when executed and continued by the unrefined policy), scores every decision
with each configuration of a grid (score weights x acceptance rule), and reports P(the picked candidate succeeds)
per configuration next to P(proposal) and P(best). It costs no simulation, so weights can be swept widely before
the few promising ones are run closed loop on validation seeds. One cell per input (its directory name and the
digest of its ``decisions.npz``); writes ``rescore.json`` (``{"args", "rows"}``) and ``rescore.md``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main

__all__ = ["RescoreArgs", "rescore", "grid", "config_of", "to_markdown", "main"]


def grid() -> list[dict]:
    """The configurations compared: each score alone, weighted sums, executed-steps-only scoring and the margin
    rule. Each is ``{"name", **RefinerConfig field changes on a base that scores nothing}``."""
    configs = [{"name": "proposal"}, {"name": "paper", **_PAPER}]
    for w_cons, w_coh, w_val in itertools.product((0.0, 1.0), (0.0, 0.05, 0.2), (0.0, 0.01, 0.05)):
        if w_cons == w_coh == w_val == 0:
            continue
        configs.append({"name": f"cons{w_cons:g}_coh{w_coh:g}_val{w_val:g}", "w_consensus": w_cons,
                        "w_coherence": w_coh, "w_value": w_val})
    configs.append({"name": "value1", "w_value": 1.0})
    configs.append({"name": "cons1_exec8", "w_consensus": 1.0, "score_steps": 8})
    for lam in (0.25, 1.0):
        configs.append({"name": f"plan{lam:g}_cons1", "lam": lam, "w_consensus": 1.0})
    for margin in (0.002, 0.005, 0.01):
        configs.append({"name": f"cons1_margin{margin:g}", "w_consensus": 1.0, "rule": "margin", "margin": margin})
    return configs


_PAPER = {"lam": 0.5, "eta": 1e-3}
_NOTHING = {"lam": 0.0, "eta": 0.0, "w_consensus": 0.0, "w_coherence": 0.0, "w_value": 0.0, "score_steps": 0,
            "rule": "argmax", "margin": 0.0}


def config_of(entry: dict):
    """The :class:`~dt_gym.refine.config.RefinerConfig` a :func:`grid` entry names."""
    from dt_gym.refine.config import RefinerConfig

    return RefinerConfig.paper().replace(**{**_NOTHING, **{k: v for k, v in entry.items() if k != "name"}})


def _pick(d: dict, cfg) -> int:
    """The candidate ``cfg`` picks at one saved decision (-1: it needs value estimates the run lacks)."""
    from dt_gym.refine.score import weighted_scores
    from dt_gym.refine.select import select

    t = {k: torch.as_tensor(d[k])[None] for k in ("candidates", "predicted", "plan", "prev", "prev_valid",
                                                    "remainder", "remainder_mask", "value")}
    if cfg.w_value > 0 and not torch.isfinite(t["value"]).all():
        return -1
    terms = weighted_scores(cfg, t["candidates"].float(), t["predicted"].float(), t["plan"].float(),
                            t["prev"].float(), t["prev_valid"].bool(), t["remainder"].float(),
                            t["remainder_mask"].bool(), t["value"].float())
    return int(select(terms["scores"], cfg.rule, cfg.margin)[0])


def rescore(dirs: list[str], configs: list[dict] | None = None) -> list[dict]:
    """``[{name, run, decisions, picked_success_rate, left_proposal, proposal_rate, best_rate}]`` per configuration
    and run, scoring each saved decision exactly as :class:`~dt_gym.refine.refiner.TrajectoryRefiner` would
    (:func:`dt_gym.refine.score.weighted_scores`, :func:`dt_gym.refine.select.select`)."""
    rows = []
    for run in dirs:
        path = Path(run) / "decisions.npz"
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not found (run dt-gym exp headroom with --out {run} first)")
        data = np.load(path)
        n = len(data["outcomes"])
        decisions = [{k: data[k][i] for k in data.files} for i in range(n)]
        outcomes = data["outcomes"].astype(bool)
        for entry in configs or grid():
            if entry["name"] == "proposal":
                picks = np.zeros(n, int)
            else:
                cfg = config_of(entry)
                picks = np.array([_pick(d, cfg) for d in decisions])
                if (picks < 0).any():
                    continue  # a value-weighted entry on a run without a value head
            rows.append({"name": entry["name"], "run": str(run), "decisions": n,
                         "picked_success_rate": float(outcomes[np.arange(n), picks].mean()),
                         "left_proposal": float((picks != 0).mean()),
                         "proposal_rate": float(outcomes[:, 0].mean()), "best_rate": float(outcomes.any(1).mean())})
    return rows


def to_markdown(rows: list[dict]) -> str:
    """One row per configuration, one column per run (P(picked succeeds), decisions in the header), the mean over
    the runs that have the configuration and how often it left the proposal."""
    names = list(dict.fromkeys(r["name"] for r in rows))
    runs = list(dict.fromkeys(r["run"] for r in rows))
    n = {r["run"]: r["decisions"] for r in rows}
    lines = ["| config | " + " | ".join(f"{Path(r).name} (n={n[r]})" for r in runs) + " | mean | left proposal |",
             "|" + "---|" * (len(runs) + 3)]
    for name in names:
        cells = {r["run"]: r for r in rows if r["name"] == name}
        have = list(cells.values())
        lines.append(f"| {name} | " + " | ".join(f"{100 * cells[r]['picked_success_rate']:.0f}%" if r in cells
                                                 else "-" for r in runs)
                     + f" | {100 * np.mean([c['picked_success_rate'] for c in have]):.1f}% | "
                     + f"{100 * np.mean([c['left_proposal'] for c in have]):.0f}% |")
    return "\n".join(lines)


@dataclass
class RescoreArgs(ExperimentArgs):
    """Flags of ``dt-gym exp rescore``."""

    out: str = "runs/rescore"  # output directory: cells/, rescore.json and .md
    runs: tuple[str, ...] = ()  # headroom output directories (each with its decisions.npz)

    def __post_init__(self):
        super().__post_init__()
        if not self.runs:
            raise ValueError("runs must name at least one headroom output directory (--runs DIR ...)")


def _cell_key(run: str) -> str:
    """A run's cell: its directory name and the digest of its ``decisions.npz``, so a re-made file is rescored."""
    import hashlib
    import re

    path = Path(run) / "decisions.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (run dt-gym exp headroom with --out {run} first)")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return f"{re.sub(r'[^A-Za-z0-9_.=+-]', '_', Path(run).resolve().name)}-{digest}"


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(RescoreArgs, argv, "dt-gym exp rescore", __doc__.split("\n")[0])
    output = ExperimentOutput(args.out, "rescore")
    store = output.store({"grid": [e["name"] for e in grid()]})
    rows = []
    for run in args.runs:
        cell = store.run(_cell_key(run), lambda run=run: ({"rows": rescore([run])}, None))
        if cell is not None:
            rows += cell["rows"]
    md = to_markdown(rows)
    output.write({"args": args.to_dict(), "rows": rows}, md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="rescore"))
