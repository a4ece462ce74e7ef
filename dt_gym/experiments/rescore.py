"""Score candidate sets offline: which scorer (and weights, rule) would have picked chunks that succeed?

    python -m dt_gym.experiments.rescore runs/headroom/open_policy runs/headroom/close_policy --out runs/rescore

Reads the ``decisions.npz`` the headroom diagnostic saved (:mod:`dt_gym.experiments.headroom`: per decision the
candidates, their world-model predictions and value estimates, the plan, the previous action and chunk remainder,
and whether each candidate succeeded when executed and continued by the unrefined policy), scores every decision
with each configuration of a grid (score weights x acceptance rule), and reports P(the picked candidate succeeds)
per configuration next to P(proposal) and P(best). It costs no simulation, so weights can be swept widely before
the few promising ones are run closed loop on validation seeds.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
import torch

__all__ = ["rescore", "grid", "main"]


def grid() -> list[dict]:
    """The configurations compared: each score alone, pairs, and the margin rule on the promising ones."""
    configs = [{"name": "proposal"}, {"name": "paper", "lam": 0.5, "eta": 1e-3}]
    for w_cons, w_coh, w_val in itertools.product((0.0, 1.0), (0.0, 0.05, 0.2), (0.0, 0.01, 0.05)):
        if w_cons == w_coh == w_val == 0:
            continue
        configs.append({"name": f"cons{w_cons:g}_coh{w_coh:g}_val{w_val:g}", "w_consensus": w_cons,
                        "w_coherence": w_coh, "w_value": w_val})
    for lam in (0.25, 1.0):
        configs.append({"name": f"plan{lam:g}_cons1", "lam": lam, "eta": 0.0, "w_consensus": 1.0})
    for margin in (0.002, 0.005, 0.01):
        configs.append({"name": f"cons1_margin{margin:g}", "w_consensus": 1.0, "rule": "margin", "margin": margin})
    return configs


def _scores(d: dict, cfg: dict) -> torch.Tensor:
    from dt_gym.refine.score import coherence, consensus, smoothness, trajectory_agreement

    cand, pred = torch.as_tensor(d["candidates"])[None], torch.as_tensor(d["predicted"])[None]
    total = torch.zeros(cand.shape[:2])
    lam, eta = cfg.get("lam", 0.0), cfg.get("eta", 0.0)
    if lam:
        total += lam * trajectory_agreement(pred, torch.as_tensor(d["plan"])[None])
    if eta:
        prev = torch.as_tensor(d["prev"])[None].float()
        total += (1 - lam) * eta * smoothness(cand, prev, torch.as_tensor(d["prev_valid"])[None])
    if cfg.get("w_consensus"):
        total += cfg["w_consensus"] * consensus(pred)
    if cfg.get("w_coherence"):
        mask = torch.as_tensor(d["remainder_mask"])[None]
        total += cfg["w_coherence"] * coherence(cand, torch.as_tensor(d["remainder"])[None], mask)
    if cfg.get("w_value"):
        if not np.isfinite(d["value"]).all():
            return torch.full(cand.shape[:2], float("nan"))
        total += cfg["w_value"] * torch.as_tensor(d["value"])[None]
    return total


def rescore(dirs: list[str], configs: list[dict] | None = None) -> list[dict]:
    """``[{name, task, decisions, picked_success_rate, proposal_rate, best_rate}]`` per configuration and run."""
    from dt_gym.refine.select import select

    rows = []
    for run in dirs:
        data = np.load(Path(run) / "decisions.npz")
        n = len(data["outcomes"])
        decisions = [{k: data[k][i] for k in data.files} for i in range(n)]
        outcomes = data["outcomes"].astype(bool)
        for cfg in configs or grid():
            if cfg["name"] == "proposal":
                picks = np.zeros(n, int)
            else:
                picks = np.array([int(select(_scores(d, cfg), cfg.get("rule", "argmax"), cfg.get("margin", 0.0))[0])
                                  for d in decisions])
            rows.append({"name": cfg["name"], "run": str(run), "decisions": n,
                         "picked_success_rate": float(outcomes[np.arange(n), picks].mean()),
                         "left_proposal": float((picks != 0).mean()),
                         "proposal_rate": float(outcomes[:, 0].mean()), "best_rate": float(outcomes.any(1).mean())})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", help="headroom output directories (with decisions.npz)")
    p.add_argument("--out", default="runs/rescore")
    args = p.parse_args(argv)
    rows = rescore(args.runs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rescore.json").write_text(json.dumps(rows, indent=1))
    names = list(dict.fromkeys(r["name"] for r in rows))
    runs = list(dict.fromkeys(r["run"] for r in rows))
    lines = ["| config | " + " | ".join(Path(r).name for r in runs) + " | mean | left proposal |",
             "|" + "---|" * (len(runs) + 3)]
    for name in names:
        cells = [next(r for r in rows if r["name"] == name and r["run"] == run) for run in runs]
        lines.append(f"| {name} | " + " | ".join(f"{100 * c['picked_success_rate']:.0f}%" for c in cells)
                     + f" | {100 * np.mean([c['picked_success_rate'] for c in cells]):.1f}% | "
                     + f"{100 * np.mean([c['left_proposal'] for c in cells]):.0f}% |")
    md = "\n".join(lines)
    (out / "rescore.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
