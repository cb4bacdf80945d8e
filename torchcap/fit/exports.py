"""The exports ``fit`` writes after its stages: ``capture.glb``, ``capture.usdc``, ``meshes/``.

:func:`write_exports` builds the run's :class:`~torchcap.export.Capture` (the
final pose, and the surface when the surface stage ran) and writes, through
the output folder's manifest and atomically:

==================  ==========================================================
``capture.glb``     always (:mod:`torchcap.export.gltf`)
``capture.usdc``    ``export.usd``: ``auto`` when usd-core is installed,
                    ``true`` always (checked before any stage runs), ``false`` never
``meshes/``         ``--mesh-sequence ply|obj`` (``export.mesh_sequence``): one
                    file per frame and ``world.json``; mesh files an earlier run
                    wrote there and this one does not are removed
==================  ==========================================================

The exports are re-written by every run (they take seconds); the stages before
them resume from their checkpoints (:mod:`torchcap.fit.stages`).
"""

from __future__ import annotations

import time

from torchcap.errors import ConfigError
from torchcap.export.capture import (
    MESH_INFO_NAME,
    MESHES_DIR,
    Capture,
    build_capture,
    check_mesh_format,
    frame_mesh_name,
    write_frame_mesh,
    write_gltf,
    write_mesh_info,
    write_usd,
)
from torchcap.export.usd import USD_HINT, have_usd
from torchcap.fit.state import FitState

GLTF_NAME = "capture.glb"
USD_NAME = "capture.usdc"


def resolve_usd(mode: str) -> bool:
    """Whether to write ``capture.usdc`` for ``export.usd`` = ``mode``.

    Raises:
        ConfigError: If ``mode`` is ``true`` and usd-core is not installed.
    """
    if mode == "true" and not have_usd():
        raise ConfigError(f"export.usd=true but usd-core is not installed; {USD_HINT}")
    return mode == "true" or (mode == "auto" and have_usd())


def resolve_mesh_format(option: str | None, config_value: str) -> str:
    """``--mesh-sequence`` if given, else ``export.mesh_sequence``; checked.

    Raises:
        ConfigError: On an unknown format.
    """
    return check_mesh_format(config_value if option is None else option)


def write_exports(state: FitState, mesh_format: str, usd: bool) -> dict[str, str]:
    """Write the exports of the run (module doc); one note per file for logs and the report.

    Args:
        state: The run, after its stages (``template``, ``params``).
        mesh_format: ``ply``, ``obj`` or ``none``.
        usd: Whether to write ``capture.usdc``.

    Returns:
        File name to a one-line note.
    """
    assert state.template is not None and state.params is not None
    t0 = time.perf_counter()
    cfg = state.config.export
    surface = None if state.surface is None else state.surface.vertices
    capture = build_capture(state.template, state.params, state.fps, valid=state.valid,
                            surface=surface, morph_targets=cfg.morph_targets, floor=cfg.floor)
    state.say(f"export: {capture.world.describe()}")
    notes: dict[str, str] = {}
    with state.out.atomic(GLTF_NAME) as tmp:
        write_gltf(capture, tmp)
    state.files.append(state.out.file(GLTF_NAME))
    what = ("skinned mesh, skeleton animation" + (f", {capture.morph.describe()}"
                                                  if capture.morph is not None else
                                                  "; no morph targets (no surface stage)"))
    notes[GLTF_NAME] = what
    if capture.morph is not None:
        state.say(f"export: {GLTF_NAME}: {capture.morph.describe()} (against surface.npz)")
    if usd:
        with state.out.atomic(USD_NAME) as tmp:
            write_usd(capture, tmp)
        state.files.append(state.out.file(USD_NAME))
        notes[USD_NAME] = ("UsdSkel skeleton and animation, "
                           + ("the deformed surface" if capture.deformed else "the skinned mesh")
                           + " as time-sampled points")
    elif cfg.usd == "auto":
        state.say(f"export: {USD_NAME} not written: usd-core is not installed ({USD_HINT})")
    written = _write_meshes(state, capture, mesh_format)
    if written:
        notes[f"{MESHES_DIR}/"] = f"{written} {mesh_format.upper()} files and {MESH_INFO_NAME}"
    state.timings["export"] = state.timings.get("export", 0.0) + time.perf_counter() - t0
    return notes


def _write_meshes(state: FitState, capture: Capture, fmt: str) -> int:
    keep: set[str] = set()
    if fmt != "none":
        for i in range(capture.num_frames):
            name = frame_mesh_name(i, fmt)
            with state.out.atomic(name) as tmp:
                write_frame_mesh(capture, i, tmp, fmt)
            keep.add(name)
        info = f"{MESHES_DIR}/{MESH_INFO_NAME}"
        with state.out.atomic(info) as tmp:
            write_mesh_info(capture, tmp)
        keep.add(info)
        state.files.append(state.out.file(MESHES_DIR))
    stale = [n for n in state.out.owned if n.startswith(f"{MESHES_DIR}/") and n not in keep]
    for name in stale:
        state.out.remove(name)
    return len(keep) - 1 if keep else 0


__all__ = ["GLTF_NAME", "USD_NAME", "resolve_mesh_format", "resolve_usd", "write_exports"]
