"""Every key of configs/default.yaml reaches the code it configures.

One ``torchcap fit --stages surface`` of a short synthetic clip sets a changed
value for every key with ``--set``. While it runs, each config section records every read
of its fields with the module that read it; the solver defaults are caught where the pose
stage hands them to Levenberg-Marquardt. Each key must be read with its changed value by
the code of its section: ``subject`` keys inside ``torchcap.detect``, ``pose`` keys inside
``torchcap.pose``, ``silhouette`` keys inside
``torchcap.silhouette``, ``refine`` keys inside ``torchcap.refine`` (``refine.resegment`` in
the refine stage), ``surface`` keys inside ``torchcap.surface``, ``export`` keys where
``fit`` writes the exports, the camera and runtime keys where ``fit`` builds the camera and
the reader, the ``solver`` keys in the LM options of the pose stage's solves
(``solver.reference_px_per_m``, how the stages weigh pixel residuals, inside ``torchcap.pose``).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers import require_default_models

import torchcap.config as config_module
from torchcap.cli.main import main
from torchcap.config import Config, default_config_path, load_config

CONSUMERS = {
    "camera": "torchcap.fit.inputs",  # resolve_camera
    "subject": "torchcap.detect",  # subject_options, read for the detect stage
    "pose": "torchcap.pose",
    "silhouette": "torchcap.silhouette",
    "refine": "torchcap.refine",
    "surface": "torchcap.surface",
    "export": "torchcap.fit",  # run_fit and write_exports (torchcap.fit.exports)
    "runtime": "torchcap.fit.inputs",  # open_reader -> FrameReader's budget
}
"""Where each section's keys must be read (a module or a package prefix)."""

KEY_CONSUMERS = {
    "refine.resegment": "torchcap.fit",  # the refine stage's second silhouette pass
    "runtime.threads": "torchcap.fit",  # run_fit's thread setting
    "runtime.chunk_frames": "torchcap.fit",  # run_fit's chunks
    "runtime.chunk_overlap": "torchcap.fit",  # the detection's chunks (torchcap.fit.chunks)
    "solver.reference_px_per_m": "torchcap.pose",  # how the stages weigh pixels, not an LM option
}
"""Keys read outside their section's package."""

SPIED = ("solver",)
"""Sections checked at the LM call instead (``dataclasses.asdict`` reads them)."""

CHANGED: dict[str, Any] = {
    "pose.e3d_align": "global",
    "pose.window": 40,  # the 24-frame clip is one window either way
    "pose.overlap": 8,
    "pose.dct_k": 6,
    "silhouette.max_crop_px": 100,  # below the clip's crop height, so the reduced path runs
    "runtime.frame_cache_mb": 64.0,
    "runtime.threads": 1,
    "runtime.chunk_frames": 20,  # the 24-frame clip in two chunks
    "runtime.chunk_overlap": 11,
    "refine.matcher": "brute",
    "refine.stab_depth": 0.6,  # in [0, 1]
    "refine.stab_relative_depth": 2.0,
    "refine.stab_torso_depth": 0.5,
    "refine.inside_weight": 0.7,  # in (0, 1]
    "refine.min_matches": 5,  # the 320x240 clip's outlines are short
    "surface.placement": "decimate",
    "surface.num_nodes": 300,  # a smaller graph keeps the test fast
    "surface.min_matches": 5,
    "surface.window": 4,
    "surface.render_scale": 0.5,
    "export.mesh_sequence": "ply",
    "export.usd": "false",
    "export.morph_targets": 5,
}
"""Changed values where ``x * 1.25`` or ``x + 1`` would not exercise the key."""


def _changed(section: str, key: str, value: Any) -> Any:
    name = f"{section}.{key}"
    if name in CHANGED:
        return CHANGED[name]
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 1.25
    raise AssertionError(f"add a changed value for {name} ({value!r}) to CHANGED")


def _keys() -> list[tuple[str, str, Any]]:
    data = yaml.safe_load(default_config_path().read_text(encoding="utf-8"))
    return [(s, k, v) for s, keys in data.items() for k, v in keys.items()]


def test_every_default_key_is_covered() -> None:
    keys = _keys()
    assert len(keys) > 20
    sections = {f.name for f in dataclasses.fields(Config)}
    assert {s for s, _, _ in keys} == sections == set(CONSUMERS) | set(SPIED)


@pytest.mark.slow
def test_every_key_reaches_its_consumer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    require_default_models()
    syn = tmp_path / "S"
    assert main(["synth", "--out", str(syn), "--frames", "24", "--size", "320x240",
                 "--motion", "walk", "--quiet"]) == 0
    keys = _keys()
    changed = {(s, k): _changed(s, k, v) for s, k, v in keys}
    reads: list[tuple[str, str, Any, str]] = []
    section_of = {type(getattr(Config(), f.name)): f.name for f in dataclasses.fields(Config)}
    for cls, section in section_of.items():
        names = {f.name for f in dataclasses.fields(cls)}

        def record(self: Any, name: str, _names: set[str] = names,
                   _section: str = section) -> Any:
            value = object.__getattribute__(self, name)
            if name in _names:
                reads.append((_section, name, value, sys._getframe(1).f_globals["__name__"]))
            return value

        monkeypatch.setattr(cls, "__getattribute__", record, raising=False)
    lm_configs: list[Any] = []
    from torchcap.pose import estimate

    real_lm = estimate.levenberg_marquardt

    def spy(*args: Any, **kwargs: Any) -> Any:
        lm_configs.append(kwargs["config"])
        return real_lm(*args, **kwargs)

    monkeypatch.setattr(estimate, "levenberg_marquardt", spy)
    sets = [a for (s, k), v in changed.items() for a in ("--set", f"{s}.{k}={v!r}"
                                                           if isinstance(v, str)
                                                           else f"{s}.{k}={v}")]
    # no --intrinsics: the camera comes from camera.fov_deg
    argv = ["fit", "--video", str(syn / "video.mp4"), "--template", str(syn / "template.npz"),
            "--out", str(tmp_path / "F"),
            "--stages", "surface", "--quiet", *sets]
    assert main(argv) == 0, capsys.readouterr().err
    monkeypatch.undo()  # stop recording; the written config must hold every changed value
    assert load_config(tmp_path / "F" / "config.yaml").to_dict() == {
        s: {k: changed[(s, k)] for s2, k, _ in keys if s2 == s} for s, _, _ in keys}
    missing = []
    for (section, key), value in changed.items():
        if section in SPIED and f"{section}.{key}" not in KEY_CONSUMERS:
            if not lm_configs or any(getattr(c, key) != value for c in lm_configs):
                missing.append(f"{section}.{key}: not in the pose stage's LM options")
            continue
        where = KEY_CONSUMERS.get(f"{section}.{key}") or CONSUMERS[section]
        if not any(s == section and k == key and v == value
                   and (m == where or m.startswith(where + "."))
                   for s, k, v, m in reads):
            seen = sorted({m for s, k, _, m in reads if (s, k) == (section, key)})
            missing.append(f"{section}.{key}: read by {seen or 'nobody'}, not by {where}")
    assert not missing, "config keys that do not reach their code:\n" + "\n".join(missing)
    # the recorder itself can fail: an unread field is not recorded
    assert not [r for r in reads if r[1] == "no_such_key"]
    assert config_module.SolverConfig in section_of
