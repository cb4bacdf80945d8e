"""``torchcap batch``: many clips, one command, here or on a Ray cluster.

:func:`~torchcap.batch.clips.plan_clips` turns the command line and a list file
into clips with distinct folder names, :func:`~torchcap.batch.runner.run_batch`
fits each with ``run_fit`` (in this process, or one Ray task per clip) and
:mod:`torchcap.batch.summary` writes ``batch.json`` and ``batch.html``.
"""

from __future__ import annotations

from torchcap.batch.clips import Clip, clip_stem, plan_clips, read_list, unique_names
from torchcap.batch.runner import BatchResult, run_batch
from torchcap.batch.summary import BatchInfo, ClipResult

__all__ = ["BatchInfo", "BatchResult", "Clip", "ClipResult", "clip_stem", "plan_clips",
           "read_list", "run_batch", "unique_names"]
