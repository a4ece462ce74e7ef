"""Record episodes of a registered env (``dt-gym collect``), driven by its privileged expert or by a policy.

Observations are recorded exactly as a learned policy sees them (through ``env.step``), together with the
``info`` fields the labels need (``ee_pose_base``, ``base_pose``). Episodes are written as they finish, so an
interrupted run keeps its work: Ctrl-C stops the workers at once (the pool is terminated, not joined), closes the
file with every finished episode and raises :class:`CollectionInterrupted`. ``workers > 1`` runs seeds in parallel
processes (one env each).

Sources: :class:`~dt_gym.experts.ExpertNoise` (the scripted expert, clean or noise-injected) or
:class:`PolicySource` (rollouts of a trained policy, e.g. with the refiner's ``random`` selection so chunks are
perturbed like refinement candidates): Stage II's "policy rollouts" with their successes and failures.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dt_gym.cli_args import UsageError
from dt_gym.data.episode import DataFormatError, Episode
from dt_gym.data.hdf5 import EpisodeFile, EpisodeWriter, check_output_file
from dt_gym.env_attrs import env_attr
from dt_gym.envs.errors import make_env
from dt_gym.experts import ExpertNoise
from dt_gym.safe_io import exclusive_lock

__all__ = ["record_episode", "collect_episodes", "CollectSummary", "PolicySource", "CollectionInterrupted"]


class CollectionInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped :func:`collect_episodes`; the file is closed and holds every episode finished before it."""

    def __init__(self, episodes: int, path: Path):
        self.episodes, self.path = episodes, Path(path)
        try:
            with EpisodeFile(self.path) as f:  # what a reader will find, not just what was sent to the file
                held = f"holds {len(f)}"
        except (DataFormatError, OSError) as e:
            held = f"cannot be read back ({e})"
        super().__init__(f"interrupted after {episodes} episodes, {self.path} {held}")


@dataclass
class PolicySource:
    """Record rollouts of a trained policy instead of the expert."""

    policy_dir: str  # a trajectory-guided or action-only policy checkpoint
    selection: str = "random"  # refiner selection while recording: "random" perturbs chunks, "original" does not
    num_candidates: int = 30  # candidate-set size for the perturbation draw
    sigma: float = 0.05  # AR(1) perturbation scale
    execute: int = 8  # actions executed per chunk

    def to_dict(self) -> dict:
        return {"policy_dir": str(self.policy_dir), "selection": self.selection, "sigma": self.sigma,
                "num_candidates": self.num_candidates, "execute": self.execute}


@dataclass
class CollectSummary:
    path: Path
    episodes: int
    successes: int
    steps: int

    @property
    def success_rate(self) -> float:
        return self.successes / max(self.episodes, 1)


def record_episode(env, act: Callable[[dict, dict], np.ndarray], seed: int, done: Callable[[], bool] | None = None,
                   max_steps: int | None = None, meta: dict | None = None, past_success: bool = False) -> Episode:
    """Run one episode of ``env`` (a gymnasium env) with ``act(obs, info) -> action`` and record it.

    The episode ends on ``terminated`` or ``truncated``, when ``done()`` returns True, or after ``max_steps``.
    With ``past_success`` a termination by success does not end it: recording goes on until ``done()`` (the
    expert's script has finished) or truncation, so the last windows before success have real futures instead of
    padding (a drawer counts as open while the pull is still moving: a demo cut at success ends mid-motion).
    """
    obs, info = env.reset(seed=seed)
    rec = {k: [] for k in ("state", "ee_pose_base", "base_pose")}
    views: dict[str, list] = {}
    steps = {k: [] for k in ("actions", "success", "terminated", "truncated", "rewards")}

    def observe(o, inf):
        rec["state"].append(np.asarray(o["state"]))
        for k, v in o.items():  # every camera view: (H, W, 3) uint8 entries of the observation
            v = np.asarray(v)
            if k != "state" and v.dtype == np.uint8 and v.ndim == 3 and v.shape[-1] == 3:
                views.setdefault(k, []).append(v)
        rec["ee_pose_base"].append(np.asarray(inf["ee_pose_base"], dtype=np.float64))
        rec["base_pose"].append(np.asarray(inf["base_pose"], dtype=np.float64))

    observe(obs, info)
    instruction = str(info.get("instruction", env_attr(env, "instruction", "")))
    task = str(info.get("task", ""))
    t = 0
    while True:
        a = np.asarray(act(obs, info), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(a)
        observe(obs, info)
        steps["actions"].append(a)
        steps["success"].append(bool(info.get("is_success", False)))
        steps["terminated"].append(bool(terminated))
        steps["truncated"].append(bool(truncated))
        steps["rewards"].append(float(reward))
        t += 1
        ended = terminated and not (past_success and done is not None and info.get("is_success", False))
        if ended or truncated or (done is not None and done()) or (max_steps is not None and t >= max_steps):
            break
    arrays = {k: np.stack(v) for k, v in rec.items() if v}
    return Episode(
        state=arrays["state"].astype(np.float32),
        images={k: np.stack(v) for k, v in views.items()},
        ee_pose_base=arrays["ee_pose_base"],
        base_pose=arrays["base_pose"],
        actions=np.stack(steps["actions"]),
        success=np.asarray(steps["success"]),
        terminated=np.asarray(steps["terminated"]),
        truncated=np.asarray(steps["truncated"]),
        rewards=np.asarray(steps["rewards"], dtype=np.float32),
        instruction=instruction,
        task=task,
        meta={"seed": int(seed), **(meta or {})},
    ).validate(where=f"episode seed {seed}")


def _make_env(env_id: str, env_kwargs: dict):
    import dt_gym  # noqa: F401  (registers the ids in a fresh worker process)

    return make_env(env_id, env_kwargs)


@dataclass(frozen=True)
class ExpertSource:
    """The env's scripted expert with ``noise``; ``past_success`` records on after success until its script ends."""

    noise: ExpertNoise
    past_success: bool = False
    meta: dict | None = None  # stamped into every episode's meta (e.g. a DAgger round's provenance)


def _expert_episode(env, seed: int, source: ExpertSource) -> Episode:
    noise = source.noise
    make_expert = env_attr(env, "make_expert")
    if make_expert is None:
        raise TypeError(f"{env.unwrapped.__class__.__name__} has no scripted expert (make_expert)")
    holder = {}  # the expert is made on the first act(), i.e. after record_episode's reset


    def act(obs, info):
        if "expert" not in holder:
            holder["expert"] = make_expert(noise=noise, seed=seed)
        return holder["expert"].act(obs, info)

    def done():
        return "expert" in holder and holder["expert"].done

    return record_episode(env, act, seed, done=done, past_success=source.past_success,
                          meta={"noise": noise.to_dict(), "source": "expert", "past_success": source.past_success,
                                **(source.meta or {})})


_POLICIES: dict = {}


def _policy_episode(env, seed: int, source: PolicySource) -> Episode:
    from dt_gym.policy import DreamTrajectoryPolicy
    from dt_gym.refine import RefinerConfig

    key = repr(source.to_dict())
    if key not in _POLICIES:
        selection = source.selection if source.selection != "random" or source.num_candidates > 1 else "original"
        _POLICIES[key] = DreamTrajectoryPolicy.from_pretrained(
            source.policy_dir, refiner=RefinerConfig(selection=selection, num_candidates=source.num_candidates,
                                                     sigma=source.sigma), execute=source.execute)
    policy = _POLICIES[key]
    policy.reset(seed=seed)
    holder = {}

    def act(obs, info):
        holder.setdefault("instruction", info.get("instruction"))
        return policy.select_action(obs, instruction=holder["instruction"])

    return record_episode(env, act, seed, meta={"source": "policy", "policy": source.to_dict()})


def _episode(env, seed: int, source) -> Episode:
    if isinstance(source, PolicySource):
        return _policy_episode(env, seed, source)
    return _expert_episode(env, seed, source if isinstance(source, ExpertSource) else ExpertSource(source))


_WORKER_ENV = {}


class _CtrlC:
    """Remember a Ctrl-C as well as raising ``KeyboardInterrupt``: Python drops an exception raised while a finalizer
    or a C callback runs ("Exception ignored in ..."), and a dropped Ctrl-C must not let the collection run on."""

    def __init__(self):
        self.requested, self._previous = False, None
        # with a worker pool the main thread only waits and polls (check() every 0.25 s), so the handler just
        # notes the request: a KeyboardInterrupt raised inside the pool's own bookkeeping (apply_async, result
        # handling) could leave it unable to terminate. A second Ctrl-C raises at once.
        self.raise_at_once = True

    def __enter__(self) -> _CtrlC:
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        again, self.requested = self.requested, True
        if self.raise_at_once or again:
            raise KeyboardInterrupt

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


def _in_order(pool, tasks: list, ctrl_c: _CtrlC, window: int) -> Iterator[Episode]:
    """The pool's episodes in task order, with at most ``window`` tasks handed to the pool at a time, waking up
    every 0.25 s to notice a Ctrl-C. Bounded so the pool's task queue never fills: with every task queued up front
    (``imap``), its feeder thread blocks on a full pipe and ``terminate()`` on Ctrl-C could hang."""
    queued = iter(tasks)
    pending = deque(pool.apply_async(_worker, (t,)) for t in itertools.islice(queued, window))
    while pending:
        while not pending[0].ready():
            pending[0].wait(0.25)
            ctrl_c.check()
        yield pending.popleft().get()  # re-raises a worker's exception here
        nxt = next(queued, None)
        if nxt is not None:
            pending.append(pool.apply_async(_worker, (nxt,)))


def _ignore_sigint() -> None:
    """Pool initializer: Ctrl-C reaches the whole process group; only the parent handles it (it terminates the
    pool), so workers do not print a KeyboardInterrupt traceback each."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker(args) -> Episode:
    env_id, env_kwargs, seed, source = args
    key = (env_id, repr(sorted(env_kwargs.items())))
    if key not in _WORKER_ENV:
        _WORKER_ENV[key] = _make_env(env_id, env_kwargs)
    return _episode(_WORKER_ENV[key], seed, source)


def collect_episodes(env_id: str, num_episodes: int, out: str | Path, noise: ExpertNoise | None = None,
                     seed: int = 0, env_kwargs: dict | None = None, workers: int = 1, overwrite: bool = False,
                     progress: bool = True, policy: PolicySource | None = None,
                     past_success: bool = False, backend=None, meta: dict | None = None) -> CollectSummary:
    """Record ``num_episodes`` episodes with seeds ``seed, seed + 1, ...`` into ``out`` (HDF5 + JSON), driven by
    the env's expert (with ``noise``; ``past_success``: on until its script ends) or, if ``policy`` is given, by
    that policy. ``backend``: a Ray backend (:mod:`dt_gym.backends`) records the episodes as Ray tasks (one env
    per worker) and this process writes them in seed order as they arrive; the file is the one a local run writes
    (every episode depends only on its seed). A policy source's checkpoint path must exist on every Ray node.
    ``meta`` (expert sources): entries added to every episode's meta, e.g. its provenance."""
    for name, value in (("num_episodes", num_episodes), ("workers", workers)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"collect_episodes: {name} must be an int >= 1, got {value!r}")
    if policy is not None and noise is not None and not noise.is_clean:
        raise ValueError("collect_episodes: give either expert noise or a policy source, not both")
    if policy is not None and past_success:
        raise ValueError("collect_episodes: past_success applies to the scripted expert, not to a policy")
    source = policy if policy is not None else ExpertSource(noise or ExpertNoise(), past_success, meta)
    env_kwargs = dict(env_kwargs or {})
    check_output_file(out, overwrite)  # before the env is built: a bad --out must not cost an env and a bar
    if policy is not None:
        _check_policy(policy)
    # one writer per file: a second collect into the same --out is refused here, before any env is built
    with exclusive_lock(out, "episode file"):
        return _record_all(env_id, num_episodes, out, source, seed, env_kwargs, workers, overwrite, progress,
                           policy, backend)


def _remote_episode(shared, seed: int) -> Episode:
    """What a Ray worker runs for ``collect``: one episode of ``shared = (env_id, env_kwargs, source)``."""
    env_id, env_kwargs, source = shared
    return _worker((env_id, env_kwargs, seed, source))


def _collect_in_seed_order(backend, shared, seeds: list[int], write) -> None:
    """Run the episodes on ``backend`` and ``write`` each in seed order, as soon as every earlier one arrived (a
    stopped run keeps every episode up to the first one missing)."""
    buffer, order = {}, iter(seeds)
    state = {"next": next(order, None)}

    def arrived(s, ep):
        buffer[s] = ep
        while state["next"] is not None and state["next"] in buffer:
            write(buffer.pop(state["next"]))
            state["next"] = next(order, None)

    backend.run(_remote_episode, shared, seeds, arrived, desc="collect", progress=False)


def _record_all(env_id, num_episodes, out, source, seed, env_kwargs, workers, overwrite, progress, policy,
                backend=None):
    probe = _make_env(env_id, env_kwargs)
    if policy is None and env_attr(probe, "make_expert") is None:
        probe.close()
        raise UsageError(f"{env_id} has no scripted expert (make_expert); record rollouts of a policy instead "
                         f"(--policy DIR)")
    spec = probe.spec
    embodiment = env_attr(probe, "embodiment")
    env_info = {"env_id": env_id, "env_kwargs": env_kwargs,
                "max_episode_steps": getattr(spec, "max_episode_steps", None)}
    layout = embodiment.to_json() if embodiment is not None else {}
    seeds = [seed + i for i in range(num_episodes)]
    successes = steps = 0
    bar = tqdm(total=num_episodes, desc=f"collect {env_id}", disable=not progress, unit="ep")
    pool, finished, interrupted = None, False, False
    try:
        with EpisodeWriter(out, env_info, layout, overwrite=overwrite, lock=False) as writer, _CtrlC() as ctrl_c:
            try:
                if backend is not None and backend.name != "local":
                    probe.close()
                    episodes = None
                elif workers <= 1:
                    episodes = (_episode(probe, s, source) for s in seeds)
                else:
                    probe.close()
                    ctrl_c.raise_at_once = False
                    pool = mp.get_context("spawn").Pool(workers, initializer=_ignore_sigint)
                    tasks = [(env_id, env_kwargs, s, source) for s in seeds]
                    episodes = _in_order(pool, tasks, ctrl_c, window=2 * workers)
                def write(ep):
                    nonlocal successes, steps
                    writer.add(ep)
                    successes += ep.is_success
                    steps += ep.num_steps
                    bar.update(1)
                    bar.set_postfix(success=f"{successes}/{bar.n}")

                if backend is not None and backend.name != "local":
                    _collect_in_seed_order(backend, (env_id, env_kwargs, source), seeds, write)
                else:
                    for ep in episodes:
                        write(ep)
                        ctrl_c.check()
                finished = True
            except KeyboardInterrupt:
                interrupted = True
            finally:
                if pool is not None:
                    # join() alone would wait for every queued episode: on Ctrl-C or an error, stop the workers
                    pool.close() if finished else pool.terminate()
                    pool.join()
                bar.close()
            written = len(writer)
    finally:
        probe.close()  # idempotent: already closed when workers ran the episodes
    if interrupted:
        raise CollectionInterrupted(written, Path(out))
    return CollectSummary(Path(out), num_episodes, successes, steps)


def _check_policy(policy: PolicySource) -> None:
    """Read the policy checkpoint's config now, so a wrong --policy fails before any env or worker starts."""
    from dt_gym.checkpoint import read_checkpoint_config
    from dt_gym.models.policy_model import TrajectoryGuidedPolicyModel

    read_checkpoint_config(policy.policy_dir, TrajectoryGuidedPolicyModel.checkpoint_kind)
