"""Checks of user-given values, shared by the library and the ``risknav`` command line.

Each ``check_*`` / ``parse_*`` helper returns the value (or its parsed form) or raises a
``ValueError`` whose message names the flag or key (``"--trials must be a positive integer, got
-1"``); the CLI prints it as one ``error: ...`` line with exit status 2 (:mod:`agents.cli`), and a
sweep file (:mod:`agents.experiments.sweep`) or a benchmark run
(:mod:`agents.evaluation.benchmark`) reports it with the key. This module sits below the CLI: it
imports no ``agents.cli`` module, so library modules may import it. Heavy modules are imported
only when a check needs them, so ``risknav --help`` stays light.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any


def check_positive_int(name: str, value: int) -> int:
    """``value`` if it is an integer >= 1, else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return value


def check_non_negative_int(name: str, value: int) -> int:
    """``value`` if it is an integer >= 0, else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return value


#: Most trials (``--trials``, ``--episodes``, a sweep's ``trials``) one run may ask for.
MAX_TRIALS = 1_000_000
#: Environment variable that raises the ``--workers`` cap above the CPU count (a number).
MAX_WORKERS_ENV = "RISKNAV_MAX_WORKERS"
#: Widest hidden layer ``--net-arch`` accepts.
MAX_LAYER_WIDTH = 4096
#: Most hidden layers ``--net-arch`` accepts.
MAX_LAYERS = 16


def check_trials(value: int, name: str = "--trials") -> int:
    """A trial count: an integer in ``[1, MAX_TRIALS]`` (``ValueError`` naming ``name``)."""
    check_positive_int(name, value)
    if value > MAX_TRIALS:
        raise ValueError(f"{name} must be at most {MAX_TRIALS}, got {value!r}")
    return value


def max_workers() -> int:
    """The ``--workers`` cap: the CPU count, or ``$RISKNAV_MAX_WORKERS`` when set.

    Raises:
        ValueError: ``RISKNAV_MAX_WORKERS`` is set but not a positive integer.
    """
    raw = os.environ.get(MAX_WORKERS_ENV)
    if raw is None or not raw.strip():
        return cpu_count()
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"{MAX_WORKERS_ENV} must be a positive integer, got {raw!r}")
    return value


def cpu_count() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def check_workers(value: int, name: str = "--workers") -> int:
    """A worker count: an integer in ``[1, max_workers()]`` (``ValueError`` naming ``name``).

    More processes than CPUs only add start-up cost and memory (every worker loads numba
    kernels, torch for a PPO policy); ``RISKNAV_MAX_WORKERS=N`` allows up to ``N`` (e.g. for a
    Ray cluster started locally for testing).
    """
    check_positive_int(name, value)
    cap = max_workers()
    if value > cap:
        raise ValueError(f"{name} must be at most {cap} (the CPU count; set {MAX_WORKERS_ENV} "
                         f"to allow more), got {value!r}")
    return value


def parse_net_arch(text: str, name: str = "--net-arch") -> list[int]:
    """Hidden layer sizes ``"64,64"``: 1 to :data:`MAX_LAYERS` widths in ``[1, MAX_LAYER_WIDTH]``.

    ``""`` (no hidden layer) is refused: it would train a linear policy by accident.
    """
    sizes = list(parse_int_list(name, text, label="layer width"))
    if len(sizes) > MAX_LAYERS:
        raise ValueError(f"{name}: at most {MAX_LAYERS} hidden layers, got {len(sizes)}")
    wide = [w for w in sizes if w > MAX_LAYER_WIDTH]
    if wide:
        raise ValueError(f"{name}: a layer width must be at most {MAX_LAYER_WIDTH}, got "
                         f"{wide[0]} in {text!r}")
    return sizes


def check_seed(value: int, name: str = "--seed") -> int:
    """A seed: an integer >= 0 (numpy and Gymnasium refuse negative seeds)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{name} must be an integer >= 0 (numpy refuses negative seeds), "
                         f"got {value!r}")
    return value


def check_float(
    name: str,
    value: float,
    *,
    above: float | None = None,
    at_least: float | None = None,
    below: float | None = None,
) -> float:
    """``value`` if it is finite and inside the given bounds, else a ``ValueError``.

    Args:
        name: the flag, for the message.
        value: the number.
        above: exclusive lower bound.
        at_least: inclusive lower bound.
        below: exclusive upper bound.
    """
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (above is None or value > above) and (at_least is None or value >= at_least)
    ok = ok and (below is None or value < below)
    if not ok:
        parts = []
        if above is not None:
            parts.append(f"> {above:g}")
        if at_least is not None:
            parts.append(f">= {at_least:g}")
        if below is not None:
            parts.append(f"< {below:g}")
        bounds = f" {' and '.join(parts)}" if parts else ""
        raise ValueError(f"{name} must be a finite number{bounds}, got {value!r}")
    return float(value)


def check_fraction(name: str, value: float) -> float:
    """``value`` if it is in the open interval (0, 1) (a level such as ``--alpha``)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 < value < 1.0):
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return float(value)


def check_delta(value: float | None, name: str = "--delta") -> float | None:
    """A Delta override: None or finite and >= 1 (a conformal score is at least 1)."""
    if value is None:
        return None
    if not (math.isfinite(value) and value >= 1.0):
        raise ValueError(f"{name} must be a finite number >= 1 (a conformal score is at least "
                         f"1), got {value!r}")
    return float(value)


def parse_int_list(name: str, text: str, *, allow_empty: bool = False, minimum: int = 1,
                   distinct: bool = False, label: str = "positive integer") -> tuple[int, ...]:
    """``"2,4,8"`` as integers >= ``minimum`` (``label``: what one item is called).

    Junk, smaller values, repeats (if ``distinct``) or (unless allowed) none fail with a
    ``ValueError`` naming ``name``.
    """
    kind = "positive integers" if minimum == 1 else f"integers >= {minimum}"
    values = []
    for item in (v.strip() for v in str(text).split(",")):
        if not item:
            continue
        try:
            value = int(item)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise ValueError(f"{name} must be a comma-separated list of {kind}, "
                             f"got {text!r} (bad item {item!r})")
        values.append(value)
    if not values and not allow_empty:
        raise ValueError(f"{name} must list at least one {label}, got {text!r}")
    if distinct and len(set(values)) != len(values):
        raise ValueError(f"{name}: a {label} is repeated in {text!r}")
    return tuple(values)


def parse_seed_ranges(name: str, text: str) -> list[int]:
    """``"3,5,10-12"`` -> ``[3, 5, 10, 11, 12]`` (seeds >= 0, ranges inclusive, no repeats)."""
    seeds: list[int] = []
    for item in (v.strip() for v in str(text).split(",")):
        a, sep, b = item.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            lo, hi = -1, -1
        if lo < 0 or hi < lo:
            raise ValueError(f"{name} must be comma-separated seeds >= 0 or ranges A-B (A <= B), "
                             f"got {text!r} (bad item {item!r})")
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{name}: a seed is repeated in {text!r}")
    return seeds


def parse_name_list(name: str, text: str, choices: Iterable[str]) -> tuple[str, ...]:
    """``"a,b"`` as names from ``choices`` (in order, no repeats, at least one)."""
    allowed = tuple(choices)
    names = tuple(v.strip() for v in str(text).split(",") if v.strip())
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        raise ValueError(f"{name}: unknown name(s) {unknown} in {text!r}; choose from "
                         f"{list(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{name}: a name is repeated in {text!r}")
    return names


def check_config(config: Any, name: str = "--config") -> Any:
    """Load the env config (preset, YAML path or dict of overrides) now; returns the EnvConfig.

    A missing or invalid file, a directory or a bad key fails here instead of in a worker.
    """
    from risk_nav_env import load_env_config

    try:
        return load_env_config(config)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None


def _probe_folder(folder: Path) -> None:
    """Make ``folder`` and write and remove a probe file in it (``OSError`` if impossible)."""
    folder.mkdir(parents=True, exist_ok=True)
    fd, probe = tempfile.mkstemp(prefix=".risknav-write-test-", dir=folder)
    try:
        os.write(fd, b"ok")
    finally:
        os.close(fd)
        os.unlink(probe)


def check_out_dir(path: str | os.PathLike, name: str = "--out") -> Path:
    """Create the output folder ``path`` and test-write a file in it (removed again).

    An output that cannot be written (under a regular file, a read-only folder, a full disk)
    then fails before a long run instead of after it.
    """
    out = Path(path)
    try:
        _probe_folder(out)
    except OSError as exc:
        raise ValueError(f"{name} {str(path)!r} is not a writable directory: {exc}") from None
    return out


def check_out_file(path: str | os.PathLike, name: str = "--out") -> Path:
    """``path`` is to be written as a file: not a folder; its folder is made and writable."""
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{name} {str(path)!r} is a directory; give a file name")
    try:
        _probe_folder(target.parent)
    except OSError as exc:
        raise ValueError(f"{name} {str(path)!r}: its directory is not writable: {exc}") from None
    return target


def check_policy(spec: str, config: Any, name: str = "--policy") -> None:
    """``go-to-goal``, ``ppo`` or a policy file that exists and has a known type.

    A safe policy file (``.json`` / ``.npz``, and the shipped ``ppo``) is loaded against the
    config's env (cheap: no torch, no unpickling), so a broken file or one whose observation
    size does not fit fails now. An SB3 ``.zip`` is not unpickled here; it must be a zip archive
    and stable-baselines3 must be installed.
    """
    import zipfile

    from agents.policies import POLICY_NAMES, SAFE_POLICY_SUFFIXES, SHIPPED_PPO

    spec = str(spec)
    if spec == "go-to-goal":
        return
    path = SHIPPED_PPO if spec == "ppo" else Path(spec)
    safe = " or ".join(SAFE_POLICY_SUFFIXES)
    kinds = f"{' or '.join(POLICY_NAMES)}, a safe policy file ({safe}) or a stable-baselines3 .zip"
    if path.is_dir():
        raise ValueError(f"{name} {spec!r} is a directory; expected {kinds}")
    if not path.exists():
        raise ValueError(f"{name} {spec!r}: no such file; expected {kinds}")
    if not path.is_file():  # a FIFO would block the zip check; a device never ends
        raise ValueError(f"{name} {spec!r} is not a regular file; expected {kinds}")
    suffix = path.suffix.lower()
    if suffix in SAFE_POLICY_SUFFIXES:
        import gymnasium as gym

        import risk_nav_env  # noqa: F401  (registers RiskNav-v0)
        from agents.policies.policy_format import load_policy

        env = gym.make("RiskNav-v0", config=config)
        try:
            load_policy(spec, env)
        except ValueError as exc:
            raise ValueError(f"{name} {spec!r}: {exc}") from None
        finally:
            env.close()
    elif suffix == ".zip":
        if not zipfile.is_zipfile(path):
            raise ValueError(f"{name} {spec!r} is not a zip archive (a stable-baselines3 model)")
        check_sb3_installed(f"{name} {spec!r} (a stable-baselines3 .zip)")
    else:
        raise ValueError(f"{name} {spec!r}: unknown file type {suffix or '(none)'!r}; "
                         f"expected {kinds}")


def check_sb3_installed(what: str) -> None:
    """A ``ValueError`` if stable-baselines3 is missing (``what`` says who needs it)."""
    import importlib.util

    if importlib.util.find_spec("stable_baselines3") is None:
        raise ValueError(f"{what} needs stable-baselines3 (pip install 'risknav[rl]')")


def check_calibration(spec: str, delta: float | None, presets: Iterable[str] = ("paper",)
                      ) -> None:
    """Load the calibration set ``spec`` for every filter preset in ``presets`` now.

    With a ``--delta`` override the paper preset does not read the set (the recommended one
    still does), exactly as the run will.
    """
    from agents.evaluation.episodes import resolve_calibration

    try:
        cal = resolve_calibration(spec, delta)
        for preset in dict.fromkeys(presets):
            cal.wrapper_kwargs(preset)
    except (ValueError, OSError, KeyError) as exc:
        raise ValueError(f"--calibration {spec!r}: {exc}") from None


def default_calibration(config: Any) -> str:
    """The calibration set made in ``config``'s world, or ``paper`` if none ships.

    A world's conformal factors hold for its own obstacles and noise, so ``--config dense`` (or
    a YAML file holding the same world, such as ``configs/dense.yaml``) reads the shipped
    ``dense`` set unless ``--calibration`` names another; a world without a shipped set gets
    ``paper``, which the wrappers then refuse unless ``--calibration-world any``.
    """
    from risk_nav_env import load_env_config
    from safety_filter.perception.conformal import load_calibration, shipped_calibrations
    from safety_filter.wrapper import calibration_world_problem

    shipped = shipped_calibrations()
    if isinstance(config, str) and config in shipped:
        return config
    try:
        env_config = load_env_config(config)
    except (ValueError, TypeError):
        return "paper"  # the config's own error is reported where it is loaded
    for name in (n for n in shipped if "-" not in n):  # the sets: paper, dense, corridor, ...
        if calibration_world_problem(load_calibration(name), env_config) is None:
            return name
    return "paper"


__all__ = [
    "MAX_LAYERS",
    "MAX_LAYER_WIDTH",
    "MAX_TRIALS",
    "MAX_WORKERS_ENV",
    "check_calibration",
    "check_config",
    "check_delta",
    "check_float",
    "check_fraction",
    "check_non_negative_int",
    "check_out_dir",
    "check_out_file",
    "check_policy",
    "check_positive_int",
    "check_sb3_installed",
    "check_seed",
    "check_trials",
    "check_workers",
    "cpu_count",
    "default_calibration",
    "max_workers",
    "parse_int_list",
    "parse_name_list",
    "parse_net_arch",
    "parse_seed_ranges",
]
