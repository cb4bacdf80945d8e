"""CPU threads of torch and onnxruntime, and how idle threads wait.

Two settings decide how torchcap shares a machine with other work:

* **how many threads**: ``--threads N`` of the commands, ``runtime.threads`` of the
  config (``0``, the default: :func:`auto_threads`, the cores this process may use,
  at most :data:`MAX_AUTO_THREADS`). :func:`apply_threads` gives torch's intra-op
  pool that many and records it for the onnxruntime sessions opened afterwards
  (:func:`torchcap.detect.session.open_session`).
* **how idle threads wait**: OpenMP threads that spin between parallel regions burn a
  core each; beside another busy process they steal its core and stall their own
  parallel regions (2-30x slower on 2 cores; BENCHMARKS.md, "Sharing the machine").
  ``import torchcap`` therefore sets ``OMP_WAIT_POLICY=PASSIVE`` when the variable is
  unset and torch is not imported yet (OpenMP reads it once, when torch loads), and
  onnxruntime's intra-op threads do not spin (``session.intra_op.allow_spinning``)
  unless the user set ``OMP_WAIT_POLICY=ACTIVE``. Set ``OMP_WAIT_POLICY`` yourself
  to choose otherwise; :func:`wait_policy` says which one is in force.

Example:
    >>> auto_threads() >= 1
    True
    >>> resolve_threads(3)
    3
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

from torchcap.errors import ConfigError

WAIT_POLICY_ENV = "OMP_WAIT_POLICY"
MAX_AUTO_THREADS = 4
"""The most threads ``auto`` picks: torchcap's solves and rasteriser gain little beyond."""

_policy_set_here = False
_threads: int | None = None


def set_passive_wait() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless the user set a policy or torch is loaded.

    Returns:
        Whether this call set it (``import torchcap`` calls it first thing).
    """
    global _policy_set_here
    if WAIT_POLICY_ENV in os.environ or "torch" in sys.modules:
        return False
    os.environ[WAIT_POLICY_ENV] = "PASSIVE"
    _policy_set_here = True
    return True


def wait_policy() -> str:
    """The OpenMP wait policy in force: ``"passive"``, ``"active"`` or ``"default"``.

    ``"default"`` is OpenMP's own (GNU OpenMP spins for a while, then sleeps): the
    variable was unset when torch loaded, before torchcap was imported.
    """
    value = os.environ.get(WAIT_POLICY_ENV, "").strip().lower()
    return value if value in ("passive", "active") else "default"


def policy_set_by_torchcap() -> bool:
    """Whether ``import torchcap`` set the passive policy (the user had set none)."""
    return _policy_set_here


def onnx_spinning() -> bool:
    """Whether onnxruntime's idle intra-op threads may spin: only under an active policy."""
    return wait_policy() == "active"


def available_cores() -> int:
    """CPU cores this process may use (its affinity mask, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def auto_threads() -> int:
    """The default thread count: :func:`available_cores`, at most :data:`MAX_AUTO_THREADS`."""
    return min(available_cores(), MAX_AUTO_THREADS)


def resolve_threads(threads: int | None) -> int:
    """``threads`` itself, or :func:`auto_threads` for ``None`` and ``0``.

    Raises:
        ConfigError: If ``threads`` is negative or not an integer.
    """
    if threads is None or (isinstance(threads, int) and not isinstance(threads, bool)
                           and threads == 0):
        return auto_threads()
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
        raise ConfigError(f"--threads (runtime.threads) must be a whole number >= 1, or 0 for "
                          f"the default ({auto_threads()} here), got {threads!r}")
    return threads


def apply_threads(threads: int | None) -> int:
    """Give torch ``threads`` intra-op threads and record them for onnxruntime.

    Args:
        threads: The count; ``None`` or ``0``: :func:`auto_threads`.

    Returns:
        The count applied.

    Raises:
        ConfigError: If ``threads`` is negative.
    """
    global _threads
    n = resolve_threads(threads)
    import torch

    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    _threads = n
    return n


@contextlib.contextmanager
def using_threads(threads: int | None) -> Iterator[int]:
    """:func:`apply_threads` for the ``with`` block, then restore torch's count and ours.

    ``torchcap fit`` and ``segment`` (:func:`torchcap.fit.run_fit`) run inside one, so a
    program that calls them keeps its own thread setting afterwards.

    Example:
        >>> import torch
        >>> before = torch.get_num_threads()
        >>> with using_threads(1) as n:
        ...     n, torch.get_num_threads()
        (1, 1)
        >>> torch.get_num_threads() == before
        True
    """
    global _threads
    import torch

    before, ours = torch.get_num_threads(), _threads
    n = apply_threads(threads)
    try:
        yield n
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)
        _threads = ours


def current_threads() -> int:
    """The count :func:`apply_threads` set, else :func:`auto_threads`."""
    return _threads if _threads is not None else auto_threads()


__all__ = [
    "MAX_AUTO_THREADS",
    "WAIT_POLICY_ENV",
    "apply_threads",
    "auto_threads",
    "available_cores",
    "current_threads",
    "onnx_spinning",
    "policy_set_by_torchcap",
    "resolve_threads",
    "set_passive_wait",
    "using_threads",
    "wait_policy",
]
