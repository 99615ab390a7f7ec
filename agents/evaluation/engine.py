"""Where jobs run: this process or a local process pool (``local``), or Ray tasks (``ray``).

Benchmarks, sweeps and PPO seeds are lists of independent jobs (a trial builds a fresh env and
filter, so its result does not depend on which process runs it or what ran there before). An
engine only decides where each job runs; :func:`run_jobs` yields ``(index, result)`` pairs in
the order jobs finish and the caller puts them back in place, so both engines give the same
results for the same jobs.

- ``local`` (the default): one worker runs the jobs in this process; more workers are a
  ``spawn`` process pool, one job at a time per worker. This is what ``risknav benchmark`` always
  did.
- ``ray``: jobs go out in chunks, one Ray task per chunk (a task costs about a millisecond of
  scheduling, a trial about a second: chunks keep that overhead negligible while leaving enough
  tasks to balance the load and to make a lost task cheap). Without an address a local cluster
  of ``workers`` CPUs is started on the loopback interface (and shut down after); with
  ``address`` (``"auto"``, ``"HOST:6379"`` or ``"ray://HOST:10001"``) an existing cluster is used
  and its CPUs decide the parallelism. A chunk whose worker process or node dies is re-run by
  Ray (``max_retries``), so a killed worker loses no job: jobs are deterministic, and a re-run
  chunk returns the same results. Exceptions raised by a job are not retried (they would fail
  again); the first one is re-raised here. Each worker process runs the ``initializer`` (e.g.
  the numba warm-up) once, before its first chunk.

Ray is an optional extra (``pip install -e ".[ray]"``): it is imported only inside the ``ray``
engine, never by the core package.
"""

from __future__ import annotations

import importlib.util
import math
import multiprocessing as mp
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

#: Engine names (``--engine``).
ENGINES = ("local", "ray")

#: The error when ``--engine ray`` is asked for without Ray installed.
RAY_MISSING = '--engine ray needs the [ray] extra: pip install -e ".[ray]"'

#: Times Ray re-runs a chunk whose worker process (or node) died.
RAY_MAX_RETRIES = 3

#: Automatic chunking: about this many chunks per cluster CPU (load balance, short tail) ...
CHUNKS_PER_CPU = 4
#: ... and at most this many jobs per chunk (what a dead worker costs in re-run work).
MAX_CHUNK = 16

#: Object store of a local cluster (Ray's default takes 30% of the memory).
LOCAL_OBJECT_STORE_BYTES = 256 * 2**20

#: Seconds to wait for a TCP connection to a Ray ``--address`` before refusing it.
RAY_CONNECT_TIMEOUT_S = 10.0

# Set inside a Ray task; the initializers already run in this process (by qualified name).
_IN_RAY_TASK = False
_INITIALIZED: set[str] = set()
_REMOTE_CHUNK: Any = None


@dataclass(frozen=True)
class EngineSpec:
    """Where to run.

    Attributes:
        name: ``"local"`` or ``"ray"``.
        workers: local: processes (1: this process). ray without ``address``: CPUs of the local
            cluster.
        address: ray only: the cluster to connect to (None: start a local one).
        chunk_size: ray only: jobs per task (None: automatic, see :func:`auto_chunk_size`).
    """

    name: str = "local"
    workers: int = 1
    address: str | None = None
    chunk_size: int | None = None


def ray_installed() -> bool:
    """Whether the ``ray`` package can be imported (without importing it)."""
    return importlib.util.find_spec("ray") is not None


def in_worker() -> bool:
    """True in a pool worker process or inside a Ray task (not in the driver)."""
    return _IN_RAY_TASK or mp.parent_process() is not None


def check_engine(name: str, address: str | None = None, chunk_size: int | None = None,
                 probe: bool = False) -> None:
    """Check ``--engine``, ``--address`` and ``--chunk-size`` together (``ValueError`` naming them).

    ``--address`` and ``--chunk-size`` belong to the Ray engine only, and the Ray engine needs
    Ray installed. With ``probe``, a ``HOST:PORT`` address must also accept a TCP connection
    within :data:`RAY_CONNECT_TIMEOUT_S` (:func:`check_ray_address`).
    """
    if name not in ENGINES:
        raise ValueError(f"--engine must be one of {list(ENGINES)}, got {name!r}")
    if name != "ray":
        if address is not None:
            raise ValueError("--address needs --engine ray (the local engine has no cluster)")
        if chunk_size is not None:
            raise ValueError("--chunk-size needs --engine ray (the local engine sends one job "
                             "at a time)")
        return
    if address is not None and not str(address).strip():
        raise ValueError("--address must not be empty (e.g. auto, HOST:6379 or ray://HOST:10001)")
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int)
                                   or chunk_size < 1):
        raise ValueError(f"--chunk-size must be a positive integer, got {chunk_size!r}")
    if not ray_installed():
        raise ValueError(RAY_MISSING)
    if probe and address is not None:
        check_ray_address(address)


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``HOST:PORT``, ``ray://HOST:PORT`` or ``[V6]:PORT``; None for auto."""
    text = address.strip()
    if text in ("auto", "local"):
        return None
    text = text.removeprefix("ray://").rstrip("/")
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"--address must be auto, HOST:PORT or ray://HOST:PORT, got "
                         f"{address!r}")
    host = host.removeprefix("[").removesuffix("]")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 < number < 65536:
        raise ValueError(f"--address {address!r}: the port must be an integer in 1..65535")
    return host, number


def check_ray_address(address: str, timeout: float | None = None) -> None:
    """Refuse a Ray address whose port does not accept a TCP connection within ``timeout`` s.

    ``timeout`` None: :data:`RAY_CONNECT_TIMEOUT_S` (10 s).

    ``ray.init`` waits much longer (minutes, in its own retries) for an unreachable cluster;
    this refuses it at once, naming ``--address``. ``auto`` is not probed (Ray finds the
    cluster itself, and says so quickly when there is none).

    Raises:
        ValueError: a malformed address, or no connection within ``timeout``.
    """
    import socket

    target = _host_port(str(address))
    if target is None:
        return
    timeout = RAY_CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    try:
        with socket.create_connection(target, timeout=timeout):
            pass
    except (OSError, ValueError, UnicodeError) as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else (
            getattr(exc, "strerror", None) or str(exc) or type(exc).__name__)
        raise ValueError(f"--address {address!r}: cannot connect to {target[0]}:{target[1]} "
                         f"within {timeout:g} s ({reason})") from None


def auto_chunk_size(n_jobs: int, cpus: int) -> int:
    """Jobs per Ray task: about :data:`CHUNKS_PER_CPU` tasks per CPU, at most :data:`MAX_CHUNK`."""
    return max(1, min(MAX_CHUNK, math.ceil(n_jobs / (CHUNKS_PER_CPU * max(1, cpus)))))


def chunks(items: Sequence[Any], size: int) -> list[list[Any]]:
    """``items`` in consecutive lists of ``size`` (the last one shorter)."""
    return [list(items[i:i + size]) for i in range(0, len(items), size)]


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    spec: EngineSpec = EngineSpec(),
    initializer: Callable[[], None] | None = None,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(i, fn(jobs[i]))`` for every job, in the order they finish.

    Args:
        fn: a module-level function (it is pickled by reference to the workers).
        jobs: picklable job descriptions.
        spec: the engine.
        initializer: run once per worker process before its first job (module-level too).
    """
    if spec.name == "local":
        yield from _run_local(fn, jobs, spec.workers, initializer)
    elif spec.name == "ray":
        yield from _run_ray(fn, jobs, spec, initializer)
    else:
        raise ValueError(f"engine must be one of {list(ENGINES)}, got {spec.name!r}")


def _call(item: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    fn, i, job = item
    return i, fn(job)


def _run_local(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int,
               initializer: Callable[[], None] | None) -> Iterator[tuple[int, Any]]:
    if not jobs:  # nothing to do: no warm-up either
        return
    if workers <= 1:
        if initializer is not None:
            initializer()
        for i, job in enumerate(jobs):
            yield i, fn(job)
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=initializer) as pool:
        items = [(fn, i, job) for i, job in enumerate(jobs)]
        yield from pool.imap_unordered(_call, items, chunksize=1)
        # Let the workers exit on their own (leaving the block terminates them, which leaks
        # what torch's workers hold); an error or an abandoned run still terminates them.
        pool.close()
        pool.join()


def _run_chunk(fn: Callable[[Any], Any], initializer: Callable[[], None] | None,
               chunk: list[tuple[int, Any]]) -> list[tuple[int, Any]]:
    """The body of one Ray task: the initializer once per process, then the chunk's jobs."""
    global _IN_RAY_TASK
    _IN_RAY_TASK = True
    if initializer is not None:
        key = f"{initializer.__module__}.{initializer.__qualname__}"
        if key not in _INITIALIZED:
            initializer()
            _INITIALIZED.add(key)
    return [(i, fn(job)) for i, job in chunk]


def _remote_chunk() -> Any:
    global _REMOTE_CHUNK
    if _REMOTE_CHUNK is None:
        import ray

        # retry_exceptions=False: only a dead worker or node re-runs a chunk; a job that raises
        # would raise again.
        _REMOTE_CHUNK = ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES,
                                   retry_exceptions=False)(_run_chunk)
    return _REMOTE_CHUNK


@contextmanager
def ray_session(spec: EngineSpec) -> Iterator[Any]:
    """``ray``, initialised for ``spec``; a session started here is shut down on exit.

    A session already running in this process (``ray.init`` by the caller, as the tests do) is
    used as it is.
    """
    try:
        import ray
    except ImportError:
        raise ValueError(RAY_MISSING) from None
    if ray.is_initialized():
        yield ray
        return
    if spec.address is None:
        # address="local": a new cluster on this machine even when RAY_ADDRESS is set. Jobs and
        # results are small (settings in, per-trial rows out): a small object store does.
        ray.init(address="local", num_cpus=max(1, spec.workers), include_dashboard=False,
                 logging_level="ERROR", _node_ip_address="127.0.0.1",
                 object_store_memory=LOCAL_OBJECT_STORE_BYTES)
    else:
        check_ray_address(spec.address)  # an unreachable cluster fails in seconds, not minutes
        ray.init(address=spec.address, logging_level="ERROR")
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus(ray: Any) -> int:
    """CPUs of the connected cluster (at least 1)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _run_ray(fn: Callable[[Any], Any], jobs: Sequence[Any], spec: EngineSpec,
             initializer: Callable[[], None] | None) -> Iterator[tuple[int, Any]]:
    if not jobs:
        return
    with ray_session(spec) as ray:
        size = spec.chunk_size or auto_chunk_size(len(jobs), cluster_cpus(ray))
        remote = _remote_chunk()
        pending = [remote.remote(fn, initializer, chunk)
                   for chunk in chunks(list(enumerate(jobs)), size)]
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                try:
                    results = ray.get(ready[0])
                except ray.exceptions.RayTaskError as exc:
                    # The job's own exception (a ValueError stays a ValueError for the CLI).
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from None
                    raise
                yield from results
        finally:
            for ref in pending:  # an error or an abandoned generator: stop the rest
                ray.cancel(ref, force=False)


__all__ = [
    "CHUNKS_PER_CPU",
    "ENGINES",
    "MAX_CHUNK",
    "RAY_MAX_RETRIES",
    "RAY_MISSING",
    "EngineSpec",
    "add_engine_arguments",
    "RAY_CONNECT_TIMEOUT_S",
    "auto_chunk_size",
    "check_engine",
    "check_ray_address",
    "chunks",
    "cluster_cpus",
    "in_worker",
    "ray_installed",
    "ray_session",
    "run_jobs",
]


def add_engine_arguments(p: Any, chunk_size: bool = True) -> None:
    """``--engine``, ``--address``, ``--workers`` and (if ``chunk_size``) ``--chunk-size``."""
    p.add_argument(
        "--engine", default="local", metavar="{local,ray}",
        help="where jobs run: local (this process, or a process pool with --workers > 1) or "
        "ray (Ray tasks: a local cluster of --workers CPUs, or the cluster at --address; needs "
        "the [ray] extra) (default: local)",
    )
    p.add_argument(
        "--address", default=None,
        help="--engine ray: the Ray cluster to use (auto, HOST:6379 or ray://HOST:10001; "
        "default: start a local cluster)",
    )
    p.add_argument(
        "--workers", type=int, default=1,
        help="parallel workers: local processes, or the CPUs of the local Ray cluster "
        "(with --address the cluster's CPUs decide) (default: 1)",
    )
    if chunk_size:
        p.add_argument(
            "--chunk-size", type=int, default=None,
            help="--engine ray: jobs per Ray task (default: automatic, about "
            f"{CHUNKS_PER_CPU} tasks per CPU and at most {MAX_CHUNK} jobs each)",
        )
