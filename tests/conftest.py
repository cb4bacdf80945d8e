"""Shared fixtures: seeding, dtype/device parametrisation and the real data in ../shared/data.

Plain helpers (``require_shared``, ``TOL``) live in ``tests/helpers.py``:
``from helpers import require_shared``. Skip only through its ``skip_or_fail`` /
``skip_unless`` / ``require_shared`` / ``require_default_models``: they fail instead of
skipping when ``CI=true`` (tests/test_skips.py rejects any other skip).
"""

from __future__ import annotations

from collections.abc import Iterator
from importlib.util import find_spec
from pathlib import Path
from typing import Any

import pytest
import torch
from helpers import TOL, require_shared, skip_unless

__all__ = ["TOL", "require_shared"]


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


@pytest.fixture(params=[torch.float32, torch.float64], ids=["f32", "f64"])
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    return request.param


def _devices() -> list[str]:
    return ["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"]


@pytest.fixture(params=_devices())
def device(request: pytest.FixtureRequest) -> torch.device:
    return torch.device(request.param)


@pytest.fixture
def makehuman_dir() -> Path:
    return require_shared("mesh", "makehuman_hm08")


@pytest.fixture(scope="session")
def small_capture(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``(clip, fit folder)`` of a real 16-frame capture (``helpers.make_small_capture``)."""
    from helpers import make_small_capture

    return make_small_capture(tmp_path_factory.mktemp("small_capture"))


@pytest.fixture(scope="module")
def ray_session() -> Iterator[Any]:
    """A local Ray of 2 CPUs for one test module (skipped without Ray)."""
    skip_unless(find_spec("ray") is not None, "ray is not installed (pip install 'torchcap[dev]')")
    import logging

    import ray

    ray.init(num_cpus=2, logging_level=logging.WARNING)
    try:
        yield ray
    finally:
        ray.shutdown()
