"""The allocator setting of the torchcap command."""

from __future__ import annotations

import sys

from torchcap._alloc import keep_large_blocks


def test_keep_large_blocks_is_idempotent() -> None:
    first = keep_large_blocks()
    assert keep_large_blocks() == first
    if sys.platform.startswith("linux"):
        assert first  # glibc's mallopt is available on the supported Linux machines
