"""Fail-closed file handling: every loader reads regular files only, bounded, and writes atomically.

Each attack is refused with a ``ValueError`` naming the file, within 1 s and without a big
allocation (issue 27, items 5 and 6).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import time
import tracemalloc
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
from safety_filter import safe_io

pytestmark = pytest.mark.skipif(os.name != "posix", reason="FIFOs and /dev/zero are POSIX")

ALIAS_BOMB = "\n".join(
    ["a: &a [x, x, x, x, x, x, x, x, x, x]"]
    + [f"{chr(98 + i)}: &{chr(98 + i)} [" + ", ".join([f"*{chr(97 + i)}"] * 10) + "]"
       for i in range(8)]
) + "\n"


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "pipe.yaml"
    os.mkfifo(path)
    return path


@pytest.fixture
def zero(tmp_path):
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    path = tmp_path / "zero.yaml"
    path.symlink_to("/dev/zero")
    return path


class _Quick:
    """Asserts the block ran within ``seconds`` and traced at most ``megabytes`` at its peak."""

    def __init__(self, seconds: float = 1.0, megabytes: float = 100.0):
        self.seconds, self.megabytes = seconds, megabytes

    def __enter__(self):
        tracemalloc.start()
        self.start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        elapsed = time.perf_counter() - self.start
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert elapsed < self.seconds, f"took {elapsed:.2f} s"
        assert peak < self.megabytes * 2**20, f"peak {peak / 2**20:.0f} MB"
        return False


# --- the reader ------------------------------------------------------------------------------


def test_fifo_device_directory_and_missing_are_refused(tmp_path, fifo, zero):
    for path, message in ((fifo, "is a FIFO"), (zero, "is a character device"),
                          (tmp_path, "is a directory"), (tmp_path / "nope", "does not exist")):
        with _Quick(), pytest.raises(ValueError, match=message) as exc:
            safe_io.read_text(path, what=f"config file {str(path)!r}")
        assert str(path) in str(exc.value)


def test_size_cap_is_checked_before_reading(tmp_path):
    big = tmp_path / "big.json"
    with big.open("wb") as fh:  # a sparse 64 MiB file: cheap to make, costly to read
        fh.truncate(64 * 2**20)
    with _Quick(megabytes=5), pytest.raises(ValueError, match="larger than 16777216 bytes"):
        safe_io.load_json(big)
    small = tmp_path / "small.json"
    small.write_text("[1, 2]")
    assert safe_io.load_json(small) == [1, 2]
    with pytest.raises(ValueError, match="larger than 3 bytes"):
        safe_io.read_regular_bytes(small, max_bytes=3)


def test_not_utf8_is_a_value_error(tmp_path):
    path = tmp_path / "latin.yaml"
    path.write_bytes(b"a: \xe9\n")
    with pytest.raises(ValueError, match="not UTF-8"):
        safe_io.load_yaml(path)


@pytest.mark.parametrize("text, message", [
    ("[" * 200 + "]" * 200, "deeper than 64"),
    ("[" * 100_000 + "]" * 100_000, "deeper than 64"),
    ('{"a": 1, "a": 2}', "appears twice"),
    ('{"a": NaN}', "NaN is not allowed"),
    ('{"a": 1e400}', "overflows"),
    ("{not json", "not valid JSON"),
    ("1" * 5000, "cannot be parsed"),
])
def test_json_refusals(text, message):
    with _Quick(), pytest.raises(ValueError, match=message):
        safe_io.parse_json(text, what="spec")


def test_json_depth_limit_is_exact():
    assert safe_io.parse_json("[" * 64 + "]" * 64) is not None
    with pytest.raises(ValueError, match="deeper than 64"):
        safe_io.parse_json("[" * 65 + "]" * 65)
    assert safe_io.parse_json('{"x": NaN}', allow_nan=True)["x"] != 0  # NaN when asked for


@pytest.mark.parametrize("text, message", [
    (ALIAS_BOMB, "anchors"),
    ("a: *b\n", "alias"),
    ("- " * 200 + "1\n", "deeper than 64"),
    ("[" * 200 + "]" * 200 + "\n", "deeper than 64"),
    ("a: 1\na: 2\n", "appears twice"),
    ("a: !!python/object/apply:os.system [echo hi]\n", "not valid YAML"),
    ("a: 1\n---\nb: 2\n", "not valid YAML"),
    ("a: [1,\n", "not valid YAML at line"),
    ("a: " + "9" * 5000 + "\n", "cannot be read"),
])
def test_yaml_refusals(text, message):
    with _Quick(), pytest.raises(ValueError, match=message):
        safe_io.parse_yaml(text, what="sweep 'x.yaml'")


def test_shipped_yaml_files_load():
    # No shipped YAML uses anchors, aliases, repeated keys or deep nesting.
    root = Path(__file__).resolve().parents[1]
    files = sorted([*root.glob("configs/**/*.yaml"), *root.glob("risk_nav_env/presets/*.yaml")])
    assert files
    for path in files:
        safe_io.load_yaml(path)


# --- outputs ---------------------------------------------------------------------------------


def test_write_atomic_replaces_a_planted_symlink(tmp_path):
    outside = tmp_path / "outside.txt"
    outside.write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.md").symlink_to(outside)
    safe_io.write_atomic(out / "results.md", "new\n")
    assert outside.read_text() == "precious\n"
    assert not (out / "results.md").is_symlink()
    assert (out / "results.md").read_text() == "new\n"
    assert sorted(p.name for p in out.iterdir()) == ["results.md"]  # no temporary left


def test_write_atomic_refuses_a_directory_and_leaves_nothing_on_error(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        safe_io.write_atomic(tmp_path / "d", "x")
    with pytest.raises(RuntimeError), safe_io.atomic_output(tmp_path / "f.txt") as fh:
        fh.write("half")
        raise RuntimeError("killed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_write_atomic_mode_follows_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        path = safe_io.write_atomic(tmp_path / "f.bin", b"\x00")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o640


# --- every loader ----------------------------------------------------------------------------


def test_env_config_loader_fails_closed(tmp_path, fifo, zero):
    from risk_nav_env import load_env_config

    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(ALIAS_BOMB)
    for path, message in ((fifo, "FIFO"), (zero, "character device"), (bomb, "anchors")):
        with _Quick(), pytest.raises(ValueError, match=f"config file .*{message}"):
            load_env_config(path)
        with _Quick(), pytest.raises(ValueError, match=message):
            gym.make("RiskNav-v0", config=str(path))
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b"arena_width: \xe9\n")
    with pytest.raises(ValueError, match="not UTF-8"):
        load_env_config(latin)
    deep = tmp_path / "deep.yaml"
    deep.write_text("start: " + "[" * 300 + "]" * 300 + "\n")
    with pytest.raises(ValueError, match="deeper than 64"):
        load_env_config(deep)


def test_sweep_loader_fails_closed(tmp_path, fifo, zero):
    from agents.experiments.sweep import load_sweep

    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("sweep:\n  env.dt: [0.1]\n" + ALIAS_BOMB)
    for path, message in ((fifo, "FIFO"), (zero, "character device"), (bomb, "anchors")):
        with _Quick(), pytest.raises(ValueError, match=f"sweep .*{message}"):
            load_sweep(path)


def test_sweep_grid_is_capped_before_expanding(tmp_path):
    from agents.experiments.sweep import load_sweep

    axis = "[" + ", ".join(str(0.05 + i * 1e-4) for i in range(100)) + "]"
    path = tmp_path / "huge.yaml"
    path.write_text("methods: [unfiltered]\nsweep:\n" + "".join(
        f"  {k}: {axis}\n" for k in ("env.dt", "env.goal_tolerance", "env.start_jitter",
                                     "env.goal_jitter", "env.clearance_margin")))
    with _Quick(), pytest.raises(ValueError, match="more than 10000 cells"):
        load_sweep(path)  # 1e10 points: refused from the axis lengths
    path.write_text("methods: [unfiltered]\ntrials: 1000\nsweep:\n"
                    f"  env.dt: {axis}\n  env.goal_tolerance: {axis}\n")
    with _Quick(), pytest.raises(ValueError, match="more than 1000000 trials"):
        load_sweep(path)
    path.write_text("methods: [unfiltered]\ntrials: 10000000\nsweep:\n  env.dt: [0.1]\n")
    with pytest.raises(ValueError, match="'trials' must be at most 1000000"):
        load_sweep(path)


def test_calibrate_set_values_fail_closed():
    from agents.cli.cmd_calibrate import _parse_set

    assert _parse_set(["range_noise_scale=0.3"]) == {"range_noise_scale": 0.3}
    for item, message in (("dt=[1,", "--set dt is not valid YAML"),
                          ("dt=&a [*a]", "--set dt"),
                          ("dt=" + "[" * 100 + "]" * 100, "deeper than 64")):
        with pytest.raises(ValueError, match=message):
            _parse_set([item])
    with pytest.raises(ValueError, match="given twice"):
        _parse_set(["dt=0.1", "dt=0.2"])


def test_reuse_results_json_fails_closed(tmp_path):
    from agents.evaluation.benchmark import BenchmarkSettings, reusable_trials

    os.mkfifo(tmp_path / "results.json")
    with _Quick(), pytest.raises(ValueError, match="--reuse: .*FIFO"):
        reusable_trials(BenchmarkSettings(reuse=str(tmp_path)))


# --- policy files ----------------------------------------------------------------------------


def _shipped(tmp_path):
    from agents.policies import SHIPPED_PPO

    spec = json.loads(SHIPPED_PPO.read_text())
    shutil.copy(SHIPPED_PPO.with_suffix(".npz"), tmp_path / "p.npz")
    spec["weights"]["file"] = "p.npz"
    return spec


def _write_spec(tmp_path, spec, npz: Path) -> Path:
    spec["weights"]["sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    path = tmp_path / "p.json"
    path.write_text(json.dumps(spec))
    return path


def _npy_header(shape, descr="<f8", version=(1, 0), pad=0) -> bytes:
    text = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {tuple(shape)}, }}"
    text += " " * pad
    text += " " * (-(len(text) + 11) % 64) + "\n"
    if version == (1, 0):
        return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text.encode("latin1")
    return b"\x93NUMPY\x02\x00" + struct.pack("<I", len(text)) + text.encode("latin1")


def _crafted_npz(tmp_path, replace: dict[str, bytes], deflate: bool = False) -> Path:
    """The shipped weights with some members replaced by raw bytes (written by hand)."""
    src = np.load(tmp_path / "p.npz")
    path = tmp_path / "p.npz"
    members = {f"{k}.npy": None for k in src.files}
    arrays = {k: src[k] for k in src.files}
    src.close()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED
                         ) as zf:
        for member in members:
            key = member[:-4]
            if key in replace:
                zf.writestr(member, replace[key])
            else:
                with zf.open(member, "w") as fh:
                    np.lib.format.write_array(fh, arrays[key], allow_pickle=False)
    return path


@pytest.fixture(scope="module")
def env():
    e = gym.make("RiskNav-v0")
    yield e
    e.close()


def test_npz_member_declaring_a_huge_shape_is_refused_before_allocation(tmp_path, env):
    from agents.policies.policy_format import load_safe_policy

    spec = _shipped(tmp_path)
    # A header declaring 1e9 x 364 float64 (2.9 TB), with a few bytes of data.
    npz = _crafted_npz(tmp_path, {"weight_0": _npy_header((10**9, 364)) + b"\x00" * 64})
    path = _write_spec(tmp_path, spec, npz)
    with _Quick(), pytest.raises(ValueError, match=r"'weight_0' has shape \(1000000000, 364\)"):
        load_safe_policy(path, env)


def test_npz_member_with_the_right_shape_but_short_data_is_refused(tmp_path, env):
    from agents.policies.policy_format import load_safe_policy

    spec = _shipped(tmp_path)
    shape = tuple(np.load(tmp_path / "p.npz")["weight_0"].shape)
    npz = _crafted_npz(tmp_path, {"weight_0": _npy_header(shape, "<f4") + b"\x00" * 64})
    path = _write_spec(tmp_path, spec, npz)
    with _Quick(), pytest.raises(ValueError, match="'weight_0' holds 64 data bytes"):
        load_safe_policy(path, env)


def test_npz_decompression_bomb_is_refused_from_the_zip_directory(tmp_path, env):
    from agents.policies.policy_format import load_safe_policy

    spec = _shipped(tmp_path)
    # A v2 header that declares 4e9 bytes of padding (numpy would read them before its own
    # header limit): deflated, 20 MB of spaces are about 20 kB in the archive.
    bomb = b"\x93NUMPY\x02\x00" + struct.pack("<I", 4_000_000_000) + b" " * 20_000_000
    npz = _crafted_npz(tmp_path, {"bias_0": bomb}, deflate=True)
    assert npz.stat().st_size < 1_000_000
    path = _write_spec(tmp_path, spec, npz)
    del bomb
    with _Quick(), pytest.raises(ValueError, match="'bias_0' declares 20000012 bytes"):
        load_safe_policy(path, env)


def test_npz_duplicate_member_is_refused(tmp_path, env):
    import warnings

    from agents.policies.policy_format import load_safe_policy

    spec = _shipped(tmp_path)
    npz = tmp_path / "p.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # zipfile warns about the duplicate
        with zipfile.ZipFile(npz, "a") as zf:
            zf.writestr("bias_0.npy", _npy_header((64,)) + b"\x00" * 512)
    path = _write_spec(tmp_path, spec, npz)
    with pytest.raises(ValueError, match="appears twice"):
        load_safe_policy(path, env)


def test_policy_files_that_are_fifos_or_devices_are_refused(tmp_path, env, zero):
    from agents.policies.policy_format import load_safe_policy

    spec = _shipped(tmp_path)
    os.unlink(tmp_path / "p.npz")
    os.mkfifo(tmp_path / "p.npz")
    spec["weights"]["sha256"] = "0" * 64
    (tmp_path / "p.json").write_text(json.dumps(spec))
    with _Quick(), pytest.raises(ValueError, match="p.npz' is a FIFO"):
        load_safe_policy(tmp_path / "p.json", env)
    os.unlink(tmp_path / "p.json")
    (tmp_path / "p.json").symlink_to(zero)
    with _Quick(), pytest.raises(ValueError, match="p.json' is a character device"):
        load_safe_policy(tmp_path / "p.json", env)


def test_policy_spec_with_a_repeated_key_or_deep_nesting_is_refused(tmp_path, env):
    from agents.policies.policy_format import load_safe_policy

    spec = _shipped(tmp_path)
    path = _write_spec(tmp_path, spec, tmp_path / "p.npz")
    text = path.read_text()
    path.write_text(text.replace('"format": "risknav-policy"',
                                 '"format": "risknav-policy", "format": "risknav-policy"'))
    with pytest.raises(ValueError, match="'format' appears twice"):
        load_safe_policy(path, env)
    spec["training"] = {"x": json.loads("[" * 200 + "]" * 200)}
    path.write_text(json.dumps(spec))
    with _Quick(), pytest.raises(ValueError, match="deeper than 64"):
        load_safe_policy(path, env)
