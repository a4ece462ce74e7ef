"""Counterfactual candidate labels: how likely each candidate chunk at one state is to succeed, estimated by rolling
it out several times from the saved simulator state.

    python -m dt_gym.experiments.candidate_labels --task dt_gym/ArxLift-OpenDrawer-v0 --episodes 40 \\
        --seed 300000 --decisions 0 8 16 24 --candidates 16 --continuations 3 --out runs/labels/open_val

Protocol, per episode seed ``s`` (every random stream derives from ``s``, :mod:`dt_gym.seeding`):

1. the unrefined trajectory-guided policy runs the episode;
2. at each decision step ``t`` of ``--decisions`` (replan steps) the simulator state is saved and the candidate
   set drawn: the policy's proposal (the chunk the run executes) + ``N - 1`` fresh policy samples of the same
   observation (their own stream, so the run itself is the same whatever ``N`` is);
3. the world model predicts every candidate's trajectory (and value) and each scorer of
   :data:`dt_gym.refine.presets.SCORERS` picks one;
4. every candidate is executed for ``execute`` steps from the saved state and the *unrefined* policy continues to
   the episode's end, ``R`` times: continuation ``r`` has its own policy noise and, where the env can reseed it
   (``reseed_noise``), its own realism noise; the ``r``-th seeds are shared by the candidates of a decision
   (common random numbers, so candidate differences are paired);
5. the state is restored and the run goes on with the proposal.

Each episode is a cell of a :class:`~dt_gym.experiments.cell_store.CellStore` (resumable, lockable, safe to
run in several processes or on Ray workers); ``decisions.json`` holds every decision's outcomes and picks (small,
for committing), ``labels.h5`` stacks every decision (the observation as the policy
saw it, candidates, their plans and predictions, values, the ``(N, R)`` outcomes, the scorers' picks).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from dt_gym.backends import BACKENDS, make_backend
from dt_gym.experiments.harness import ExperimentArgs, parse_experiment_args
from dt_gym.experiments.registry import run_experiment_main
from dt_gym.safe_io import atomic_write_text
from dt_gym.seeding import derive_seed, replan_generator

__all__ = ["LabelSpec", "setup_labelling", "draw_candidates", "label_episode", "run_labels", "decisions_record",
           "write_labels_h5", "headroom_table", "headroom_summary", "check_env_can_label", "main"]

REQUIRED = ("save_state", "restore_state")


@dataclass(frozen=True)
class LabelSpec:
    """Everything one episode's labelling depends on (picklable: it is what a worker receives)."""

    task: str
    bundle: str | None = None  # checkpoint bundle (None: the shipped one)
    decisions: tuple[int, ...] = (0, 8, 16, 24)
    num_candidates: int = 16  # N, the proposal included
    continuations: int = 3  # R per candidate
    execute: int = 8
    max_steps: int | None = None  # episode limit (None: the task's)
    scorers: tuple[str, ...] = field(default=())  # () = every SCORERS entry the world model supports

    def __post_init__(self):
        if self.num_candidates < 2 or self.continuations < 1 or self.execute < 1:
            raise ValueError(f"LabelSpec: need num_candidates >= 2, continuations >= 1, execute >= 1, got "
                             f"{self.num_candidates}, {self.continuations}, {self.execute}")
        bad = [t for t in self.decisions if t < 0 or t % self.execute]
        if bad or not self.decisions:
            raise ValueError(f"LabelSpec: decisions {list(self.decisions)} must be replan steps (multiples of "
                             f"execute = {self.execute})")

    def settings(self) -> dict:
        return {**asdict(self), "decisions": list(self.decisions), "scorers": list(self.scorers)}


def check_env_can_label(env) -> None:
    """One clear error, before any work, if the env cannot save and restore its simulator state."""
    base = env.unwrapped
    missing = [m for m in REQUIRED if not callable(getattr(base, m, None))]
    if missing:
        raise ValueError(f"candidate labels need an env that can save and restore its simulator state: "
                         f"{type(base).__name__} lacks {missing} on env.unwrapped")


_CACHE: dict = {}  # per process: the models and the env of the spec last used (a worker runs many episodes)


def setup_labelling(spec: LabelSpec) -> dict:
    """The models, env and scorers of ``spec`` (cached per process: a worker runs many episodes)."""
    key = (spec.task, spec.bundle, spec.num_candidates, spec.execute, spec.scorers)
    if _CACHE.get("key") != key:
        import gymnasium as gym

        import dt_gym  # noqa: F401  (registers the ids in a fresh worker)
        from dt_gym.policy import DreamTrajectoryPolicy
        from dt_gym.refine import RefinerConfig, TrajectoryRefiner
        from dt_gym.refine.presets import available_scorers, scorer_config

        if "env" in _CACHE:
            _CACHE["env"].close()
        dt = DreamTrajectoryPolicy.from_bundle(spec.bundle, "dt", execute=spec.execute)  # loads the world model
        wm = dt.world_model
        src = RefinerConfig.paper(source="policy", num_candidates=spec.num_candidates)
        names = [s for s in (spec.scorers or available_scorers(wm)) if s in available_scorers(wm)]
        env = gym.make(spec.task, image_size=dt.config.image_size[0])
        check_env_can_label(env)
        _CACHE.update(key=key, env=env, dt=dt, wm=wm,
                      runner=DreamTrajectoryPolicy(dt.model, execute=spec.execute),
                      cont=DreamTrajectoryPolicy(dt.model, execute=spec.execute),
                      pickers={n: TrajectoryRefiner(wm, scorer_config(n, src)) for n in names})
    return _CACHE


def _continue(env, chunk: np.ndarray, t0: int, max_steps: int, execute: int, policy, instruction: str,
              seed: int) -> tuple[bool, int]:
    """Execute ``chunk[:execute]`` from the env's current state, then the unrefined ``policy`` to the end:
    ``(success, steps taken)``."""
    base = env.unwrapped
    if hasattr(base, "reseed_noise"):
        base.reseed_noise(derive_seed(seed, "env"))
    t, obs = t0, None
    for h in range(execute):
        obs, _, term, _, info = base.step(chunk[h])
        t += 1
        if term or t >= max_steps:
            return bool(info["is_success"]), t - t0
    policy.reset(seed=seed)
    while t < max_steps:
        action, _ = policy.predict(obs, instruction=instruction)
        obs, _, term, _, info = base.step(action)
        t += 1
        if term:
            return bool(info["is_success"]), t - t0
    return False, t - t0


def draw_candidates(c: dict, obs: dict, instruction: str, seed: int, t: int, num_candidates: int):
    """At a replanning step of episode ``seed``: the runner's proposal (it is the chunk the run executes) and
    ``num_candidates - 1`` fresh policy samples of the same observation from their own stream, with the world
    model's predictions. Returns ``(action, chunk (1, H, A), plan (1, H, 7), candidates (1, N, H, A),
    plans (1, N, H, 7), model_obs, predicted (1, N, H, 7), value (1, N) or None)``."""
    runner, wm = c["runner"], c["wm"]
    action, _ = runner.predict(obs, instruction=instruction)
    chunk = torch.as_tensor(runner.last_plan[0]["actions"])[None]
    plan = torch.as_tensor(runner.last_plan[0]["trajectory"])[None]
    gen = [replan_generator(runner.seed, derive_seed(seed, "candidates"), t, "policy")]
    extra, extra_plans = runner.bind_sampler(obs, instruction, generators=gen).sample(num_candidates - 1)
    cand = torch.cat([chunk[:, None], extra.to(chunk)], 1)  # (1, N, H, A), the proposal first
    plans = torch.cat([plan[:, None], extra_plans.to(plan)], 1)
    model_obs = c["dt"].context.model_observation(obs, batched=False)
    with torch.no_grad():
        ctx = wm.encode(model_obs)
        pred = wm.rollout(ctx, cand)
        value = wm.value(ctx, cand) if getattr(wm, "has_value_head", False) else None
    return action, chunk, plan, cand, plans, model_obs, pred, value


def label_episode(spec: LabelSpec, seed: int) -> tuple[dict, dict[str, np.ndarray]]:
    """Label every decision the unrefined policy reaches in episode ``seed``: ``(record, arrays)`` (one cell)."""
    c = setup_labelling(spec)
    env, runner, cont = c["env"], c["runner"], c["cont"]
    base = env.unwrapped
    max_steps = spec.max_steps or env.spec.max_episode_steps
    t0_wall = time.time()
    obs, info = base.reset(seed=seed)
    instruction = str(info["instruction"])
    runner.reset(seed=seed)
    decisions, arrays = [], {}
    t, success = 0, False
    R = spec.continuations
    while t < max_steps:
        if t in spec.decisions and runner.needs_replan(0):
            prev, prev_valid = runner.context.previous([0])
            rem, rem_mask = runner.context.remainders([0])
            state = base.save_state()
            action, chunk, plan, cand, plans, model_obs, pred, value = draw_candidates(c, obs, instruction, seed, t,
                                                                                       spec.num_candidates)
            picks = {n: int(r.refine(model_obs, chunk, plan, prev, prev_valid, candidates=cand, remainder=rem,
                                     remainder_mask=rem_mask).index[0]) for n, r in c["pickers"].items()}
            outcomes = np.zeros((spec.num_candidates, R), bool)
            lengths = np.zeros((spec.num_candidates, R), np.int32)
            cand_np = cand[0].numpy()
            for r in range(R):
                cseed = derive_seed(seed, t, r, "continuation")
                for k in range(spec.num_candidates):
                    base.restore_state(state)
                    outcomes[k, r], lengths[k, r] = _continue(env, cand_np[k], t, max_steps, spec.execute, cont,
                                                              instruction, cseed)
            base.restore_state(state)
            decisions.append({"seed": seed, "t": t, "picks": picks, "p_hat": outcomes.mean(1).round(4).tolist()})
            row = {"candidates": cand_np, "plans": plans[0].numpy(), "predicted": pred[0].numpy(),
                   "value": np.full(spec.num_candidates, np.nan, np.float32) if value is None else value[0].numpy(),
                   "outcomes": outcomes, "lengths": lengths, "prev": prev[0], "prev_valid": prev_valid[0],
                   "remainder": _pad(rem[0], cand_np.shape[1]), "remainder_mask": _pad(rem_mask[0], cand_np.shape[1]),
                   "state": np.asarray(obs["state"], np.float32), "t": np.int32(t), "seed": np.int64(seed),
                   **{f"obs_{k}": np.asarray(obs[k]) for k in c["dt"].embodiment.image_keys}}
            for k, v in row.items():
                arrays.setdefault(k, []).append(np.asarray(v))
        else:
            action, _ = runner.predict(obs, instruction=instruction)
        obs, _, term, _, info = base.step(action)
        t += 1
        if term:
            success = bool(info["is_success"])
            break
    record = {"seed": seed, "episode_success": success, "steps": t, "instruction": instruction,
              "decisions": decisions, "wall_s": round(time.time() - t0_wall, 1)}
    return record, {k: np.stack(v) for k, v in arrays.items()}


def _pad(x: np.ndarray, H: int) -> np.ndarray:
    out = np.zeros((H, *x.shape[1:]), x.dtype)
    out[:len(x)] = x
    return out


def run_labels(spec: LabelSpec, seeds: list[int], out: str | Path, progress: bool = True, backend=None,
               episode=None) -> list[dict]:
    """Label ``seeds`` into the cell store at ``out`` (finished episodes are skipped; episodes another process is
    running are left to it); ``backend``: a :mod:`dt_gym.backends` backend (Ray: one episode per task, the
    cells written here as they arrive); ``episode(spec, seed) -> (record, arrays)``: what one cell holds
    (default :func:`label_episode`; a module-level function, so a Ray worker can import it). Returns the records
    of every finished episode of ``seeds``."""
    from tqdm.auto import tqdm

    from dt_gym.experiments.cell_store import CellStore

    episode = episode or label_episode
    store = CellStore(out, spec.settings())
    todo = [s for s in seeds if not store.has(str(s))]
    if backend is not None and backend.name != "local":
        backend.run(episode, spec, todo, lambda s, res: store.put(str(s), *res),
                    desc=f"labels {spec.task.split('/')[-1]}", progress=progress)
    else:
        bar = tqdm(total=len(seeds), initial=len(seeds) - len(todo), desc=f"labels {spec.task.split('/')[-1]}",
                   disable=not progress, unit="ep")
        for s in todo:
            store.run(str(s), lambda s=s: episode(spec, s))
            bar.update(1)
        bar.close()
    return [store.get(str(s)) for s in seeds if store.has(str(s))]


def headroom_table(decisions: list[dict]) -> tuple[list[dict], str]:
    """The luck-corrected headroom table (:mod:`dt_gym.evaluation.headroom_stats`) of :func:`decisions_record`
    decisions (``t``, ``picks`` and ``(N, R)`` ``outcomes`` each): ``(rows, markdown)``."""
    from dt_gym.evaluation.headroom_stats import headroom_markdown, summarize_decisions

    if not decisions:
        raise ValueError("no labelled decisions yet")
    rows = summarize_decisions([{"t": d["t"], "outcomes": np.asarray(d["outcomes"], bool), "picks": d["picks"]}
                                for d in decisions])
    return rows, headroom_markdown(rows)


def headroom_summary(out: str | Path, seeds: list[int] | None = None) -> tuple[list[dict], str]:
    """:func:`headroom_table` of the finished cells at ``out`` (``seeds``: only those)."""
    decisions = decisions_record(out, seeds)["decisions"]
    if not decisions:
        raise ValueError(f"{out}: no labelled decisions yet")
    return headroom_table(decisions)


def decisions_record(out: str | Path, seeds: list[int] | None = None) -> dict:
    """``{"settings", "decisions"}``: every finished decision's seed, step, scorer picks, ``(N, R)`` outcomes (0/1)
    and whether the episode succeeded; small enough to commit (``decisions.json``), and the headroom table
    regenerates from it."""
    from dt_gym.experiments.cell_store import CellStore

    meta = json.loads((Path(out) / "store.json").read_text())["settings"]
    store = CellStore(out, meta)
    rows = []
    for key in sorted(store.keys(), key=int):
        rec = store.get(key)
        if seeds is not None and rec["seed"] not in seeds:
            continue
        arrays = store.arrays(key)
        for i, d in enumerate(rec["decisions"]):
            rows.append({"seed": d["seed"], "t": d["t"], "picks": d["picks"],
                         "outcomes": arrays["outcomes"][i].astype(int).tolist(),
                         "episode_success": rec["episode_success"]})
    return {"settings": meta, "decisions": rows}


def write_labels_h5(out: str | Path, seeds: list[int] | None = None) -> Path:
    """Stack the finished cells' decisions into ``out/labels.h5`` (one row per decision point; written atomically)."""
    import h5py

    from dt_gym.experiments.cell_store import CellStore
    from dt_gym.safe_io import atomic_path

    meta = json.loads((Path(out) / "store.json").read_text())["settings"]
    store = CellStore(out, meta)
    keys = [k for k in store.keys() if seeds is None or int(k) in set(seeds)]
    parts = [store.arrays(k) for k in keys]
    parts = [p for p in parts if p]
    path = Path(out) / "labels.h5"
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["settings"] = json.dumps(meta)
        f.attrs["episodes"] = len(keys)
        for name in (parts[0] if parts else {}):
            data = np.concatenate([p[name] for p in parts])
            f.create_dataset(name, data=data, compression="gzip" if data.dtype == np.uint8 else None)
    return path


@dataclass
class CandidateLabelsArgs(ExperimentArgs):
    """Flags of ``dt-gym exp label-candidates``."""

    out: str = "runs/labels/candidates"  # output directory: cells/, labels.h5, headroom.json and .md
    episodes: int = 40  # episodes (seeds)
    seed: int = 400_000  # first episode seed (labels to train on: 400000+; validation decision points: 300000+)
    threads: int = 1  # torch CPU threads (1: two label jobs share two cores)
    task: str = "dt_gym/ArxLift-OpenDrawer-v0"  # env id
    bundle: str = ""  # checkpoint bundle ("": the shipped one)
    decisions: tuple[int, ...] = (0, 8, 16, 24)  # replanning steps to label
    candidates: int = 16  # candidates per decision (the proposal + fresh policy samples)
    continuations: int = 3  # independent continuations R of each candidate
    execute: int = 8  # steps executed per chunk
    backend: str = "local"  # local, or ray (one episode per task)
    address: str = ""  # Ray cluster address (--backend ray; "": a local instance)
    summary_only: bool = False  # only write the headroom table of the finished cells

    def __post_init__(self):
        super().__post_init__()
        if min(self.candidates, self.continuations, self.execute) < 1 or min(self.decisions) < 0:
            raise ValueError("candidates, continuations and execute must be >= 1 and decisions >= 0")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")


def main(argv: list[str] | None = None) -> int:
    args = parse_experiment_args(CandidateLabelsArgs, argv, "dt-gym exp label-candidates", __doc__.split("\n")[0])
    from dt_gym.envs.errors import check_env_id

    check_env_id(args.task)
    spec = LabelSpec(args.task, args.bundle or None, tuple(args.decisions), args.candidates, args.continuations,
                     args.execute)
    seeds = list(range(args.seed, args.seed + args.episodes))
    if not args.summary_only:
        backend = make_backend(args.backend, args.address or None)
        try:
            run_labels(spec, seeds, args.out, backend=backend)
        finally:
            backend.close()
        print(f"wrote {write_labels_h5(args.out)}")
    record = decisions_record(args.out, seeds)
    if not record["decisions"]:
        raise ValueError(f"{args.out}: no labelled decisions yet")
    rows, md = headroom_table(record["decisions"])
    atomic_write_text(Path(args.out) / "decisions.json", json.dumps(record))
    atomic_write_text(Path(args.out) / "headroom.md", md + "\n")
    atomic_write_text(Path(args.out) / "headroom.json", json.dumps({"rows": rows, "seeds": [seeds[0], seeds[-1]]},
                                                                  indent=1))
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_experiment_main(main, name="label-candidates"))
