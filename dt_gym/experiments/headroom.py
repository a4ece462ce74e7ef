"""Headroom: is a task's refinement limit the candidate set or the scorer?

    dt-gym exp headroom --task dt_gym/ArxLift-OpenDrawer-v0 --episodes 20 --seed 300000 \\
        --decisions 0 16 32 --source policy --candidates 16 --out runs/headroom/open_policy

The unrefined trajectory-guided policy runs each episode. At each decision step (a replanning step in
``--decisions``) the simulator state is saved and a candidate set is drawn around the policy's proposal (its
``--source``: fresh policy samples, AR(1) perturbations or re-noised chunks). Every candidate is then executed
from the saved state for ``execute`` steps, followed by the *unrefined* policy to the episode's end, and its
success recorded. The table reports, per decision step: P(proposal succeeds), P(some candidate succeeds),
P(a random candidate succeeds), and P(the candidate a scorer picks succeeds) for each score of
:mod:`dt_gym.refine.presets` on the same candidates, plus the oracle pick of the paper's objective.

Everything needed to re-score the candidates offline is saved (``decisions.npz``: candidates, world-model
predictions, plan, previous action and chunk remainder, value estimates, outcomes), so new scorers and weights
can be compared without re-running the simulator. Continuations use their own seeded noise, identical for every
candidate of a decision, so outcome differences come from the candidates. One resumable cell per episode seed in
``OUT/cells/`` (records + arrays); ``headroom.json``, ``.md`` and ``decisions.npz`` are rebuilt from them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from dt_gym.experiments.harness import ExperimentArgs, ExperimentOutput, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.safe_io import atomic_path

__all__ = ["HeadroomArgs", "run_headroom", "summarize", "main"]


def _continue(env, first: np.ndarray, t0: int, max_steps: int, execute: int, policy, seed: int,
              instruction: str) -> bool:
    """Execute ``first[:execute]`` from the env's current state, then the unrefined ``policy`` to the end."""
    t, obs = t0, None
    for h in range(execute):
        obs, _, term, _, info = env.step(first[h])
        t += 1
        if term or t >= max_steps:
            return bool(info["is_success"])
    policy.reset(seed=seed)
    while t < max_steps:
        action, _ = policy.predict(obs, instruction=instruction)
        obs, _, term, _, info = env.step(action)
        t += 1
        if term:
            return bool(info["is_success"])
    return False


def run_headroom(task: str, episodes: int, seed: int, decisions: list[int], source: str, num_candidates: int,
                 bundle=None, execute: int = 8, scorers: tuple[str, ...] | None = None, progress: bool = True,
                 max_steps: int | None = None) -> tuple[list[dict], dict]:
    """Returns ``(records, arrays)``: one record per decision reached, and the arrays ``decisions.npz`` holds
    (``max_steps``: a shorter episode limit than the task's, for quick checks)."""
    import gymnasium as gym
    from tqdm.auto import tqdm

    import dt_gym  # noqa: F401  (registers the ids)
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig, TrajectoryRefiner
    from dt_gym.refine.presets import available_scorers, scorer_config

    policy = DreamTrajectoryPolicy.from_bundle(bundle, "dt", execute=execute)  # loads the world model
    wm = policy.world_model
    runner = DreamTrajectoryPolicy(policy.model, execute=execute)  # the unrefined policy, same weights
    cont = DreamTrajectoryPolicy(policy.model, execute=execute)
    src = RefinerConfig.paper(source=source, num_candidates=num_candidates)
    src_refiner = TrajectoryRefiner(wm, src)
    names = [s for s in (scorers or available_scorers(wm)) if s in available_scorers(wm)]
    pickers = {n: TrajectoryRefiner(wm, scorer_config(n, src)) for n in names}
    size = policy.config.image_size
    probe = gym.make(task, image_size=size[0])
    max_steps = probe.spec.max_episode_steps if max_steps is None else max_steps
    env = probe.unwrapped
    records, arrays = [], {k: [] for k in ("candidates", "predicted", "plan", "outcomes", "prev", "prev_valid",
                                            "remainder", "remainder_mask", "value")}
    bar = tqdm(total=episodes, desc=f"headroom {task.split('/')[-1]} {source}", disable=not progress, unit="ep")
    for e in range(episodes):
        ep_seed = seed + e
        obs, info = env.reset(seed=ep_seed)
        instruction = info["instruction"]
        runner.reset(seed=ep_seed)
        t, success = 0, False
        while t < max_steps:
            if t in decisions and runner.needs_replan(0):
                prev, prev_valid = runner.context.previous([0])
                rem, rem_mask = runner.context.remainders([0])
                state = env.save_state()
                action, _ = runner.predict(obs, instruction=instruction)
                chunk = torch.as_tensor(runner.last_plan[0]["actions"])[None]
                plan = torch.as_tensor(runner.last_plan[0]["trajectory"])[None]
                sampler = runner.bind_sampler(obs, instruction)
                model_obs = policy.context.model_observation(obs, batched=False)
                cand = src_refiner.candidates(chunk, plan, sampler)
                with torch.no_grad():
                    ctx = wm.encode(model_obs)
                    pred = wm.rollout(ctx, cand)
                    value = wm.value(ctx, cand) if getattr(wm, "has_value_head", False) else None
                picks = {n: int(r.refine(model_obs, chunk, plan, prev, prev_valid, candidates=cand, remainder=rem,
                                         remainder_mask=rem_mask).index[0]) for n, r in pickers.items()}
                outcomes = []
                cand_np = cand[0].numpy()
                for c in range(cand_np.shape[0]):
                    env.restore_state(state)
                    outcomes.append(_continue(env, cand_np[c], t, max_steps, execute, cont,
                                              1_000_003 * ep_seed + t, instruction))
                env.restore_state(state)
                outcomes = np.asarray(outcomes, bool)
                records.append({"seed": ep_seed, "t": t, "proposal": bool(outcomes[0]), "any": bool(outcomes.any()),
                                "random": float(outcomes[1:].mean()), "mean": float(outcomes.mean()),
                                **{f"pick_{n}": bool(outcomes[i]) for n, i in picks.items()},
                                "picks": picks})
                for k, v in (("candidates", cand_np), ("predicted", pred[0].numpy()), ("plan", plan[0].numpy()),
                             ("outcomes", outcomes), ("prev", prev[0]), ("prev_valid", prev_valid[0]),
                             ("remainder", _pad(rem[0], chunk.shape[1])), ("remainder_mask", _pad(rem_mask[0],
                                                                                                  chunk.shape[1])),
                             ("value", np.full(cand_np.shape[0], np.nan) if value is None else value[0].numpy())):
                    arrays[k].append(v)
            else:
                action, _ = runner.predict(obs, instruction=instruction)
            obs, _, term, _, info = env.step(action)
            t += 1
            if term:
                success = bool(info["is_success"])
                break
        for r in records:
            if r["seed"] == ep_seed:
                r["episode_success"] = success
        bar.update(1)
        bar.set_postfix(decisions=len(records))
    bar.close()
    probe.close()
    return records, {k: np.stack(v) for k, v in arrays.items() if v}


def _pad(x: np.ndarray, H: int) -> np.ndarray:
    out = np.zeros((H, *x.shape[1:]), x.dtype)
    out[:len(x)] = x
    return out


def summarize(records: list[dict]) -> str:
    """Markdown table: one row per decision step (and all), probabilities over the decisions reached."""
    from dt_gym.evaluation.stats import format_rate

    picks = sorted({k for r in records for k in r if k.startswith("pick_")})
    head = ["decision t", "n", "proposal", "any", "random", *[p.removeprefix("pick_") for p in picks]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in [*sorted({r["t"] for r in records}), None]:
        rs = [r for r in records if t is None or r["t"] == t]
        n = len(rs)
        cells = [("all" if t is None else str(t)), str(n), format_rate(sum(r["proposal"] for r in rs), n),
                 format_rate(sum(r["any"] for r in rs), n), f"{100 * np.mean([r['random'] for r in rs]):.1f}%"]
        cells += [format_rate(sum(r[p] for r in rs), n) for p in picks]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


@dataclass
class HeadroomArgs(ExperimentArgs):
    """Flags of ``dt-gym exp headroom``."""

    out: str = "runs/headroom"  # output directory: cells/, headroom.json, .md and decisions.npz
    episodes: int = 20  # episodes (seeds)
    task: str = "dt_gym/ArxLift-OpenDrawer-v0"  # env id
    bundle: str = ""  # checkpoint bundle ("": the shipped one)
    decisions: tuple[int, ...] = (0, 16, 32)  # replanning steps to branch at
    source: str = "policy"  # candidate source: policy | perturb | renoise
    candidates: int = 16  # candidates per decision
    execute: int = 8  # steps executed per chunk
    max_steps: int = 0  # episode step limit (0: the task's own)

    def __post_init__(self):
        super().__post_init__()
        if self.source not in ("policy", "perturb", "renoise"):
            raise ValueError(f"source must be policy, perturb or renoise, got {self.source!r}")
        if self.candidates < 2 or self.execute < 1 or self.max_steps < 0:
            raise ValueError("candidates must be >= 2, execute >= 1 and max_steps >= 0")
        bad = [t for t in self.decisions if t < 0 or t % self.execute]
        if bad:
            raise ValueError(f"decisions {bad} are not replanning steps (multiples of execute {self.execute})")


def main(argv: list[str] | None = None) -> int:
    from dt_gym.bundle import resolve_bundle
    from dt_gym.evaluation.episode_job import checkpoint_digests

    args = parse_experiment_args(HeadroomArgs, argv, "dt-gym exp headroom", __doc__.split("\n")[0])
    bundle = resolve_bundle(args.bundle or None)
    output = ExperimentOutput(args.out, "headroom")
    # one cell per episode seed: more --episodes later extends the same store
    store = output.store({"checkpoints": checkpoint_digests(bundle), "task": args.task,
                          "decisions": list(args.decisions), "source": args.source, "candidates": args.candidates,
                          "execute": args.execute, "max_steps": args.max_steps})
    t0, records, parts = time.time(), [], []
    for ep_seed in range(args.seed, args.seed + args.episodes):
        def work(ep_seed=ep_seed):
            recs, arrays = run_headroom(args.task, 1, ep_seed, list(args.decisions), args.source, args.candidates,
                                        bundle, args.execute, progress=False, max_steps=args.max_steps or None)
            return {"seed": ep_seed, "records": recs}, arrays

        cell = store.run(f"seed{ep_seed}", work)
        if cell is None:
            continue  # another process is running this episode
        records += cell["records"]
        if cell["records"]:
            parts.append(store.arrays(f"seed{ep_seed}"))
        print(f"headroom seed {ep_seed}: {len(cell['records'])} decisions", flush=True)
    md = summarize(records)
    output.write({"args": args.to_dict(), "records": records, "wall_s": round(time.time() - t0, 1)}, md)
    if parts:
        with atomic_path(output.out / "decisions.npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **{k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="headroom"))
