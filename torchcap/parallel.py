"""Where a stage's independent pieces run: here, one after another, or as Ray tasks.

A stage that splits its work into pieces (chunks of frames, groups of windows)
hands them to an :class:`Executor`'s :meth:`~Executor.map`: ``fn(item, *shared)``
for every item, the results in the items' order. :class:`LocalExecutor` runs
them in this process, in order; :class:`RayExecutor` submits each as a Ray
task (``num_cpus`` the threads per task, retried when its worker dies), puts
every shared object in the object store once per executor (:func:`ray.put`,
cached by identity, so the template and the configuration travel once per run)
and keeps at most ``max_in_flight`` tasks submitted (:func:`ray.wait`). Both
call ``on_result(index, result)`` as each piece finishes, in this process,
which is where the stages write their checkpoints.

The functions given to :meth:`~Executor.map` must be module-level (Ray pickles
them by reference), and the same pieces give the same results either way:
the pieces are the stage's, not the executor's (``runtime.chunk_frames``).

The Ray connection helpers (:func:`effective_address`, :func:`connect_ray`) are
here too, shared by ``torchcap batch`` and ``torchcap fit --ray-address``.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

from torchcap.errors import ConfigError, TorchcapError

CONNECT_TIMEOUT = 10.0
"""Seconds to wait for a Ray cluster's address to answer before giving up."""

RAY_HINT = "pip install 'torchcap[cluster]'"
"""How to install Ray for ``--ray-address``."""

DEFAULT_RETRIES = 3
"""Times a Ray task is run again when its worker process dies."""


class Pieces(Sequence[Any]):
    """``make(0), ..., make(count - 1)``, each made when asked for (not kept).

    A stage's pieces built on demand: :class:`Executor` asks for each just before
    it runs (Ray: before it is submitted), so a long clip never holds all of them.

    Example:
        >>> list(Pieces(3, lambda i: i * i))
        [0, 1, 4]
    """

    def __init__(self, count: int, make: Callable[[int], Any]) -> None:
        self.size, self.make = int(count), make

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, i: int) -> Any:  # type: ignore[override]
        if not isinstance(i, int):
            raise TypeError("Pieces are indexed by int")
        if not -self.size <= i < self.size:
            raise IndexError(i)
        return self.make(i % self.size)


def one_line(text: object) -> str:
    """``text`` on one line (newlines and runs of spaces folded)."""
    return " ".join(str(text).split())


class Executor:
    """Runs a stage's pieces (module doc); the base class runs them here, in order.

    Attributes:
        name: ``local`` or ``ray``.
        workers: How many pieces can run at once.
        tasks: Pieces run so far.
        seconds: Wall seconds spent in :meth:`map` so far.
    """

    name = "local"

    def __init__(self) -> None:
        self.workers = 1
        self.tasks = 0
        self.seconds = 0.0

    def map(self, fn: Callable[..., Any], items: Sequence[Any], shared: Sequence[Any] = (), *,
            on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
        """``[fn(item, *shared) for item in items]``; ``on_result(i, result)`` as each ends.

        Raises:
            Whatever ``fn`` raises (the first failing piece's error).
        """
        t0 = time.perf_counter()
        out: list[Any] = []
        try:
            for i, item in enumerate(items):
                r = fn(item, *shared)
                self.tasks += 1
                if on_result is not None:
                    on_result(i, r)
                out.append(r)
        finally:
            self.seconds += time.perf_counter() - t0
        return out

    def describe(self) -> str:
        """One line: where the pieces run."""
        return "in this process"

    def close(self) -> None:
        """Release what the executor holds (nothing here)."""


LocalExecutor = Executor
"""The pieces run here, in order (the default)."""


class RayExecutor(Executor):
    """The pieces as Ray tasks (module doc).

    Args:
        ray: The ``ray`` module, initialised (:func:`connect_ray`).
        address: The address it was connected with (for messages).
        cpus_per_task: ``num_cpus`` of each task (the threads each uses).
        retries: Times a task is run again when its worker dies.
        max_in_flight: Tasks submitted at a time (default: twice the cluster's
            CPUs over ``cpus_per_task``).
        started: Whether this process started the Ray session (then
            :meth:`close` shuts it down).
    """

    name = "ray"

    def __init__(self, ray: Any, address: str, *, cpus_per_task: int = 1,
                 retries: int = DEFAULT_RETRIES, max_in_flight: int | None = None,
                 started: bool = False) -> None:
        super().__init__()
        if cpus_per_task < 1:
            raise ConfigError(f"cpus_per_task must be >= 1, got {cpus_per_task}")
        if retries < 0:
            raise ConfigError(f"retries must be >= 0, got {retries}")
        self.ray, self.address, self.started = ray, address, started
        self.cpus_per_task, self.retries = int(cpus_per_task), int(retries)
        self.cpus = float(ray.cluster_resources().get("CPU", 1.0))
        self.workers = max(1, int(self.cpus // self.cpus_per_task))
        self.max_in_flight = (max(1, 2 * self.workers) if max_in_flight is None
                              else int(max_in_flight))
        if self.max_in_flight < 1:
            raise ConfigError(f"max_in_flight must be >= 1, got {max_in_flight}")
        self._remote: dict[Any, Any] = {}
        self._refs: dict[int, tuple[Any, Any]] = {}  # id(obj) -> (obj kept alive, ObjectRef)
        self.put_count = 0
        """Objects put in the object store so far (each shared object once)."""

    def describe(self) -> str:
        """One line: the cluster and the tasks' size."""
        return (f"on Ray ({self.address}): {self.cpus:g} CPUs, {self.cpus_per_task} per task, "
                f"at most {self.max_in_flight} in flight")

    def share(self, obj: Any) -> Any:
        """The object store's reference of ``obj`` (put once per executor)."""
        got = self._refs.get(id(obj))
        if got is not None and got[0] is obj:
            return got[1]
        ref = self.ray.put(obj)
        self._refs[id(obj)] = (obj, ref)
        self.put_count += 1
        return ref

    def _task(self) -> Any:
        remote = self._remote.get(run_piece)
        if remote is None:
            remote = self.ray.remote(num_cpus=self.cpus_per_task,
                                     max_retries=self.retries)(run_piece)
            self._remote[run_piece] = remote
        return remote

    def map(self, fn: Callable[..., Any], items: Sequence[Any], shared: Sequence[Any] = (), *,
            on_result: Callable[[int, Any], None] | None = None) -> list[Any]:
        """As :meth:`Executor.map`, as Ray tasks (at most ``max_in_flight`` submitted).

        Raises:
            TorchcapError: The first failing piece's own error when it is one
                (a user error raised inside the task), else one naming the task's
                failure (a worker that died more than ``retries`` times).
        """
        ray = self.ray
        t0 = time.perf_counter()
        remote = self._task()
        refs = [self.share(s) for s in shared]
        results: list[Any] = [None] * len(items)
        queue = list(range(len(items)))
        pending: dict[Any, int] = {}
        try:
            while queue or pending:
                while queue and len(pending) < self.max_in_flight:
                    i = queue.pop(0)
                    pending[remote.remote(fn, self.cpus_per_task, items[i], *refs)] = i
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    i = pending.pop(ref)
                    try:
                        r = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - Ray's task errors, one line each
                        raise task_error(exc, self.retries, getattr(fn, "__name__", "task"),
                                         i) from None
                    self.tasks += 1
                    results[i] = r
                    if on_result is not None:
                        on_result(i, r)
        finally:
            for ref in pending:  # interrupted or failed: the rest is not needed
                ray.cancel(ref, force=True)
            self.seconds += time.perf_counter() - t0
        return results

    def close(self) -> None:
        """Drop the shared objects; shut Ray down if this process started it."""
        self._refs.clear()
        self._remote.clear()
        if self.started and self.ray.is_initialized():
            self.ray.shutdown()
        self.started = False


def run_piece(fn: Callable[..., Any], threads: int, item: Any, *shared: Any) -> Any:
    """A Ray task: ``fn(item, *shared)`` with torch and onnxruntime on ``threads`` threads."""
    from torchcap.threads import using_threads

    with using_threads(threads):
        return fn(item, *shared)


def task_error(exc: Exception, retries: int, what: str, index: int) -> TorchcapError:
    """The error to raise for a failed Ray task: its own ``TorchcapError``, or a one-line one."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, TorchcapError):
        return cause
    if isinstance(exc, TorchcapError):
        return exc
    name = type(exc).__name__
    if "WorkerCrashed" in name or "NodeDied" in name or "ActorDied" in name:
        return TorchcapError(f"the Ray worker running piece {index} of {what} died "
                             f"{retries + 1} time(s) ({name}); rerun the same command to "
                             "resume from the checkpoints")
    text = str(cause if cause is not None else exc).strip()
    first = one_line(text.splitlines()[0]) if text else ""
    return TorchcapError(f"piece {index} of {what} failed on Ray ({name}: {first})")


def effective_address(ray_address: str | None) -> str | None:
    """The Ray address a run uses: ``ray_address``, replaced by ``RAY_ADDRESS`` as Ray does.

    ``RAY_ADDRESS`` (when set and not empty) replaces a missing address and ``auto``;
    ``None`` means the local backend (no Ray).
    """
    env = os.environ.get("RAY_ADDRESS") or None
    if ray_address is None or ray_address == "auto":
        return env if env is not None else ray_address
    return ray_address


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """Raise unless ``HOST:PORT`` (or ``ray://HOST:PORT``) accepts a connection within ``timeout``.

    Raises:
        ConfigError: On a malformed address or one that does not answer.
    """
    hostport = address.split("://", 1)[-1].rstrip("/")
    host, _, port = hostport.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit():
        raise ConfigError(f"--ray-address expects local, auto or HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else (
            exc.strerror or type(exc).__name__)
        raise ConfigError(f"cannot reach a Ray cluster at {address} ({reason}); start one with "
                          "`ray start --head`, or check --ray-address and RAY_ADDRESS") from None


def import_ray() -> Any:
    """The ``ray`` module.

    Raises:
        ConfigError: If Ray is not installed (naming ``pip install 'torchcap[cluster]'``).
    """
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--ray-address needs Ray, which is not installed: {RAY_HINT}") from None
    return ray


def connect_ray(address: str) -> tuple[Any, bool]:
    """Start or join Ray for ``address`` (:func:`effective_address`'s value).

    A Ray session already started in this process (``ray.init`` by the caller)
    is used as it is.

    Returns:
        ``(ray, started)``: the module and whether this call started the session.

    Raises:
        ConfigError: Without Ray, on an unreachable address, or when ``ray.init`` fails.
    """
    ray = import_ray()
    if ray.is_initialized():
        return ray, False
    if address not in ("local", "auto"):
        check_reachable(address)
    try:
        ray.init(address=address, logging_level=logging.WARNING)
    except Exception as exc:  # noqa: BLE001 - Ray raises many types; one line for the user
        where = "start Ray locally" if address == "local" else f"connect to Ray at {address}"
        first = one_line(str(exc).strip().splitlines()[0] if str(exc).strip() else exc)
        raise ConfigError(f"cannot {where} ({type(exc).__name__}: {first}); check --ray-address "
                          "and RAY_ADDRESS") from None
    return ray, True


def open_executor(ray_address: str | None, *, cpus_per_task: int = 1,
                  retries: int = DEFAULT_RETRIES, max_in_flight: int | None = None) -> Executor:
    """The executor of ``--ray-address`` (:func:`effective_address`): local, or Ray tasks.

    Raises:
        ConfigError: Without Ray, or on an address that cannot be reached.
    """
    address = effective_address(ray_address)
    if address is None:
        return LocalExecutor()
    ray, started = connect_ray(address)
    try:
        return RayExecutor(ray, address, cpus_per_task=cpus_per_task, retries=retries,
                           max_in_flight=max_in_flight, started=started)
    except BaseException:
        if started:
            ray.shutdown()
        raise


__all__ = ["CONNECT_TIMEOUT", "DEFAULT_RETRIES", "RAY_HINT", "Executor", "LocalExecutor", "Pieces",
           "RayExecutor", "check_reachable", "connect_ray", "effective_address", "import_ray",
           "one_line", "open_executor", "run_piece", "task_error"]
