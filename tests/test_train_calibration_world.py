"""Shielded training in a world with no calibration of its own: refused, or "any"."""

import warnings

import pytest


def _settings(**kw):
    from agents.rl.training import TrainSettings

    return TrainSettings(config="trap", timesteps=64, seed=0, shielded=True, n_envs=1, n_steps=32,
                         batch_size=32, n_epochs=1, net_arch=[8], eval_freq=0, **kw)


def test_shielded_training_in_the_trap_world_needs_calibration_world_any(tmp_path):
    from agents.rl.training import train_ppo

    with pytest.raises(ValueError, match="calibration_world"):
        train_ppo(_settings(), tmp_path / "refused", progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = train_ppo(_settings(calibration_world="any"), tmp_path / "any", progress=False)
    assert path.is_file()


def test_a_bad_calibration_world_is_refused_by_name():
    with pytest.raises(ValueError, match="calibration_world"):
        _settings(calibration_world="some")
