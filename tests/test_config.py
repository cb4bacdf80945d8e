import dataclasses

import pytest
import yaml

from torchcap.config import Config, default_config_path, load_config, parse_override
from torchcap.errors import ConfigError, InputFileError


def test_default_yaml_matches_dataclass_defaults():
    data = yaml.safe_load(default_config_path().read_text())
    assert data == Config().to_dict(), "configs/default.yaml and torchcap/config.py drifted"


def test_paper_defaults():
    cfg = load_config()
    assert (cfg.pose.window, cfg.pose.overlap, cfg.pose.dct_k) == (50, 10, 8)
    assert cfg.silhouette.gmm_components == 5 and cfg.runtime.frame_cache_mb == 2048.0


def test_overrides_and_types(tmp_path):
    cfg = load_config(overrides=["pose.window=40", "pose.w3d=2", "solver.xtol=1.0e-6"])
    assert cfg.pose.window == 40 and cfg.pose.w3d == 2.0 and isinstance(cfg.pose.w3d, float)
    assert cfg.solver.xtol == 1e-6
    # exponent notation without a dot, a string to YAML 1.1, is a number here too
    assert load_config(overrides=["solver.xtol=1e-6"]).solver.xtol == 1e-6
    assert load_config(overrides=["pose.w3d=2E+3"]).pose.w3d == 2000.0
    f = tmp_path / "exp.yaml"
    f.write_text("solver:\n  gtol: 1e-9\n")
    assert load_config(f).solver.gtol == 1e-9
    f = tmp_path / "c.yaml"
    f.write_text("pose:\n  overlap: 5\n")
    cfg = load_config(f, ["pose.window=30"])
    assert (cfg.pose.window, cfg.pose.overlap, cfg.pose.dct_k) == (30, 5, 8)
    assert dataclasses.is_dataclass(cfg) and cfg.validate() is cfg


def test_unknown_keys_list_valid_ones(tmp_path):
    with pytest.raises(
        ConfigError, match=r"unknown config key 'pose.windw'; valid keys in pose: window, overlap"
    ):
        load_config(overrides=["pose.windw=3"])
    with pytest.raises(
        ConfigError,
        match=r"unknown config key .posx.; valid keys: camera, subject, pose, silhouette, refine, "
              r"surface, solver, export, runtime",
    ):
        load_config(overrides=["posx.window=3"])
    f = tmp_path / "c.yaml"
    f.write_text("pose:\n  nodes: 10\n")
    with pytest.raises(ConfigError, match=r"c.yaml: unknown config key 'pose.nodes'"):
        load_config(f)


def test_bad_values(tmp_path):
    with pytest.raises(ConfigError, match="pose.window must be an integer"):
        load_config(overrides=["pose.window=abc"])
    with pytest.raises(ConfigError, match="pose.overlap must be in"):
        load_config(overrides=["pose.overlap=60"])
    with pytest.raises(ConfigError, match="must be a number"):
        load_config(overrides=["pose.w3d=true"])
    with pytest.raises(ConfigError, match="must be a number"):
        load_config(overrides=["pose.w3d=1e"])
    with pytest.raises(ConfigError, match="pose.window must be an integer"):
        load_config(overrides=["pose.window=1e2"])
    with pytest.raises(ConfigError, match="non-negative"):
        load_config(overrides=["pose.wd=-1"])
    with pytest.raises(ConfigError, match="runtime.frame_cache_mb must be >= 0"):
        load_config(overrides=["runtime.frame_cache_mb=-1"])
    for gone in ("surface.graph_nodes=5", "refine.graph_nodes=1", "template.height=1.8",
                 "solver.ftol=1e-9"):  # read by no code: removed (pose.ftol is the pose's)
        with pytest.raises(ConfigError, match="unknown config key"):
            load_config(overrides=[gone])
    for bad in ("nan", "inf"):
        with pytest.raises(ConfigError, match="solver.reference_px_per_m must be a number"):
            load_config(overrides=[f"solver.reference_px_per_m={bad}"])
    with pytest.raises(ConfigError, match=r"solver.reference_px_per_m must be a finite "
                       r"number >= 0 \(0: the video's own pixels\)"):
        load_config(overrides=["solver.reference_px_per_m=-1"])
    assert load_config(overrides=["solver.reference_px_per_m=0"]).solver.reference_px_per_m == 0
    for bad, message in (("refine.icp_iterations=0", "refine.icp_iterations must be at least 1"),
                         ("refine.max_iterations=0", "refine.max_iterations must be at least 1"),
                         ("refine.normal_angle_deg=200", "refine.normal_angle_deg must be in"),
                         ("refine.matcher=octree", "refine.matcher must be kdtree or brute"),
                         ("refine.max_distance=0", "refine.max_distance must be positive"),
                         ("refine.stab_depth=2", "refine.stab_depth must be in"),
                         ("refine.stab_relative_depth=0",
                          "refine.stab_relative_depth must be positive"),
                         ("refine.stab_leg_depth=-0.1",
                          "refine.stab_leg_depth must be non-negative"),
                         ("refine.stab_torso_depth=-0.1",
                          "refine.stab_torso_depth must be non-negative"),
                         ("refine.max_gap=-0.01", "refine.max_gap must be in"),
                         ("refine.max_gap=1", "refine.max_gap must be in"),
                         ("refine.huber_px=0", "refine.huber_px must be positive"),
                         ("refine.inside_weight=0", "refine.inside_weight must be in"),
                         ("refine.min_matches=0", "refine.min_matches must be at least 1"),
                         ("refine.border_px=-1", "refine.border_px must be >= 0"),
                         ("refine.render_scale=0", "refine.render_scale must be in"),
                         ("refine.max_outline=-1", "refine.max_outline must be >= 0"),
                         ("refine.edge_px=-1", "refine.edge_px must be >= 0"),
                         ("refine.max_shift_m=0", "refine.max_shift_m must be positive"),
                         ("refine.max_depth_change=1", "refine.max_depth_change must be in"),
                         ("refine.w_stab=-1", "refine.w_stab must be non-negative"),
                         ("refine.resegment=3", "refine.resegment must be"),
                         ("surface.num_nodes=0", "surface.num_nodes must be at least 1"),
                         ("surface.placement=grid", "surface.placement must be sample or"),
                         ("surface.max_influences=0", "surface.max_influences must be at"),
                         ("surface.window=0", "surface.window must be at least 1"),
                         ("surface.icp_iterations=0", "surface.icp_iterations must be at"),
                         ("surface.max_iterations=0", "surface.max_iterations must be at"),
                         ("surface.pcg_tol=0", "surface.pcg_tol must be positive"),
                         ("surface.pcg_iterations=0", "surface.pcg_iterations must be at"),
                         ("surface.huber_px=0", "surface.huber_px must be positive"),
                         ("surface.normal_angle_deg=200", "surface.normal_angle_deg must be"),
                         ("surface.max_distance=0", "surface.max_distance must be positive"),
                         ("surface.min_matches=0", "surface.min_matches must be at least"),
                         ("surface.border_px=-1", "surface.border_px must be >= 0"),
                         ("surface.render_scale=2", "surface.render_scale must be in"),
                         ("surface.max_outline=-1", "surface.max_outline must be >= 0"),
                         ("surface.edge_px=-0.5", "surface.edge_px must be >= 0"),
                         ("surface.max_move_m=0", "surface.max_move_m must be positive"),
                         ("surface.w_arap=-1", "surface.w_arap must be non-negative")):
        with pytest.raises(ConfigError, match=message):
            load_config(overrides=[bad])
    with pytest.raises(ConfigError, match="pose.swap_cost must be non-negative"):
        load_config(overrides=["pose.swap_cost=-0.1"])
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_override("pose.window")
    with pytest.raises(ConfigError, match="section.key"):
        parse_override("window=3")
    with pytest.raises(InputFileError, match="config file not found"):
        load_config(tmp_path / "none.yaml")
    f = tmp_path / "bad.yaml"
    f.write_text("pose: [1, 2\n")
    with pytest.raises(InputFileError, match="cannot read config YAML"):
        load_config(f)
    f.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping of sections"):
        load_config(f)
