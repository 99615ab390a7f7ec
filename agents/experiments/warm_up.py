"""Compile every numba kernel once into numba's on-disk cache, for every later process.

On a fresh install nothing is cached: the first filtered step of each process compiles the
kernels (about a minute; ``safety_filter`` logs one line then), and each worker of a process pool,
a ``SubprocVecEnv`` or an ``AsyncVectorEnv`` started before any of them finished compiles them
again. :func:`warm_kernels` compiles them once (``risknav warm-up``; ``make test`` runs it
first): later processes load them from the cache instead, as long as they see the same cache
(numba keeps it beside the sources, in ``~/.cache/numba`` when they are read-only, or under
``NUMBA_CACHE_DIR`` when that is set: set it alike for every process).

Numba compiles on one core, so two halves run in two processes side by side (the filter's
compiled stack; the fits, the uncompiled path, the env and the look-ahead), then, in this
process, the stack's warm-up, a few real wrapped steps, batched calls and point clustering,
which load those from the cache and compile what is left.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

_OBSTACLES = [((3.0, 0.5), (0.6, 0.4), 0.3), ((2.0, -0.8), (0.5, 0.5), 0.0)]
_STATES = ([0.0, 0.0, 0.0], [1.6, -0.6, 0.0])  # clear, then inside: the relaxed path


def _compiled_stack() -> None:
    """The filter's compiled stack (SOCPs, SDP and QP in one kernel): about half the time."""
    from safety_filter import CPVolumeCBFFilter, Ellipse

    obstacles = [Ellipse.from_axes(*o) for o in _OBSTACLES]
    filt = CPVolumeCBFFilter((0.3, 0.2), config="recommended")
    filt.set_workspace((-5.0, -5.0, 10.0, 10.0))
    for state in _STATES:
        filt.filter(state, obstacles, [1.0, 0.3])
    filt.filter(_STATES[0], (np.array([o.center for o in obstacles]),
                             np.array([o.shape for o in obstacles])), [1.0, 0.3])  # pair_clear


def _fits_python_path_and_world() -> None:
    """The rest of the big ones: the fits, the uncompiled path and the env's kernels.

    The uncompiled path's QP and SOCPs (no SDP, which the other half compiles), the env's ray
    casting, info rows, border reflection and collision checks, the look-ahead.
    """
    import gymnasium as gym

    import risk_nav_env  # noqa: F401  (registers the envs)
    from safety_filter import CPVolumeCBFFilter, Ellipse
    from safety_filter.evasion import Evasion, Gatekeeper
    from safety_filter.perception.fitting import fit_ellipses

    points = np.random.default_rng(0).normal(size=(40, 2)) * 0.2 + [3.0, 0.0]
    fit_ellipses(points, np.zeros(40, dtype=np.int64), min_semi_axis=0.2)
    obstacles = [Ellipse.from_axes(*o) for o in _OBSTACLES]
    filt = CPVolumeCBFFilter((0.3, 0.2), config="paper", volume_cbf=False)
    filt._compiled = False
    for state in _STATES:
        filt.filter(state, obstacles, [1.0, 0.3])
    # The env's kernels: its compiled step (risk_nav_env/step_kernel.py), the reference step's
    # ray casting (into the observation, with and without info's rows, and into a float64
    # buffer for env.scan()), the rows after dropouts and spurious returns (the realistic
    # world), the border reflection and the collision test.
    for env_id, keys in (("RiskNav-v0", None), ("RiskNav-v0", "slim"),
                         ("RiskNav-Dynamic-v0", None), ("RiskNav-Realistic-v0", None)):
        env = gym.make(env_id, info_keys=keys)
        env.reset(seed=0)
        for reference in (False, True):
            env.unwrapped._reference = reference
            env.step(np.array([0.5, 0.0], dtype=np.float32))
        env.unwrapped.scan()
        env.unwrapped._collides(np.array([*env.unwrapped._centers[0], 0.0]))
        env.close()
    low, high, weight = np.array([-1.0, -0.5]), np.array([1.0, 0.5]), np.array([1.0, 0.1])
    centers, shapes = np.array([[2.0, 0.0]]), np.eye(2)[None] * 4.0
    velocities, bounds = np.array([[-0.3, 0.0]]), np.array([0.0, 0.0, 20.0, 20.0])
    state = np.array([1.0, 1.0, 0.0])
    Evasion(3.0, 0.1, 0.5, low, high, weight).reference(
        state, np.array([1.0, 0.0]), centers, shapes, velocities, bounds)
    Gatekeeper(3.0, 0.1, 0.5, low, high, weight).step(
        state, np.array([1.0, 0.0]), centers, shapes, velocities, bounds, shapes)


def _wrapped_and_batched() -> None:
    """Real wrapped steps, batched calls and clustering (the rest, mostly from the cache)."""
    import gymnasium as gym

    import risk_nav_env  # noqa: F401  (registers the envs)
    from safety_filter import CPVolumeCBFFilter, CPVolumeCBFWrapper

    for env_id, preset in (("RiskNav-v0", "recommended"), ("RiskNav-Dynamic-v0", "predictive")):
        env = CPVolumeCBFWrapper(gym.make(env_id), config=preset)
        _, info = env.reset(seed=0)
        for _ in range(3):
            _, _, _, _, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
        filt = CPVolumeCBFFilter(config="paper")
        states = np.stack([info["robot_state"]] * 2)
        points = [info["point_cloud"]] * 2
        labels = [info["point_labels"]] * 2
        filt.filter_point_cloud_batch(states, points, labels, np.array([[0.5, 0.0]] * 2))
        keep = info["point_labels"] >= 0
        filt.filter_point_cloud(info["robot_state"], info["point_cloud"][keep], None, [0.5, 0.0])
        env.close()
    # The batched stages (robots with a deadlock monitor, at least FUSED_BATCH_BELOW of them):
    # their kernels are among those kernels_cached() reads, and the batches above take each
    # robot's fused step instead.
    from safety_filter import Ellipse
    from safety_filter.pipeline import FUSED_BATCH_BELOW

    many = CPVolumeCBFFilter(config="recommended-v1")
    n = FUSED_BATCH_BELOW
    many.filter_batch(np.zeros((n, 3)), [[Ellipse.from_axes((2.0, 0.3), (0.5, 0.4), 0.2)]] * n,
                      np.tile([0.5, 0.0], (n, 1)))
    crowd = gym.make("RiskNav-Crowd-v0")  # the social-force kernels of the env
    crowd.reset(seed=0)
    crowd.step(np.zeros(2, dtype=np.float32))
    crowd.close()


def cache_dir() -> str:
    """Where numba keeps this package's compiled kernels (one kernel's cache folder)."""
    from safety_filter.cbf import stack_kernel

    try:
        return str(stack_kernel.stack_kernel._cache._cache_path)
    except AttributeError:  # numba's private cache API moved
        return "numba's cache"


def warm_kernels(serial: bool = False) -> float:
    """Compile (or load) every kernel into numba's on-disk cache; return the seconds it took.

    Args:
        serial: the two halves one after the other in this process (for timing), instead of
            in two processes side by side.
    """
    from safety_filter.filter import _announce_compile, warm_up

    start = time.perf_counter()
    _announce_compile()  # once, here (forked halves inherit that it was said)
    halves = (_compiled_stack, _fits_python_path_and_world)
    if serial:
        for half in halves:
            half()
    else:
        with ProcessPoolExecutor(2) as pool:
            for job in [pool.submit(half) for half in halves]:
                job.result()
    warm_up()  # what the halves left of the stack (loaded from the cache or compiled here)
    _wrapped_and_batched()
    return time.perf_counter() - start
