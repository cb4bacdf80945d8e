"""Every skip goes through tests/helpers.py, which fails instead of skipping when ``CI=true``.

A test that skips because ../shared/data, the installed models or an optional dev package is
missing would let a CI run pass without running it. ``helpers.skip_or_fail`` (and
``skip_unless``, ``require_shared``, ``require_default_models`` built on it) skips on a
developer's machine and fails under CI. This module rejects any other way to skip in tests/:
``pytest.skip(...)``, ``pytest.importorskip(...)``, ``pytest.mark.skip``/``skipif``,
``unittest.skip*`` and ``SkipTest``, found in the syntax tree (so strings and comments, like
this docstring, do not count).
"""

from __future__ import annotations

import ast
from pathlib import Path

import helpers
import pytest

TESTS = Path(__file__).resolve().parent

# Files allowed to skip directly, each with the reason.
ALLOWED = {
    "helpers.py": "defines skip_or_fail, the one place that calls pytest.skip",
}

_CALLS = {"skip", "importorskip", "skipTest"}  # pytest.skip(...), self.skipTest(...)
_ATTRS = {"skipif", "skipIf", "skipUnless", "SkipTest"}  # mark.skipif, unittest.skipIf, ...


def skip_sites(source: str) -> list[tuple[int, str]]:
    """``(line, what)`` of every direct skip in a test module's source."""
    tree = ast.parse(source)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in ("pytest", "unittest"):
            for alias in node.names:
                if alias.name in _CALLS | _ATTRS | {"skip"}:
                    found.append((node.lineno, f"from {node.module} import {alias.name}"))
        elif isinstance(node, ast.Attribute):
            if node.attr in _ATTRS:
                found.append((node.lineno, f".{node.attr}"))
            elif node.attr == "skip" and isinstance(node.value, ast.Attribute) \
                    and node.value.attr == "mark":
                found.append((node.lineno, "mark.skip"))
            elif node.attr == "skip" and isinstance(node.value, ast.Name) \
                    and node.value.id == "unittest":
                found.append((node.lineno, "unittest.skip"))
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if name in _CALLS:
                found.append((node.lineno, f"{name}(...)"))
    return sorted(set(found))


def test_skips_go_through_the_helper() -> None:
    files = sorted(TESTS.rglob("*.py"))
    assert len(files) > 50  # the scan sees the whole test tree
    bad = []
    for path in files:
        rel = path.relative_to(TESTS).as_posix()
        if rel in ALLOWED:
            continue
        for line, what in skip_sites(path.read_text(encoding="utf-8")):
            bad.append(f"tests/{rel}:{line}: {what}")
    assert not bad, (
        "skip through tests/helpers.py (skip_or_fail, skip_unless, require_shared), "
        "which fails under CI=true: " + "; ".join(bad)
    )


def test_allow_list_is_current() -> None:
    for rel in ALLOWED:
        assert (TESTS / rel).is_file(), rel
    assert skip_sites((TESTS / "helpers.py").read_text(encoding="utf-8"))


@pytest.mark.parametrize("source", [
    "import pytest\npytest.skip('no data')\n",
    "import pytest\n\n@pytest.mark.skipif(True, reason='x')\ndef test_a():\n    pass\n",
    "import pytest\n\n@pytest.mark.skip(reason='x')\ndef test_a():\n    pass\n",
    "import pytest\npytestmark = pytest.mark.skip\n",
    "import pytest\ncv2 = pytest.importorskip('cv2')\n",
    "from pytest import skip\nskip('x')\n",
    "import unittest\n\n@unittest.skipIf(True, 'x')\ndef test_a():\n    pass\n",
    "import unittest\nraise unittest.SkipTest('x')\n",
    "class T:\n    def test_a(self):\n        self.skipTest('x')\n",
])
def test_scanner_finds_direct_skips(source: str) -> None:
    assert skip_sites(source)


def test_scanner_ignores_text_and_the_helper() -> None:
    source = (
        '"""pytest.skip(...) and skipif in a docstring."""\n'
        "import pytest\n"
        "from helpers import skip_unless\n"
        "# pytest.importorskip('x') in a comment\n"
        "def test_a():\n"
        "    skip_unless(True, 'pytest.skip(\"no\")')\n"
        "    with pytest.raises(pytest.skip.Exception):\n"
        "        pass\n"
    )
    assert skip_sites(source) == []


# ------------------------------------------------------------------------- the helper

# pytest.skip and pytest.fail raise these; both are caught so that a skip where a failure is
# expected fails the test (an escaping skip exception would skip it and hide the bug)
OUTCOMES = (pytest.skip.Exception, pytest.fail.Exception)


def _outcome(fn, *args) -> BaseException:
    with pytest.raises(OUTCOMES) as exc:
        fn(*args)
    return exc.value



@pytest.mark.parametrize("value", ["true", "TRUE", "True"])
def test_skip_or_fail_fails_under_ci(monkeypatch: pytest.MonkeyPatch, value: str) -> None:
    monkeypatch.setenv("CI", value)
    assert helpers.under_ci()
    for out in (_outcome(helpers.skip_or_fail, "no widget installed"),
                _outcome(helpers.skip_unless, False, "no widget installed")):
        assert isinstance(out, pytest.fail.Exception), f"skipped under CI=true: {out}"
        assert "no widget installed" in str(out)


@pytest.mark.parametrize("value", [None, "", "false", "0", "1"])
def test_skip_or_fail_skips_otherwise(monkeypatch: pytest.MonkeyPatch, value: str | None) -> None:
    if value is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", value)
    assert not helpers.under_ci()
    for out in (_outcome(helpers.skip_or_fail, "no widget installed"),
                _outcome(helpers.skip_unless, 0, "no widget installed")):
        assert isinstance(out, pytest.skip.Exception), f"failed outside CI: {out}"
        assert str(out) == "no widget installed"


@pytest.mark.parametrize("ci", [None, "true"])
def test_skip_unless_returns_when_the_condition_holds(monkeypatch: pytest.MonkeyPatch,
                                                     ci: str | None) -> None:
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    assert helpers.skip_unless(True, "unused") is None
    assert helpers.skip_unless([1], "unused") is None


def test_require_shared(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    (tmp_path / "video").mkdir()
    (tmp_path / "video" / "clip.mp4").write_bytes(b"")
    monkeypatch.setenv("TORCHCAP_SHARED_DATA", str(tmp_path))
    monkeypatch.delenv("CI", raising=False)
    assert helpers.require_shared("video", "clip.mp4") == tmp_path / "video" / "clip.mp4"
    out = _outcome(helpers.require_shared, "video", "absent.mp4")
    assert isinstance(out, pytest.skip.Exception) and "TORCHCAP_SHARED_DATA" in str(out)
    assert str(tmp_path / "video" / "absent.mp4") in str(out)
    monkeypatch.setenv("CI", "true")
    assert helpers.require_shared("video") == tmp_path / "video"
    out = _outcome(helpers.require_shared, "video", "absent.mp4")
    assert isinstance(out, pytest.fail.Exception), f"skipped under CI=true: {out}"
