"""A calibration records what it was made with, and a filter made otherwise refuses it."""

from __future__ import annotations

import copy
import json

import pytest

from safety_filter import CPVolumeCBFFilter
from safety_filter.perception.conformal import Calibration, load_calibration
from safety_filter.perception.fingerprint import fingerprint, loop_problem

SENSOR = {"range_noise": 2 / 3, "max_range": 8.0}


@pytest.fixture(scope="module")
def labelled() -> Calibration:
    return load_calibration("paper-recommended-v1")  # closed-loop, recommended-v1's loop


def _edited(cal: Calibration, edit) -> Calibration:
    data = copy.deepcopy(cal.to_dict())
    data.pop("fingerprint")
    edit(data)
    return Calibration.from_dict(data)


@pytest.mark.parametrize(("what", "edit"), [
    ("perception", lambda d: d["fit"].update(ray_window=3)),
    ("perception", lambda d: d["fit"].update(perception="segments")),
    ("sensor", lambda d: d["env_config"].update(range_noise_scale=0.5)),
    ("sensor", lambda d: d["env_config"].update(lidar_dropout_probability=0.05)),
    ("world", lambda d: d["env_config"].update(num_obstacles_max=12)),
    ("preset", lambda d: d["sampling"].update(preset="recommended-v9")),
    ("loop", lambda d: d["sampling"]["filter_config"].update(kappa_obstacle=2.0)),
    ("loop", lambda d: d["sampling"].update(stride=5)),
    ("loop", lambda d: d["sampling"].update(near_stride=3)),
])
def test_the_fingerprint_changes_with_every_recorded_setting(labelled, what, edit):
    before, after = labelled.fingerprint, _edited(labelled, edit).fingerprint
    assert after["hash"] != before["hash"]
    assert after[what] != before[what]
    also = {"world"} if what == "sensor" else set()  # the sensor is part of the world
    assert {k for k in before if before[k] != after[k]} == {what, "hash"} | also


def test_settings_that_do_not_shape_the_loop_leave_it(labelled):
    for key, value in (("backend", "osqp"), ("calibration", "x"), ("jitter_margin", 0.3)):
        edited = _edited(labelled, lambda d, k=key, v=value: d["sampling"]["filter_config"]
                         .update({k: v}))
        assert edited.fingerprint == labelled.fingerprint
    # Rewards, costs and rendering are not the world either.
    edited = _edited(labelled, lambda d: d["env_config"].update(reward_goal=3.0))
    assert edited.fingerprint["world"] == labelled.fingerprint["world"]


def test_a_file_whose_fingerprint_disagrees_with_its_records_is_refused(labelled, tmp_path):
    data = labelled.to_dict()
    assert data["fingerprint"] == fingerprint(labelled)  # written with the file
    data["fit"]["ray_window"] = 3  # edited by hand, fingerprint left as it was
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="fingerprint.*risknav calibrate"):
        Calibration.load(path)
    del data["fingerprint"]  # a file without one (older layout) is checked on its records
    path.write_text(json.dumps(data))
    assert Calibration.load(path).fit["ray_window"] == 3


def test_the_filter_refuses_another_closed_loop_unless_told(labelled):
    CPVolumeCBFFilter(config="recommended-v1", calibration=labelled)  # its own loop
    for change in ({"robust_rows": False}, {"qp_weight": (1.0, 0.2)}, {"deadlock": "none"},
                   {"calibration_mode": "marginal"}):
        with pytest.raises(ValueError, match="closed loop.*risknav calibrate.*calibration_loop"):
            CPVolumeCBFFilter(config="recommended-v1", calibration=labelled, **change)
        filt = CPVolumeCBFFilter(config="recommended-v1", calibration=labelled,
                                 calibration_loop="any", **change)
        assert filt.calibration_loop == "any"
    # The backend solves the same QP: the same loop.
    CPVolumeCBFFilter(config="recommended-v1", calibration=labelled, backend="osqp")
    assert loop_problem(load_calibration("paper"), CPVolumeCBFFilter(config="paper").config) \
        is None  # uniform poses: no loop to match
    with pytest.raises(ValueError, match="calibration_loop"):
        CPVolumeCBFFilter(config="recommended-v1", calibration=labelled, calibration_loop="x")


def test_the_filter_refuses_another_sensor(labelled):
    segments = load_calibration("paper-recommended-v9")
    CPVolumeCBFFilter(calibration=segments, **SENSOR)
    with pytest.raises(ValueError, match="another sensor.*range_noise.*risknav calibrate"):
        CPVolumeCBFFilter(calibration=segments, range_noise=0.5, max_range=8.0)
    with pytest.raises(ValueError, match="another sensor.*max_range"):
        CPVolumeCBFFilter(calibration=segments, range_noise=2 / 3, max_range=10.0)
