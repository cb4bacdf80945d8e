"""Benchmark ``torchcap template build`` on synthetic orbits (``torchcap synth --orbit``).

For the default template and the MakeHuman one (../shared/data/mesh/makehuman_hm08), an
orbit (1920x1080, 300 frames, 10 s, T-pose; the MakeHuman actor once more in an A-pose)
is rendered and a template built from it
(60 frames, ``--height`` the actor's true height; once more without ``--height`` for
the scale error). Figures, each beside its baseline from the same run:

* **shape**: symmetric mean Chamfer distance (mm) between the built mesh and the true
  posed mesh after a rigid ICP alignment, its 95th percentile, and where the error sits
  (armpits, between the legs, the rest). Baseline: the default template scaled to the
  actor's height (no build at all);
* **joints**: mean distance (mm) of the built skeleton's joints to the true ones
  (same alignment);
* **registration**: frames registered, and the camera rotation error (degrees) after
  aligning the SfM cameras to the true ones;
* **scale** without ``--height``: the built height against the true one;
* **downstream**: a walk of the same actor (``torchcap synth``, 90 frames 854x480)
  fitted with ``--stages surface`` once with the built template and once with the true
  one (the baseline): root-relative MPJPE and the surface's Chamfer distance (mm);
* **where the downstream gap comes from**: the same walk fitted with hybrids rigged
  as the build rigs (heat weights, bind pose from the joints): the true mesh with the
  true joints (the control), the true mesh with the built joints, the built mesh with
  the true joints (both aligned as for the shape figures); and the built rig's joints
  minus the true ones in the orbit's pose (mm, y up, z forward), per joint;
* **speed**: seconds per step of the build.

Usage::

    python tools/bench_template.py [--work DIR] [--only default|makehuman|makehuman_apose]
                                   [--refit] [--write]

``--refit`` keeps the builds cached in ``--work`` and fits the downstream walks again (after a
change to the fit, not to the build).
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh
from benchlib import machine, write_section
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parent.parent
TORCHCAP = [sys.executable, "-m", "torchcap.cli.main"]
SHARED = ROOT.parent / "shared" / "data"


def run(*args: str) -> None:
    subprocess.run([*TORCHCAP, *args], check=True, stdout=subprocess.DEVNULL)


def icp(src: np.ndarray, dst: np.ndarray, iterations: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Rigid ``(R, t)`` taking points ``src`` onto ``dst`` (point-to-point ICP)."""
    tree = cKDTree(dst)
    rot, shift = np.eye(3), dst.mean(0) - src.mean(0)
    for _ in range(iterations):
        p = src @ rot.T + shift
        _, idx = tree.query(p)
        q = dst[idx]
        pc, qc = p.mean(0), q.mean(0)
        u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
        d = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
        step = vt.T @ d @ u.T
        rot, shift = step @ rot, step @ (shift - pc) + qc
    return rot, shift


def regions(points: np.ndarray, joints: np.ndarray) -> dict[str, np.ndarray]:
    """Armpits (near a shoulder, below it, close to the torso) and between the legs."""
    from torchcap.rig.joints import JOINT_INDEX as J

    pel = joints[J["pelvis"]]
    out = {}
    arm = np.zeros(len(points), bool)
    for side in ("left", "right"):
        s = joints[J[f"{side}_shoulder"]]
        arm |= (np.linalg.norm(points - s, axis=1) < 0.12) & (points[:, 1] < s[1])
    out["armpits"] = arm
    hips = 0.5 * (joints[J["left_hip"]] + joints[J["right_hip"]])
    out["between the legs"] = ((np.abs(points[:, 0] - pel[0]) < 0.08)
                               & (points[:, 1] < hips[1]) & (points[:, 1] > hips[1] - 0.25))
    return out


def aligned(built: Any, gt: dict[str, np.ndarray]
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The built mesh and joints (y up) rigidly aligned onto the true posed mesh.

    Returns ``(vertices, joints, built surface samples, true surface samples)``, aligned.
    """
    from torchcap.io.axes import from_body

    v = from_body(built.vertices.detach().double().numpy(), "y_up")
    j = from_body(built.bind_joints.detach().double().numpy(), "y_up")
    gv, gj = gt["vertices"].astype(np.float64), gt["joints3d"].astype(np.float64)
    gm = trimesh.Trimesh(gv, gt["faces"], process=False)
    bm = trimesh.Trimesh(v - j[0] + gj[0], built.faces.numpy(), process=False)
    gs, _ = trimesh.sample.sample_surface(gm, 30000, seed=0)
    bs, _ = trimesh.sample.sample_surface(bm, 30000, seed=1)
    rot, shift = icp(bs, gs)
    return ((v - j[0] + gj[0]) @ rot.T + shift, (j - j[0] + gj[0]) @ rot.T + shift,
            bs @ rot.T + shift, gs)


def shape_figures(built: Any, gt: dict[str, np.ndarray]) -> dict[str, Any]:
    v, jj, bs, gs = aligned(built, gt)
    gv, gj = gt["vertices"].astype(np.float64), gt["joints3d"].astype(np.float64)
    d_b, _ = cKDTree(gs).query(bs)
    d_g, _ = cKDTree(bs).query(gs)
    where = {name: float(1000 * d_g[m].mean()) for name, m in regions(gs, gj).items() if m.any()}
    rest = ~np.any(np.stack(list(regions(gs, gj).values())), axis=0)
    where["the rest"] = float(1000 * d_g[rest].mean())
    return {"chamfer_mm": float(500 * (d_b.mean() + d_g.mean())),
            "p95_mm": float(1000 * np.percentile(np.concatenate([d_b, d_g]), 95)),
            "where_mm": where,
            "joints_mm": float(1000 * np.linalg.norm(jj - gj, axis=1).mean()),
            "height_m": float(v[:, 1].max() - v[:, 1].min()),
            "true_height_m": float(gv[:, 1].max() - gv[:, 1].min())}


def rotation_error(build_json: dict[str, Any], gt: dict[str, np.ndarray]) -> float:
    frames = build_json["cameras"]["frames"]
    r = np.asarray(build_json["cameras"]["R"])
    g = gt["R"][frames]
    m = sum(g[i].T @ r[i] for i in range(len(frames)))
    u, _, vt = np.linalg.svd(m)
    q = u @ vt
    errs = [np.degrees(np.arccos(np.clip((np.trace(r[i] @ (g[i] @ q).T) - 1) / 2, -1, 1)))
            for i in range(len(frames))]
    return float(np.mean(errs))


def downstream(template_true: Path, template_built: Path, work: Path, name: str
               ) -> dict[str, Any]:
    clip = work / f"walk_{name}"
    if not (clip / "gt.npz").is_file():
        run("synth", "--out", str(clip), "--template", str(template_true), "--frames", "90",
            "--cloth", "none", "--quiet")
    out: dict[str, Any] = {}
    for label, tpl in (("true template (baseline)", template_true), ("built", template_built)):
        tag = "true" if "true" in label else "built"
        out[label] = _fit_walk(tpl, clip, work / f"fit_{name}_{tag}")
    return out


def _fit_walk(template: Path, clip: Path, fit: Path) -> dict[str, float]:
    """rr-MPJPE and surface Chamfer (mm) of ``fit --stages surface`` on the walk ``clip``."""
    run("fit", "--video", str(clip / "video.mp4"), "--intrinsics", str(clip / "camera.json"),
        "--template", str(template), "--stages", "surface", "--out", str(fit), "--quiet",
        "--overwrite")
    report = fit.parent / f"eval_{fit.name}.json"
    run("eval", "--pred", str(fit), "--gt", str(clip), "--json", str(report))
    m = json.loads(report.read_text())["metrics"]
    return {"rr_mpjpe": m["rr_mpjpe"]["mean"], "surface": _chamfer_seq(fit, clip)}


HYBRIDS = (("true mesh, true joints", "true", "true"), ("true mesh, built joints", "true", "built"),
           ("built mesh, true joints", "built", "true"))
"""The split of the downstream gap: ``(label, mesh, joints)``, each re-rigged as the build rigs."""


def downstream_split(built: Any, gt: dict[str, np.ndarray], work: Path, name: str
                     ) -> dict[str, Any]:
    """The walk fitted with the :data:`HYBRIDS`, and the built joints' offsets (mm)."""
    from torchcap.io.axes import to_body
    from torchcap.rig.heat_weights import compute_skin_weights
    from torchcap.rig.joints import JOINT_NAMES
    from torchcap.rig.template import Template

    v, j, _, _ = aligned(built, gt)
    gv, gj = gt["vertices"].astype(np.float64), gt["joints3d"].astype(np.float64)
    meshes = {"true": (gv, np.asarray(gt["faces"])), "built": (v, built.faces.numpy())}
    joints = {"true": gj, "built": j}
    out: dict[str, Any] = {"offsets_mm": {n: (1000 * (j[k] - gj[k])).tolist()
                                          for k, n in enumerate(JOINT_NAMES)}}
    for label, mesh_of, joints_of in HYBRIDS:
        verts, faces = meshes[mesh_of]
        vb, jb = to_body(verts, "y_up"), to_body(joints[joints_of], "y_up")
        weights = compute_skin_weights(vb, faces, jb)
        hybrid = Template.from_bind_pose(torch.as_tensor(vb), torch.as_tensor(faces),
                                         torch.as_tensor(jb), torch.as_tensor(weights),
                                         name=label)
        path = work / f"hybrid_{name}_{mesh_of}_mesh_{joints_of}_joints.npz"
        hybrid.save(path)
        out[label] = _fit_walk(path, work / f"walk_{name}", work / f"fit_{name}_{path.stem}")
    return out


def _chamfer_seq(fit: Path, clip: Path) -> float:
    """Mean symmetric vertex Chamfer distance (mm) of the fitted surface to the true one."""
    with np.load(fit / "surface.npz") as z:
        pred = z["vertices"]
    with np.load(clip / "gt.npz") as z:
        true = z["vertices"]
    out = []
    for p, g in zip(pred[::3], true[::3], strict=True):
        a, _ = cKDTree(g).query(p)
        b, _ = cKDTree(p).query(g)
        out.append(500.0 * (a.mean() + b.mean()))
    return float(np.mean(out))


def posed_default(height: float, pose: str) -> Any:
    """The default template at ``height`` in the orbit's ``pose`` (body frame), for the baseline."""
    from types import SimpleNamespace

    from torchcap.rig.template import Template
    from torchcap.synth.orbit import orbit_pose_params

    default = Template.default(height)
    params = orbit_pose_params(default, pose).to(default.vertices.dtype)[None].clone()
    params[:, :6] = 0.0  # the angles only: the body frame, pelvis at the origin
    with torch.no_grad():
        return SimpleNamespace(vertices=default.pose(params)[0],
                               bind_joints=default.skeleton(params).joints[0],
                               faces=default.faces)


def bench_actor(name: str, template_arg: str | None, work: Path, pose: str = "tpose",
                refit: bool = False) -> dict[str, Any]:
    from torchcap.rig.template import Template

    cached = work / f"result_{name}.json"
    if cached.is_file():  # an earlier run of this version (delete it to measure again);
        # the baseline (no build: a second) is measured again in this run
        fig = dict(json.loads(cached.read_text()))
        gt = dict(np.load(work / f"orbit_{name}" / "orbit_gt.npz"))
        fig["baseline"] = shape_figures(posed_default(float(gt["height_m"]), pose), gt)
        if refit:  # the same builds, the downstream walks fitted again by this version's fit
            fig["downstream"] = downstream(work / f"orbit_{name}" / "template.npz",
                                           work / f"built_{name}" / "template.glb", work, name)
            fig.pop("split", None)
        if "split" not in fig:
            fig["split"] = downstream_split(
                Template.load(work / f"built_{name}" / "template.glb"), gt, work, name)
            cached.write_text(json.dumps(fig, default=float))
        return fig

    orbit = work / f"orbit_{name}"
    if not (orbit / "orbit_gt.npz").is_file():
        args = ["synth", "--orbit", "--orbit-pose", pose, "--out", str(orbit), "--quiet"]
        if template_arg:
            args += ["--template", template_arg]
        run(*args)
    gt = dict(np.load(orbit / "orbit_gt.npz"))
    height = float(gt["height_m"])
    built_dir = work / f"built_{name}"
    run("template", "build", "--video", str(orbit / "video.mp4"), "--out", str(built_dir),
        "--height", f"{height:.4f}", "--quiet")
    info = json.loads((built_dir / "build.json").read_text())
    built = Template.load(built_dir / "template.glb")
    fig = shape_figures(built, gt)
    q = info["quality"]
    fig["registered"] = f"{q['frames_registered']} / {q['frames_picked']}"
    fig["rotation_deg"] = rotation_error(info, gt)
    fig["timings"] = info["timings"]
    # baseline: the default template scaled to the actor's height, no build
    fig["baseline"] = shape_figures(posed_default(height, pose), gt)
    free_dir = work / f"built_{name}_noheight"
    run("template", "build", "--video", str(orbit / "video.mp4"), "--out", str(free_dir),
        "--quiet")
    free = Template.load(free_dir / "template.glb")
    from torchcap.io.axes import from_body

    fv = from_body(free.vertices.detach().double().numpy(), "y_up")
    fig["height_without_m"] = float(fv[:, 1].max() - fv[:, 1].min())
    fig["downstream"] = downstream(orbit / "template.npz", built_dir / "template.glb", work, name)
    fig["split"] = downstream_split(built, gt, work, name)
    (work / f"result_{name}.json").write_text(json.dumps(fig, default=float))
    return fig


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--only", choices=("default", "makehuman", "makehuman_apose"),
                        default=None)
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--refit", action="store_true",
                        help="keep the builds cached in --work; fit the downstream walks again")
    args = parser.parse_args()
    from torchcap.rig.joints import JOINT_NAMES

    work = args.work or Path(tempfile.mkdtemp(prefix="bench_template-"))
    work.mkdir(parents=True, exist_ok=True)
    mh = str(SHARED / "mesh" / "makehuman_hm08")
    actors = [("default", None, "tpose"), ("makehuman", mh, "tpose"),
              ("makehuman_apose", mh, "apose")]
    if args.only:
        actors = [a for a in actors if a[0] == args.only]
    rows_shape, rows_down, rows_time, rows_split, rows_off = [], [], [], [], []
    for name, tpl, pose in actors:
        f = bench_actor(name, tpl, work, pose, refit=args.refit)
        print(name, json.dumps(f, indent=1, default=float), flush=True)
        b = f["baseline"]
        where = ", ".join(f"{k} {v:.1f}" for k, v in f["where_mm"].items())
        rows_shape.append(
            f"| {name} | {f['chamfer_mm']:.1f} | {f['p95_mm']:.1f} | {where} | "
            f"{f['joints_mm']:.1f} | {f['registered']} | {f['rotation_deg']:.3f} | "
            f"{f['true_height_m']:.3f} / {f['height_without_m']:.3f} "
            f"({100 * (f['height_without_m'] / f['true_height_m'] - 1):+.1f} %) | "
            f"{b['chamfer_mm']:.1f} / {b['joints_mm']:.1f} |")
        d = f["downstream"]
        t, u = d["true template (baseline)"], d["built"]
        rows_down.append(
            f"| {name} | {t['rr_mpjpe']:.1f} | {u['rr_mpjpe']:.1f} "
            f"({100 * (u['rr_mpjpe'] / t['rr_mpjpe'] - 1):+.1f} %) | {t['surface']:.1f} | "
            f"{u['surface']:.1f} ({100 * (u['surface'] / t['surface'] - 1):+.1f} %) |")
        sp = f["split"]
        rows_split.append(f"| {name} | {t['rr_mpjpe']:.1f} / {t['surface']:.1f} | "
                          + " | ".join(f"{sp[h]['rr_mpjpe']:.1f} / {sp[h]['surface']:.1f}"
                                       for h, _, _ in HYBRIDS)
                          + f" | {u['rr_mpjpe']:.1f} / {u['surface']:.1f} |")
        rows_off.append(f"| {name} | " + " | ".join(
            "{:+.0f}, {:+.0f}, {:+.0f}".format(*o) for o in sp["offsets_mm"].values()) + " |")
        rows_time.append(f"| {name} | " + ", ".join(f"{k} {v:.1f}" for k, v in
                                                    f["timings"].items()) + " |")
    body = "\n".join([
        f"Machine: {machine('torch ' + torch.__version__)}. Command: `python "
        f"tools/bench_template.py {'--work DIR --refit ' if args.refit else ''}--write`, "
        f"{datetime.date.today().isoformat()}"
        + (" (the builds, their figures and timings cached in DIR by an earlier run of the "
           "same build code; the downstream walks and hybrids fitted again in this run)"
           if args.refit else "") + ". Orbits: "
        "`torchcap synth --orbit` (1920x1080, 300 frames, seed 0; T-pose, and the MakeHuman "
        "actor once more in an A-pose, `--orbit-pose apose`); builds: 60 frames, "
        "`--height` the true height (and once without it).", "",
        "| actor | Chamfer mean (mm) | p95 (mm) | where (mean mm, true surface to built) | "
        "joints (mm) | registered | rotation error (deg) | height true / without --height | "
        "baseline: default template at the true height, Chamfer / joints (mm) |",
        "|---|---|---|---|---|---|---|---|---|", *rows_shape, "",
        "Downstream: a 90-frame walk of the same actor fitted with every stage.", "",
        "| actor | rr-MPJPE (mm), true template (baseline) | rr-MPJPE, built | surface Chamfer "
        "(mm, every 3rd frame), true template (baseline) | surface, built |",
        "|---|---|---|---|---|", *rows_down, "",
        "Where the downstream gap comes from: the same walk and fit with hybrids rigged as "
        "the build rigs (heat weights, bind pose from the joints); rr-MPJPE / surface "
        "Chamfer (mm).", "",
        "| actor | true template (baseline) | " + " | ".join(h for h, _, _ in HYBRIDS)
        + " | built |",
        "|---|---|---|---|---|---|", *rows_split, "",
        "The built rig's joints minus the true ones in the orbit's pose (x, y, z mm; y up, z "
        "the actor's forward), after the shape alignment:", "",
        "| actor | " + " | ".join(JOINT_NAMES) + " |",
        "|---|" + "---|" * len(JOINT_NAMES), *rows_off, "",
        "| actor | build time per step (s) |", "|---|---|", *rows_time])
    print(body)
    if args.write:
        write_section("template", "## Template acquisition (`tools/bench_template.py`)", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
