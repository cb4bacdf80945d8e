"""Process-level memory-allocator setting used by the ``torchcap`` command.

Per-frame stages allocate full-frame buffers (a 1080p z-buffer and
barycentric image are tens of MB). glibc serves blocks that large with
``mmap`` and returns them with ``munmap`` on every free, so each frame pays for
page faults on fresh memory (about 18 ms of a 1080p rasterisation on the
2-core benchmark machine). :func:`keep_large_blocks` raises glibc's mmap and
trim thresholds so that freed buffers are reused instead. It changes the whole
process, so the library never calls it on import; the command-line entry point
does, and so do the benchmarks that say so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 256 << 20
"""Blocks below this come from the heap and are reused after ``free``."""
TRIM_THRESHOLD_BYTES = 1 << 30
"""Free heap memory above this is returned to the system."""

_DONE = False


def keep_large_blocks() -> bool:
    """Set glibc's thresholds (Linux only; a no-op elsewhere). Returns whether it applied."""
    global _DONE
    if _DONE:
        return True
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    _DONE = ok
    return ok
