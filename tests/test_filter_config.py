"""FilterConfig: presets mirrored in YAML, accepted forms, errors that name the key, conflicts."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from safety_filter import CPVolumeCBFFilter, Ellipse, config
from safety_filter.config import FILTER_PRESETS, FilterConfig, load_filter_config

PRESET_FILES = sorted((Path(config.__file__).parent / "presets").glob("*.yaml"))


@pytest.mark.parametrize("path", PRESET_FILES, ids=lambda p: p.stem)
def test_preset_files_list_every_key_and_round_trip(path):
    data = yaml.safe_load(path.read_text())  # sectioned: tests/test_filter_sections.py
    keys = [k for section in data.values() for k in section]
    assert sorted(keys) == sorted(f.name for f in dataclasses.fields(FilterConfig))  # all, once
    cfg = config.PRESETS[path.stem]
    assert cfg.to_sections() == data
    assert load_filter_config(path) == cfg  # a copy of the file loads to the same preset
    assert load_filter_config(cfg.to_sections() | {"base": "paper"}) == cfg  # and round-trips


def test_bare_names_alias_the_newest_version():
    assert config.PRESET_ALIASES == {"paper": "paper-v1", "recommended": "recommended-v9",
                                     "predictive": "predictive-v8"}
    for alias, pid in config.PRESET_ALIASES.items():
        assert config.resolve_preset(alias) == pid
        assert FILTER_PRESETS[alias] is config.PRESETS[pid]
    with pytest.raises(ValueError, match="unknown filter preset 'recommended-v10'"):
        config.resolve_preset("recommended-v10")


def test_label_free_versions_differ_only_in_perception():
    """recommended-v2 / predictive-v4 are v1 / v3 without the sensor's labels (and their
    own calibrations): nothing else changed meaning."""
    for old, new in (("recommended-v1", "recommended-v2"), ("predictive-v3", "predictive-v4")):
        a, b = config.PRESETS[old].to_dict(), config.PRESETS[new].to_dict()
        assert {k for k in a if a[k] != b[k]} == {"perception", "calibration"}
        assert (a["perception"], b["perception"]) == ("oracle-labels", "segments")


def test_recommended_v3_is_v2_with_the_held_fallback():
    a, b = config.PRESETS["recommended-v2"].to_dict(), config.PRESETS["recommended-v3"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"fallback", "calibration"}
    assert (a["fallback"], b["fallback"]) == ("relaxed", "hold")


def test_recommended_v4_is_v3_with_capped_breakpoints_and_swallowed_returns():
    a, b = config.PRESETS["recommended-v3"].to_dict(), config.PRESETS["recommended-v4"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"segment_gap_widths", "swallowed_returns",
                                              "calibration"}
    assert (b["segment_gap_widths"], b["swallowed_returns"]) == (1.0, True)


def test_recommended_v9_is_v8_with_segments_across_a_dropped_return():
    a, b = config.PRESETS["recommended-v8"].to_dict(), config.PRESETS["recommended-v9"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"segment_bridge", "calibration"}
    assert (a["segment_bridge"], b["segment_bridge"]) == (0, 1)
    with pytest.raises(ValueError, match="segment_bridge.*perception 'segments'"):
        load_filter_config("recommended-v1").replace(perception={"segment_bridge": 1})
    with pytest.raises(ValueError, match="segment_bridge"):
        load_filter_config("recommended-v9").replace(perception={"segment_bridge": 4})


def test_recommended_v8_is_v7_with_the_conditional_quantile():
    a, b = config.PRESETS["recommended-v7"].to_dict(), config.PRESETS["recommended-v8"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"conformal_variant", "confidence_delta",
                                              "calibration"}
    assert (a["conformal_variant"], a["confidence_delta"]) == ("marginal", None)
    assert (b["conformal_variant"], b["confidence_delta"]) == ("conditional", 0.1)


@pytest.mark.parametrize(("section", "match"), [
    ({"conformal_variant": "conditional"}, "confidence_delta.*must be set"),
    ({"confidence_delta": 0.1}, "confidence_delta.*null with 'marginal'"),
    ({"conformal_variant": "beta", "confidence_delta": 0.1}, "conformal_variant.*one of"),
    ({"conformal_variant": "conditional", "confidence_delta": 0.7}, "confidence_delta.*0.5"),
    ({"conformal_variant": "conditional", "confidence_delta": 0.0}, "confidence_delta"),
    ({"conformal_variant": "conditional", "confidence_delta": "0.1"}, "confidence_delta"),
])
def test_the_quantile_keys_are_checked_together(section, match):
    with pytest.raises(ValueError, match=match):
        load_filter_config("recommended-v7").replace(calibration=section)


def test_a_filter_refuses_a_file_made_with_another_quantile():
    with pytest.raises(ValueError, match=r"'conformal_variant' is marginal but the calibration "
                                         r"was made with the conditional \(confidence_delta "
                                         r"0.1\) quantile.*risknav calibrate"):
        CPVolumeCBFFilter(config="recommended-v7", calibration="paper-recommended-v8")
    with pytest.raises(ValueError, match="is conditional .confidence_delta 0.1. but.*marginal"):
        CPVolumeCBFFilter(config="recommended-v8", calibration="paper-recommended-v7")
    other = load_filter_config("recommended-v8").replace(calibration={"confidence_delta": 0.05})
    with pytest.raises(ValueError, match="confidence_delta 0.05"):
        CPVolumeCBFFilter(config=other, calibration="paper-recommended-v8")
    # Without inflation no factor is read: any file goes (the paper's no-CP ablation).
    CPVolumeCBFFilter(config=load_filter_config("recommended-v7").replace(
        calibration={"inflate": False}), calibration="paper-recommended-v8",
        calibration_loop="any")


def test_recommended_v7_is_v6_with_the_cut_parts_calibrated_apart():
    a, b = config.PRESETS["recommended-v6"].to_dict(), config.PRESETS["recommended-v7"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"part_group", "calibration"}
    assert (a["part_group"], b["part_group"]) == (False, True)


def test_recommended_v6_is_v5_with_covering_fits_cut():
    a, b = config.PRESETS["recommended-v5"].to_dict(), config.PRESETS["recommended-v6"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"split_covering", "calibration"}
    assert (a["split_covering"], b["split_covering"]) == (0, 4)


def test_recommended_v5_is_v4_with_the_free_space_gate():
    a, b = config.PRESETS["recommended-v4"].to_dict(), config.PRESETS["recommended-v5"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"free_space_gate", "calibration"}
    assert b["free_space_gate"] == 0.2


def test_predictive_v6_is_v5_with_the_least_deep_backup():
    a, b = config.PRESETS["predictive-v5"].to_dict(), config.PRESETS["predictive-v6"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"gatekeeper_least_violation", "calibration"}
    assert b["gatekeeper_least_violation"] is True


def test_predictive_v8_is_v6_with_a_look_ahead_not_told_the_law():
    a, b = config.PRESETS["predictive-v6"].to_dict(), config.PRESETS["predictive-v8"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"prediction", "calibration"}
    assert (a["prediction"], b["prediction"]) == ("reflect", "walls-reach")


def test_predictive_v5_is_v4_with_restarted_tracks_handing_on_their_velocity():
    a, b = config.PRESETS["predictive-v4"].to_dict(), config.PRESETS["predictive-v5"].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"restart_inherit", "calibration"}
    assert b["restart_inherit"] == 1.0


def test_paper_preset_is_the_paper():
    cfg = FILTER_PRESETS["paper"]
    assert (cfg.kappa_obstacle, cfg.kappa_volume, cfg.gamma_0, cfg.volume_0) == (
        3.3, 1.1, 1.2, 0.01)
    assert cfg.qp_weight == (1.0, 1.0)  # M = I
    assert cfg.calibration == "paper" and cfg.calibration_mode == "marginal"
    assert (cfg.ray_window, cfg.fusion_scans, cfg.robust_rows, cfg.deadlock) == (0, 0, False,
                                                                                 "none")


def test_default_is_recommended():
    assert load_filter_config() == FILTER_PRESETS["recommended"]
    assert CPVolumeCBFFilter().config == FILTER_PRESETS["recommended"]


def test_overrides_and_forms(tmp_path):
    cfg = load_filter_config("paper", inflate=False, qp_weight=[1, 0.1])
    assert cfg.inflate is False and cfg.qp_weight == (1.0, 0.1)
    assert load_filter_config({"base": "paper", "qp": {"volume_cbf": False}}).volume_cbf is False
    path = tmp_path / "f.yaml"
    path.write_text("base: paper\nqp:\n  kappa_obstacle: 2.0\n")  # (flat: test_filter_sections)
    assert load_filter_config(path).kappa_obstacle == 2.0
    assert load_filter_config(dataclasses.replace(FilterConfig(), gamma_0=1.5)).gamma_0 == 1.5


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"kappa_obstacle": -1.0}, "kappa_obstacle"),
        ({"qp_weight": [1.0, 0.0]}, "qp_weight"),
        ({"qp_weight": [1.0]}, "qp_weight"),
        ({"fallback": "stop"}, "fallback"),
        ({"backend": "gurobi"}, "backend"),
        ({"calibration_mode": "per-hit"}, "calibration_mode"),
        ({"deadlock": "random"}, "deadlock"),
        ({"ray_window": -1}, "ray_window"),
        ({"ray_window": 1.5}, "ray_window"),
        ({"robust_rows": "yes"}, "robust_rows"),
        ({"jitter_margin": -0.1}, "jitter_margin"),
        ({"calibration": None, "delta": 0.5}, "delta"),
        ({"nonsense": 1}, "nonsense"),
        ({"kappa_obstacle": "2"}, "kappa_obstacle"),
        ({"gamma_0": True}, "gamma_0"),
        ({"qp_weight": "ab"}, "qp_weight"),
        ({"qp_weight": [1.0, float("nan")]}, "qp_weight"),
        ({"track_min_sightings": 1}, "track_min_sightings"),
        ({"track_min_sightings": 9}, "track_min_sightings"),  # above track_window (8)
        ({"track_min_sightings": 2.5}, "track_min_sightings"),
        ({"track_shrinkage": -0.1}, "track_shrinkage"),
        ({"track_shrinkage": float("inf")}, "track_shrinkage"),
        ({"gatekeeper_horizon": -1.0}, "gatekeeper_horizon"),
        ({"gatekeeper_horizon": float("inf")}, "gatekeeper_horizon"),
        ({"gatekeeper_fit_fallback": "yes"}, "gatekeeper_fit_fallback"),
        ({"gatekeeper_fit_fallback": True, "sweep_horizon": 1.0}, "gatekeeper_fit_fallback"),
        ({"gatekeeper_velocity_error": -0.1}, "gatekeeper_velocity_error"),
        ({"gatekeeper_velocity_error": float("nan")}, "gatekeeper_velocity_error"),
        ({"fit_depth_along": "sideways"}, "fit_depth_along"),
        ({"fit_depth_along": 1}, "fit_depth_along"),
    ],
)
def test_bad_values_name_the_key(overrides, key):
    with pytest.raises(ValueError, match=key):
        load_filter_config("paper", **overrides)


def test_delta_with_calibration_conflicts():
    with pytest.raises(ValueError, match="conflict"):
        load_filter_config("paper", calibration="paper", delta=1.3)
    with pytest.raises(ValueError, match="conflict"):
        CPVolumeCBFFilter(config="paper", calibration="paper", delta=1.3)
    # an explicit delta alone replaces the preset's calibration
    f = CPVolumeCBFFilter(config="paper", delta=1.3)
    assert f.calibration is None and f.effective_delta == 1.3


def test_calibration_must_match_perception():
    # the paper calibration was made from raw fits: the recommended perception cannot use it
    with pytest.raises(ValueError, match="ray_window"):
        CPVolumeCBFFilter(config="recommended", calibration="paper")
    with pytest.raises(ValueError, match="mondrian"):
        CPVolumeCBFFilter(config="recommended", calibration=None, delta=1.2)
    # fits with their depth along the rays are not the view fits the shipped factors cover
    with pytest.raises(ValueError, match="fit_depth_along"):
        CPVolumeCBFFilter(config=load_filter_config("predictive", fit_depth_along="ray"))
    with pytest.raises(ValueError, match="fit_depth_along"):
        CPVolumeCBFFilter(config=load_filter_config("predictive-v1", fit_depth_along="view"))


def test_paper_preset_matches_explicit_paper_arguments():
    """The preset is the paper's stack: same input as the same settings spelled out."""
    rng = np.random.default_rng(4)
    preset = CPVolumeCBFFilter(config="paper")
    spelled = CPVolumeCBFFilter(config=FilterConfig(), calibration="paper")
    for _ in range(20):
        obstacles = [Ellipse.from_axes(rng.uniform(3, 7, 2), rng.uniform(0.4, 1.2, 2),
                                       rng.uniform(0, np.pi)) for _ in range(3)]
        state = np.array([2.0, 2.0, rng.uniform(-np.pi, np.pi)])
        u_ref = rng.uniform([-1, -0.5], [1, 0.5])
        a = preset.filter(state, obstacles, u_ref)
        b = spelled.filter(state, obstacles, u_ref)
        np.testing.assert_array_equal(a.u, b.u)
        assert a.status == b.status
        np.testing.assert_allclose(a.deltas, preset.delta)


def test_paper_preset_is_the_papers_qp_assembled_by_hand():
    """The preset's input equals eq. safety_feasibility_qp built from the stack's own pieces.

    Robust rows, wall rows, groups, fusion and deadlock handling are all off in the preset, so
    its input is the paper's QP (M = I, the shipped Delta) on the same fits: nothing new leaks in.
    """
    from safety_filter.cbf.qp import FilterQP
    from safety_filter.cbf.scaling import collision_cbf
    from safety_filter.cbf.volume_cbf import cbf_rows, volume_cbf

    rng = np.random.default_rng(11)
    filt = CPVolumeCBFFilter((0.5, 0.3), config="paper")
    filt.set_workspace((0.0, 0.0, 20.0, 20.0))  # ignored: the preset has no wall rows
    delta = filt.delta
    assert delta == pytest.approx(1.830933857413779)
    qp = FilterQP(np.array([-1.0, -0.5]), np.array([1.0, 0.5]), np.eye(2))
    for _ in range(25):
        obstacles = [Ellipse.from_axes(rng.uniform(2.5, 6, 2), rng.uniform(0.4, 1.0, 2),
                                       rng.uniform(0, np.pi)) for _ in range(3)]
        state = np.array([1.0, 1.0, rng.uniform(-np.pi, np.pi)])
        u_ref = rng.uniform([-1, -0.5], [1, 0.5])
        got = filt.filter(state, obstacles, u_ref)
        centers = np.array([o.center for o in obstacles])
        shapes = np.array([o.shape for o in obstacles]) / delta
        cbf = collision_cbf(state, (0.5, 0.3), centers, shapes)
        if np.any(cbf.center_inside):
            continue
        a, b = cbf_rows(state[2], cbf, 1.2, 3.3)
        vol = volume_cbf(state, cbf, np.array([-1.0, -0.5]), np.array([1.0, 0.5]), 1.2, 3.3)
        row = (-vol.lg, 1.1 * (vol.volume - 0.01)) if vol.ellipse.ok else None
        sol = qp.solve(u_ref, a, b, row)
        if sol.status != "optimal":
            assert got.status != "optimal"
            continue
        assert got.status == "optimal"
        np.testing.assert_allclose(got.u, np.clip(sol.u, [-1, -0.5], [1, 0.5]), atol=1e-7)
        np.testing.assert_allclose(got.h, cbf.gamma - 1.2, rtol=1e-12)


def test_numpy_scalars_accepted_and_bad_weights_refused():
    cfg = load_filter_config("paper", ray_window=np.int64(3), kappa_obstacle=np.float32(2.0))
    assert cfg.ray_window == 3 and cfg.kappa_obstacle == 2.0
    with pytest.raises(ValueError, match="weight"):
        CPVolumeCBFFilter(config="paper", weight=np.array([[1.0, 0.0], [0.0, np.nan]]))
    with pytest.raises(ValueError, match="robot_semi_axes"):
        CPVolumeCBFFilter((float("nan"), 0.3), config="paper")
