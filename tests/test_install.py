"""torchcap installed the way users install it: a wheel in a fresh venv, run from elsewhere.

``python -m build`` makes the sdist and, from it, the wheel (so the sdist must hold
everything the wheel needs); the wheel goes into a new virtual environment outside the
checkout, and the commands run from a temporary folder: nothing of the checkout
(configs/, the editable install, the working directory) can stand in for the package.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CONFIG_FILES = ("default.yaml", "detectors/blazepose_full.yaml",
                "detectors/blazepose_to_torchcap.yaml", "rigs/bvh_cmu.yaml",
                "rigs/bvh_torchcap.yaml", "rigs/gltf_default.yaml", "rigs/makehuman_hm08.yaml")
_IGNORE = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__",
                                 ".pytest_cache", ".mypy_cache", ".ruff_cache")


def _run(args: list[str | Path], cwd: Path, env: dict[str, str], timeout: float = 600
         ) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, (f"{' '.join(map(str, args))} exited {proc.returncode}:\n"
                                  f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def test_packages_listed_in_pyproject_match_the_source_tree() -> None:
    import tomllib
    from setuptools import find_packages

    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    found = set(find_packages(str(ROOT), include=["torchcap*"]))
    configs = {"torchcap.configs"} | {f"torchcap.configs.{d.name}"
                                     for d in (ROOT / "configs").iterdir() if d.is_dir()}
    assert set(listed) == found | configs


def test_configs_dir_prefers_the_package_copy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                              ) -> None:
    from torchcap import paths

    pkg = tmp_path / "site" / "torchcap"
    (pkg / "configs").mkdir(parents=True)
    (tmp_path / "site" / "configs").mkdir()  # someone else's folder beside the package
    monkeypatch.setattr(paths, "PACKAGE_DIR", pkg)
    monkeypatch.setattr(paths, "REPO_DIR", tmp_path / "site")
    assert paths.configs_dir() == pkg / "configs"
    (pkg / "configs").rmdir()
    assert paths.configs_dir() == tmp_path / "site" / "configs"


@pytest.mark.slow
@pytest.mark.e2e
def test_wheel_in_a_fresh_venv_runs_from_another_folder(tmp_path: Path) -> None:
    from helpers import require_default_models

    require_default_models()  # the fit below uses the installed models (the shared cache)
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=_IGNORE)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "build", "--outdir", dist, src], tmp_path, env)
    wheel = next(dist.glob("torchcap-*.whl"))
    sdist = next(dist.glob("torchcap-*.tar.gz"))
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    assert {f"torchcap/configs/{f}" for f in CONFIG_FILES} <= names
    assert not any(n.startswith(("configs/", "tests/")) for n in names)
    with tarfile.open(sdist) as t:
        members = {m.split("/", 1)[1] for m in t.getnames() if "/" in m}
    assert {f"configs/{f}" for f in CONFIG_FILES} <= members

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", venv], tmp_path, env)
    py, exe = venv / "bin" / "python", venv / "bin" / "torchcap"
    pip = [py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    _run([*pip, os.environ.get("TORCHCAP_TORCH", "torch==2.13.0")], tmp_path, env)
    _run([*pip, wheel], tmp_path, env)

    work = tmp_path / "elsewhere"
    work.mkdir()
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    where = _run([py, "-c", "import json, torchcap, torchcap.paths as p; print(json.dumps("
                  "[torchcap.__file__, str(p.configs_dir())]))"], work, env)
    module, configs = json.loads(where.stdout)
    site = str(venv)
    assert module.startswith(site) and configs.startswith(site), (module, configs)

    assert "fit" in _run([exe, "--help"], work, env).stdout
    assert "pose_landmark_full" in _run([exe, "models", "list"], work, env).stdout
    _run([exe, "demo", "--rig", "--out", "demo"], work, env)
    assert (work / "demo" / "motion.npz").is_file()
    _run([exe, "synth", "--out", "clip", "--frames", "30", "--cloth", "none", "--quiet"],
         work, env)
    _run([exe, "fit", "--video", "clip/video.mp4", "--intrinsics", "clip/camera.json", "--out",
          "fit", "--quiet"], work, env)
    info = json.loads((work / "fit" / "fit.json").read_text())
    assert info["num_frames"] == 30
    for name in ("motion.npz", "capture.glb", "report.html", "template.npz"):
        assert (work / "fit" / name).is_file(), name
