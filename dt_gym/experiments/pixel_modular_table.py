"""The table of a ``dt-gym exp pixel-modular`` run (:mod:`dt_gym.experiments.pixel_modular`): each arm's success,
the camera policy paired by seed against the state policy with the true object state, failure modes, estimate
error. Apart from the experiment so that the results tests and the index read committed runs without it."""

from __future__ import annotations

import numpy as np

__all__ = ["ARMS", "table"]

ARMS = ("state_true", "modular")


def table(cells: list[dict]) -> tuple[str, dict]:
    """Markdown + JSON summary of the evaluation cells: each arm's success [Wilson 95%], the camera policy paired
    against the state policy with true object state (+wins / -losses, exact McNemar), failure modes, estimate
    error."""
    from dt_gym.evaluation.failures import format_failures
    from dt_gym.evaluation.stats import cell_summary, format_rate

    evals = [c for c in cells if c.get("kind") == "eval"]
    base = next((c for c in evals if c["arm"] == "state_true"), None)
    rows = ["| env | arm | success [Wilson 95%] (k/n) | vs state_true: +wins / -losses | McNemar p | "
            "estimate error at the first replan (cm, median) | failures |", "|---|---|---|---|---|---|---|"]
    summary = []
    for c in sorted(evals, key=lambda c: (ARMS.index(c["arm"]), c.get("control_rounds", 0), c.get("rounds", 0),
                                          c.get("fits", 1))):
        entry = {"arm": c["arm"], "rounds": c.get("rounds", 0), **({"fits": c["fits"]} if "fits" in c else {}),
                 **({"control_rounds": c["control_rounds"]} if "control_rounds" in c else {}),
                 **cell_summary(c, base if c is not base else None)}
        vs, p = "-", "-"
        if "mcnemar_p" in entry:
            vs, p = f"+{entry['wins']} / -{entry['losses']}", f"{entry['mcnemar_p']:.3g}"
        eps = c["per_episode"]
        err = f"{np.median([e['first_error_cm'] for e in eps]):.2f}" if "first_error_cm" in eps[0] else "-"
        if err != "-":
            entry["median_first_error_cm"] = float(err)
        name = c["arm"] if c["arm"] != "modular" else f"modular ({entry['rounds']} estimator rounds" + (
            f", ensemble of {c['fits']})" if "fits" in c else ")")
        if c.get("control_rounds"):  # the state policy after DAgger rounds on its own rollouts
            name += f" [state policy after {c['control_rounds']} DAgger rounds]"
        summary.append(entry)
        rows.append(f"| {c['env_id']} | {name} | {format_rate(entry['successes'], entry['n'])} | {vs} | {p} | {err} | "
                    f"{format_failures(entry['failures'])} |")
    return "\n".join(rows), {"arms": summary}
