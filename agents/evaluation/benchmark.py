"""The paper's Table 1 as a benchmark: trials x methods, paired seeds, parallel workers.

Trial ``i`` of every method resets the env with seed ``S + i`` (same scene, same first scan), so
method differences are paired. Every trial builds a fresh env and filter (the QP solvers
warm-start from their previous solve, so reusing them across trials would make a trial depend on
the ones a worker ran before); results are therefore identical for any number of workers.

Where trials run is an engine (:mod:`agents.evaluation.engine`): this process or a local process
pool (``local``, the default) or Ray tasks on a cluster (``ray``); the per-trial results are the
same.

Filter settings shared by every filtered method (the paper leaves them open; see
results/REPRODUCTION.md): QP weight ``M = diag(1, qp_weight_omega)`` and ``fallback``. With the
identity weight the go-to-goal law deadlocks in front of most obstacles on its line (a known
property of CBF-QPs on a unicycle); ``M = diag(1, 0.1)``, cheaper turning than braking, removes
most of those deadlocks.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from agents.evaluation.engine import EngineSpec, check_engine, in_worker, run_jobs
from agents.evaluation.episodes import (
    METHODS,
    NOISE_SEED_BASE,
    CalibrationChoice,
    EpisodeResult,
    make_env,
    merge_env_overrides,
    paired_comparison,
    parse_methods,
    resolve_calibration,
    run_episode,
    summarize,
)

#: The paper's Table 1 (success rate, runtime per trial in seconds, CVXPY + SCS on a laptop).
PAPER_TABLE = {
    "proposed": {"success_rate": 0.961, "runtime_per_trial_s": 29.93},
    "no-cp": {"success_rate": 0.907, "runtime_per_trial_s": 29.35},
    "no-volume": {"success_rate": 0.946, "runtime_per_trial_s": 26.38},
}

#: Default omega weight of the filter QP weight ``M = diag(1, w)``.
DEFAULT_QP_WEIGHT_OMEGA = 0.1

#: Largest ``results.json`` (and ``trials.csv.gz``, decompressed) that ``--reuse`` reads (bytes).
MAX_RESULTS_BYTES = 512 * 2**20


@dataclass
class BenchmarkSettings:
    """One benchmark run.

    Attributes:
        config: env config (preset name or YAML path).
        methods: method names (see :data:`agents.evaluation.METHODS`).
        trials: trials per method.
        seed: trial ``i`` uses env seed ``seed + i``.
        workers: processes (1: in this process).
        backend: filter backend (``native``, ``scs``, ``clarabel``).
        policy: ``go-to-goal``, ``ppo`` (shipped model) or a path to an SB3 ``.zip``.
        fallback: filter fallback when the QP is infeasible (``relaxed``, ``brake`` or
            ``hold``); None: each method's preset's.
        qp_weight_omega: ``w`` in the QP weight ``M = diag(1, w)``.
        calibration: calibration name or path (:func:`safety_filter.load_calibration`).
        delta: override the calibration's Delta (None: use the calibration).
        deterministic: deterministic policy actions (PPO).
        k_omega: heading gain of the go-to-goal law (1/s).
        k_p: speed gain of the go-to-goal law (1/s).
        reuse: a results folder of an earlier run whose trials of the same methods, settings and
            seeds are taken instead of re-run (see :func:`reusable_trials`).
        noise_seeds: 0: trial ``i`` is scene (and noise) seed ``seed + i``. ``K > 0``: the
            paper's protocol, where only the noise varies: trials come in groups of ``K`` on one
            scene each (scene seed ``seed + i // K``), each with its own noise seed
            (``NOISE_SEED_BASE + i``).
        env_overrides: env config keys changed from ``config`` (``risknav sweep`` sets them; see
            :func:`env_config`).
        filter_overrides: :class:`~safety_filter.config.FilterConfig` keys changed in every
            filtered method (``risknav sweep`` sets them).
        engine: where trials run, ``local`` or ``ray`` (:mod:`agents.evaluation.engine`); it
            does not change the results, so it is no reuse key.
        address: the Ray cluster (``engine="ray"``; None: a local one of ``workers`` CPUs).
        chunk_size: trials per Ray task (None: automatic).
        calibration_world: ``"match"`` (the wrapper refuses a calibration made in another
            world than the env's) or ``"any"`` (a study of a world the calibration was not made
            for, such as a sweep over the env's noise: no coverage guarantee holds there;
            :data:`safety_filter.wrapper.CALIBRATION_WORLDS`).
    """

    config: str = "paper"
    methods: list[str] = field(default_factory=lambda: ["proposed", "no-cp", "no-volume"])
    trials: int = 100
    seed: int = 0
    workers: int = 1
    backend: str = "native"
    policy: str = "go-to-goal"
    fallback: str | None = None
    qp_weight_omega: float = DEFAULT_QP_WEIGHT_OMEGA
    calibration: str = "paper"
    delta: float | None = None
    deterministic: bool = True
    k_omega: float = 1.0
    k_p: float = 1.0
    noise_seeds: int = 0
    reuse: str | None = None
    env_overrides: dict[str, Any] = field(default_factory=dict)
    filter_overrides: dict[str, Any] = field(default_factory=dict)
    engine: str = "local"
    address: str | None = None
    chunk_size: int | None = None
    calibration_world: str = "match"

    def engine_spec(self) -> EngineSpec:
        """Where the trials run (:class:`agents.evaluation.engine.EngineSpec`)."""
        return EngineSpec(self.engine, self.workers, self.address, self.chunk_size)


#: Settings that must match for a method's trials to be reused from an earlier run (not the
#: engine, workers or chunking: they do not change a trial's result).
_REUSE_KEYS = ("config", "seed", "backend", "policy", "fallback", "qp_weight_omega",
               "calibration", "delta", "deterministic", "k_omega", "k_p", "noise_seeds",
               "env_overrides", "filter_overrides")

#: Settings that results.json files written before they existed lack, with their value then.
_LATER_KEYS = {"noise_seeds": 0, "env_overrides": {}, "filter_overrides": {}}


def reusable_trials(settings: BenchmarkSettings) -> tuple[dict[str, list[EpisodeResult]], str]:
    """Trials of ``settings.methods`` found in ``settings.reuse`` with identical settings.

    A method is reused only if the earlier run has at least ``trials`` of its trials, every
    setting in ``_REUSE_KEYS`` is equal, and its provenance (:mod:`agents.evaluation.provenance`) is
    this run's: the same commit with a clean working tree, the same resolved filter config and the
    same calibration (hashes). Anything else is refused, naming what differs.
    """
    from agents.evaluation.episodes import episode_from_dict
    from agents.evaluation.provenance import provenance, reuse_problem
    from agents.evaluation.run_folder import read_trials
    from safety_filter.safe_io import load_json

    path = Path(str(settings.reuse)) / "results.json"
    # results.json may hold NaN (json.dumps writes it); everything else fails closed.
    old = load_json(path, what=f"--reuse: {str(path)!r}", max_bytes=MAX_RESULTS_BYTES,
                    allow_nan=True)
    if not isinstance(old, dict):
        raise ValueError(f"--reuse: {str(path)!r} must hold a JSON object")
    st = dict(old.get("settings", {}))
    for key, default in _LATER_KEYS.items():
        st.setdefault(key, default)
    # results.json records the Delta in use; only a --delta override is a setting
    st["delta"] = st.get("delta") if st.get("delta_source") == "--delta" else None
    mine = asdict(settings)
    clash = [k for k in _REUSE_KEYS if st.get(k) != mine[k]]
    if clash:
        raise ValueError(f"--reuse {settings.reuse}: settings differ in {clash}")
    taken = {}
    now = provenance(settings, build_env)
    # The rows: DIR/trials.csv.gz, or in results.json itself (a folder written before the CSV).
    try:
        trials = read_trials(settings.reuse, old)
    except ValueError as exc:
        raise ValueError(f"--reuse {settings.reuse}: {exc}") from None
    for m in settings.methods:
        rows = trials.get(m, [])
        if len(rows) >= settings.trials:
            problem = reuse_problem(old.get("provenance"), now, m)
            if problem is not None:
                raise ValueError(f"--reuse {settings.reuse}: {m!r} cannot be reused: {problem}")
            taken[m] = [episode_from_dict(r) for r in rows[: settings.trials]]
    return taken, str(old.get("machine", {}).get("git_commit"))


def env_config(settings: BenchmarkSettings) -> Any:
    """The env config of ``settings``: ``config`` itself, or with ``env_overrides`` applied.

    With overrides it is a mapping of keys on a ``base`` preset (what a config YAML holds), so
    it stays JSON-friendly and goes through :func:`risk_nav_env.load_env_config`'s checks.
    """
    if not settings.env_overrides:
        return settings.config
    return merge_env_overrides(settings.config, settings.env_overrides)


def scene_options(config: Any, scene_seed: int) -> dict[str, Any]:
    """The scene of ``reset(seed=scene_seed)`` as reset options (obstacles, start, goal)."""
    from risk_nav_env import RiskNavEnv

    env = RiskNavEnv(config=config)
    env.reset(seed=int(scene_seed))
    return {"obstacles": list(env.obstacles), "start": env.state.copy(), "goal": env.goal.copy()}


def trial_seeds(settings: BenchmarkSettings, trial: int) -> tuple[int, dict[str, Any] | None]:
    """The reset seed of ``trial`` and, in the fixed-scene protocol, its scene as options."""
    if settings.noise_seeds <= 0:
        return settings.seed + trial, None
    scene = settings.seed + trial // settings.noise_seeds
    return NOISE_SEED_BASE + trial, scene_options(env_config(settings), scene)


# One policy and one calibration per worker process, loaded on first use (PPO loads torch).
_POLICY_CACHE: dict[str, Any] = {}
_CALIBRATION_CACHE: dict[tuple[str, float | None], CalibrationChoice] = {}


def get_calibration(settings: BenchmarkSettings) -> CalibrationChoice:
    """The settings' Delta (and the calibration object, for its fit settings), cached."""
    key = (settings.calibration, settings.delta)
    if key not in _CALIBRATION_CACHE:
        import warnings

        with warnings.catch_warnings():
            # The main process has already warned (run_benchmark resolves it first).
            warnings.simplefilter("ignore" if in_worker() else "default")
            _CALIBRATION_CACHE[key] = resolve_calibration(settings.calibration, settings.delta)
    return _CALIBRATION_CACHE[key]


def _one_torch_thread() -> None:
    """One torch thread per worker (parallel workers would oversubscribe the cores), if loaded.

    Only an SB3 ``.zip`` policy needs torch; the go-to-goal law and the safe policy format do
    not, and importing torch costs each worker seconds. :func:`get_policy` calls this again
    after loading a policy, before its first prediction.
    """
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _worker_init() -> None:
    _one_torch_thread()
    from safety_filter.filter import warm_up

    # Compile (or load) every kernel before the first trial: otherwise the first trials of each
    # process pay it and the per-step times of the methods they happen to run look slower.
    warm_up()


def build_env(settings: BenchmarkSettings, method: str, render_mode: str | None = None) -> Any:
    """The env of ``method`` with the benchmark's filter settings."""
    extra: dict[str, Any] = {}
    if METHODS[method].filtered:
        from safety_filter.config import FILTER_PRESETS

        preset = FILTER_PRESETS[METHODS[method].preset_id]
        extra = {
            **settings.filter_overrides,
            "qp_weight": (1.0, settings.qp_weight_omega),
            "backend": settings.backend,
            "calibration_world": settings.calibration_world,
        }
        if settings.fallback is not None:
            extra["fallback"] = settings.fallback
        # A sweep or study that changes filter keys runs another closed loop than the one the
        # preset's calibration was drawn in: it uses the factors anyway, and says so.
        if (settings.filter_overrides or extra["qp_weight"] != preset.qp_weight
                or extra.get("fallback", preset.fallback) != preset.fallback):
            extra["calibration_loop"] = "any"
    return make_env(
        env_config(settings), method, get_calibration(settings), render_mode=render_mode, **extra
    )


def get_policy(settings: BenchmarkSettings, env: Any) -> Any:
    """The settings' policy (cached per process, except the go-to-goal law which is stateless)."""
    from agents.policies import GoToGoalConfig, GoToGoalPolicy
    from agents.policies.policy_format import load_policy

    if settings.policy == "go-to-goal":
        return GoToGoalPolicy.from_env(env, GoToGoalConfig(settings.k_omega, settings.k_p))
    if settings.policy not in _POLICY_CACHE:
        _POLICY_CACHE[settings.policy] = load_policy(settings.policy, env)
        _one_torch_thread()
    return _POLICY_CACHE[settings.policy]


def run_trial(settings: BenchmarkSettings, method: str, trial: int) -> EpisodeResult:
    """Trial ``trial`` of ``method``: a fresh env and filter, env seed ``settings.seed + trial``."""
    env = build_env(settings, method)
    seed, options = trial_seeds(settings, trial)
    try:
        policy = get_policy(settings, env)
        return run_episode(env, policy, seed, options=options,
                           deterministic=settings.deterministic)
    finally:
        env.close()


def _task(job: tuple[dict[str, Any], str, int]) -> tuple[str, int, EpisodeResult]:
    raw, method, trial = job
    return method, trial, run_trial(BenchmarkSettings(**raw), method, trial)


def run_benchmark(
    settings: BenchmarkSettings, progress: bool = True, progress_label: str = "benchmark"
) -> dict[str, Any]:
    """Run every (method, trial) pair and return the results dict (see :func:`write_results`).

    Args:
        settings: what to run.
        progress: show a tqdm progress bar.
        progress_label: the bar's description (the command that runs it).
    """
    from tqdm.auto import tqdm

    parse_methods(settings.methods)  # validate names early
    get_calibration(settings)
    from agents.validation import check_trials

    check_trials(settings.trials, "trials")
    if settings.noise_seeds < 0:
        raise ValueError(f"noise_seeds must be >= 0, got {settings.noise_seeds}")
    if settings.seed < 0:  # trial seeds are seed + i, and numpy refuses negative seeds
        raise ValueError(f"seed must be >= 0, got {settings.seed}")
    check_engine(settings.engine, settings.address, settings.chunk_size)
    # Interleave methods so a partial run (and the progress bar's estimate) covers all of them.
    reused, reused_commit = reusable_trials(settings) if settings.reuse else ({}, None)
    jobs = [(asdict(settings), m, i) for i in range(settings.trials) for m in settings.methods
            if m not in reused]
    episodes: dict[str, list[EpisodeResult | None]] = {
        m: list(reused[m]) if m in reused else [None] * settings.trials for m in settings.methods
    }
    start = time.perf_counter()
    bar = tqdm(total=len(jobs), desc=progress_label, unit="trial", disable=not progress)
    try:
        for _, (method, trial, res) in run_jobs(_task, jobs, settings.engine_spec(),
                                                initializer=_worker_init):
            episodes[method][trial] = res
            bar.update()
    finally:
        bar.close()
    wall = time.perf_counter() - start
    done = {m: [e for e in eps if e is not None] for m, eps in episodes.items()}
    results = assemble_results(settings, done, wall)
    from agents.evaluation.provenance import provenance

    results["provenance"] = provenance(settings, build_env)
    if reused:
        results["reused"] = {m: {"from": settings.reuse, "git_commit": reused_commit}
                             for m in reused}
    return results


def assemble_results(
    settings: BenchmarkSettings, episodes: dict[str, list[EpisodeResult]], wall_s: float
) -> dict[str, Any]:
    """The results dict: settings, per-method summaries, paired comparisons, per-trial rows."""
    summaries = {m: {"label": METHODS[m].label, **summarize(eps)} for m, eps in episodes.items()}
    paired = {}
    firsts = ("predictive", "recommended", "proposed")
    for k, first in enumerate(firsts):
        if first in episodes:
            for m, eps in episodes.items():
                if m != first and m not in firsts[:k]:
                    paired[f"{first}_vs_{m}"] = paired_comparison(episodes[first], eps)
    cal = get_calibration(settings)
    sources = {}
    if "recommended" in episodes:
        from agents.evaluation.episodes import calibration_path

        sources["recommended"] = calibration_path(settings.calibration, "recommended")
    return {
        "settings": {**asdict(settings), "delta": cal.delta, "delta_source": cal.source,
                     "calibration_files": sources},
        "machine": {
            "git_commit": _git_commit(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
        },
        "wall_clock_s": wall_s,
        "methods": summaries,
        "paired": paired,
        "paper": {m: v for m, v in PAPER_TABLE.items() if m in episodes},
        "trials": {m: [e.to_dict() for e in eps] for m, eps in episodes.items()},
    }


def _git_commit() -> str | None:
    import subprocess

    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _pct(x: float) -> str:
    return f"{x:.3f}"


def format_table(results: dict[str, Any]) -> str:
    """A Markdown table of the per-method summaries (and, in a moving world, the crowd table)."""
    head = (
        "| method | success [95% CI] | collision | timeout | fallback (trials / steps) "
        "| runtime/trial (s) | runtime/step (ms) | filter/step (ms) | mean steps |"
    )
    lines = [head, "|" + "---|" * 9]
    for m, s in results["methods"].items():
        lo, hi = s["success_ci95"]
        lines.append(
            f"| {m} | {_pct(s['success_rate'])} [{lo:.3f}, {hi:.3f}] "
            f"| {_pct(s['collision_rate'])} | {_pct(s['timeout_rate'])} "
            f"| {_pct(s['fallback_rate'])} / {_pct(s['fallback_step_fraction'])} "
            f"| {s['runtime_per_trial_s']:.2f} | {s['runtime_per_step_ms']:.2f} "
            f"| {s['filter_per_step_ms']:.2f} | {s['mean_steps']:.0f} |"
        )
    crowd = format_crowd_table(results)
    return "\n".join(lines) + ("" if crowd is None else "\n\n" + crowd)


def _num(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def format_crowd_table(results: dict[str, Any]) -> str | None:
    """The crowd metrics per method, or None in a world without moving obstacles.

    Time to goal and path length over the successful trials; minimum separation (true robot to
    nearest obstacle surface, mean over trials of each one's minimum, and the smallest);
    discomfort: share of steps ending within ``DISCOMFORT_DISTANCE`` of an obstacle, and share
    of trials with such a step.
    """
    from agents.evaluation.episodes import DISCOMFORT_DISTANCE

    rows = {m: s for m, s in results["methods"].items() if "discomfort_frequency" in s}
    if not rows:
        return None
    d = f"{DISCOMFORT_DISTANCE:g}"
    lines = [f"| method | success | collision | time to goal (s) | path length (m) | min "
             f"separation mean / min (m) | discomfort steps (< {d} m) | trials with discomfort |",
             "|" + "---|" * 8]
    for m, s in rows.items():
        lines.append(
            f"| {m} | {_pct(s['success_rate'])} | {_pct(s['collision_rate'])} "
            f"| {_num(s['time_to_goal_s_mean'], '.1f')} | {_num(s['path_length_m_mean'], '.1f')} "
            f"| {_num(s['min_separation_m_mean'], '.3f')} / "
            f"{_num(s['min_separation_m_min'], '.3f')} "
            f"| {_pct(s['discomfort_frequency'])} | {_pct(s['discomfort_trial_fraction'])} |")
    return "\n".join(lines)


def format_markdown(results: dict[str, Any], command: str | None = None) -> str:
    """The whole ``results.md``: settings, the table, status counts, paired tests, the paper."""
    st = results["settings"]
    out = ["# RiskNav benchmark", ""]
    if command:
        out += ["```", command, "```", ""]
    k = st.get("noise_seeds", 0)
    seeds = (
        f"env seeds {st['seed']}..{st['seed'] + st['trials'] - 1}" if not k else
        f"fixed-scene protocol: scene seeds {st['seed']}..{st['seed'] + (st['trials'] - 1) // k}, "
        f"{k} noise seeds each"
    )
    out.append(
        f"config `{st['config']}`, {st['trials']} trials per method ({seeds}, paired), "
        f"policy `{st['policy']}`, backend "
        f"`{st['backend']}`, fallback `{st['fallback'] or 'of the preset'}`, QP weight M = diag(1, "
        f"{st['qp_weight_omega']}), Delta = {st['delta']:.4f} ({st['delta_source']}), "
        f"{st['workers']} worker(s){' on Ray' if st.get('engine') == 'ray' else ''}, "
        f"wall clock {results['wall_clock_s']:.0f} s."
    )
    out += ["", format_table(results), ""]
    for m, r in results.get("reused", {}).items():
        out.append(f"- {m}: trials reused from `{r['from']}` (commit {r['git_commit']}, the "
                   "same commit, filter config and calibration as this run: hashes in "
                   "results.json, `provenance`).")
    if results.get("reused"):
        out.append("")
    out.append(
        "success / collision / timeout: fractions of trials (collision with the true obstacles; "
        "timeout: 600 steps without either). fallback: fraction of trials with at least one "
        "step whose filter QP was not solved as posed / fraction of all steps. Runtimes are "
        "wall clock per trial and per step (policy + filter + env); filter/step is the filter "
        "alone."
    )
    if format_crowd_table(results) is not None:
        out += ["", "Crowd table (moving obstacles; the true geometry): time to goal and path "
                "length over the successful trials; minimum separation, the true signed distance "
                "from the robot ellipse to the nearest obstacle surface (negative in contact), "
                "the mean over trials of each trial's minimum and the smallest; discomfort, the "
                "share of all steps that end closer than 0.5 m to an obstacle, and the share of "
                "trials with such a step."]
    out += ["", "Filter statuses (steps), and the share of fallback steps at which some collision "
            "CBF h_i was already negative:", ""]
    for m, s in results["methods"].items():
        if s["status_counts"]:
            neg = s.get("fallback_steps_h_negative")
            tail = "" if neg is None else f" (h_min < 0 at {neg:.3f} of the fallback steps)"
            out.append(
                f"- {m}: " + ", ".join(f"{k} {v}" for k, v in s["status_counts"].items()) + tail
            )
    if results["paired"]:
        out += ["", "Paired success (same seeds), McNemar exact test:", ""]
        for key, c in results["paired"].items():
            first, other = key.split("_vs_")
            out.append(
                f"- {first} vs {other}: both {c['both']}, only {first} {c['only_first']}, "
                f"only {other} {c['only_second']}, neither {c['neither']}, "
                f"p = {c['mcnemar_p']:.3g}"
                + ("" if "collision_only_first" not in c else
                   f"; collided only {first} {c['collision_only_first']}, only {other} "
                   f"{c['collision_only_second']}, p = {c['collision_mcnemar_p']:.3g}")
            )
    if results["paper"]:
        out += ["", "Paper (Table 1, CVXPY + SCS on an i9-13900HX laptop):", ""]
        for m, v in results["paper"].items():
            out.append(
                f"- {m}: success {v['success_rate']:.3f}, runtime/trial "
                f"{v['runtime_per_trial_s']:.2f} s"
            )
    return "\n".join(out) + "\n"


def command_line(settings: BenchmarkSettings, out: str | os.PathLike) -> str:
    """The ``risknav benchmark`` command that reproduces ``settings`` (written into results)."""
    import shlex

    parts = [
        "risknav", "benchmark", "--config", str(settings.config),
        "--methods", ",".join(settings.methods), "--trials", str(settings.trials),
        "--seed", str(settings.seed), "--workers", str(settings.workers),
        "--backend", settings.backend, "--policy", str(settings.policy),
        "--qp-weight-omega", f"{settings.qp_weight_omega:g}",
        "--calibration", str(settings.calibration),
    ]
    if settings.fallback is not None:
        parts += ["--fallback", settings.fallback]
    if settings.calibration_world != "match":
        parts += ["--calibration-world", settings.calibration_world]
    if settings.engine != "local":
        parts += ["--engine", settings.engine]
    if settings.address is not None:
        parts += ["--address", settings.address]
    if settings.chunk_size is not None:
        parts += ["--chunk-size", str(settings.chunk_size)]
    if settings.policy == "go-to-goal":
        parts += ["--k-omega", f"{settings.k_omega:g}", "--k-p", f"{settings.k_p:g}"]
    if settings.delta is not None:
        parts += ["--delta", f"{settings.delta:g}"]
    if settings.noise_seeds:
        parts += ["--noise-seeds", str(settings.noise_seeds)]
    if settings.reuse:
        parts += ["--reuse", str(settings.reuse)]
    parts += ["--out", str(out)]
    return " ".join(shlex.quote(p) for p in parts)


def write_results(
    results: dict[str, Any], out: str | os.PathLike, command: str | None = None
) -> tuple[Path, Path]:
    """Write the run folder ``out``; return the paths of ``results.json`` and ``results.md``.

    ``trials.csv.gz`` (the per-trial rows), ``results.json`` (everything else: settings,
    summaries, paired tests, provenance), ``results.md`` and, last, ``manifest.json`` (what
    made the run and the SHA-256 of the other files): :mod:`agents.evaluation.run_folder`.
    """
    from agents.evaluation.run_folder import (
        TRIALS_FILE,
        build_manifest,
        write_manifest,
        write_trials_csv,
    )
    from safety_filter.safe_io import write_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "results.json", out / "results.md"
    payload = {k: v for k, v in results.items() if k != "trials"}
    if "trials" in results:
        payload["trials_file"] = TRIALS_FILE
    if command:
        payload["command"] = command
    # Each written to a temporary file in ``out`` and renamed: a symlink planted at
    # OUT/results.md is replaced, never followed.
    if "trials" in results:
        write_trials_csv(out / TRIALS_FILE, results["trials"])
    write_atomic(js, json.dumps(payload, indent=1) + "\n", what=f"output {str(js)!r}")
    write_atomic(md, format_markdown(results, command), what=f"output {str(md)!r}")
    write_manifest(build_manifest(payload, out, command), out)
    return js, md


__all__ = [
    "DEFAULT_QP_WEIGHT_OMEGA",
    "NOISE_SEED_BASE",
    "PAPER_TABLE",
    "BenchmarkSettings",
    "assemble_results",
    "build_env",
    "command_line",
    "env_config",
    "format_crowd_table",
    "format_markdown",
    "format_table",
    "merge_env_overrides",
    "paired_comparison",
    "run_benchmark",
    "run_trial",
    "write_results",
]
