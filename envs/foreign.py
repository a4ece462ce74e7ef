"""``ForeignEnvAdapter``: a Gymnasium env that dt_gym did not write, in dt_gym's conventions.

dt_gym's models and wrappers expect (docs/conventions.md) a ``Dict`` observation with one uint8 ``(H, W, 3)``
entry per camera view of the embodiment and a float32 ``state`` in its ``state_names`` layout, and ``info`` with
``ee_pose_base`` (EE pose in the base frame), ``base_pose`` (planar base pose) and ``is_success`` every step. The
adapter builds exactly that from any env:

* camera views under the names the embodiment uses, read from paths into the env's (nested) observation
  (``"sensor_data/base_camera/rgb"``) or computed by callables;
* the state assembled from the env's own fields (paths or a callable); the entry ``"ee_pose_base"`` in the list
  stands for the EE pose, computed by Pinocchio FK from the measured joints when the env does not report it;
* torch tensors and single-env batches (ManiSkill returns ``(1, ...)`` tensors) as unbatched numpy;
* ``info["ee_pose_base"]``, ``info["base_pose"]`` (a fixed base sits at the origin unless a callable says where),
  ``info["is_success"]`` (from the env's success key) and the instruction at reset.

It refuses what would silently turn into plausible wrong data: a success key the env's ``info`` does not have
(checked at every reset: ``is_success`` would otherwise be ``False`` forever), camera images that are not
``uint8`` RGB (float images must lie in ``[0, 1]`` and are scaled to ``0..255``; RGBA drops its alpha channel;
anything else is an error naming the view), and actions of the wrong shape, non-finite or outside the action
space (checked like dt_gym's own envs; the inner env would clip them silently). ``save_state`` /
``restore_state`` work where the inner env has ManiSkill's ``get_state_dict`` / ``set_state_dict`` (the oracle and
candidate labelling need them).

The embodiment (and an optional scripted expert, ``make_expert``) are attributes of the adapter, so
``dt-gym collect``, the refine wrappers and the ``fk`` planner find them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import gymnasium as gym
import numpy as np

from dt_gym.embodiment import Embodiment
from dt_gym.envs.errors import EnvError

__all__ = ["ForeignEnvAdapter", "to_numpy", "lookup"]

EE_POSE = "ee_pose_base"  # the state entry the adapter computes (FK of the measured joints)


def to_numpy(x, unbatch: bool = True) -> np.ndarray:
    """A tensor / array as numpy, with a leading batch axis of size 1 dropped (single-env simulators batch)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    return x[0] if unbatch and x.ndim >= 1 and x.shape[:1] == (1,) else x


def lookup(tree, path: str):
    """``tree["a"]["b"]`` for ``path = "a/b"``; a missing key raises ``KeyError`` naming the path."""
    node = tree
    for part in path.split("/"):
        if not isinstance(node, Mapping) or part not in node.keys():  # (a gym Dict space's `in` tests samples)
            have = sorted(node) if isinstance(node, Mapping) else type(node).__name__
            raise KeyError(f"no {part!r} at {path!r} in the env's observation (found {have})")
        node = node[part]
    return node


class ForeignEnvAdapter(gym.Wrapper):
    """Adapt a third-party env to dt_gym's observation and info conventions (module docstring).

    Args:
        env: the env (single-env; a ``(1, ...)`` batch is unbatched).
        embodiment: the robot (:class:`~dt_gym.embodiment.Embodiment`); its ``image_keys`` name the views and its
            ``state_names`` the state entries.
        views: ``{view name: path in the observation or callable(obs) -> (H, W, 3) uint8}``, one per
            ``embodiment.image_keys`` entry; ``image_shape`` gives the shape when it cannot be read from the space.
        state: what to concatenate, in order: paths into the observation, callables ``obs -> array`` and
            ``"ee_pose_base"`` (the EE pose, 7 entries); or one callable ``(obs, info) -> (S,)``.
        success: the info key (or a callable ``info -> bool``) that says the task is done.
        ee_pose: ``"fk"`` (Pinocchio FK of the measured joints), a path into the observation, or a callable
            ``(obs, state) -> (7,)``; in the base frame, quaternions (w, x, y, z).
        base_pose: callable ``(obs, info) -> (3,)`` planar base pose; ``None``: a fixed base at the origin.
        instruction: the language instruction of the task.
        make_expert: optional ``(adapter, noise, seed) -> ScriptedExpert`` (for ``dt-gym collect``).
        make_labeller: optional ``adapter -> labeller`` whose ``label()`` is the expert's action at the current
            state from that state alone (DART / DAgger labels); the adapter then has ``make_labeller()``.
        privileged_state: optional ``adapter -> (P,)`` object state a camera would have to see (labels for an
            object estimator, inputs of a state policy); the adapter then has ``privileged_state()``.
        privileged_names: the names of the ``privileged_state()`` entries (the adapter's ``privileged_names``).
        render_views: optional ``adapter -> {view: (H, W, 3) uint8}``, the camera views of the current state on
            demand; the adapter then has ``render_views()``. An env made without per-step rendering (ManiSkill's
            ``obs_mode="state"``) can still record frames, only where they are wanted (rendering is most of a
            step's cost).
    """

    def __init__(self, env: gym.Env, embodiment: Embodiment, views: Mapping[str, str | Callable],
                 state: Sequence[str] | Callable, success: str | Callable = "success", ee_pose="fk",
                 base_pose: Callable | None = None, instruction: str = "", make_expert: Callable | None = None,
                 image_shape: tuple[int, int] | None = None, make_labeller: Callable | None = None,
                 privileged_state: Callable | None = None, privileged_names: Sequence[str] = (),
                 render_views: Callable | None = None):
        super().__init__(env)
        self.embodiment, self.instruction = embodiment, instruction
        missing = [v for v in embodiment.image_keys if v not in views]
        if missing or set(views) - set(embodiment.image_keys):
            raise EnvError(f"ForeignEnvAdapter: views {sorted(views)} must name exactly the embodiment's camera "
                           f"views {list(embodiment.image_keys)}")
        act = env.action_space
        if not isinstance(act, gym.spaces.Box) or act.shape[-1:] != (embodiment.action_dim,):
            raise EnvError(f"ForeignEnvAdapter: the env's action space {act} does not fit embodiment "
                           f"{embodiment.name!r} ({embodiment.action_dim} channels {list(embodiment.action_names)})")
        self.views, self.state_spec, self.success = dict(views), state, success
        self._ee_pose, self._base_pose = ee_pose, base_pose
        if make_expert is not None:  # only then does the adapter have one (dt-gym collect looks for the attribute)
            self.make_expert = lambda noise=None, seed=None: make_expert(self, noise, seed)
        if make_labeller is not None:
            self.make_labeller = lambda: make_labeller(self)
        if privileged_state is not None:
            self.privileged_state = lambda: np.asarray(privileged_state(self), np.float32)
            self.privileged_names = tuple(privileged_names)
        if render_views is not None:
            self.render_views = lambda: {v: self._image(v, to_numpy(img)) for v, img in render_views(self).items()}
        self._fk = None
        if ee_pose == "fk" or (not callable(state) and any(s == EE_POSE for s in state)):
            from dt_gym.models.world_models.fk import AnalyticalFKConfig, AnalyticalFKModel

            self._fk = AnalyticalFKModel(AnalyticalFKConfig(embodiment=embodiment.name), embodiment)
        spaces = {v: gym.spaces.Box(0, 255, (*self._view_shape(v, image_shape), 3), np.uint8) for v in views}
        spaces["state"] = gym.spaces.Box(-np.inf, np.inf, (embodiment.state_dim,), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(to_numpy(act.low), to_numpy(act.high), (embodiment.action_dim,),
                                           np.float32)
        self._last_obs: dict | None = None
        self._success_seen = False
        self._episode_seeds: np.random.Generator | None = None  # unseeded resets of a self-seeding simulator
        self._seeds_itself: bool | None = None

    def _view_shape(self, view: str, image_shape) -> tuple[int, int]:
        spec = self.views[view]
        problem = "it is computed by a callable"
        if not callable(spec):
            try:
                space = lookup(self.env.observation_space, spec)
                return tuple(int(s) for s in space.shape[-3:-1])
            except KeyError as e:  # a typo in the path: say so, rather than asking for a shape
                if image_shape is None:
                    raise EnvError(f"ForeignEnvAdapter: view {view!r}: {e.args[0]}") from None
                problem = str(e.args[0])
            except AttributeError:
                problem = "the env's observation space has no shape there"
        if image_shape is None:
            raise EnvError(f"ForeignEnvAdapter: cannot read the shape of view {view!r} from the env's observation "
                           f"space ({problem}); pass image_shape=(H, W)")
        return tuple(image_shape)

    # ------------------------------------------------------------------ conversion
    def _ee_from(self, raw, state: np.ndarray) -> np.ndarray:
        if callable(self._ee_pose):
            return np.asarray(self._ee_pose(raw, state), np.float64)
        if self._ee_pose != "fk":
            return to_numpy(lookup(raw, self._ee_pose)).astype(np.float64)
        return self._fk.ee_from_state(state[None].astype(np.float64))[0]

    def _state(self, raw, info) -> np.ndarray:
        emb = self.embodiment
        if callable(self.state_spec):
            state = np.asarray(self.state_spec(raw, info), np.float64).reshape(-1)
        else:
            parts = []
            for spec in self.state_spec:
                if spec == EE_POSE:
                    parts.append(np.full(7, np.nan))
                else:
                    parts.append(to_numpy(spec(raw) if callable(spec) else lookup(raw, spec)).reshape(-1))
            state = np.concatenate(parts).astype(np.float64)
        if state.shape != (emb.state_dim,):
            raise EnvError(f"ForeignEnvAdapter: the assembled state has {state.size} entries, embodiment "
                           f"{emb.name!r} has {emb.state_dim} ({list(emb.state_names)})")
        if not callable(self.state_spec) and any(s == EE_POSE for s in self.state_spec):
            state[list(emb.ee_state)] = 0.0  # the EE slots from the measured joints (which are in the state)
            state[list(emb.ee_state)] = self._ee_from(raw, state)
        return state

    def observation(self, raw) -> dict:
        return {view: self._image(view, to_numpy(spec(raw) if callable(spec) else lookup(raw, spec)))
                for view, spec in self.views.items()}

    @staticmethod
    def _image(view: str, img: np.ndarray) -> np.ndarray:
        """An env image as ``(H, W, 3)`` uint8: float images in [0, 1] are scaled, RGBA loses its alpha channel,
        anything else is an error (a float image cast to uint8 would be black, an RGBA one a 4-channel view)."""
        if img.ndim != 3 or img.shape[-1] not in (3, 4):
            raise EnvError(f"ForeignEnvAdapter: view {view!r} must be an (H, W, 3) RGB (or RGBA) image, got shape "
                           f"{img.shape}")
        if img.shape[-1] == 4:
            img = img[..., :3]
        if np.issubdtype(img.dtype, np.floating):
            lo, hi = (float(img.min()), float(img.max())) if img.size else (0.0, 0.0)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo >= 0.0 and hi <= 1.0):
                raise EnvError(f"ForeignEnvAdapter: view {view!r} is a float image with values in [{lo:.3g}, "
                               f"{hi:.3g}]; float images must lie in [0, 1] (or give uint8 0..255)")
            return np.round(img * 255.0).astype(np.uint8)
        if img.dtype != np.uint8:
            raise EnvError(f"ForeignEnvAdapter: view {view!r} has dtype {img.dtype}; give uint8 0..255 or float "
                           f"in [0, 1]")
        return img

    def _convert(self, raw, info) -> tuple[dict, dict]:
        info = {k: (to_numpy(v) if hasattr(v, "shape") else v) for k, v in dict(info).items()}
        info = {k: (v.item() if isinstance(v, np.ndarray) and v.size == 1 else v) for k, v in info.items()}
        state = self._state(raw, info)
        obs = {**self.observation(raw), "state": state.astype(np.float32)}
        info["ee_pose_base"] = state[list(self.embodiment.ee_state)].copy()
        info["base_pose"] = (np.zeros(3) if self._base_pose is None
                             else np.asarray(self._base_pose(raw, info), np.float64))
        done = self.success(info) if callable(self.success) else info.get(self.success, False)
        info["is_success"] = bool(done)
        self._last_obs = obs
        return obs, info

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed=None, options=None):
        inner = self.env.unwrapped
        if seed is None and self._episode_seeds is not None:
            # an env with its own RNG (ManiSkill) does not replay reset() after reset(seed=s); draw each unseeded
            # episode's seed from a stream seeded by s, so the sequence of episodes is reproducible as Gymnasium's
            # reset contract requires
            seed_in = int(self._episode_seeds.integers(2**31 - 1))
        else:
            seed_in = seed
        raw, info = self.env.reset(seed=seed_in, options=options)
        if seed is not None:
            if self._seeds_itself is None:  # does the simulator seed Gymnasium's generator itself?
                self._seeds_itself = getattr(inner, "_np_random_seed", None) == seed
            if not self._seeds_itself:
                # it leaves Gymnasium's generator unseeded: seed it as Env.reset would, so env.np_random follows
                # reset(seed=...) (gymnasium's check_env requires it)
                inner._np_random, inner._np_random_seed = gym.utils.seeding.np_random(seed)
                self._episode_seeds = np.random.default_rng(seed)
        # an env that reports success only from its first step on is checked there
        self._success_seen = callable(self.success) or self.success in info
        obs, info = self._convert(raw, info)
        info["instruction"] = self.instruction
        return obs, info

    def _check_action(self, action) -> np.ndarray:
        names = self.embodiment.action_names
        try:
            a = np.asarray(action, dtype=np.float32)
        except (TypeError, ValueError):
            raise ValueError(f"ForeignEnvAdapter: action must be numbers of shape ({len(names)},), got "
                             f"{type(action).__name__}") from None
        if a.shape != (self.embodiment.action_dim,):
            raise ValueError(f"ForeignEnvAdapter: action must have shape ({self.embodiment.action_dim},), got "
                             f"{a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"ForeignEnvAdapter: action contains NaN or inf in channels "
                             f"{[names[i] for i in np.flatnonzero(~np.isfinite(a))]}")
        low, high = self.action_space.low, self.action_space.high
        over = (a < low - 1e-6) | (a > high + 1e-6)
        if over.any():
            bad = {names[i]: float(a[i]) for i in np.flatnonzero(over)}
            raise ValueError(f"ForeignEnvAdapter: action outside the action space [{low.min():g}, {high.max():g}] in "
                             f"channels {bad}; clip or rescale it before env.step")
        return np.clip(a, low, high)

    # ------------------------------------------------------------------ state save / restore
    def save_state(self) -> dict:
        """A copy of the inner simulator's full state (ManiSkill ``get_state_dict``) and of every time limit
        around it, re-applied at once so the run continuing from here equals every replay after a restore."""
        inner = self.env.unwrapped
        if not callable(getattr(inner, "get_state_dict", None)):
            raise AttributeError(f"ForeignEnvAdapter.save_state: {type(inner).__name__} has no get_state_dict()")

        def clone(x):
            if isinstance(x, dict):
                return {k: clone(v) for k, v in x.items()}
            return x.clone() if hasattr(x, "clone") else x

        # ManiSkill counts an episode's steps on the env itself (``_elapsed_steps``, which truncates it) and
        # get_state_dict leaves that counter out: without it, a look-ahead would eat into the episode's limit
        state = {"sim": clone(inner.get_state_dict()), "elapsed": self._elapsed(), "last_obs": self._last_obs,
                 "inner_elapsed": clone(getattr(inner, "_elapsed_steps", None))}
        self.restore_state(state)
        return state

    def restore_state(self, state: dict) -> None:
        """Return to a state from :meth:`save_state`."""
        if not isinstance(state, dict) or "sim" not in state:
            raise ValueError("ForeignEnvAdapter.restore_state expects a dict returned by save_state()")
        self.env.unwrapped.set_state_dict(state["sim"])
        for w, steps in zip(self._limits(), state["elapsed"]):
            w._elapsed_steps = steps
        if state.get("inner_elapsed") is not None:
            inner = self.env.unwrapped
            inner._elapsed_steps = state["inner_elapsed"].clone() if hasattr(state["inner_elapsed"], "clone") \
                else state["inner_elapsed"]
        self._last_obs = state["last_obs"]

    def step_physics(self, action) -> dict:
        """One :meth:`step` for look-ahead between :meth:`save_state` and :meth:`restore_state` (expert labels):
        only its ``info`` (with ``ee_pose_base`` and ``base_pose``) is returned."""
        return self.step(action)[4]

    def _limits(self) -> list:
        out, e = [], self.env
        while isinstance(e, gym.Wrapper):
            if hasattr(e, "_elapsed_steps"):
                out.append(e)
            e = e.env
        return out

    def _elapsed(self) -> list:
        return [w._elapsed_steps for w in self._limits()]

    def step(self, action):
        a = self._check_action(action)
        raw, reward, terminated, truncated, info = self.env.step(a)
        if not self._success_seen:
            if self.success not in info:
                raise EnvError(f"ForeignEnvAdapter: the env's info has no success key {self.success!r} (at reset "
                               f"or step it has {sorted(info)}); pass success=<key> or a callable info -> bool")
            self._success_seen = True
        obs, info = self._convert(raw, info)
        return obs, float(to_numpy(reward)), bool(to_numpy(terminated)), bool(to_numpy(truncated)), info
