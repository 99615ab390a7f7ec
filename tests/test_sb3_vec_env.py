"""``FreshInfoDummyVecEnv`` returns what SB3's ``DummyVecEnv`` returns, without its deep copy."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from agents.evaluation.episodes import resolve_calibration  # noqa: E402
from agents.rl.sb3_vec_env import FreshInfoDummyVecEnv  # noqa: E402
from agents.rl.training import TrainSettings, _env_factory  # noqa: E402


def _same(a, b, where: str) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            if not where.endswith(".episode") or k != "t":  # Monitor's wall-clock time
                _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b or (a != a and b != b), where


def test_the_same_steps_as_dummy_vec_env_and_no_info_shared_between_steps():
    settings = TrainSettings(config="configs/ppo.yaml", eval_freq=0, tensorboard=False)
    cal = resolve_calibration()
    factories = [_env_factory(settings, cal, None) for _ in range(3)]
    ours, theirs = FreshInfoDummyVecEnv(factories), DummyVecEnv(factories)
    for venv in (ours, theirs):
        venv.seed(8950100)
    _same(ours.reset(), theirs.reset(), "reset")
    rng = np.random.default_rng(3)
    ends = 0
    previous = None
    for step in range(600):
        action = rng.uniform(-1.0, 1.0, (3, 2)).astype(np.float32)
        got, want = ours.step(action), theirs.step(action)
        for k, (a, b) in enumerate(zip(got, want, strict=True)):
            _same(a, b, f"step {step} item {k}")
        ends += int(got[2].sum())
        infos = got[3]
        if previous is not None:  # a new dict and new arrays each step
            for old, new in zip(previous, infos, strict=True):
                assert old is not new and old["point_cloud"] is not new["point_cloud"]
        previous = infos
        got[0][:] = np.nan  # the caller's arrays are its own
        assert np.isfinite(ours.buf_obs[None]).all()
    assert ends > 0  # episodes ended (terminal observations, resets) on the way
