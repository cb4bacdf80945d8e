"""Typed pipeline configuration loaded from YAML with command-line overrides.

Every section is a frozen dataclass. Loading rejects unknown sections and
keys with a one-line :class:`~torchcap.errors.ConfigError` that lists the valid
ones, and converts values to the declared types.

Example:
    >>> cfg = load_config(overrides=["pose.window=40"])
    >>> cfg.pose.window, cfg.pose.overlap
    (40, 10)
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar, get_type_hints

import yaml

from torchcap.errors import ConfigError, InputFileError
from torchcap.paths import configs_dir

T = TypeVar("T")


@dataclass(frozen=True)
class CameraConfig:
    """Camera defaults."""

    fov_deg: float = 55.0


E3D_ALIGNMENTS = ("global", "parts")
"""Values of ``pose.e3d_align`` (:mod:`torchcap.pose.alignment`)."""


@dataclass(frozen=True)
class PoseConfig:
    """Batch-based pose estimation (stage 3)."""

    window: int = 50
    overlap: int = 10
    dct_k: int = 8
    w3d: float = 1500.0
    e3d_align: str = "parts"
    wd: float = 100.0
    lambda_t: float = 10.0
    lambda_r: float = 10.0
    lambda_theta: float = 1.0
    pck_threshold: float = 0.5
    pck_radius: float = 0.1
    min_confidence: float = 0.3
    huber_px: float = 10.0
    swap_cost: float = 0.05
    max_iterations: int = 30
    ftol: float = 1e-3


@dataclass(frozen=True)
class SilhouetteConfig:
    """Silhouette extraction (stage 4); sizes are fractions of the person's height in pixels."""

    bone_radius: float = 0.008
    erode: float = 0.02
    dilate: float = 0.08
    gmm_components: int = 5
    iterations: int = 3
    smoothness: float = 50.0
    motion_weight: float = 50.0
    motion_threshold: float = 8.0
    person_prob_weight: float = 30.0
    max_crop_px: int = 540


@dataclass(frozen=True)
class RefineConfig:
    """Silhouette pose refinement (stage 5); see torchcap.refine and docs/conventions.md."""

    icp_iterations: int = 3
    max_iterations: int = 3
    ftol: float = 1e-3
    normal_angle_deg: float = 20.0
    matcher: str = "kdtree"
    max_distance: float = 0.06
    max_gap: float = 0.03
    w_stab: float = 100.0
    stab_depth: float = 0.4
    stab_relative_depth: float = 1.0
    stab_torso_depth: float = 0.1
    stab_leg_depth: float = 1.0
    wd: float = 0.0
    w_accel: float = 30.0
    huber_px: float = 3.0
    inside_weight: float = 1.0
    min_matches: int = 30
    border_px: int = 2
    render_scale: float = 0.35
    max_outline: int = 300
    edge_px: float = 4.0
    max_shift_m: float = 0.3
    max_depth_change: float = 0.25
    resegment: bool = True


@dataclass(frozen=True)
class SurfaceConfig:
    """Non-rigid surface refinement (stage 6); see torchcap.surface and docs/conventions.md."""

    num_nodes: int = 1000
    placement: str = "sample"
    max_influences: int = 4
    window: int = 10
    icp_iterations: int = 3
    max_iterations: int = 4
    ftol: float = 1e-3
    pcg_tol: float = 1e-2
    pcg_iterations: int = 10
    w_arap: float = 1e4
    w_temporal: float = 1e5
    w_anchor: float = 1e3
    huber_px: float = 3.0
    normal_angle_deg: float = 45.0
    max_distance: float = 0.02
    min_matches: int = 30
    border_px: int = 2
    render_scale: float = 0.35
    max_outline: int = 600
    edge_px: float = 4.0
    max_move_m: float = 0.3


@dataclass(frozen=True)
class SolverConfig:
    """Defaults of every stage's solves: LM options and the units of pixel residuals.

    The Levenberg-Marquardt options go to :func:`lm_config`; ``reference_px_per_m`` sets
    the units in which the stages weigh their pixel residuals.

    Each stage sets its own iteration cap and cost tolerance (``pose.max_iterations``,
    ``pose.ftol``); these apply to all of them.
    """

    initial_damping: float = 1e-3
    gtol: float = 1e-8
    xtol: float = 1e-8
    reference_px_per_m: float = 200.0
    """A view finer than this many pixels per metre at the actor weighs its pixel residuals
    as if seen at it (:mod:`torchcap.camera.scale`); 0 weighs them in the video's own pixels."""


@dataclass(frozen=True)
class SubjectConfig:
    """Choosing and keeping the subject (``torchcap.detect.subject``, ``.identity``)."""

    scan_frames: int = 90
    scan_every: int = 15
    scan_turn_every: int = 6
    check_every: int = 15
    turn_every: int = 10
    max_appearance: float = 0.7
    appearance_rate: float = 0.05
    motion_gate: float = 0.5
    motion_growth: float = 0.05
    reacquire_after: int = 15
    focus_radius: float = 0.08


MESH_SEQUENCE_FORMATS = ("none", "ply", "obj")
"""``export.mesh_sequence`` / ``--mesh-sequence`` values."""

USD_MODES = ("auto", "true", "false")
"""``export.usd`` values: write ``capture.usdc`` when usd-core is installed, always, never."""


@dataclass(frozen=True)
class ExportConfig:
    """What ``fit`` hands over besides ``motion.npz`` (``torchcap.export``)."""

    morph_targets: int = 32
    mesh_sequence: str = "none"
    usd: str = "auto"
    floor: bool = True


@dataclass(frozen=True)
class RuntimeConfig:
    """How a run uses the machine."""

    frame_cache_mb: float = 2048.0
    threads: int = 0
    chunk_frames: int = 0
    chunk_overlap: int = 10


@dataclass(frozen=True)
class Config:
    """The whole pipeline configuration."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    subject: SubjectConfig = field(default_factory=SubjectConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    silhouette: SilhouetteConfig = field(default_factory=SilhouetteConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict, as in the YAML file."""
        return dataclasses.asdict(self)

    def validate(self) -> Config:
        """Check cross-field constraints; return ``self``.

        Raises:
            ConfigError: If a value is out of range.
        """
        sj = self.subject
        for name in ("scan_frames", "scan_every", "scan_turn_every", "check_every", "turn_every"):
            _require(getattr(sj, name) >= 1, f"subject.{name} must be at least 1")
        _require(0.0 <= sj.max_appearance <= 1.0, "subject.max_appearance must be in [0, 1] "
                 "(a Bhattacharyya distance)")
        _require(0.0 <= sj.appearance_rate <= 1.0, "subject.appearance_rate must be in [0, 1]")
        _require(sj.motion_gate >= 0.0, "subject.motion_gate must be >= 0 (ROI sizes)")
        _require(sj.motion_growth >= 0.0, "subject.motion_growth must be >= 0 (ROI sizes)")
        _require(sj.reacquire_after >= 0, "subject.reacquire_after must be >= 0 (frames)")
        _require(0.0 <= sj.focus_radius <= 1.0, "subject.focus_radius must be in [0, 1] "
                 "(ROI sizes; 0 turns focused crops off)")
        rp = self.solver.reference_px_per_m
        _require(math.isfinite(rp) and rp >= 0.0, "solver.reference_px_per_m must be a finite "
                 "number >= 0 (0: the video's own pixels)")
        p = self.pose
        _require(p.window >= 2, "pose.window must be at least 2")
        _require(0 <= p.overlap < p.window, "pose.overlap must be in [0, pose.window)")
        _require(1 <= p.dct_k <= p.window, "pose.dct_k must be in [1, pose.window]")
        _require(0.0 <= p.pck_threshold <= 1.0, "pose.pck_threshold must be in [0, 1]")
        _require(p.swap_cost >= 0.0, "pose.swap_cost must be non-negative (0 turns it off)")
        check_e3d_align(p.e3d_align)
        _require(self.silhouette.gmm_components >= 1, "silhouette.gmm_components must be >= 1")
        r = self.refine
        _check_icp("refine", r)
        _require(r.matcher in ("kdtree", "brute"), "refine.matcher must be kdtree or brute")
        _require(0.0 <= r.stab_depth <= 1.0, "refine.stab_depth must be in [0, 1]")
        _require(r.stab_relative_depth > 0.0, "refine.stab_relative_depth must be positive")
        _require(r.stab_torso_depth >= 0.0, "refine.stab_torso_depth must be non-negative")
        _require(r.stab_leg_depth >= 0.0, "refine.stab_leg_depth must be non-negative")
        _require(0.0 <= r.max_gap < 1.0, "refine.max_gap must be in [0, 1) (0: off)")
        _require(0.0 < r.inside_weight <= 1.0, "refine.inside_weight must be in (0, 1]")
        _require(r.max_shift_m > 0.0, "refine.max_shift_m must be positive")
        _require(0.0 < r.max_depth_change < 1.0, "refine.max_depth_change must be in (0, 1)")
        sf = self.surface
        _check_icp("surface", sf)
        _require(sf.num_nodes >= 1, "surface.num_nodes must be at least 1")
        _require(sf.placement in ("sample", "decimate"),
                 "surface.placement must be sample or decimate")
        _require(sf.max_influences >= 1, "surface.max_influences must be at least 1")
        _require(sf.window >= 1, "surface.window must be at least 1")
        _require(sf.pcg_tol > 0.0, "surface.pcg_tol must be positive")
        _require(sf.pcg_iterations >= 1, "surface.pcg_iterations must be at least 1")
        _require(sf.max_move_m > 0.0, "surface.max_move_m must be positive")
        ex = self.export
        _require(ex.morph_targets >= 1, "export.morph_targets must be at least 1 (the mean "
                 "offset; more add principal components)")
        _require(ex.mesh_sequence in MESH_SEQUENCE_FORMATS, "export.mesh_sequence must be one of "
                 f"{', '.join(MESH_SEQUENCE_FORMATS)}, got {ex.mesh_sequence!r}")
        _require(str(ex.usd) in USD_MODES, f"export.usd must be one of {', '.join(USD_MODES)}, "
                 f"got {ex.usd!r}")
        _require(0.0 < self.camera.fov_deg < 180.0, "camera.fov_deg must be in (0, 180)")
        _require(self.runtime.frame_cache_mb >= 0.0,
                 "runtime.frame_cache_mb must be >= 0 (0 streams the input on every pass)")
        _require(self.runtime.threads >= 0,
                 "runtime.threads must be >= 0 (0: the cores this process may use, at most 4)")
        _require(self.runtime.chunk_frames == 0 or self.runtime.chunk_frames >= 20,
                 "runtime.chunk_frames must be 0 (no chunks; 300 with --ray-address) or at "
                 "least 20 frames")
        _require(self.runtime.chunk_overlap >= 1, "runtime.chunk_overlap must be >= 1 (frames "
                 "each detection chunk starts before its own)")
        _require(self.runtime.chunk_frames == 0
                 or self.runtime.chunk_overlap < self.runtime.chunk_frames,
                 "runtime.chunk_overlap must be smaller than runtime.chunk_frames")
        for section in fields(self):
            for f in fields(getattr(self, section.name)):
                value = getattr(getattr(self, section.name), f.name)
                if isinstance(value, float) and f.name.startswith(("w", "lambda")):
                    _require(value >= 0.0, f"{section.name}.{f.name} must be non-negative")
        return self


def _check_icp(name: str, c: RefineConfig | SurfaceConfig) -> None:
    """The checks the silhouette ICP settings of ``refine`` and ``surface`` share."""
    _require(c.icp_iterations >= 1, f"{name}.icp_iterations must be at least 1")
    _require(c.max_iterations >= 1, f"{name}.max_iterations must be at least 1")
    _require(0.0 <= c.normal_angle_deg <= 180.0, f"{name}.normal_angle_deg must be in [0, 180]")
    _require(c.max_distance > 0.0, f"{name}.max_distance must be positive (a fraction of the "
             "person's height in pixels)")
    _require(c.huber_px > 0.0, f"{name}.huber_px must be positive")
    _require(c.min_matches >= 1, f"{name}.min_matches must be at least 1")
    _require(c.border_px >= 0, f"{name}.border_px must be >= 0")
    _require(0.0 < c.render_scale <= 1.0, f"{name}.render_scale must be in (0, 1]")
    _require(c.max_outline >= 0, f"{name}.max_outline must be >= 0 (0 = every outline vertex)")
    _require(c.edge_px >= 0.0, f"{name}.edge_px must be >= 0 (0 = the outline's vertices as "
             "projected)")


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def check_e3d_align(name: str) -> None:
    """Raise :class:`ConfigError` unless ``name`` is one of :data:`E3D_ALIGNMENTS`."""
    _require(name in E3D_ALIGNMENTS,
             f"pose.e3d_align must be one of {', '.join(E3D_ALIGNMENTS)}, got {name!r}")


_EXPONENT_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")
"""A number in exponent notation, which YAML 1.1 (PyYAML) leaves a string without a dot."""


def _convert(value: Any, kind: type, where: str) -> Any:
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where} must be true or false, got {value!r}")
    if kind is int:
        if isinstance(value, bool) or not (
            isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        ):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, str) and _EXPONENT_FLOAT.fullmatch(value.strip()):
            return float(value)  # YAML 1.1 reads 1e-6 (no dot) as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if kind is str:
        if isinstance(value, bool):  # YAML reads an unquoted true/false as a bool
            return "true" if value else "false"
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported config type {kind}")


def _build(cls: type[T], data: Any, where: str) -> T:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    valid = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in valid:
            full = f"{where}.{key}" if where else str(key)
            scope = f" in {where}" if where else ""
            raise ConfigError(f"unknown config key {full!r}; valid keys{scope}: {', '.join(valid)}")
        kind = hints[key]
        sub_where = f"{where}.{key}" if where else key
        if dataclasses.is_dataclass(kind):
            kwargs[key] = _build(kind, value, sub_where)  # type: ignore[arg-type]
        else:
            kwargs[key] = _convert(value, kind, sub_where)
    return cls(**kwargs)


def default_config_path() -> Path:
    """``configs/default.yaml``."""
    return configs_dir() / "default.yaml"


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``section.key=value`` into the key path and a YAML-parsed value.

    Raises:
        ConfigError: If the text has no ``=`` or no dotted key.
    """
    if "=" not in text:
        raise ConfigError(
            f"override {text!r} must look like section.key=value, e.g. pose.window=40"
        )
    key, raw = text.split("=", 1)
    path = [part.strip() for part in key.strip().split(".")]
    if len(path) < 2 or not all(path):
        raise ConfigError(f"override key {key!r} must be section.key, e.g. pose.window")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return path, value


def load_config(
    path: str | os.PathLike[str] | None = None,
    overrides: list[str] | None = None,
) -> Config:
    """Load the configuration: defaults, then ``path`` (if given), then overrides.

    Args:
        path: A YAML file with any subset of the sections of configs/default.yaml.
            ``None`` loads configs/default.yaml (or the built-in defaults when the
            file is not present, e.g. in an installed wheel).
        overrides: ``section.key=value`` strings, applied last.

    Returns:
        A validated :class:`Config`.

    Raises:
        InputFileError: If the file is missing or not YAML.
        ConfigError: On unknown keys or bad values.
    """
    data: dict[str, Any] = {}
    source = Path(path) if path is not None else default_config_path()
    if path is not None or source.exists():
        try:
            loaded = yaml.safe_load(source.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputFileError(
                f"{source}: config file not found; check the --config path"
            ) from None
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputFileError(f"{source}: cannot read config YAML ({detail})") from None
        if loaded is not None and not isinstance(loaded, dict):
            raise ConfigError(f"{source}: the config must be a mapping of sections")
        data = dict(loaded or {})
    for text in overrides or []:
        keys, value = parse_override(text)
        node = data
        for k in keys[:-1]:
            child = node.setdefault(k, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {text!r}: {k!r} is not a section")
            node = child
        node[keys[-1]] = value
    try:
        return _build(Config, data, "").validate()
    except ConfigError as exc:
        if path is not None:
            raise ConfigError(f"{source}: {exc}") from None
        raise
