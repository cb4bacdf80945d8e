"""CPU threads and the OpenMP wait policy (torchcap/threads.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchcap.threads as threads
from torchcap.config import Config, RuntimeConfig
from torchcap.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent

_PROBE = ("import json, os, sys\n{pre}\nimport torchcap, torchcap.threads as t\n"
          "print(json.dumps([os.environ.get('OMP_WAIT_POLICY'), t.wait_policy(), "
          "t.onnx_spinning(), t.policy_set_by_torchcap()]))")


def _probe(pre: str = "", policy: str | None = None) -> list[object]:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if policy is not None:
        env["OMP_WAIT_POLICY"] = policy
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run([sys.executable, "-c", _PROBE.format(pre=pre)], env=env, check=True,
                         capture_output=True, text=True, cwd=ROOT)
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


def test_import_sets_the_passive_wait_unless_the_user_chose() -> None:
    assert _probe() == ["PASSIVE", "passive", False, True]
    assert _probe(policy="ACTIVE") == ["ACTIVE", "active", True, False]
    assert _probe(policy="passive") == ["passive", "passive", False, False]
    # torch loaded first: OpenMP has read the (unset) policy already; torchcap leaves it
    assert _probe(pre="import torch") == [None, "default", False, False]


def test_resolve_threads() -> None:
    cores = threads.available_cores()
    assert threads.auto_threads() == min(cores, threads.MAX_AUTO_THREADS)
    assert threads.resolve_threads(None) == threads.resolve_threads(0) == threads.auto_threads()
    assert threads.resolve_threads(3) == 3
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ConfigError, match=r"--threads \(runtime.threads\) must be a whole "
                           "number >= 1, or 0"):
            threads.resolve_threads(bad)  # type: ignore[arg-type]


def test_using_threads_restores_torch_and_the_sessions_count() -> None:
    before = torch.get_num_threads()
    with threads.using_threads(1) as n:
        assert n == 1 and torch.get_num_threads() == 1 and threads.current_threads() == 1
        from torchcap.detect.session import default_threads

        assert default_threads() == 1  # onnxruntime sessions opened now get one thread
    assert torch.get_num_threads() == before
    assert threads.current_threads() == threads.auto_threads()
    with pytest.raises(ConfigError):
        with threads.using_threads(-2):
            pass
    assert torch.get_num_threads() == before


def test_runtime_threads_is_checked() -> None:
    assert Config().runtime.threads == 0
    with pytest.raises(ConfigError, match="runtime.threads must be >= 0"):
        Config(runtime=RuntimeConfig(threads=-1)).validate()


def test_fit_and_segment_refuse_bad_threads(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from torchcap.cli.main import main

    clip = tmp_path / "missing.mp4"
    for cmd in ("fit", "segment"):
        assert main([cmd, "--video", str(clip), "--out", str(tmp_path / cmd), "--threads",
                     "-3"]) == 2
        err = [e for e in capsys.readouterr().err.splitlines() if e.startswith("torchcap: ")]
        assert len(err) == 1 and "--threads (runtime.threads) must be a whole number" in err[0]
