"""onnxruntime sessions: model files from names or paths, CPU threads, tensor look-up.

Installed model names (``pose_landmark_full``, ``pose_detection``, ...) resolve
through :func:`torchcap.models.ensure_model`, which installs them on first use;
its errors (no network, checksum mismatch) are :class:`~torchcap.errors.TorchcapError`
and reach the user as one line.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torchcap.errors import ConfigError, InputFileError
from torchcap.threads import current_threads, onnx_spinning


def default_threads() -> int:
    """The threads of a session: ``--threads`` / ``runtime.threads`` once applied, else auto.

    See :func:`torchcap.threads.current_threads`.
    """
    return current_threads()


def resolve_model(model: str, models_dir: str | os.PathLike[str] | None = None, *,
                  log: Callable[[str], Any] = print) -> Path:
    """The ONNX file of a spec's ``model`` entry.

    Args:
        model: An absolute path to an ``.onnx`` file, or an installed model name.
        models_dir: Folder of installed models (``--models-dir``); default: the cache.
        log: Receives the one line printed when a model is installed on first use.

    Returns:
        Path of an existing ONNX file.

    Raises:
        InputFileError: If a model path does not exist.
        TorchcapError: Whatever :func:`torchcap.models.ensure_model` raises.
    """
    if os.path.isabs(model):
        path = Path(model)
        if not path.is_file():
            raise InputFileError(f"{path}: no such ONNX model file; check the spec's 'model'")
        return path
    try:
        from torchcap.models import ensure_model
    except ImportError as exc:  # pragma: no cover - the models package ships with torchcap
        raise ConfigError(f"cannot install model {model!r} ({exc}); point the detector spec's "
                          "'model' at an .onnx file instead") from None
    return Path(ensure_model(model, models_dir, log=log))


def open_session(path: str | os.PathLike[str], threads: int | None = None, *,
                 spinning: bool | None = None) -> Any:
    """An onnxruntime CPU session for ``path``.

    Args:
        path: The ONNX file.
        threads: Intra-op threads (default: :func:`default_threads`).
        spinning: Let idle intra-op threads spin, waiting for the next run. Never right
            for one run now and then (the person detector): its threads then spin beside
            the landmark model's and slow it down (on 2 cores, 15 -> 10 ms per landmark
            run when the detector is passive; BENCHMARKS.md, joint detection). Default
            (``None``): only under ``OMP_WAIT_POLICY=ACTIVE``
            (:func:`torchcap.threads.onnx_spinning`), as spinning threads beside another
            busy process slow both down.

    Returns:
        An ``onnxruntime.InferenceSession``.

    Raises:
        InputFileError: If onnxruntime cannot load the file.
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads or default_threads())
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    if not (onnx_spinning() if spinning is None else spinning):
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), sess_options=opts,
                                    providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        msg = " ".join(str(exc).split())[:200]
        raise InputFileError(f"{path}: onnxruntime cannot load this model ({msg}); reinstall it "
                             "(torchcap models install) or check the file") from None


def output_index(session: Any, ref: str | int, where: str) -> int:
    """Position of an output named by name or position.

    Raises:
        ConfigError: If no such output exists; the message lists the outputs.
    """
    outs = session.get_outputs()
    if isinstance(ref, int):
        if ref < len(outs):
            return ref
    else:
        for i, o in enumerate(outs):
            if o.name == ref:
                return i
    listing = ", ".join(f"{i}: {o.name} {o.shape}" for i, o in enumerate(outs))
    raise ConfigError(f"{where}: the model has no output {ref!r}; its outputs are {listing}")


def input_name(session: Any, ref: str | int, where: str) -> str:
    """Name of an input named by name or position.

    Raises:
        ConfigError: If no such input exists; the message lists the inputs.
    """
    ins = session.get_inputs()
    if isinstance(ref, int) and ref < len(ins):
        return str(ins[ref].name)
    for i in ins:
        if i.name == ref:
            return str(i.name)
    listing = ", ".join(f"{i.name} {i.shape}" for i in ins)
    raise ConfigError(f"{where}: the model has no input {ref!r}; its inputs are {listing}")
