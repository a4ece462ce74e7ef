"""Where episodes run: this process (the default) or a Ray cluster (``--backend ray [--address ADDR]``).

A backend runs ``fn(shared, item)`` for every item and hands each result to ``on_result(item, result)`` as it
arrives; ``shared`` (the job: settings and packed checkpoints) is sent to the workers once (Ray's object store),
items are small (an episode seed). Results come back in completion order; callers that write files keep their
own order (seed order) and store every result at once, so a stopped run keeps what finished.

* :class:`LocalBackend`: a plain loop here (no Ray import).
* :class:`RayBackend`: one Ray task per item, one CPU and one torch thread each by default; a task whose worker
  dies (killed, out of memory, a lost node) is retried elsewhere by Ray (``max_retries``) and delivered once; an
  exception raised by ``fn`` itself is not retried (it is a bug or bad input) and stops the run with its message;
  Ctrl-C cancels what is still pending and re-raises, after every finished result was handed over. A progress bar
  counts finished items over all workers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass

__all__ = ["LocalBackend", "RayBackend", "make_backend", "BACKENDS", "BackendError"]

BACKENDS = ("local", "ray")


class BackendError(ValueError):
    """A backend that cannot run here: Ray not installed, or no Ray cluster at the given address."""


class LocalBackend:
    """Run every item in this process, in order."""

    name = "local"

    def run(self, fn: Callable, shared, items: Iterable, on_result: Callable, desc: str = "",
            progress: bool = True) -> None:
        from tqdm.auto import tqdm

        items = list(items)
        for item in tqdm(items, desc=desc, disable=not progress or not items, unit="ep"):
            on_result(item, fn(shared, item))

    def close(self) -> None:
        pass


def _ray():
    try:
        import ray
    except ImportError:
        raise BackendError("--backend ray needs Ray, which is not installed: pip install 'dt-gym[ray]' (or pip "
                           "install ray)") from None
    return ray


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """One line at once if nothing listens at ``host:port`` (``ray://host:port`` too)."""
    import socket

    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise BackendError(f"--address {address!r}: expected HOST:PORT (what `ray start --head` prints), or 'auto'")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as e:
        raise BackendError(f"--backend ray: no Ray cluster answers at {address} ({e.strerror or e}); start one with "
                           f"`ray start --head` and pass the address it prints") from None


def _call(fn: Callable, shared, item, threads: int):
    """What a Ray worker runs: ``fn(shared, item)`` with ``threads`` torch threads (one by default: a worker per
    CPU, and oversubscribed OpenMP pools are slow)."""
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:
        pass
    return fn(shared, item)


@dataclass
class RayBackend:
    """Run items as Ray tasks.

    Args:
        address: a running cluster (``ray start --head`` prints it, e.g. ``"10.0.0.1:6379"``, or ``"auto"``);
            ``None`` starts a local instance with ``num_cpus`` CPUs (all of this machine's by default).
        num_cpus: CPUs of the local instance (ignored with ``address``).
        cpus_per_task: CPUs Ray reserves per task (and torch threads it uses).
        max_retries: how often a task whose worker died is retried.
    """

    address: str | None = None
    num_cpus: int | None = None
    cpus_per_task: int = 1
    max_retries: int = 3
    name = "ray"

    def __post_init__(self):
        ray = _ray()
        if self.address not in (None, "auto", "local"):
            _check_reachable(self.address)  # ray.init waits minutes on an address nobody listens at
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
            if self.address is None:
                kwargs["num_cpus"] = self.num_cpus or os.cpu_count()
            try:
                ray.init(address=self.address, **kwargs)
            except (ConnectionError, RuntimeError, ValueError, TimeoutError) as e:
                where = self.address or "a new local instance"
                first = (str(e).strip().splitlines() or [type(e).__name__])[0]
                raise BackendError(f"--backend ray: cannot reach a Ray cluster at {where} ({first}); start one with "
                                   f"`ray start --head` and pass the address it prints") from None
        self._ray = ray

    def run(self, fn: Callable, shared, items: Iterable, on_result: Callable, desc: str = "",
            progress: bool = True) -> None:
        from tqdm.auto import tqdm

        ray = self._ray
        items = list(items)
        if not items:
            return
        shared_ref = ray.put(shared)  # once, however many tasks read it
        remote = ray.remote(num_cpus=self.cpus_per_task, max_retries=self.max_retries,
                            retry_exceptions=False)(_call)
        pending = {remote.remote(fn, shared_ref, item, self.cpus_per_task): item for item in items}
        bar = tqdm(total=len(items), desc=f"{desc} (ray)", disable=not progress, unit="ep")
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in done:
                    item = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:  # fn raised: show its own error, not Ray's wrapper
                        cause = e.as_instanceof_cause() if hasattr(e, "as_instanceof_cause") else e
                        raise cause from None
                    on_result(item, result)
                    bar.update(1)
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        finally:
            bar.close()

    def close(self) -> None:
        if self.address is None and self._ray.is_initialized():
            self._ray.shutdown()


def make_backend(name: str = "local", address: str | None = None, num_cpus: int | None = None):
    """The backend ``name`` (``"local"`` or ``"ray"``); ``address`` is only for Ray."""
    if name == "local":
        if address:
            raise BackendError("--address is for --backend ray")
        return LocalBackend()
    if name == "ray":
        return RayBackend(address=address, num_cpus=num_cpus)
    raise BackendError(f"unknown backend {name!r}; choose from {BACKENDS}")
