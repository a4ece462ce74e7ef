"""A thin PyBullet client: one DIRECT physics server, named bodies, link-mounted cameras and state snapshots that
include Python-side controller state.

PyBullet's ``saveState`` / ``restoreState`` covers the physics (positions, velocities, contacts) but not what a
controller keeps in Python (integrated base command, arm targets, filter, noise RNG). Components register a
``get_state() -> object`` / ``set_state(object)`` pair with :meth:`SimClient.register_state`, and
:meth:`SimClient.save_state` / :meth:`SimClient.restore_state` handle both halves together. The client holds
registered bound methods weakly: the components own the client, and a strong reference back would make a cycle
that keeps the physics server (and its memory) alive until the cyclic garbage collector happens to run.

Poses returned here follow the library's conventions: ``[x, y, z, qw, qx, qy, qz]`` in the world frame.
"""

from __future__ import annotations

import contextlib
import ctypes
import inspect
import os
import sys
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from dt_gym.geometry import quat_from_xyzw

__all__ = ["SimClient", "Snapshot", "CameraSpec"]


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole camera mounted on a link: it looks along the link's +x axis with the link's +z up."""

    fov_deg: float  # vertical field of view
    near: float = 0.02  # near clipping plane (m)
    far: float = 4.0  # far clipping plane (m)

    def __post_init__(self):
        if not 1.0 <= self.fov_deg <= 170.0:
            raise ValueError(f"CameraSpec.fov_deg must be in [1, 170], got {self.fov_deg}")
        if not 0 < self.near < self.far:
            raise ValueError(f"CameraSpec needs 0 < near < far, got near={self.near}, far={self.far}")


@dataclass
class Snapshot:
    """Physics state id + Python-side component states of one :class:`SimClient` world."""

    state_id: int  # pybullet saveState id
    world: int  # world generation the snapshot belongs to (reset_world increments it)
    components: dict = field(default_factory=dict)  # name -> whatever the component's get_state returned


@contextlib.contextmanager
def _quiet_c_stdout():
    """Send the C-level stdout to /dev/null for a moment: PyBullet's connect prints ``argv[0]=`` with printf,
    which would end up in the middle of tables that scripts print."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real file descriptor (e.g. a notebook): leave it
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
        yield
    finally:
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).fflush(None)  # flush libc's buffer while it still points at /dev/null
        os.dup2(saved, fd)
        os.close(saved)


def _hold(fn: Callable) -> Callable[[], Callable | None]:
    """A callable returning ``fn``: weakly for a bound method (``None`` once its object is gone), else strongly."""
    if inspect.ismethod(fn):
        return weakref.WeakMethod(fn)
    return lambda: fn


def _remove_state(client_ref, state_id: int, world: int) -> None:
    client = client_ref()
    if client is not None and client.is_connected and client.world == world:
        client.p.removeState(state_id)


class SimClient:
    """One PyBullet DIRECT server with the project's defaults.

    Args:
        timestep: physics step in seconds (1/240: PyBullet's default, which its solver is tuned for).
        gravity: z gravity in m/s^2.

    Attributes:
        p: the underlying ``pybullet_utils.bullet_client.BulletClient`` (every pybullet function, bound).
        world: generation counter, incremented by :meth:`reset_world`; snapshots of older worlds are refused.
    """

    def __init__(self, timestep: float = 1.0 / 240.0, gravity: float = -9.81):
        if not 0 < timestep <= 0.05:
            raise ValueError(f"SimClient: timestep must be in (0, 0.05] s, got {timestep}")
        self.timestep = float(timestep)
        self.gravity = float(gravity)
        with _quiet_c_stdout():
            self.p = BulletClient(connection_mode=pybullet.DIRECT)
        self._connected = True
        self.world = 0
        self._bodies: dict[str, int] = {}
        # name -> (get_state, set_state), each held through _hold (see the module docstring)
        self._components: dict[str, tuple[Callable[[], Callable | None], Callable[[], Callable | None]]] = {}
        self._configure()

    def _configure(self) -> None:
        self.p.setTimeStep(self.timestep)
        self.p.setGravity(0.0, 0.0, self.gravity)
        # Overlapping pairs in a fixed order, so the same seed gives the same contacts.
        self.p.setPhysicsEngineParameter(deterministicOverlappingPairs=1)

    # ------------------------------------------------------------------ world and bodies
    @property
    def is_connected(self) -> bool:
        return self._connected

    def reset_world(self) -> None:
        """Remove every body and start an empty world (invalidates older snapshots and body ids)."""
        self._require_connected()
        self.p.resetSimulation()
        self._configure()
        self._bodies.clear()
        self._components.clear()
        self.world += 1

    def add_body(self, name: str, body_id: int) -> int:
        """Register ``body_id`` under ``name`` (unique within a world) and return it."""
        if name in self._bodies:
            raise ValueError(f"SimClient: a body named {name!r} already exists")
        self._bodies[name] = int(body_id)
        return int(body_id)

    def body(self, name: str) -> int:
        try:
            return self._bodies[name]
        except KeyError:
            raise KeyError(f"SimClient: no body named {name!r} (have {sorted(self._bodies)})") from None

    def has_body(self, name: str) -> bool:
        return name in self._bodies

    @property
    def bodies(self) -> dict[str, int]:
        """Name -> body id (a copy)."""
        return dict(self._bodies)

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of :attr:`timestep`."""
        for _ in range(n):
            self.p.stepSimulation()

    # ------------------------------------------------------------------ kinematics helpers
    def link_pose(self, body: int, link: int) -> np.ndarray:
        """``(7,)`` world pose of the URDF frame of ``link`` (``-1``: the base).

        Uses ``getLinkState(...)[4:6]`` (the link frame), not ``[0:2]`` (its centre of mass).
        """
        if link == -1:
            pos, orn = self.p.getBasePositionAndOrientation(body)
        else:
            st = self.p.getLinkState(body, link, computeForwardKinematics=True)
            pos, orn = st[4], st[5]
        return np.concatenate([pos, quat_from_xyzw(orn)])

    def base_pose(self, body: int) -> np.ndarray:
        """``(7,)`` world pose of a body's base frame."""
        return self.link_pose(body, -1)

    # ------------------------------------------------------------------ cameras
    def render_from_pose(self, eye: np.ndarray, forward: np.ndarray, up: np.ndarray, width: int, height: int,
                         spec: CameraSpec) -> np.ndarray:
        """``(height, width, 3)`` uint8 RGB image from a camera at ``eye`` looking along ``forward`` (world).

        Uses the CPU TINY renderer without a segmentation mask: on CPU it is faster than the EGL plugin, and
        mixing the two in one client gives blank images.
        """
        view = self.p.computeViewMatrix(list(eye), list(np.asarray(eye) + np.asarray(forward)), list(up))
        proj = self.p.computeProjectionMatrixFOV(spec.fov_deg, width / height, spec.near, spec.far)
        img = self.p.getCameraImage(width, height, view, proj, renderer=pybullet.ER_TINY_RENDERER,
                                    flags=pybullet.ER_NO_SEGMENTATION_MASK)
        return np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()

    def render_link_camera(self, body: int, link: int, width: int, height: int, spec: CameraSpec) -> np.ndarray:
        """Image of a camera mounted on ``link`` (looks along the link's +x, +z up)."""
        st = self.p.getLinkState(body, link, computeForwardKinematics=True)
        R = np.asarray(self.p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return self.render_from_pose(np.asarray(st[4]), R[:, 0], R[:, 2], width, height, spec)

    def render_orbit(self, target, distance: float, yaw_deg: float, pitch_deg: float, width: int, height: int,
                     fov_deg: float = 60.0) -> np.ndarray:
        """Third-person view of ``target`` (world point) from an orbit camera."""
        view = self.p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw_deg, pitch_deg, 0.0, 2)
        proj = self.p.computeProjectionMatrixFOV(fov_deg, width / height, 0.05, 10.0)
        img = self.p.getCameraImage(width, height, view, proj, renderer=pybullet.ER_TINY_RENDERER,
                                    flags=pybullet.ER_NO_SEGMENTATION_MASK)
        return np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()

    # ------------------------------------------------------------------ state snapshots
    def register_state(self, name: str, get_state: Callable[[], object], set_state: Callable[[object], None]) -> None:
        """Include a Python component's state in every snapshot of this world (re-register after reset_world).

        Bound methods are held weakly (a component that is gone drops out of later snapshots); plain functions
        and lambdas strongly, so they must not capture the component (use its bound methods instead)."""
        self._components[name] = (_hold(get_state), _hold(set_state))

    def _live_components(self) -> dict[str, tuple[Callable, Callable]]:
        live = {}
        for name, (get_ref, set_ref) in self._components.items():
            getter, setter = get_ref(), set_ref()
            if getter is not None and setter is not None:
                live[name] = (getter, setter)
        return live

    def save_state(self) -> Snapshot:
        """Snapshot of the physics and every registered component. The physics copy is released when the
        snapshot is garbage-collected (or by :meth:`remove_state`)."""
        self._require_connected()
        snap = Snapshot(self.p.saveState(), self.world, {k: g() for k, (g, _) in self._live_components().items()})
        weakref.finalize(snap, _remove_state, weakref.ref(self), snap.state_id, snap.world)
        return snap

    def restore_state(self, snapshot: Snapshot) -> None:
        """Restore a snapshot taken in the current world (same bodies)."""
        self._require_connected()
        if not isinstance(snapshot, Snapshot):
            raise TypeError(f"SimClient.restore_state: expected a Snapshot, got {type(snapshot).__name__}")
        if snapshot.world != self.world:
            raise ValueError("SimClient.restore_state: the snapshot belongs to an earlier world (the env was reset "
                             "since it was saved); snapshots are valid only within one episode")
        live = self._live_components()
        missing = set(live) - set(snapshot.components)
        if missing:
            raise ValueError(f"SimClient.restore_state: snapshot lacks component states {sorted(missing)}")
        self.p.restoreState(stateId=snapshot.state_id)
        for name, (_, setter) in live.items():
            setter(snapshot.components[name])

    def remove_state(self, snapshot: Snapshot) -> None:
        """Free a snapshot's physics copy now (it cannot be restored afterwards)."""
        _remove_state(weakref.ref(self), snapshot.state_id, snapshot.world)
        snapshot.world = -1

    # ------------------------------------------------------------------ lifetime
    def _require_connected(self) -> None:
        if not self._connected:
            raise RuntimeError("SimClient: the physics client is closed")

    def close(self) -> None:
        """Disconnect (idempotent)."""
        if self._connected:
            self._connected = False
            try:
                self.p.disconnect()
            except pybullet.error:
                pass
