"""Locations torchcap reads from: the repository's configs and the shared test data."""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent
SHARED_DATA_ENV = "TORCHCAP_SHARED_DATA"


def configs_dir() -> Path:
    """The ``configs/`` folder: inside the package when installed from a wheel, else the checkout's.

    The wheel carries the top-level ``configs/`` as ``torchcap/configs``
    (pyproject.toml); an editable install or a checkout reads ``configs/`` beside
    the package. The package's own copy comes first, so that an unrelated
    ``configs`` folder beside an installed package is never read.
    """
    for candidate in (PACKAGE_DIR / "configs", REPO_DIR / "configs"):
        if candidate.is_dir():
            return candidate
    return REPO_DIR / "configs"


def shared_data_dir() -> Path:
    """Real test data: ``$TORCHCAP_SHARED_DATA``, else ``../shared/data`` beside the checkout."""
    env = os.environ.get(SHARED_DATA_ENV)
    if env:
        return Path(env)
    return REPO_DIR.parent / "shared" / "data"
