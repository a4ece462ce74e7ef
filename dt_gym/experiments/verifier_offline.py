"""``dt-gym exp verifier-offline``: does a learned same-state verifier pick better candidates than the cheap scores?

    dt-gym exp verifier-offline --labels runs/labels/open_drawer_train \\
        --val-labels runs/labels/open_drawer_val runs/labels/open_drawer_val_t0 --out runs/verifier_offline

On the validation decisions of counterfactual candidate labels (:mod:`dt_gym.experiments.candidate_labels`:
every candidate continued ``R`` times from the saved state), each scorer picks one candidate per decision and is
credited with that candidate's estimated success. Compared: the proposal, a random candidate, world-model
consensus, the value head, the expert's chunk as a reference (:mod:`dt_gym.evaluation.expert_distance`), the
verifier (:mod:`dt_gym.models.world_models.verifier`, trained on the *training* label episodes, its checkpoint
chosen on a held-out slice of them; the ``repeats`` fits on all of them as an ensemble) and consensus + verifier
weighed as ``RefinerConfig(w_consensus=1, w_verifier=w_verifier_matched)`` does, against the luck-corrected
split-sample ceiling. The learning curve retrains the verifier on fractions of the training episodes
(``repeats`` subsets each), so the label budget is sized by data, not a guess.

Cells (one per scorer set / verifier fit) hold every validation decision's pick; ``verifier_offline.json``
stacks them with each decision's ``(N, R)`` outcomes, so the tables regenerate from it
(:func:`tables_from_data`).
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, apply_threads, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.models.world_models.verifier import standardize

__all__ = ["VerifierOfflineArgs", "baseline_scores", "rank_agreement", "tables_from_data", "main"]


@dataclass
class VerifierOfflineArgs(ExperimentArgs):
    """Flags of ``dt-gym exp verifier-offline`` (``--episodes`` / ``--seed`` are unused: the label stores are the
    episodes)."""

    out: str = "runs/verifier_offline"  # output directory: cells/, verifier_offline.json, .md and .png
    labels: tuple[str, ...] = ("runs/labels/open_drawer_train",)  # training label stores (label seeds)
    val_labels: tuple[str, ...] = ("runs/labels/open_drawer_val", "runs/labels/open_drawer_val_t0")  # reported only
    world_model: str = ""  # world-model checkpoint ("": the shipped bundle's)
    decision_step: int = 0  # the decisions compared (t; the chunk effect is at t = 0)
    fractions: tuple[float, ...] = (0.25, 0.5, 1.0)  # learning curve: fractions of the training episodes
    repeats: int = 3  # verifier fits (episode subsets and initialisations) per fraction
    losses: tuple[str, ...] = ("listwise", "pairwise")  # ranking losses compared
    steps: int = 2000  # optimizer steps per fit
    reference_labels: tuple[str, ...] = ()  # label-references stores: also fit verifiers to the expert's ranking
    reference_target: str = "expert_trajectory"  # which expert distance (expert_trajectory | expert_action)
    reference_temperature: float = 0.01  # its softmax temperature (metres for expert_trajectory)
    reference_fractions: tuple[float, ...] = (0.125, 0.25, 0.5, 1.0)  # learning curve over the reference labels

    def __post_init__(self):
        super().__post_init__()
        if self.repeats < 1 or self.steps < 1:
            raise ValueError(f"repeats and steps must be >= 1, got {self.repeats}, {self.steps}")
        bad = [f for f in (*self.fractions, *self.reference_fractions) if not 0 < f <= 1]
        if bad:
            raise ValueError(f"fractions must be in (0, 1], got {bad}")
        if self.reference_target not in ("expert_trajectory", "expert_action"):
            raise ValueError(f"reference_target must be expert_trajectory or expert_action, got "
                             f"{self.reference_target!r}")
        bad = [loss for loss in self.losses if loss not in ("listwise", "pairwise")]
        if bad:
            raise ValueError(f"losses must be listwise or pairwise, got {bad}")


def baseline_scores(val: dict, task: str, normalizer) -> dict[str, np.ndarray]:
    """``(D, N)`` scores of the cheap scorers on the validation decisions (``-inf`` nowhere; the value head's
    only where the labels have values)."""
    from tqdm.auto import tqdm

    from dt_gym.evaluation.expert_distance import expert_distance_scores, expert_reference, reference_env
    from dt_gym.refine.score import consensus

    D, N = val["p_hat"].shape
    out = {"proposal": np.tile(np.r_[1.0, np.zeros(N - 1)], (D, 1)),
           "consensus": consensus(torch.as_tensor(val["predicted"], dtype=torch.float32)).numpy()}
    if np.isfinite(val["value"]).all():
        out["value"] = val["value"].astype(np.float64)
    rows = {"expert_action": [], "expert_trajectory": []}
    env = reference_env(task)  # one env re-creates every decision
    try:
        for i in tqdm(range(D), desc="expert references", unit="decision"):
            ref = expert_reference(env, int(val["seed"][i]), val["state"][i], val["candidates"].shape[2])
            for k, v in expert_distance_scores(val["candidates"][i], val["predicted"][i], ref, normalizer).items():
                rows[k].append(v)
    finally:
        env.close()
    out.update({k: np.stack(v) for k, v in rows.items()})
    return out


def _subset(data: dict, fraction: float, repeat: int) -> dict:
    """The decisions of ``round(fraction * episodes)`` training episodes (at least 2), drawn by ``repeat``."""
    episodes = np.unique(data["episode"])
    k = max(2, int(round(fraction * len(episodes))))
    keep = np.random.default_rng(1000 + repeat).choice(episodes, min(k, len(episodes)), replace=False)
    sel = np.isin(data["episode"], keep)
    return {n: v[sel] for n, v in data.items()}


def _fit(data: dict, name: str, features, fraction: float, repeat: int, cfg) -> dict:
    """One verifier fit on ``fraction`` of ``data``'s episodes (drawn by ``repeat``; its checkpoint chosen on a
    held-out slice of them): its ``(D_val, N)`` validation scores. ``features(name)``: the ``(D, N, F)`` features of
    the label set ``name`` (``"val"`` for the validation decisions), computed once."""
    from dt_gym.experiments import train_verifier as training

    x, x_val = features(name), features("val")

    sub = _subset(data, fraction, repeat)
    fit_part, sel = training.split_episodes(sub, cfg.select_fraction, repeat)
    index = {e: i for i, e in enumerate(data["episode"])}  # one decision per episode at one decision step

    def rows(d):
        return torch.as_tensor([index[e] for e in d["episode"]])

    head, _ = training.fit_verifier(x[rows(fit_part)], torch.as_tensor(fit_part["p_hat"]), cfg,
                                    (x[rows(sel)], sel) if sel is not None else None, progress=False)
    out = {"labels": cfg.target, "loss": cfg.loss, "fraction": fraction, "repeat": repeat,
           "train_episodes": int(len(np.unique(sub["episode"]))), "fit_decisions": int(len(fit_part["p_hat"]))}
    with torch.no_grad():
        out["scores"] = head(x_val).numpy().round(6).tolist()
        if f"ref_{cfg.target}" in data:  # does it reproduce the expert's ranking on the decisions it fitted?
            out["fit_rank_agreement"] = rank_agreement(head(x[rows(fit_part)]).numpy(),
                                                       fit_part[f"ref_{cfg.target}"])
            if sel is not None:
                out["select_rank_agreement"] = rank_agreement(head(x[rows(sel)]).numpy(), sel[f"ref_{cfg.target}"])
    return out


def rank_agreement(a, b) -> float:
    """The mean over decisions of the Spearman correlation of two ``(D, N)`` score arrays' within-decision
    rankings (1: the same order; 0: unrelated)."""
    from scipy.stats import rankdata

    ra, rb = rankdata(np.asarray(a), axis=1), rankdata(np.asarray(b), axis=1)
    ra, rb = ra - ra.mean(1, keepdims=True), rb - rb.mean(1, keepdims=True)
    den = np.sqrt((ra ** 2).sum(1) * (rb ** 2).sum(1))
    return float(np.mean(np.where(den > 0, (ra * rb).sum(1) / np.where(den > 0, den, 1), 0.0)))


def _store_digest(data: dict) -> str:
    return hashlib.sha256(np.ascontiguousarray(np.sort(data["seed"])).tobytes()).hexdigest()[:12]


def tables_from_data(data: dict) -> tuple[list[dict], list[dict], str]:
    """``(scorer rows, curve rows, markdown)`` from ``verifier_offline.json``'s ``decisions`` (each with its
    ``outcomes``) and ``picks`` / ``scores`` / ``curve`` (the table a test recomputes from the committed file)."""
    from dt_gym.evaluation.headroom_stats import decision_stats
    from dt_gym.models.world_models.verifier import pairwise_accuracy

    outcomes = [np.asarray(d["outcomes"], bool) for d in data["decisions"]]
    p = np.stack([o.mean(1) for o in outcomes])
    stats = [decision_stats(o) for o in outcomes]
    random = float(np.mean([s["random"] for s in stats]))
    ceiling = float(np.mean([s["split_ceiling"] for s in stats]))

    def share(top1: float) -> float:
        return (top1 - random) / (ceiling - random) if ceiling > random else float("nan")

    rows = [{"scorer": "random candidate", "top1": random}]
    for name, picks in data["picks"].items():
        top1 = float(p[np.arange(len(p)), np.asarray(picks)].mean())
        row = {"scorer": name, "top1": top1}
        if name in data.get("scores", {}):
            row["pairwise_accuracy"], row["pairs"] = pairwise_accuracy(
                torch.as_tensor(data["scores"][name]), torch.as_tensor(p), 0.5)
            if "expert_trajectory" in data["scores"]:
                row["expert_agreement"] = rank_agreement(data["scores"][name], data["scores"]["expert_trajectory"])
        rows.append(row)
    rows.append({"scorer": "split-sample ceiling", "top1": ceiling})
    # paired bootstrap over decisions: each scorer's top-1 minus consensus's, on the same resampled decisions
    boot = np.random.default_rng(0).integers(0, len(p), (2000, len(p)))
    ref = p[np.arange(len(p)), np.asarray(data["picks"]["consensus"])] if "consensus" in data["picks"] else None
    for r in rows:
        r["gap_share"] = share(r["top1"])
        if ref is not None and r["scorer"] in data["picks"] and r["scorer"] != "consensus":
            d = p[np.arange(len(p)), np.asarray(data["picks"][r["scorer"]])] - ref
            lo, hi = np.percentile(d[boot].mean(1), [2.5, 97.5])
            r["vs_consensus"] = (float(d.mean()), float(lo), float(hi))
    lines = [f"{len(p)} validation decisions at t = {data['decisions'][0]['t']}, {outcomes[0].shape[0]} candidates x "
             f"{outcomes[0].shape[1]} continuations each. Top-1: the mean estimated success of the candidate a scorer "
             "picks; gap share: (top-1 - random) / (ceiling - random); pairwise accuracy over within-decision pairs "
             "whose estimated success differs by >= 0.5; vs consensus: the mean paired difference in points with a "
             "95% bootstrap interval over decisions; expert rank agreement: the mean within-decision Spearman "
             "correlation with the expert_trajectory scores.", "",
             "| scorer | top-1 estimated success | gap share | vs consensus [95% CI] | pairwise accuracy (pairs) | "
             "expert rank agreement |", "|---|---|---|---|---|---|"]
    for r in rows:
        pa = f"{r['pairwise_accuracy']:.3f} ({r['pairs']})" if "pairs" in r else "-"
        vs = "{:+.1f} [{:+.1f}, {:+.1f}]".format(*(100 * x for x in r["vs_consensus"])) if "vs_consensus" in r else "-"
        ea = f"{r['expert_agreement']:.2f}" if "expert_agreement" in r else "-"
        lines.append(f"| {r['scorer']} | {100 * r['top1']:.1f}% | {100 * r['gap_share']:.0f}% | {vs} | {pa} | {ea} |")
    curve = []
    for c in data.get("curve", []):
        top1 = [float(p[np.arange(len(p)), np.asarray(k)].mean()) for k in c["picks"]]
        curve.append({"labels": c.get("labels", "success"), "loss": c["loss"], "fraction": c["fraction"],
                      "train_episodes": c["train_episodes"], "fit_rank_agreement": c.get("fit_rank_agreement"),
                      "top1_mean": float(np.mean(top1)), "top1_min": min(top1), "top1_max": max(top1),
                      "fits": len(top1)})
    if curve:
        lines += ["", "Learning curve (fits on subsets of the training decisions; expert rank agreement on the "
                  "decisions each fit was trained on, where its labels are the expert's):", "",
                  "| labels | loss | training decisions | top-1 mean [min, max] over fits | gap share (mean) | "
                  "fitted expert rank agreement (mean) |", "|---|---|---|---|---|---|"]
        for c in curve:
            fa = "-" if c["fit_rank_agreement"] is None else f"{np.mean(c['fit_rank_agreement']):.2f}"
            lines.append(f"| {c['labels']} | {c['loss']} | {c['train_episodes']} | {100 * c['top1_mean']:.1f}% "
                         f"[{100 * c['top1_min']:.1f}, {100 * c['top1_max']:.1f}] ({c['fits']} fits) | "
                         f"{100 * share(c['top1_mean']):.0f}% | {fa} |")
    return rows, curve, "\n".join(lines)


def _figure(curve: list[dict], rows: list[dict]):
    def draw(path):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for labels, loss in dict.fromkeys((c["labels"], c["loss"]) for c in curve):
            cs = [c for c in curve if (c["labels"], c["loss"]) == (labels, loss)]
            x = [c["train_episodes"] for c in cs]
            ax.errorbar(x, [100 * c["top1_mean"] for c in cs],
                        yerr=[[100 * (c["top1_mean"] - c["top1_min"]) for c in cs],
                              [100 * (c["top1_max"] - c["top1_mean"]) for c in cs]], marker="o", capsize=3,
                        label=f"verifier ({labels} labels, {loss})")
        for r, style in zip([r for r in rows if r["scorer"] in ("random candidate", "consensus",
                                                                 "split-sample ceiling", "expert_trajectory")],
                            (":", "--", "-", "-.")):
            ax.axhline(100 * r["top1"], ls=style, color="gray", lw=1)
            ax.text(0.01, 100 * r["top1"], r["scorer"], transform=ax.get_yaxis_transform(), fontsize=7,
                    va="bottom", color="dimgray")
        ax.set_xscale("log")
        ax.set_xlabel("training decisions (t = 0, one per episode)")
        ax.set_ylabel("top-1 estimated success on validation decisions (%)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)

    return draw


def main(argv: list[str] | None = None) -> int:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.experiments import train_verifier as training
    from dt_gym.models.world_models import load_world_model
    from dt_gym.models.world_models.verifier import world_model_digest

    args = parse_experiment_args(VerifierOfflineArgs, argv, "dt-gym exp verifier-offline", __doc__.split("\n")[0])
    apply_threads(args.threads)
    wm_dir = args.world_model or resolve_bundle().require("world_model", "verifier-offline")
    wm = load_world_model(wm_dir).eval()
    t = (args.decision_step,)
    train, val = training.load_decisions(list(args.labels), t), training.load_decisions(list(args.val_labels), t)
    task = _task_of(args.labels)
    output = ExperimentOutput(args.out, "verifier_offline")
    # the label sets are part of each cell's key, not of the store's settings: a rerun after more labels came in
    # keeps the baselines of the same validation set and adds the new fits
    store = output.store({"world_model": world_model_digest(wm_dir), "decision_step": args.decision_step,
                          "steps": args.steps, "task": task})
    tv, vv = _store_digest(train), _store_digest(val)
    base = store.run(f"baselines-{vv}", lambda: ({"scores": {k: v.round(6).tolist() for k, v in
                                                        baseline_scores(val, task, wm.normalizer).items()}}, None))
    scores = {k: np.asarray(v) for k, v in (base or {"scores": {}})["scores"].items()}
    sets = [("success", train, tv, args.fractions)]
    if args.reference_labels:
        ref = training.load_decisions(list(args.reference_labels), t, args.reference_target,
                                      args.reference_temperature)
        sets.append((args.reference_target, ref, _store_digest(ref), args.reference_fractions))
    label_sets = {"val": val, **{target: data for target, data, _, _ in sets}}
    # features only when a fit has to run (a rerun whose cells are all stored encodes nothing)
    features = functools.cache(lambda name: training.decision_features(wm, label_sets[name]))
    curve, full = [], {}
    for target, data_, digest, fractions in sets:
        for loss in args.losses:
            for fraction in fractions:
                fits = []
                for r in range(args.repeats):
                    cfg = training.VerifierTrainConfig(steps=args.steps, loss=loss, decisions_at=t, seed=r,
                                                       target=target,
                                                       reference_temperature=args.reference_temperature)
                    work = functools.partial(_fit, data_, target, features, fraction, r, cfg)
                    fits.append(store.run(f"{target}-{loss}-f{fraction:g}-r{r}-{digest}-{vv}",
                                          lambda work=work: (work(), None)))
                if base is None or any(f is None for f in fits):
                    raise RuntimeError(f"{args.out}: another process is computing some of these cells; rerun when "
                                       f"it has finished (its cells are then reused)")
                agree = [f["fit_rank_agreement"] for f in fits if "fit_rank_agreement" in f]
                curve.append({"labels": target, "loss": loss, "fraction": fraction,
                              "train_episodes": fits[0]["train_episodes"],
                              **({"fit_rank_agreement": agree} if agree else {}),
                              "picks": [np.asarray(f["scores"]).argmax(1).tolist() for f in fits]})
                if fraction == max(fractions):  # the scorer: the fits on the most data, as an ensemble
                    # what VerifierEnsemble computes: the mean of the members' standardized scores
                    full[(target, loss)] = np.mean([standardize(torch.as_tensor(f["scores"])).numpy()
                                                    for f in fits], 0)
    # what RefinerConfig(w_consensus=1, w_verifier=w) computes with the ensemble (train-verifier's
    # w_verifier_matched, from the training decisions only)
    w = training.matched_weight(train)
    for (target, loss), sc in full.items():
        name = f"verifier ({loss}" + ("" if target == "success" else f", {target} labels")
        scores[f"{name}, {args.repeats}-member ensemble)"] = sc
        scores[f"consensus + {w:.3g} x {name})"] = scores["consensus"] + w * sc
    data = {"args": args.to_dict(), "task": task, "world_model": str(wm_dir), "w_verifier_matched": w,
            "train_episodes": int(len(np.unique(train["episode"]))),
            "decisions": [{"seed": int(s), "t": int(tt), "outcomes": o.astype(int).tolist()}
                          for s, tt, o in zip(val["seed"], val["t"], val["outcomes"])],
            "picks": {k: v.argmax(1).tolist() for k, v in scores.items()},
            "scores": {k: np.asarray(v).round(6).tolist() for k, v in scores.items() if k != "proposal"},
            "curve": curve}
    rows, curve_rows, md = tables_from_data(data)
    output.write(data, md, _figure(curve_rows, rows))
    print(md)
    return 0


def _task_of(stores) -> str:
    tasks = {json.loads((Path(s) / "store.json").read_text())["settings"]["task"] for s in stores}
    if len(tasks) != 1:
        raise ValueError(f"labels: the training stores must label one task, got {sorted(tasks)}")
    return tasks.pop()


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="verifier-offline"))
