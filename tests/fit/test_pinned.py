"""``torchcap fit`` on 10 real DAVIS frames gives what it gave before its stage structure.

``tests/data/pinned_fit_davis10.json`` was written by torchcap 488cb7f, the last commit
before ``fit`` became a sequence of stages with one reader and one render pass: the fitted
pose of every frame, each silhouette's foreground pixel count and the SHA-256 of the
bit-packed silhouettes, and the mean colour of every overlay frame. A change that alters
what ``fit`` computes fails here; a deliberate one rewrites the file and says so. The poses
are compared to 1e-4 (radians, metres) and the overlay colours to 1e-2: the detector's
floats differ in their last digits between CPU generations (4e-6 in the poses and 1.3e-3
in one overlay mean between two AMD EPYC hosts), far below any change of method.

The fit runs with ``solver.reference_px_per_m 270``, the default until 2026-12-24 (these
frames then give 488cb7f's values). The default of 200 weighs the dancer's pixels, seen at
about 280 px per metre, as if seen at 200, and moves these poses by up to 0.17 (a deliberate
change, BENCHMARKS.md "The same capture at three resolutions").
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import read_video_frames, require_default_models, require_shared

from torchcap.cli.main import main

PIN = Path(__file__).resolve().parents[1] / "data" / "pinned_fit_davis10.json"


@pytest.mark.slow
@pytest.mark.e2e
def test_fit_on_ten_davis_frames_is_pinned(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    require_default_models()
    davis = require_shared("davis", "dance-twirl")
    images = tmp_path / "img"
    images.mkdir()
    for f in sorted((davis / "JPEGImages").glob("*.jpg"))[:10]:
        shutil.copy(f, images / f.name)
    out = tmp_path / "out"
    assert main(["fit", "--images", str(images), "--stages", "pose,silhouette", "--out",
                 str(out), "--quiet", "--set", "solver.reference_px_per_m=270"]) == 0, \
        capsys.readouterr().err
    pin = json.loads(PIN.read_text(encoding="utf-8"))
    with np.load(out / "motion.npz") as z:
        np.testing.assert_allclose(z["params"], np.asarray(pin["params"]), rtol=0, atol=1e-4)
    with np.load(out / "silhouettes.npz") as z:
        packed, shape, status = z["masks"], z["masks_shape"], z["status"]
    masks = np.unpackbits(packed, axis=-1, count=int(shape[2])).astype(bool)
    assert [int(m.sum()) for m in masks] == pin["fg_pixels"]
    assert status.tolist() == pin["status"]
    assert hashlib.sha256(np.ascontiguousarray(packed).tobytes()).hexdigest() == \
        pin["masks_sha256"]
    means = [f.astype(np.float64).mean(axis=(0, 1)) for f in
             read_video_frames(out / "overlay.mp4")]
    np.testing.assert_allclose(np.asarray(means), np.asarray(pin["overlay_mean_bgr"]),
                               rtol=0, atol=1e-2)
