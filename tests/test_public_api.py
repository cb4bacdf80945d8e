"""The public API is a contract: renaming anything here must be a conscious decision.

The top level's names are listed by hand; the subpackages are checked from what the package
tree holds (their exports change as the pipeline grows): every package has an ``__all__``
without duplicates or private names, every exported name resolves, and every exported class
and function is documented. Import-time behaviour (lazy subpackages, the template loader
installed by ``import torchcap``) is checked in fresh interpreters.
"""

from __future__ import annotations

import importlib
import inspect
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

import torchcap
import torchcap.functional
import torchcap.geometry

PACKAGE_DIR = Path(torchcap.__file__).resolve().parent

EXPECTED_TOP = {
    "Camera",
    "DOFS",
    "FKResult",
    "JOINT_NAMES",
    "LinearBlendSkinning",
    "PARAM_NAMES",
    "PARENTS",
    "Skeleton",
    "SkinWeights",
    "Template",
    "TorchcapError",
    "__version__",
}

# Packages without a Python API, so without ``__all__`` (checked to exist and to lack one, so
# the list cannot go stale: a package that gains an ``__all__`` leaves this list).
NO_ALL = {
    "torchcap.cli": "the command-line entry point: its interface is the `torchcap` command",
}

# Top-level private names that ``__all__`` may hold.
PRIVATE_OK = {"torchcap": {"__version__"}}


def _packages() -> list[str]:
    """``torchcap`` and every package below it, found from the files (``__init__.py``)."""
    found = sorted(
        ".".join(("torchcap", *init.parent.relative_to(PACKAGE_DIR).parts))
        for init in PACKAGE_DIR.rglob("__init__.py")
        if "__pycache__" not in init.parts
    )
    return found


def _top_subpackages() -> list[str]:
    return sorted(p.name for p in PACKAGE_DIR.iterdir() if (p / "__init__.py").is_file())


PACKAGES = _packages()
API_PACKAGES = [p for p in PACKAGES if p not in NO_ALL]


def test_package_discovery_finds_the_pipeline() -> None:
    # guards the discovery itself: an empty or wrong listing would make the checks below vacuous
    subs = _top_subpackages()
    assert PACKAGES[0] == "torchcap"
    assert {"camera", "detect", "fit", "io", "pose", "rig", "silhouette", "solve"} <= set(subs)
    assert all(f"torchcap.{s}" in PACKAGES for s in subs)
    assert set(NO_ALL) <= set(PACKAGES)


@pytest.mark.parametrize("name", sorted(NO_ALL))
def test_packages_without_all_are_still_exempt(name: str) -> None:
    module = importlib.import_module(name)
    assert not hasattr(module, "__all__"), f"{name} has an __all__ now: drop it from NO_ALL"
    assert (module.__doc__ or "").strip(), f"{name} needs a docstring saying what it is"


def test_top_level_api() -> None:
    assert set(torchcap.__all__) == EXPECTED_TOP
    assert torchcap.__version__ and isinstance(torchcap.__version__, str)


@pytest.mark.parametrize("name", API_PACKAGES)
def test_all_is_well_formed(name: str) -> None:
    module = importlib.import_module(name)
    assert hasattr(module, "__all__"), f"{name} has no __all__"
    exported = module.__all__
    assert isinstance(exported, (list, tuple)) and all(isinstance(n, str) for n in exported)
    assert exported, f"{name}.__all__ is empty"
    dups = sorted({n for n in exported if list(exported).count(n) > 1})
    assert not dups, f"{name}.__all__ lists {dups} more than once"
    private = sorted(set(n for n in exported if n.startswith("_")) - PRIVATE_OK.get(name, set()))
    assert not private, f"{name}.__all__ exports private names {private}"


@pytest.mark.parametrize("name", API_PACKAGES)
def test_all_names_resolve_and_are_documented(name: str) -> None:
    module = importlib.import_module(name)
    missing, undocumented = [], []
    for attr in module.__all__:
        try:
            obj = getattr(module, attr)
        except AttributeError:
            missing.append(attr)
            continue
        if not (inspect.isclass(obj) or inspect.isroutine(obj)):
            continue  # constants, type aliases: no docstring of their own
        if not str(getattr(obj, "__module__", "")).startswith("torchcap"):
            continue  # re-exported from another library
        # a class's own __doc__ (not inherited); dataclasses and NamedTuples fill in
        # "Name(field, ...)" when the class has none
        doc = (obj.__doc__ or "").strip()
        if not doc or doc.startswith(f"{obj.__name__}("):
            undocumented.append(attr)
    assert not missing, f"{name}.__all__ names {missing}, which do not resolve"
    assert not undocumented, f"{name} exports {undocumented} without a docstring"


def test_contract_members() -> None:
    sk = torchcap.Skeleton.default()
    for method in ("default", "forward_kinematics", "forward", "scaled"):
        assert callable(getattr(torchcap.Skeleton, method)), method
    assert isinstance(sk.rest_joints, torch.Tensor) and sk.rest_joints.shape == (16, 3)
    assert sk.lower.shape == sk.upper.shape == (len(torchcap.PARAM_NAMES),)
    assert bool((sk.lower <= sk.upper).all())
    assert tuple(sk.param_names) == tuple(torchcap.PARAM_NAMES)
    assert tuple(sk.joint_names) == tuple(torchcap.JOINT_NAMES)
    assert isinstance(sk.bone_lengths, torch.Tensor) and sk.bone_lengths.shape[0] > 0

    t = torchcap.Template.default()
    for method in ("default", "load", "save", "pose"):
        assert callable(getattr(torchcap.Template, method)), method
    assert t.vertices.ndim == 2 and t.vertices.shape[1] == 3
    assert t.faces.ndim == 2 and t.faces.shape[1] == 3
    assert isinstance(t.skeleton, torchcap.Skeleton)
    assert isinstance(t.skin_weights, torchcap.SkinWeights)

    cam = torchcap.Camera.from_fov(640, 480, 60.0)
    for method in ("from_fov", "from_file", "project", "unproject"):
        assert callable(getattr(torchcap.Camera, method)), method
    assert isinstance(cam.K, torch.Tensor) and cam.K.shape[-2:] == (3, 3)


def test_functional_api() -> None:
    assert {
        "forward_kinematics",
        "linear_blend_skinning",
        "sparsify_weights",
        "SkinWeights",
        "FKResult",
    } <= set(torchcap.functional.__all__)
    assert {"axis_angle_to_matrix", "matrix_to_axis_angle"} <= set(torchcap.geometry.__all__)
    # the top level re-exports the functional core's types, not copies of them
    assert torchcap.SkinWeights is torchcap.functional.SkinWeights
    assert torchcap.FKResult is torchcap.functional.FKResult


# ------------------------------------------------------------------ fresh interpreters


def _fresh_python(code: str, tmp_path: Path) -> dict:
    """Run ``code`` in a new interpreter importing this torchcap; its last stdout line as JSON."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(PACKAGE_DIR.parent), *filter(None, [env.get("PYTHONPATH")])]
    )
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_is_lazy(tmp_path: Path) -> None:
    got = _fresh_python(
        """
        import json, sys
        import torchcap
        heavy = ("torchcap.solve", "torchcap.pose", "torchcap.fit")
        before = [m for m in heavy if m in sys.modules]
        solve = torchcap.solve
        try:
            torchcap.nope
            nope = "no error"
        except AttributeError as exc:
            nope = "AttributeError: " + str(exc)
        print(json.dumps({
            "file": torchcap.__file__,
            "before": before,
            "solve_is_module": solve is sys.modules.get("torchcap.solve"),
            "solve_name": getattr(solve, "__name__", None),
            "pose_still_lazy": "torchcap.pose" not in sys.modules,
            "nope": nope,
        }))
        """,
        tmp_path,
    )
    assert Path(got["file"]).resolve() == Path(torchcap.__file__).resolve()
    assert got["before"] == [], f"import torchcap imported {got['before']}"
    assert got["solve_is_module"] and got["solve_name"] == "torchcap.solve"
    assert got["pose_still_lazy"], "torchcap.solve imported torchcap.pose"
    assert got["nope"].startswith("AttributeError") and "nope" in got["nope"]


def test_every_subpackage_is_an_attribute(tmp_path: Path) -> None:
    subs = [s for s in _top_subpackages() if f"torchcap.{s}" not in NO_ALL]
    got = _fresh_python(
        f"""
        import json, sys
        import torchcap
        bad = []
        for sub in {subs!r}:
            try:
                ok = getattr(torchcap, sub) is sys.modules["torchcap." + sub]
            except (AttributeError, KeyError) as exc:
                ok = False
            if not ok:
                bad.append(sub)
        print(json.dumps({{"bad": bad}}))
        """,
        tmp_path,
    )
    assert got["bad"] == [], f"torchcap.<name> does not give the subpackage for {got['bad']}"


def test_submodule_import_installs_template_loader(tmp_path: Path) -> None:
    template = torchcap.Template.default()
    path = template.save(tmp_path / "t.npz")
    got = _fresh_python(
        f"""
        import json, sys
        import torchcap.rig.template
        from torchcap.rig.template import Template
        io_loaded = "torchcap.io" in sys.modules
        t = Template.load({str(path)!r})
        print(json.dumps({{
            "io_loaded": io_loaded,
            "vertices": list(t.vertices.shape),
            "faces": list(t.faces.shape),
            "vsum": float(t.vertices.double().sum()),
        }}))
        """,
        tmp_path,
    )
    assert got["io_loaded"], "importing a torchcap submodule did not import torchcap.io"
    assert got["vertices"] == list(template.vertices.shape)
    assert got["faces"] == list(template.faces.shape)
    assert got["vsum"] == pytest.approx(float(template.vertices.double().sum()), abs=1e-6)
