"""PPO (stable-baselines3) on ``RiskNav-v0``, with or without the safety filter in the loop.

``train_ppo`` writes to its output folder:

- ``model.zip``: the final policy (``best_model.zip``: the best periodic evaluation);
- ``policy.zip``: the final policy without the optimizer state;
- ``policy.json`` + ``policy.npz``: the final policy's actor in the safe format of
  :mod:`agents.policies.policy_format` (loads without unpickling or torch; what
  ``agents/models`` ships);
- ``monitor.csv``: one row per training episode (return ``r``, length ``l``, time ``t``, and the
  ``collision`` and ``goal_reached`` flags of its last step), from SB3's ``Monitor``;
- ``evaluations.npz``: SB3's ``EvalCallback`` log (timesteps, returns, lengths);
- ``lagrangian.csv`` (``algorithm="ppo-lag"`` or ``"ppo-pid-lag"``): lambda's trajectory, one row
  per dual update (timesteps, the rollout's mean episode cost, lambda after the update);
- ``train.json``: the settings and the wall-clock time.

With ``shielded=True`` the envs are filtered by :class:`~agents.rl.sb3_shield.ShieldedVecEnv` with
the proposed method (one batched filter for all of them; the same answers as a
:class:`~safety_filter.wrapper.CPVolumeCBFWrapper` per env); PPO learns from the action it
sampled (the shield applies the filtered one). Reward: the env's (``reward_*`` keys of the
config; ``configs/ppo.yaml`` adds a small time penalty). ``algorithm="ppo-lag"`` (dual ascent)
and ``"ppo-pid-lag"`` (PID-Lagrangian) train PPO on the reward shaped by lambda against a cost
budget per episode (:mod:`agents.rl.sb3_lagrangian`), shielded or not. PPO sees
:func:`agents.policies.goal_features` of the observation (the goal as bearing and distance),
through :class:`GoalFeatures`; :func:`agents.policies.policy_format.load_policy` recognises such
models by their input size and applies the same transform.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.evaluation.episodes import CalibrationChoice, make_env, resolve_calibration
from agents.policies import EXTRA_FEATURES, PRIORS, arena_diagonal, goal_features

#: Info keys that ``Monitor`` copies into ``monitor.csv`` at the end of each episode.
MONITOR_KEYWORDS = ("collision", "goal_reached")


@dataclass
class TrainSettings:
    """Everything that defines a PPO run.

    Attributes:
        config: env config (preset, YAML path or dict).
        timesteps: environment steps in total (over all parallel envs).
        seed: seeds PPO, the envs (``seed + i``) and the evaluation env (``seed + 10_000``).
        shielded: train through the safety filter (proposed method).
        n_envs: parallel envs (in one process, ``DummyVecEnv``).
        n_steps: rollout length per env per update.
        batch_size: minibatch size.
        n_epochs: passes over each rollout.
        learning_rate: Adam step size.
        gamma: discount.
        ent_coef: entropy bonus.
        net_arch: hidden layer sizes of the policy and value networks.
        log_std_init: initial log standard deviation of the Gaussian policy. SB3's default 0
            (std 1 on a [-1, 1] action box) makes the first policies bang-bang random walks
            that rarely reach the goal; -1 (std 0.37) explores around a smooth policy.
        eval_freq: environment steps between evaluations (0: none).
        eval_episodes: episodes per evaluation.
        qp_weight_omega: omega weight of the filter QP (see ``agents.evaluation.benchmark``).
        fallback: filter fallback (None: the shield preset's).
        device: torch device.
        algorithm: ``"ppo"``, ``"sac"``, ``"ppo-lag"`` (PPO-Lagrangian, dual ascent on lambda)
            or ``"ppo-pid-lag"`` (PID-Lagrangian); the PPO hyperparameters above apply to the
            three PPO learners.
        shield: the filter preset of a shielded run: ``"recommended"`` (default) or ``"paper"``
            (the paper's proposed method, as the first shielded runs used).
        intervention_penalty: reward penalty per unit of intervention (see
            :class:`~agents.rl.sb3_shield.ShieldedVecEnv`).
        observe_filter: append the shield's (h_min, V) features to the observation.
        intervention_done: an intervention above this ends the learner's episode with the
            collision reward (SAILR's surrogate MDP; :class:`agents.rl.sb3_shield.ShieldedVecEnv`).
            0: off.
        learner_action: ``"agent"`` (default) or ``"applied"`` (SAC stores the filtered action).
        residual: ``"none"`` (default) or ``"go-to-goal"``: the learner's action is added to the
            go-to-goal law's (:class:`~agents.rl.sb3_residual.ResidualVecEnv`, over the shield), and
            the exported policy names that prior.
        tensorboard: log to ``out/tb`` (TensorBoard), with success, collision, episode cost and
            intervention rate per rollout (and ``lagrangian/*``, lambda among them, for the
            Lagrangian learners).
        cost_limit: the budget per episode of the Lagrangian learners (default 25,
            ``risk_nav_env.CMDP_COST_LIMIT``).
        lambda_lr: dual ascent's step size (``ppo-lag``).
        lambda_init: lambda before the first update.
        pid_kp: proportional gain (``ppo-pid-lag``).
        pid_ki: integral gain (``ppo-pid-lag``).
        pid_kd: derivative gain (``ppo-pid-lag``).
        cost_terms: the terms of ``info["cost_terms"]`` the Lagrangian learners charge, or
            ``"auto"``: unshielded, ``info["cost"]`` (every env term: collision and proximity);
            shielded, ``collision`` and ``intervention`` (the proximity term charges clearances
            the shield itself allows, and the agent cannot refuse what the shield does).
        cost_intervention: weight of the shield's intervention cost term
            (:class:`~agents.rl.sb3_shield.ShieldedVecEnv`; shielded runs only).
        calibration_world: ``"match"``: the shield refuses a calibration made in another world
            (a world without its own calibration cannot be trained in shielded); ``"any"``: it
            uses the named one anyway (no coverage guarantee there).
    """

    config: Any = "paper"
    timesteps: int = 200_000
    seed: int = 0
    shielded: bool = True
    n_envs: int = 4
    n_steps: int = 512
    batch_size: int = 128
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    ent_coef: float = 0.0
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    log_std_init: float = -1.0
    eval_freq: int = 20_000
    eval_episodes: int = 10
    qp_weight_omega: float = 0.1
    fallback: str | None = None
    device: str = "cpu"
    algorithm: str = "ppo"
    shield: str = "recommended"
    intervention_penalty: float = 0.0
    observe_filter: bool = False
    intervention_done: float = 0.0
    learner_action: str = "agent"
    residual: str = "none"
    tensorboard: bool = True
    cost_limit: float = 25.0
    lambda_lr: float = 0.01
    lambda_init: float = 0.0
    pid_kp: float = 0.05
    pid_ki: float = 0.01
    pid_kd: float = 0.01
    cost_terms: str | tuple[str, ...] = "auto"
    cost_intervention: float = 0.0
    calibration_world: str = "match"

    def __post_init__(self) -> None:
        for key, value, choices in (("algorithm", self.algorithm, ALGORITHMS),
                                    ("shield", self.shield, SHIELDS),
                                    ("learner_action", self.learner_action, LEARNER_ACTIONS),
                                    ("residual", self.residual, PRIORS)):
            if value not in choices:
                raise ValueError(f"{key} must be one of {choices}, got {value!r}")
        if self.learner_action == "applied" and self.algorithm != "sac":
            raise ValueError("learner_action='applied' needs an off-policy algorithm (sac): PPO's "
                             "update needs the log-probability of the action it sampled")
        if self.residual != "none" and (self.learner_action == "applied" or self.observe_filter):
            raise ValueError("residual needs learner_action='agent' and observe_filter=False (the "
                             "law reads the goal from the last observation entries; a stored "
                             "applied action would include the law)")
        if not (isinstance(self.gamma, (int, float)) and 0.0 < self.gamma < 1.0):
            raise ValueError(f"gamma must be a number in (0, 1), got {self.gamma!r}")
        if not (np.isfinite(self.intervention_done) and self.intervention_done >= 0):
            raise ValueError(f"intervention_done must be finite and >= 0, got "
                             f"{self.intervention_done!r}")
        if not (np.isfinite(self.intervention_penalty) and self.intervention_penalty >= 0):
            raise ValueError(f"intervention_penalty must be finite and >= 0, got "
                             f"{self.intervention_penalty!r}")
        from safety_filter.wrapper import check_cost_weight

        check_cost_weight(self.cost_intervention)
        if self.calibration_world not in ("match", "any"):
            raise ValueError(f"calibration_world must be 'match' or 'any', got "
                             f"{self.calibration_world!r}")
        if self.cost_intervention > 0.0 and not self.shielded:
            raise ValueError("cost_intervention needs shielded=True (no shield, no intervention)")
        if self.cost_terms != "auto":
            terms = self.cost_terms
            if isinstance(terms, str) or not terms or not all(
                    isinstance(t, str) and t for t in terms):
                raise ValueError(f"cost_terms must be 'auto' or a non-empty sequence of term "
                                 f"names, got {terms!r}")
            self.cost_terms = tuple(terms)
        if self.lagrangian:
            self.make_multiplier()  # every setting checked before any work

    @property
    def lagrangian(self) -> bool:
        """Whether the learner is a Lagrangian one (``ppo-lag``, ``ppo-pid-lag``)."""
        return self.algorithm in LAGRANGIAN_ALGORITHMS

    def make_multiplier(self) -> Any:
        """A fresh lambda of the Lagrangian learner (:mod:`agents.rl.lagrangian`)."""
        from agents.rl.lagrangian import LagrangeMultiplier, PIDLagrangeMultiplier

        if self.algorithm == "ppo-lag":
            return LagrangeMultiplier(self.cost_limit, lr=self.lambda_lr, init=self.lambda_init)
        return PIDLagrangeMultiplier(self.cost_limit, kp=self.pid_kp, ki=self.pid_ki,
                                     kd=self.pid_kd, init=self.lambda_init)

    def lagrangian_cost_terms(self) -> tuple[str, ...] | None:
        """The ``info["cost_terms"]`` the Lagrangian charges (None: ``info["cost"]``)."""
        if self.cost_terms != "auto":
            return tuple(self.cost_terms)
        return ("collision", "intervention") if self.shielded else None


#: Learners ``risknav train`` knows; shields (filter presets: "paper" is the proposed method);
#: which action an off-policy learner stores.
ALGORITHMS = ("ppo", "sac", "ppo-lag", "ppo-pid-lag")
#: The learners that constrain the episode cost with a Lagrange multiplier (PPO underneath).
LAGRANGIAN_ALGORITHMS = ("ppo-lag", "ppo-pid-lag")
SHIELDS = ("paper", "recommended")
LEARNER_ACTIONS = ("agent", "applied")


class GoalFeatures(gym.ObservationWrapper):
    """Observation wrapper applying :func:`agents.policies.goal_features` (PPO's input)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.diagonal = arena_diagonal(env)
        low, high = env.observation_space.low, env.observation_space.high
        n = low.shape[0] - 2
        self.observation_space = gym.spaces.Box(
            np.concatenate([low[:n], [-1.0, -1.0, 0.0, 0.0]]).astype(np.float32),
            np.concatenate([high[:n], np.ones(2 + EXTRA_FEATURES)]).astype(np.float32),
            dtype=np.float32,
        )

    def observation(self, observation: Any) -> Any:
        """The features of ``observation``."""
        return goal_features(observation, self.diagonal)


def _env_factory(
    settings: TrainSettings, calibration: CalibrationChoice, monitor_path: str | None
) -> Any:
    from stable_baselines3.common.monitor import Monitor

    def make() -> Any:
        # Unfiltered here: a shielded run filters all envs at once (_vec_env, ShieldedVecEnv).
        env = make_env(settings.config, "unfiltered", calibration)
        return GoalFeatures(Monitor(env, monitor_path, info_keywords=MONITOR_KEYWORDS))

    return make


def _vec_env(settings: TrainSettings, calibration: CalibrationChoice,
             monitor_paths: list[str | None], learner: bool = True) -> Any:
    """The training (or, ``learner=False``, evaluation) VecEnv; shielded: one batched filter.

    Only the learner's env ends episodes at large interventions (``intervention_done``).
    """
    from agents.rl.sb3_vec_env import FreshInfoDummyVecEnv

    venv = envs = FreshInfoDummyVecEnv([_env_factory(settings, calibration, p)
                                        for p in monitor_paths])
    if settings.shielded:
        from agents.evaluation.episodes import METHODS
        from agents.rl.sb3_shield import ShieldedVecEnv

        method = METHODS["proposed" if settings.shield == "paper" else "recommended"]
        venv = ShieldedVecEnv(venv, intervention_penalty=settings.intervention_penalty,
                              observe_filter=settings.observe_filter,
                              intervention_done=settings.intervention_done if learner else 0.0,
                              cost_intervention=settings.cost_intervention,
                              calibration_world=settings.calibration_world,
                              **method.filter_kwargs(),
                              **calibration.wrapper_kwargs(method.preset),
                              **({} if settings.fallback is None else
                                 {"fallback": settings.fallback}),
                              **_filter_weight(settings, "proposed"))
    if settings.residual == "go-to-goal":
        from agents.policies import GoToGoalPolicy
        from agents.rl.sb3_residual import ResidualVecEnv

        # Outermost: the shield certifies the sum (what the env executes), not the residual.
        venv = ResidualVecEnv(venv, GoToGoalPolicy.from_env(envs.envs[0]))
    if settings.lagrangian and learner:
        from agents.rl.sb3_lagrangian import LagrangianVecEnv

        # Outermost: the learner's reward is shaped; the Monitor files and the evaluation env
        # keep the env's own reward.
        venv = LagrangianVecEnv(venv, settings.make_multiplier(),
                                cost_terms=settings.lagrangian_cost_terms())
    return venv


def _filter_weight(settings: TrainSettings, method: str) -> dict[str, Any]:
    if method == "unfiltered":
        return {}
    return {"weight": np.diag([1.0, settings.qp_weight_omega])}


class _ProgressBar:
    """A tqdm bar over training timesteps (SB3's own bar needs ``rich``)."""

    def __new__(cls, total: int, enabled: bool) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback
        from tqdm.auto import tqdm

        class Bar(BaseCallback):
            def _on_training_start(self) -> None:
                self.bar = tqdm(total=total, unit="step", desc="train", disable=not enabled)

            def _on_step(self) -> bool:
                self.bar.update(self.training_env.num_envs)
                return True

            def _on_training_end(self) -> None:
                self.bar.close()

        return Bar()


def _make_model(settings: TrainSettings, venv: Any, tensorboard_log: str | None) -> Any:
    """The SB3 learner of ``settings`` (PPO, or SAC, storing the applied action if asked)."""
    common = {"seed": settings.seed, "device": settings.device, "verbose": 0,
              "tensorboard_log": tensorboard_log, "gamma": settings.gamma,
              "learning_rate": settings.learning_rate}
    if settings.algorithm != "sac":  # PPO, and PPO on the Lagrangian's shaped reward
        from stable_baselines3 import PPO

        return PPO("MlpPolicy", venv, n_steps=settings.n_steps, batch_size=settings.batch_size,
                   n_epochs=settings.n_epochs, ent_coef=settings.ent_coef,
                   policy_kwargs={"net_arch": list(settings.net_arch),
                                  "log_std_init": settings.log_std_init}, **common)
    from stable_baselines3 import SAC

    from agents.rl.sb3_shield import applied_action_algorithm

    cls = applied_action_algorithm(SAC) if settings.learner_action == "applied" else SAC
    return cls("MlpPolicy", venv, buffer_size=200_000, batch_size=256,
               learning_starts=min(5_000, max(settings.timesteps // 10, 100)),
               policy_kwargs={"net_arch": list(settings.net_arch)}, **common)


class _SafetyMetrics:
    """Per-episode success, collision, episode cost and intervention rate.

    Logged as TensorBoard scalars (``safety/*``, when a TensorBoard log is on) and kept as the
    rows of ``episodes.csv``.
    """

    def __new__(cls) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback

        class SafetyMetrics(BaseCallback):
            #: One row per finished training episode (written to ``episodes.csv``).
            rows: list[tuple[int, float, float, float, float]]

            def _on_training_start(self) -> None:
                self.rows = []

            def _on_step(self) -> bool:
                for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                    sf = info.get("safety_filter", {})
                    if not done or sf.get("learner_episode_end", False):
                        continue  # the env's episode goes on
                    self.rows.append((
                        self.num_timesteps, float(info.get("goal_reached", False)),
                        float(info.get("collision", False)),
                        float(info.get("episode_cost", info.get("cost", 0.0))),
                        float(sf.get("intervention_rate", float("nan"))),
                    ))
                    self.logger.record_mean("safety/success", float(info.get("goal_reached",
                                                                               False)))
                    self.logger.record_mean("safety/collision", float(info.get("collision",
                                                                                 False)))
                    ep = info.get("episode", {})
                    self.logger.record_mean("safety/episode_cost",
                                            float(info.get("episode_cost", info.get("cost", 0.0))))
                    if "intervention_rate" in sf:
                        self.logger.record_mean("safety/intervention_rate",
                                                float(sf["intervention_rate"]))
                    if "l" in ep:
                        self.logger.record_mean("safety/episode_length", float(ep["l"]))
                return True

        return SafetyMetrics()


def output_names(n_envs: int) -> list[str]:
    """Every file (and folder) :func:`train_ppo` writes into its output folder."""
    return ["model.zip", "best_model.zip", "policy.zip", "policy.json", "policy.npz",
            "episodes.csv", "monitor.csv", "evaluations.npz", "train.json", "tb",
            "lagrangian.csv",
            *(f"monitor_{i}.monitor.csv" for i in range(n_envs))]


def check_outputs(out: str | os.PathLike, n_envs: int, what: str = "--out") -> None:
    """Refuse a symlink planted at any output path of :func:`train_ppo` in ``out``.

    stable-baselines3 and TensorBoard open their files by name (they would write through a
    link); the files written here are replaced atomically instead.
    """
    from safety_filter.safe_io import refuse_symlinks

    refuse_symlinks(out, output_names(n_envs), what=what)


def train_ppo(
    settings: TrainSettings,
    out: str | os.PathLike,
    progress: bool = True,
    calibration: CalibrationChoice | None = None,
    extra_callbacks: list[Any] | None = None,
) -> Path:
    """Train ``settings.algorithm`` (PPO by default) and write the model and logs into ``out``.

    ``extra_callbacks``: more SB3 callbacks, run after the built-in ones (e.g. a study's own
    per-episode log); they see the outermost training env's ``infos``. Returns the model path.
    """
    import torch
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback

    torch.set_num_threads(1)
    from safety_filter.safe_io import atomic_output, write_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    check_outputs(out, settings.n_envs)
    cal = calibration or resolve_calibration()
    # Each env writes its own Monitor file (monitor_i.monitor.csv); they are merged at the end.
    venv = _vec_env(settings, cal, [str(out / f"monitor_{i}") for i in range(settings.n_envs)])
    venv.seed(settings.seed)
    callbacks: list[Any] = [_ProgressBar(settings.timesteps, progress)]
    if settings.eval_freq > 0:
        eval_env = _vec_env(settings, cal, [None], learner=False)
        eval_env.seed(settings.seed + 10_000)
        callbacks.append(
            EvalCallback(
                eval_env,
                n_eval_episodes=settings.eval_episodes,
                eval_freq=max(1, settings.eval_freq // settings.n_envs),
                log_path=str(out),
                best_model_save_path=str(out),
                deterministic=True,
                verbose=0,
            )
        )
    metrics = _SafetyMetrics()
    callbacks.append(metrics)
    dual = None
    if settings.lagrangian:
        from agents.rl.sb3_lagrangian import DualUpdateCallback

        dual = DualUpdateCallback(venv)
        callbacks.append(dual)
    callbacks.extend(extra_callbacks or [])
    model = _make_model(settings, venv, str(out / "tb") if settings.tensorboard else None)
    start = time.perf_counter()
    model.learn(total_timesteps=settings.timesteps, callback=CallbackList(callbacks))
    wall = time.perf_counter() - start
    path = out / "model.zip"
    model.save(str(path))
    with atomic_output(out / "episodes.csv") as fh:
        fh.write("timestep,success,collision,episode_cost,intervention_rate\n")
        fh.writelines(",".join(f"{v:g}" for v in row) + "\n" for row in metrics.rows)
    if dual is not None:
        with atomic_output(out / "lagrangian.csv") as fh:
            fh.write("timestep,episode_cost,lambda\n")
            fh.writelines(f"{t},{c!r},{lam!r}\n" for t, c, lam in dual.history)
    if settings.algorithm != "sac":
        save_for_shipping(model, out / "policy.zip")
        from agents.policies.policy_format import export_policy

        export_policy(
            model, out / "policy", env_config=settings.config,
            metadata={"timesteps": settings.timesteps, "seed": settings.seed,
                      "shielded": settings.shielded, "shield": settings.shield,
                      "intervention_penalty": settings.intervention_penalty,
                      "intervention_done": settings.intervention_done,
                      **({"learner": settings.algorithm, "cost_limit": settings.cost_limit}
                         if settings.lagrangian else {})},
            prior=settings.residual,
        )
    venv.close()
    _merge_monitors(out, settings.n_envs, str(out / "monitor.csv"))
    meta = {
        "settings": asdict(settings),
        "delta": cal.delta,
        "delta_source": cal.source,
        "wall_clock_s": wall,
        "steps_per_s": settings.timesteps / wall if wall > 0 else None,
    }
    meta["settings"]["config"] = str(settings.config)
    write_atomic(out / "train.json", json.dumps(meta, indent=2) + "\n")
    return path


def _train_job(job: tuple[dict[str, Any], str, float | None, bool]) -> tuple[int, Any]:
    """One seed's run (an engine job): train into ``folder`` or, packed, ship it back as a tar.

    ``pack`` (Ray): train into a temporary folder and return it as a gzipped tar archive, since
    a Ray worker may run on another machine than the one that wants the files.
    """
    raw, folder, delta, pack = job
    settings = TrainSettings(**raw)
    cal = resolve_calibration(delta=delta)
    if not pack:
        train_ppo(settings, folder, progress=False, calibration=cal)
        return settings.seed, folder
    import io
    import tarfile
    import tempfile

    with tempfile.TemporaryDirectory(prefix="risknav-train-") as tmp:
        train_ppo(settings, tmp, progress=False, calibration=cal)
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            tar.add(tmp, arcname=".")
        return settings.seed, buf.getvalue()


def _unpack(archive: bytes, folder: Path) -> None:
    import io
    import tarfile

    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4: refuse links and odd paths
            tar.extractall(folder, filter="data")
        else:  # pragma: no cover - our own archive, made by _train_job
            tar.extractall(folder)


def train_seeds(
    settings: TrainSettings,
    seeds: list[int],
    folders: list[str | os.PathLike],
    spec: Any = None,
    delta: float | None = None,
    progress: bool = True,
) -> list[Path]:
    """Train ``settings`` once per seed (``folders[i]`` for ``seeds[i]``) on an engine.

    Each seed is one job (:mod:`agents.evaluation.engine`): in this process one after the other, in
    a local process pool, or one Ray task each; a run writes the same files as
    :func:`train_ppo`. Ray runs train into a temporary folder on their worker and send it back,
    so the folders appear here even when the workers are other machines. Returns the model
    paths, in the order of ``seeds``.
    """
    from tqdm.auto import tqdm

    from agents.evaluation.engine import EngineSpec, run_jobs

    spec = spec or EngineSpec()
    jobs = [(asdict(replace(settings, seed=s)), str(f), delta, spec.name == "ray")
            for s, f in zip(seeds, folders, strict=True)]
    bar = tqdm(total=len(jobs), desc="train seeds", unit="seed", disable=not progress)
    try:
        for i, (_, payload) in run_jobs(_train_job, jobs, replace(spec, chunk_size=1)):
            if isinstance(payload, bytes):
                _unpack(payload, Path(folders[i]))
            bar.update()
    finally:
        bar.close()
    return [Path(f) / "model.zip" for f in folders]


def save_for_shipping(model: Any, path: str | os.PathLike) -> Path:
    """Save ``model`` without its optimizer moments (a third of the size; enough to predict).

    The Adam state is replaced by a fresh one for the save only, so the saved policy can still
    be loaded, evaluated and trained further (from fresh moments).
    """
    optimizer = model.policy.optimizer
    model.policy.optimizer = type(optimizer)(model.policy.parameters(), **optimizer.defaults)
    try:
        model.save(str(path))
    finally:
        model.policy.optimizer = optimizer
    return Path(path)


def _merge_monitors(out: Path, n_envs: int, merged: str) -> None:
    """Merge ``monitor_i.monitor.csv`` into one ``monitor.csv`` ordered by wall time ``t``."""
    header = None
    rows: list[tuple[float, int, str]] = []
    for i in range(n_envs):
        path = out / f"monitor_{i}.monitor.csv"
        if not path.exists():
            continue
        lines = path.read_text().splitlines()
        header = lines[:2]
        cols = lines[1].split(",")
        t_col = cols.index("t")
        for line in lines[2:]:
            rows.append((float(line.split(",")[t_col]), i, line))
        path.unlink()
    if header is None:
        return
    rows.sort()
    text = "\n".join(header + [line for _, _, line in rows])
    from safety_filter.safe_io import write_atomic

    write_atomic(merged, text + "\n")


def read_monitor(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a ``monitor.csv`` into arrays ``r``, ``l``, ``t``, ``collision``, ``goal_reached``."""
    from safety_filter.safe_io import read_text

    lines = read_text(path, what=f"monitor file {str(path)!r}", max_bytes=512 * 2**20).splitlines()
    cols = lines[1].split(",")
    data: dict[str, list[float]] = {c: [] for c in cols}
    for line in lines[2:]:
        for c, v in zip(cols, line.split(","), strict=True):
            data[c].append(1.0 if v == "True" else 0.0 if v == "False" else float(v))
    return {c: np.asarray(v) for c, v in data.items()}


def plot_runs(runs: dict[str, str | os.PathLike], out: str | os.PathLike, window: int = 50) -> Path:
    """Training curves (return, collisions, goals per episode) of run folders, as one PNG.

    Example: ``plot_runs({"shielded": "runs/shielded", "unshielded": "runs/plain"}, "c.png")``.
    """
    from agents.evaluation.figures import plot_training_curves

    monitors = {name: read_monitor(Path(d) / "monitor.csv") for name, d in runs.items()}
    return plot_training_curves(monitors, out, window=window)


__all__ = [
    "MONITOR_KEYWORDS",
    "GoalFeatures",
    "TrainSettings",
    "plot_runs",
    "read_monitor",
    "save_for_shipping",
    "train_ppo",
    "train_seeds",
]
