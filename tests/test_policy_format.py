"""The safe policy format: same actions as SB3, round trip, validation, and no unpickling."""

from __future__ import annotations

import hashlib
import json
import pickle
import re
import shutil
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from agents.cli import main
from agents.policies import SHIPPED_PPO, SHIPPED_PPO_ZIP, PPOPolicy, arena_diagonal
from agents.policies.policy_format import SafePolicy, load_policy, load_safe_policy


@pytest.fixture(scope="module")
def env():
    e = gym.make("RiskNav-v0")
    yield e
    e.close()


@pytest.fixture(scope="module")
def sb3_model():
    sb3 = pytest.importorskip("stable_baselines3")
    return sb3.PPO.load(str(SHIPPED_PPO_ZIP), device="cpu")


def _observations(env, n=200, seed=0):
    space = env.observation_space
    space.seed(seed)
    return np.stack([space.sample() for _ in range(n)])


def _copy_shipped(tmp_path):
    spec = json.loads(SHIPPED_PPO.read_text())
    with np.load(SHIPPED_PPO.with_suffix(".npz"), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    return spec, arrays


def _write(tmp_path, spec, arrays, name="p", fix_hash=True):
    """Write spec + arrays as tmp_path/name.json + .npz (the hash updated unless told not to)."""
    npz = tmp_path / f"{name}.npz"
    np.savez(npz, **arrays)
    spec = json.loads(json.dumps(spec))
    if spec["weights"]["file"] == "ppo_shielded.npz":  # unless a test set another name
        spec["weights"]["file"] = npz.name
    if fix_hash:
        spec["weights"]["sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(spec))
    return path


# --- equality with SB3 -----------------------------------------------------------------------


def test_shipped_safe_policy_matches_sb3(env, sb3_model):
    safe = load_policy("ppo", env)
    assert isinstance(safe, SafePolicy)
    ref = PPOPolicy(sb3_model, arena_diagonal(env))
    obs = _observations(env)
    expected, _ = ref.predict(obs, deterministic=True)
    got, state = safe.predict(obs, deterministic=True)
    assert state is None and got.shape == expected.shape == (200, 2) and got.dtype == np.float32
    assert np.max(np.abs(got - expected)) < 1e-5
    one, _ = safe.predict(obs[0], deterministic=True)  # one observation: no batch axis, like SB3
    assert one.shape == (2,) and np.max(np.abs(one - expected[0])) < 1e-5


def test_export_round_trip_is_reproducible(tmp_path, env, sb3_model, capsys):
    from agents.policies.policy_format import export_policy

    spec_path = export_policy(sb3_model, tmp_path / "copy.json", env_config="configs/ppo.yaml")
    assert spec_path == tmp_path / "copy.json" and (tmp_path / "copy.npz").is_file()
    # Fixed zip timestamps: the same weights give the same bytes as the shipped file.
    assert (tmp_path / "copy.npz").read_bytes() == SHIPPED_PPO.with_suffix(".npz").read_bytes()
    spec, shipped = json.loads(spec_path.read_text()), json.loads(SHIPPED_PPO.read_text())
    for key in ("format_version", "observation", "network", "action", "distribution"):
        assert spec[key] == shipped[key]
    assert spec["training"]["env_config_sha256"] == shipped["training"]["env_config_sha256"]
    a, _ = load_safe_policy(tmp_path / "copy.npz", env).predict(
        _observations(env), deterministic=True
    )
    b, _ = load_policy("ppo", env).predict(_observations(env), deterministic=True)
    np.testing.assert_array_equal(a, b)
    assert "unpickles" not in capsys.readouterr().err  # a model object is not unpickled


def test_zip_loading_warns_once_on_stderr(env, sb3_model, capsys):
    policy = load_policy(SHIPPED_PPO_ZIP, env)
    assert isinstance(policy, PPOPolicy)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unpickles" in err[0] and "trust" in err[0]


def test_sde_tanh_relu_raw_observation_model_exports_exactly(tmp_path, env):
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    from agents.policies.policy_format import export_policy

    model = sb3.PPO(
        "MlpPolicy", env, n_steps=64, use_sde=True, seed=0, device="cpu",
        policy_kwargs={"net_arch": [16, 8], "activation_fn": torch.nn.ReLU,
                       "squash_output": True},
    )
    path = export_policy(model, tmp_path / "sde", preprocessing="none")
    spec = json.loads(path.read_text())
    assert (spec["action"]["squash"], spec["distribution"]) == ("tanh", "none")
    assert spec["network"]["activation"] == "relu"
    safe = load_safe_policy(path, env)
    obs = _observations(env, 50)
    expected, _ = model.predict(obs, deterministic=True)
    assert np.max(np.abs(safe.predict(obs, deterministic=True)[0] - expected)) < 1e-5
    with pytest.raises(ValueError, match="no sampling distribution"):
        safe.predict(obs, deterministic=False)


def test_export_policy_command(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    assert main(["export-policy", str(SHIPPED_PPO_ZIP), str(tmp_path / "out")]) == 0
    captured = capsys.readouterr()
    assert (tmp_path / "out.json").is_file() and (tmp_path / "out.npz").is_file()
    assert "unpickles" in captured.err and "wrote" in captured.out


def test_export_policy_replaces_planted_symlinks(tmp_path, capsys):
    pytest.importorskip("stable_baselines3")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "victim.json").write_text("keep\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "p.json").symlink_to(outside / "victim.json")
    (out / "p.npz").symlink_to(outside / "victim.npz")
    assert main(["export-policy", str(SHIPPED_PPO_ZIP), str(out / "p")]) == 0
    assert (outside / "victim.json").read_text() == "keep\n"
    assert not (outside / "victim.npz").exists()
    assert not (out / "p.json").is_symlink() and not (out / "p.npz").is_symlink()
    assert sorted(p.name for p in out.iterdir()) == ["p.json", "p.npz"]
    env = gym.make("RiskNav-v0")
    load_safe_policy(out / "p.json", env)  # what was written loads
    capsys.readouterr()


@pytest.mark.parametrize(
    "args, message",
    [
        (["missing.zip", "out"], "does not exist"),
        (["{tmp}", "out"], "is a directory"),
        (["{shipped_json}", "out"], "not a stable-baselines3 .zip"),
    ],
)
def test_export_policy_command_bad_input(tmp_path, capsys, args, message):
    pytest.importorskip("stable_baselines3")
    args = [a.format(tmp=tmp_path, shipped_json=SHIPPED_PPO) for a in args]
    assert main(["export-policy", *args[:1], str(tmp_path / args[1])]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err


# --- behaviour ---------------------------------------------------------------------------------


def test_stochastic_predict_is_seeded_and_bounded(env):
    a = load_safe_policy(SHIPPED_PPO, env, seed=3)
    b = load_safe_policy(SHIPPED_PPO, env, seed=3)
    obs = _observations(env, 20)
    sa, sb = a.predict(obs)[0], b.predict(obs)[0]
    np.testing.assert_array_equal(sa, sb)
    assert np.all(np.abs(sa) <= 1.0)
    assert not np.array_equal(sa, a.predict(obs, deterministic=True)[0])


def test_reseed_restarts_the_sampled_actions(env):
    policy = load_safe_policy(SHIPPED_PPO, env)
    obs = _observations(env, 5)
    policy.reseed(np.random.SeedSequence([7, 1]))
    first = policy.predict(obs)[0]
    policy.predict(obs)  # more draws in between
    policy.reseed(np.random.SeedSequence([7, 1]))
    np.testing.assert_array_equal(policy.predict(obs)[0], first)
    policy.reseed(np.random.SeedSequence([8, 1]))
    assert not np.array_equal(policy.predict(obs)[0], first)


def test_reseed_restarts_sb3_sampling(env, sb3_model):
    policy = PPOPolicy(sb3_model, arena_diagonal(env))
    obs = _observations(env, 5)
    policy.reseed(np.random.SeedSequence([7, 1]))
    first = policy.predict(obs, deterministic=False)[0]
    policy.predict(obs, deterministic=False)
    policy.reseed(np.random.SeedSequence([7, 1]))
    np.testing.assert_array_equal(policy.predict(obs, deterministic=False)[0], first)


def test_sampled_episodes_do_not_depend_on_what_ran_before(env):
    """A cached policy's stochastic episode is a function of its seed alone (any worker, order)."""
    from agents.evaluation.episodes import run_episode

    def episode(seed: int) -> tuple[int, float]:
        e = gym.make("RiskNav-v0", max_episode_steps=40)
        try:
            r = run_episode(e, policy, seed, deterministic=False)
        finally:
            e.close()
        return r.steps, r.episode_return

    policy = load_safe_policy(SHIPPED_PPO, env)
    alone = episode(11)
    episode(12)
    assert episode(11) == alone  # after another episode's draws
    policy = load_safe_policy(SHIPPED_PPO, env, seed=99)
    assert episode(11) == alone  # a policy seeded otherwise


def test_predict_rejects_bad_observation_shape(env):
    policy = load_policy("ppo", env)
    with pytest.raises(ValueError, match=r"takes \(362,\)"):
        policy.predict(np.zeros(10, dtype=np.float32))
    with pytest.raises(ValueError, match="takes"):
        policy.predict(np.zeros((2, 3, 362), dtype=np.float32))


def test_safe_loading_never_unpickles(tmp_path, env, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("pickle used")

    for name in ("load", "loads"):
        monkeypatch.setattr(pickle, name, refuse)
    calls = []
    real_load = np.load

    def checked_load(*args, **kwargs):
        calls.append(kwargs.get("allow_pickle"))
        return real_load(*args, **kwargs)

    monkeypatch.setattr(np, "load", checked_load)
    policy = load_policy("ppo", env)
    policy.predict(_observations(env, 5), deterministic=True)
    # The archive is parsed member by member from the .npy headers (sizes checked before any
    # allocation); np.load, if it is ever used again, only without pickles.
    assert all(c is False for c in calls)
    # An object array (a pickle inside the .npz) is refused from its header, never loaded.
    spec, arrays = _copy_shipped(tmp_path)
    arrays["bias_0"] = np.array([object()] * 64, dtype=object)
    npz = tmp_path / "p.npz"
    np.savez(npz, **arrays)  # pickles the object array (pickle.dump is left alone)
    spec["weights"] = {"file": "p.npz", "sha256": hashlib.sha256(npz.read_bytes()).hexdigest()}
    (tmp_path / "p.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match="'bias_0' has dtype object"):
        load_safe_policy(tmp_path / "p.json", env)


def test_loading_needs_no_torch():
    code = (
        "import sys\n"
        "sys.modules['torch'] = None; sys.modules['stable_baselines3'] = None\n"
        "import gymnasium as gym, numpy as np, risk_nav_env\n"
        "from agents.policies.policy_format import load_policy\n"
        "env = gym.make('RiskNav-v0'); obs, _ = env.reset(seed=0)\n"
        "action, _ = load_policy('ppo', env).predict(obs, deterministic=True)\n"
        "assert action.shape == (2,) and np.all(np.isfinite(action))\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# --- validation --------------------------------------------------------------------------------


def _mutate_spec(fn):
    def apply(spec, arrays):
        fn(spec)
        return spec, arrays
    return apply


def _mutate_arrays(fn):
    def apply(spec, arrays):
        fn(arrays)
        return spec, arrays
    return apply


def _nan(arrays):
    arrays["weight_1"] = arrays["weight_1"].copy()
    arrays["weight_1"][3, 4] = np.nan


def _set(section, key, value):
    def fn(spec):
        if section is None:
            spec[key] = value
        else:
            spec[section][key] = value
    return fn


def _delete(section, key):
    def fn(spec):
        del (spec if section is None else spec[section])[key]
    return fn


SPEC_ERRORS = [
    ("wrong version", _mutate_spec(_set(None, "format_version", 2)), "format_version 2"),
    ("bool version", _mutate_spec(_set(None, "format_version", True)), "format_version True"),
    ("wrong format", _mutate_spec(_set(None, "format", "sb3")), "format must be"),
    ("unknown field", _mutate_spec(_set(None, "extra", 1)), r"unknown field\(s\) \['extra'\]"),
    ("missing section", _mutate_spec(_delete(None, "network")), "missing field 'network'"),
    ("missing field", _mutate_spec(_delete("network", "activation")),
     "missing field network.'activation'"),
    ("bad activation", _mutate_spec(_set("network", "activation", "gelu")),
     "network.activation must be one of"),
    ("bad preprocessing", _mutate_spec(_set("observation", "preprocessing", "x")),
     "observation.preprocessing"),
    ("bad squash", _mutate_spec(_set("action", "squash", "sigmoid")), "action.squash"),
    ("bad bounds", _mutate_spec(_set("action", "low", [-1.0])), "action.low"),
    ("non-finite near scale", _mutate_spec(_set("observation", "goal_near_scale", -1)),
     "goal_near_scale"),
    ("input size", _mutate_spec(_set("network", "input_size", 100)), "network.input_size 100"),
    ("hidden sizes", _mutate_spec(_set("network", "hidden_sizes", [64, 0])),
     r"network.hidden_sizes\[\]"),
    ("too large", _mutate_spec(_set("network", "hidden_sizes", [100_000, 100_000])),
     "parameters, more than the limit"),
    ("path traversal", _mutate_spec(_set("weights", "file", "../p.npz")), "weights.file"),
    ("shape mismatch with the spec", _mutate_spec(_set("network", "hidden_sizes", [64, 32])),
     r"array 'weight_1' has shape \(64, 64\), the spec needs \(32, 64\)"),
    ("missing arrays", _mutate_arrays(lambda a: a.pop("bias_1")),
     r"missing \['bias_1'\], unexpected \[\]"),
    ("unexpected array", _mutate_arrays(lambda a: a.update(extra=np.zeros(2))),
     r"unexpected \['extra.npy'\]"),
    ("missing log_std", _mutate_arrays(lambda a: a.pop("log_std")), r"missing \['log_std'\]"),
    ("wrong dtype", _mutate_arrays(lambda a: a.update(bias_0=a["bias_0"].astype(np.int64))),
     "'bias_0' has dtype int64"),
    ("non-finite weights", _mutate_arrays(_nan), "'weight_1' has non-finite values"),
]


@pytest.mark.parametrize("mutate, message", [c[1:] for c in SPEC_ERRORS],
                         ids=[c[0] for c in SPEC_ERRORS])
def test_invalid_files_raise_naming_file_and_field(tmp_path, env, mutate, message):
    spec, arrays = mutate(*_copy_shipped(tmp_path))
    path = _write(tmp_path, spec, arrays)
    with pytest.raises(ValueError, match=message) as exc:
        load_safe_policy(path, env)
    assert str(tmp_path) in str(exc.value)  # names the file (the spec or its weights)


def test_hash_mismatch(tmp_path, env):
    spec, arrays = _copy_shipped(tmp_path)
    arrays["bias_0"] = arrays["bias_0"] + 1.0
    path = _write(tmp_path, spec, arrays, fix_hash=False)
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "p.npz")) + ".*SHA-256"):
        load_safe_policy(path, env)


def test_oversized_files_are_refused_before_reading(tmp_path, env):
    spec, arrays = _copy_shipped(tmp_path)
    arrays["weight_0"] = np.zeros((4000, 364), dtype=np.float32)  # 5.8 MB, the spec needs 93 kB
    path = _write(tmp_path, spec, arrays)
    with pytest.raises(ValueError, match="larger than the spec's arrays"):
        load_safe_policy(path, env)
    path.write_text(" " * 1_000_001)
    with pytest.raises(ValueError, match="larger than 1000000 bytes"):
        load_safe_policy(path, env)


def test_missing_files_and_directories(tmp_path, env):
    with pytest.raises(ValueError, match=re.escape(f"{str(tmp_path)!r} is a directory")):
        load_safe_policy(tmp_path, env)
    with pytest.raises(ValueError, match="nope.json' does not exist"):
        load_safe_policy(tmp_path / "nope.json", env)
    (tmp_path / "d.json").mkdir()
    with pytest.raises(ValueError, match="d.json' is a directory"):
        load_safe_policy(tmp_path / "d.json", env)
    shutil.copy(SHIPPED_PPO.with_suffix(".npz"), tmp_path / "w.npz")
    with pytest.raises(ValueError, match=r"policy spec .*w.json.* does not exist"):
        load_safe_policy(tmp_path / "w.npz", env)  # weights without their spec
    shutil.copy(SHIPPED_PPO, tmp_path / "ppo_shielded.json")
    with pytest.raises(ValueError, match=r"ppo_shielded.npz.*does not exist"):
        load_safe_policy(tmp_path / "ppo_shielded.json", env)  # spec without its weights
    (tmp_path / "ppo_shielded.npz").mkdir()
    with pytest.raises(ValueError, match="ppo_shielded.npz' is a directory"):
        load_safe_policy(tmp_path / "ppo_shielded.json", env)
    with pytest.raises(ValueError, match="expected a .json spec"):
        load_safe_policy(tmp_path / "x.txt", env)


def test_load_policy_rejects_unknown_and_missing(tmp_path, env):
    with pytest.raises(ValueError, match="expected one of"):
        load_policy("nope", env)
    with pytest.raises(ValueError, match="is a directory"):
        load_policy(tmp_path, env)
    with pytest.raises(ValueError, match="does not exist"):
        load_policy(tmp_path / "nope.zip", env)
    with pytest.raises(ValueError, match="does not exist"):
        load_policy(tmp_path / "nope.json", env)


@pytest.mark.parametrize("text, message", [
    ("{not json", "not valid JSON"),
    ('{"format": NaN}', "not valid JSON"),
    ("[1, 2]", "must hold a JSON object"),
])
def test_invalid_json(tmp_path, env, text, message):
    (tmp_path / "p.json").write_text(text)
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "p.json")) + ".*" + message):
        load_safe_policy(tmp_path / "p.json", env)


def test_env_with_another_observation_size(env):
    small = gym.make("RiskNav-v0", config={"base": "paper", "lidar_num_rays": 180})
    with pytest.raises(ValueError, match="observation.size is 362; the env gives 182"):
        load_safe_policy(SHIPPED_PPO, small)
