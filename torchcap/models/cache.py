"""The model cache: where the converted BlazePose models live, how they are installed and checked.

Layout of a models folder::

    DIR/manifest.json                 checksums, versions, date
    DIR/<name>.onnx                   converted models (NCHW input, symbolic batch)
    DIR/tflite/<name>.tflite          the TFLite sources, kept so a reinstall needs no network

A models folder is self-contained: copy it to another machine and point ``--models-dir`` (or
``$TORCHCAP_MODELS``) at it. Every file is written atomically; the manifest is written last.
"""

from __future__ import annotations

import datetime
import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Literal, NamedTuple

from torchcap.atomic import atomic_write_bytes, atomic_write_text, file_sha256
from torchcap.errors import ConfigError
from torchcap.models.errors import ModelInstallError
from torchcap.models.wheel import (
    MEDIAPIPE_VERSION,
    TFLITE_SOURCES,
    fetch_sources,
    read_sources,
    sha256_bytes,
)

#: The models torchcap installs: BlazePose GHUM full landmarks, the person detector and the
#: selfie segmentation.
MODEL_NAMES = ("pose_landmark_full", "pose_detection", "selfie_segmentation")

MODELS_ENV = "TORCHCAP_MODELS"
WHEEL_ENV = "TORCHCAP_MEDIAPIPE_WHEEL"
MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = 1
TFLITE_DIR = "tflite"

Status = Literal["ok", "missing", "corrupt"]
Log = Callable[[str], Any]


class ModelInfo(NamedTuple):
    """State of one cached model, as :func:`list_models` reports it.

    Attributes:
        name: Model name (one of :data:`MODEL_NAMES`).
        path: Where its ONNX file is (or would be).
        sha256: SHA-256 of the file on disk; ``None`` when the file is missing.
        size: Size of the file in bytes; 0 when missing.
        status: ``"ok"`` (checksum matches the manifest), ``"missing"`` or ``"corrupt"``
            (file present but its checksum differs from, or is absent in, the manifest).
    """

    name: str
    path: Path
    sha256: str | None
    size: int
    status: Status


def _quiet(_: str) -> None:
    return None


def models_dir(override: str | os.PathLike[str] | None = None) -> Path:
    """The models folder.

    Args:
        override: Explicit folder (``--models-dir``); wins over the environment.

    Returns:
        ``override``, else ``$TORCHCAP_MODELS``, else ``$XDG_CACHE_HOME/torchcap/models``, else
        ``~/.cache/torchcap/models``. The folder is not created.

    Example:
        >>> models_dir("/data/models").as_posix()
        '/data/models'
    """
    if override is not None and str(override) != "":
        return Path(override).expanduser()
    env = os.environ.get(MODELS_ENV)
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "torchcap" / "models"


def _check_name(name: str) -> None:
    if name not in MODEL_NAMES:
        raise ConfigError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")


def read_manifest(root: str | os.PathLike[str]) -> dict[str, Any]:
    """The manifest of a models folder; an empty one when it is absent or unreadable."""
    path = Path(root) / MANIFEST_NAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {"models": {}}
    if not isinstance(data, dict) or not isinstance(data.get("models"), dict):
        return {"models": {}}
    return data


def _info(root: Path, name: str, manifest: dict[str, Any]) -> ModelInfo:
    path = root / f"{name}.onnx"
    if not path.is_file():
        return ModelInfo(name, path, None, 0, "missing")
    actual = file_sha256(path)
    entry = manifest["models"].get(name)
    expected = entry.get("sha256") if isinstance(entry, dict) else None
    status: Status = "ok" if actual == expected else "corrupt"
    return ModelInfo(name, path, actual, path.stat().st_size, status)


def list_models(models_dir: str | os.PathLike[str] | None = None) -> list[ModelInfo]:
    """Check every model of a models folder against its manifest.

    Args:
        models_dir: The folder (default: :func:`models_dir`).

    Returns:
        One :class:`ModelInfo` per name of :data:`MODEL_NAMES`, in that order.
    """
    root = _resolve(models_dir)
    manifest = read_manifest(root)
    return [_info(root, name, manifest) for name in MODEL_NAMES]


def _resolve(override: str | os.PathLike[str] | None) -> Path:
    return models_dir(override)


def _cached_sources(root: Path, names: Iterable[str]) -> dict[str, bytes]:
    """The kept TFLite sources whose checksums match the mediapipe release."""
    out = {}
    for name in names:
        path = root / TFLITE_DIR / f"{name}.tflite"
        try:
            data = path.read_bytes()
        except OSError:
            continue
        if sha256_bytes(data) == TFLITE_SOURCES[name][1]:
            out[name] = data
    return out


def _obtain_sources(
    root: Path, names: list[str], wheel: str | os.PathLike[str] | None, log: Log
) -> tuple[dict[str, bytes], str]:
    """TFLite bytes for ``names`` and a word on where they came from."""
    if wheel is not None:
        log(f"torchcap: reading the models from {wheel}")
        return read_sources(wheel, names), str(wheel)
    sources = _cached_sources(root, names)
    todo = [n for n in names if n not in sources]
    if not todo:
        return sources, "cached tflite"
    env_wheel = os.environ.get(WHEEL_ENV)
    if env_wheel:
        log(f"torchcap: reading the models from {env_wheel} (${WHEEL_ENV})")
        sources.update(read_sources(env_wheel, todo))
        return sources, env_wheel
    log(
        f"torchcap: downloading the mediapipe {MEDIAPIPE_VERSION} wheel "
        "(for its model files; mediapipe is not installed)"
    )
    sources.update(fetch_sources(todo))
    return sources, f"pip download mediapipe=={MEDIAPIPE_VERSION}"


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()


def install_models(
    models_dir: str | os.PathLike[str] | None = None,
    *,
    wheel: str | os.PathLike[str] | None = None,
    force: bool = False,
    log: Log = print,
) -> dict[str, Path]:
    """Obtain, convert and cache the BlazePose models.

    The TFLite files come from ``wheel`` if given, else from the folder's own ``tflite/`` copies,
    else from ``$TORCHCAP_MEDIAPIPE_WHEEL``, else from ``pip download --no-deps mediapipe==0.10.21``
    (mediapipe is never installed). Each is checked against its pinned checksum, converted with
    :func:`torchcap.models.convert.convert_tflite` and written with its checksum to the manifest.

    Args:
        models_dir: Target folder (default: :func:`models_dir`).
        wheel: A local mediapipe 0.10.21 wheel to read the models from (offline install).
        force: Re-convert models that are already installed and verified.
        log: Receives one line per step.

    Returns:
        Model name -> path of its ONNX file, for every name of :data:`MODEL_NAMES`.

    Raises:
        ModelInstallError: No network (with the offline recipe in the message), a bad wheel, or
            a folder that cannot be written.
        ModelConversionError: If conversion fails.
    """
    from torchcap.models.convert import CONVERTER_VERSION, convert_tflite

    root = _resolve(models_dir)
    manifest = read_manifest(root)
    current = manifest.get("converter_version") == CONVERTER_VERSION
    infos = {i.name: i for i in (_info(root, n, manifest) for n in MODEL_NAMES)}
    todo = [n for n in MODEL_NAMES if force or not current or infos[n].status != "ok"]
    if not todo:
        log(f"torchcap: models in {root} are installed and verified (--force reinstalls)")
        return {n: infos[n].path for n in MODEL_NAMES}

    sources, origin = _obtain_sources(root, todo, wheel, log)
    entries: dict[str, Any] = dict(manifest["models"]) if current else {}
    try:
        for name in todo:
            data = sources[name]
            tfl_rel = f"{TFLITE_DIR}/{name}.tflite"
            tfl_path = root / tfl_rel
            if not tfl_path.is_file() or file_sha256(tfl_path) != sha256_bytes(data):
                atomic_write_bytes(tfl_path, data)
            log(f"torchcap: converting {name} ({len(data) / 1e6:.1f} MB TFLite) to ONNX")
            model = convert_tflite(
                data,
                name=name,
                doc=f"{name} from mediapipe {MEDIAPIPE_VERSION}, converted by torchcap",
            )
            blob = model.SerializeToString()
            out = root / f"{name}.onnx"
            atomic_write_bytes(out, blob)
            entries[name] = {
                "file": out.name,
                "sha256": sha256_bytes(blob),
                "size": len(blob),
                "source": tfl_rel,
                "source_member": TFLITE_SOURCES[name][0],
                "source_sha256": sha256_bytes(data),
                "installed": _now(),
            }
        new_manifest = {
            "format": MANIFEST_FORMAT,
            "mediapipe_version": MEDIAPIPE_VERSION,
            "converter": "torchcap.models.convert",
            "converter_version": CONVERTER_VERSION,
            "created": _now(),
            "origin": origin,
            "models": {n: entries[n] for n in MODEL_NAMES if n in entries},
        }
        atomic_write_text(root / MANIFEST_NAME, json.dumps(new_manifest, indent=2) + "\n")
    except OSError as exc:
        raise ModelInstallError(
            f"cannot write the models to {root} ({exc.strerror or exc}); pass --models-dir DIR "
            f"(or set {MODELS_ENV}) to a writable folder"
        ) from None
    log(f"torchcap: installed {', '.join(todo)} into {root}")
    return {n: root / f"{n}.onnx" for n in MODEL_NAMES}


def ensure_model(
    name: str, models_dir: str | os.PathLike[str] | None = None, *, log: Log = print
) -> Path:
    """Path of a verified ONNX model, installing the models on first use.

    A missing model triggers an install (one line through ``log``); a model whose checksum
    differs from the manifest (a corrupt cache) is reported in one line and reinstalled, from
    the folder's kept TFLite sources when they are intact (no network needed).

    Args:
        name: One of :data:`MODEL_NAMES`.
        models_dir: The models folder (default: :func:`models_dir`).
        log: Receives the one-line notice of an install.

    Returns:
        Path of ``<models_dir>/<name>.onnx``, checksum verified.

    Raises:
        ConfigError: If ``name`` is not a known model.
        ModelInstallError: If the model is absent and cannot be installed (offline: the message
            says how to use a models folder fetched elsewhere).
    """
    from torchcap.models.convert import CONVERTER_VERSION

    _check_name(name)
    root = _resolve(models_dir)
    manifest = read_manifest(root)
    info = _info(root, name, manifest)
    stale = manifest.get("converter_version") != CONVERTER_VERSION
    if info.status == "ok" and not stale:
        return info.path
    if info.status == "missing":
        log(f"torchcap: installing BlazePose models into {root} (one time) ...")
    elif info.status == "corrupt":
        log(
            f"torchcap: {info.path.name} in {root} fails its checksum (corrupt cache); "
            "reinstalling ..."
        )
    else:
        log(
            f"torchcap: models in {root} were converted by converter version "
            f"{manifest.get('converter_version')!r}; re-converting (one time) ..."
        )
        try:
            install_models(root, log=_quiet)
        except ModelInstallError as exc:  # e.g. a read-only folder copied from elsewhere
            log(f"torchcap: keeping the verified models as they are: {exc}")
            return info.path
    if info.status != "ok":
        install_models(root, log=_quiet)
    info = _info(root, name, read_manifest(root))
    if info.status != "ok":
        raise ModelInstallError(f"{info.path} is still {info.status} after reinstalling")
    return info.path
