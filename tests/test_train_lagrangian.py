"""``risknav train --algo ppo-lag / ppo-pid-lag``: settings, arguments and smoke runs."""

from __future__ import annotations

import csv
import json
import warnings

import pytest

from agents.cli import main

pytest.importorskip("stable_baselines3")

TINY = ["--timesteps", "128", "--n-envs", "2", "--n-steps", "64", "--batch-size", "64",
        "--net-arch", "8", "--eval-freq", "0", "--no-progress", "--no-tensorboard"]


def test_cli_constants_mirror_the_package():
    import risk_nav_env
    from agents.cli import cmd_train
    from agents.rl import training

    assert cmd_train.ALGORITHMS == training.ALGORITHMS
    assert cmd_train.LAGRANGIAN_ALGORITHMS == training.LAGRANGIAN_ALGORITHMS
    assert cmd_train.CMDP_COST_LIMIT == risk_nav_env.CMDP_COST_LIMIT
    assert training.TrainSettings().cost_limit == risk_nav_env.CMDP_COST_LIMIT
    defaults = training.TrainSettings()
    parser_defaults = {a.dest: a.default for a in _train_parser()._actions}
    assert parser_defaults["lambda_lr"] == defaults.lambda_lr
    assert parser_defaults["pid_gains"] == (f"{defaults.pid_kp:g},{defaults.pid_ki:g},"
                                            f"{defaults.pid_kd:g}")


def _train_parser():
    from agents.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sub.choices["train"]


@pytest.mark.parametrize(("argv", "expected"), [
    (["--cost-limit", "10"], "--cost-limit need --algo ppo-lag"),
    (["--algo", "ppo", "--pid-gains", "1,1,1"], "--pid-gains need --algo"),
    (["--algo", "ppo-lag", "--cost-limit", "-1"], "--cost-limit"),
    (["--algo", "ppo-lag", "--cost-limit", "nan"], "--cost-limit"),
    (["--algo", "ppo-lag", "--lambda-lr", "0"], "--lambda-lr"),
    (["--algo", "ppo-lag", "--lambda-init", "-1"], "--lambda-init"),
    (["--algo", "ppo-pid-lag", "--pid-gains", "1,2"], "--pid-gains"),
    (["--algo", "ppo-pid-lag", "--pid-gains", "0,0,0"], "--pid-gains"),
    (["--algo", "ppo-pid-lag", "--pid-gains", "1,-1,0"], "--pid-gains"),
    (["--algo", "ppo-lag", "--cost-terms", "collision,,x"], "--cost-terms"),
    (["--algo", "ppo-lag", "--cost-intervention", "1"], "--cost-intervention needs --shielded"),
    (["--algo", "ppo-lag", "--shielded", "--cost-intervention", "-1"], "--cost-intervention"),
])
def test_bad_lagrangian_arguments_are_one_error_line(argv, expected, tmp_path, capsys):
    code = main(["train", *argv, "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    assert expected in err[0]
    assert not (tmp_path / "out").exists()


def test_settings_choose_the_cost_and_refuse_bad_values():
    from agents.rl.lagrangian import LagrangeMultiplier, PIDLagrangeMultiplier
    from agents.rl.training import TrainSettings

    plain = TrainSettings(algorithm="ppo-lag", shielded=False)
    shielded = TrainSettings(algorithm="ppo-pid-lag", shielded=True, cost_intervention=0.5)
    assert plain.lagrangian and plain.lagrangian_cost_terms() is None  # info["cost"]
    assert shielded.lagrangian_cost_terms() == ("collision", "intervention")
    assert TrainSettings(algorithm="ppo-lag", cost_terms=["collision"]).cost_terms == (
        "collision",)
    assert isinstance(plain.make_multiplier(), LagrangeMultiplier)
    assert isinstance(shielded.make_multiplier(), PIDLagrangeMultiplier)
    assert not TrainSettings(algorithm="ppo").lagrangian
    for kwargs, name in (({"cost_limit": -1.0}, "cost_limit"), ({"lambda_lr": 0.0}, "lr"),
                         ({"cost_terms": "collision"}, "cost_terms"),
                         ({"cost_intervention": 1.0, "shielded": False}, "shielded")):
        with pytest.raises(ValueError, match=name):
            TrainSettings(algorithm="ppo-lag", **kwargs)
    with pytest.raises(ValueError, match="off-policy"):
        TrainSettings(algorithm="ppo-lag", learner_action="applied")


@pytest.mark.parametrize(("extra", "timesteps"), [
    (["--algo", "ppo-lag", "--cost-limit", "0", "--lambda-init", "0.2"], 1280),
    (["--algo", "ppo-pid-lag", "--shielded", "--shield", "paper", "--cost-intervention", "1"],
     128),
], ids=["ppo-lag", "ppo-pid-lag-shielded"])
def test_train_writes_lambdas_trajectory(extra, timesteps, tmp_path, capsys):
    """The CMDP world with every step costly (proximity over the whole arena; 16 rays unshielded).

    Unshielded, 1280 steps (10 rollouts of 2 x 64) end each env's first 600-step episode, so
    lambda is updated (upwards: a budget of 0); shielded, 128 steps check the plumbing.
    """
    import numpy as np

    out = tmp_path / "run"
    config = tmp_path / "cmdp-costly.yaml"
    # The shield's calibration holds in the CMDP world only with its own lidar (360 rays).
    rays = "" if "--shielded" in extra else "lidar_num_rays: 16\n"
    config.write_text(f"base: cmdp\ncost_proximity_distance: 50.0\n{rays}")
    argv = ["train", "--config", str(config), *TINY, *extra, "--out", str(out)]
    argv[argv.index("--timesteps") + 1] = str(timesteps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(argv)
    assert code == 0, capsys.readouterr().err
    meta = json.loads((out / "train.json").read_text())
    assert meta["settings"]["algorithm"] == extra[1]
    with open(out / "lagrangian.csv") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
    assert reader.fieldnames == ["timestep", "episode_cost", "lambda"]
    if timesteps > 600 * 2:
        assert rows and all(float(r["lambda"]) > 0.2 for r in rows)
        assert all(float(r["episode_cost"]) > 0.0 for r in rows)
    spec = json.loads((out / "policy.json").read_text())
    assert spec["training"]["learner"] == extra[1]
    assert np.isfinite(spec["training"]["cost_limit"])
