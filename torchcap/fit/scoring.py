"""Scores of a ``fit`` output folder against ground truth, into its ``scores.json`` and report.

``fit --gt DIR`` scores the run it just finished (:func:`score_state`);
:func:`rescore` scores a finished output folder afterwards (``torchcap eval
--report``, ``torchcap demo``): it reads the run from ``fit.json``, writes
``scores.json``, adds the scores to ``fit.json`` and renders ``report.html``
again with them. Only files torchcap wrote in that folder are replaced.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from torchcap._version import __version__
from torchcap.errors import InputFileError
from torchcap.eval.sequence import (
    EvalReport,
    GroundTruth,
    evaluate,
    load_ground_truth,
    load_prediction,
)
from torchcap.fit.outdir import OutputDir
from torchcap.report import REPORT_NAME, ReportInfo, render_report

FIT_JSON_NAME = "fit.json"
"""The run's summary in its output folder (:func:`info_json`)."""

SCORES_NAME = "scores.json"
"""``torchcap eval``'s JSON report against the ground truth."""

HEADLINE = ("mpjpe", "pa_mpjpe", "err2d", "iou", "v2v", "chamfer")
"""The metrics a one-line summary shows."""


def headline(report: EvalReport) -> str:
    """One line of the main scores, e.g. ``mpjpe 52.1 mm, iou 0.962 ratio``."""
    s = report.summary
    return ", ".join(f"{k} {s[k]['mean']:.3g} {s[k]['unit']}" for k in HEADLINE if k in s)


def info_json(info: ReportInfo) -> str:
    """``fit.json``: the run's :class:`~torchcap.report.ReportInfo` (scores as their means)."""
    data: dict[str, Any] = {f.name: getattr(info, f.name) for f in dataclasses.fields(info)
                            if f.name != "scores"}
    data["size"] = list(info.size)
    data["stages"] = list(info.stages)
    data["torchcap"] = __version__
    if info.scores is not None:
        data["scores"] = {k: {"mean": v["mean"] if np.isfinite(v["mean"]) else None,
                              "unit": v["unit"]} for k, v in info.scores.summary.items()}
    return json.dumps(data, indent=1, default=float, allow_nan=False) + "\n"


def load_info(path: str | os.PathLike[str]) -> ReportInfo:
    """The :class:`~torchcap.report.ReportInfo` of a ``fit.json`` (without scores).

    Raises:
        InputFileError: If the file is missing or not a ``fit.json``.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        return ReportInfo(input_name=str(data["input_name"]), size=tuple(data["size"]),
                          fps=float(data["fps"]), num_frames=int(data["num_frames"]),
                          stages=tuple(data["stages"]),
                          timings={k: float(v) for k, v in data["timings"].items()},
                          template=str(data.get("template", "")),
                          exports=dict(data.get("exports", {})),
                          messages=list(data.get("messages", [])),
                          cache_used=bool(data.get("cache_used", False)),
                          input_frames=dict(data.get("input_frames", {})))
    except FileNotFoundError:
        raise InputFileError(f"{p} is missing; pass the output folder of torchcap fit") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError,
            ValueError) as exc:
        raise InputFileError(f"{p} is not a fit.json of torchcap fit ({exc}); run torchcap "
                             "fit again") from None


def score_folder(out: OutputDir, truth: GroundTruth) -> EvalReport:
    """Score the folder's outputs against ``truth`` and write ``scores.json`` atomically."""
    report = evaluate(load_prediction(out.path), truth)
    with out.atomic(SCORES_NAME) as tmp:
        report.save_json(tmp)
    return report


def rescore(folder: str | os.PathLike[str], gt: str | os.PathLike[str],
            say: Callable[[str], Any] | None = None) -> EvalReport:
    """Score a finished ``fit`` output folder; update ``scores.json``, ``fit.json`` and the report.

    Args:
        folder: The output folder of ``torchcap fit``.
        gt: The ground truth (a ``torchcap synth`` folder or its ``gt.npz``).
        say: Receives one-line messages.

    Returns:
        The scores.

    Raises:
        InputFileError: If the folder has no ``fit.json``, or the ground truth or the
            outputs cannot be read.
    """
    out = OutputDir.open(folder, overwrite=True,
                         outputs=(SCORES_NAME, FIT_JSON_NAME, REPORT_NAME))
    info = load_info(out.file(FIT_JSON_NAME))
    truth = load_ground_truth(gt)
    report = score_folder(out, truth)
    for warning in report.warnings:
        if say is not None:
            say(f"scores: {warning}")
    info = dataclasses.replace(info, scores=report)
    out.write_text(FIT_JSON_NAME, info_json(info))
    out.write_text(REPORT_NAME, render_report(out.path, info))
    out.prune()
    return report


__all__ = ["FIT_JSON_NAME", "HEADLINE", "SCORES_NAME", "headline", "info_json", "load_info",
           "rescore", "score_folder"]
