"""A policy file format that loads without unpickling: a JSON spec plus an ``.npz`` of weights.

A stable-baselines3 ``.zip`` is a pickle (``data`` holds cloudpickled objects, ``policy.pth`` a
torch pickle): loading a crafted one runs its code. An exported policy is two files with the same
stem, written by :func:`export_policy` and read by :func:`load_safe_policy`:

``NAME.json``, the spec (format version 1)::

    {
      "format": "risknav-policy",
      "format_version": 1,
      "weights": {"file": "NAME.npz", "sha256": "<hex digest of NAME.npz>"},
      "observation": {"size": 362, "preprocessing": "goal_features", "goal_near_scale": 5.0},
      "network": {"input_size": 364, "hidden_sizes": [64, 64], "activation": "tanh",
                  "output_size": 2},
      "action": {"squash": "clip", "low": [-1.0, -1.0], "high": [1.0, 1.0]},
      "distribution": "diag_gaussian",
      "prior": {"law": "go-to-goal", "k_omega": 1.0, "k_p": 1.0},
      "training": {...}
    }

- ``observation.size``: entries of the env's observation. ``preprocessing`` is
  ``"goal_features"`` (:func:`agents.policies.goal_features`, what ``agents.rl.training`` trains
  on: ``input_size = size + 2``; ``goal_near_scale`` in metres) or ``"none"`` (raw observations).
- ``network``: the actor, ``x -> act(W_0 x + b_0) -> ... -> W_L h + b_L`` (``activation``:
  ``"tanh"`` or ``"relu"``), the output being the mean action (SB3's deterministic action).
- ``action.squash``: ``"clip"`` (SB3's default: the mean clipped to ``[low, high]``) or
  ``"tanh"`` (SB3's ``squash_output``: ``tanh``, then rescaled from ``[-1, 1]`` to
  ``[low, high]``).
- ``distribution``: ``"diag_gaussian"`` (``log_std`` is stored; ``deterministic=False`` samples
  ``mean + exp(log_std) * N(0, 1)`` before the squash) or ``"none"`` (deterministic only).
- ``prior`` (optional): the network is a residual on a nominal law: the action is
  ``clip(law(obs) + network action, -1, 1)``, the law being the go-to-goal law
  (:class:`agents.policies.GoToGoalPolicy` with these gains and the env's scales). Absent: no
  prior (what every policy before it had).
- ``training``: free-form and informational, never checked on load: the algorithm, the
  stable-baselines3 version, the source file and its SHA-256, and the training env config as
  given (``env_config``) with :func:`env_config_sha256` of it.

``NAME.npz`` (a zip of ``.npy`` members, parsed member by member without ``np.load`` or pickles)
holds exactly the arrays
``weight_i`` (``(out, in)``, torch's layout) and ``bias_i`` (``(out,)``) for ``i = 0 .. L`` (``L``
= number of hidden layers; layer ``L`` is the action layer), plus ``log_std`` (``(output_size,)``)
when ``distribution`` is ``"diag_gaussian"``; float32 or float64, all finite. Every shape and
dtype is checked against the spec from the ``.npy`` headers before any data is read (and each
member's declared uncompressed size and data size before anything is allocated: no crafted
header or decompression bomb makes the loader allocate more than the spec's arrays), and the
archive's SHA-256 against the spec, so a spec and weights that do not belong together are
rejected. Both files are read as regular files only (:mod:`safety_filter.safe_io`); the spec
may not repeat a key. Inference is plain numpy: loading needs neither torch nor
stable-baselines3 (exporting does, since it reads an SB3 model).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import sys
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.policies.go_to_goal import GoToGoalConfig, GoToGoalPolicy, Policy
from agents.policies.learned import (
    EXTRA_FEATURES,
    GOAL_NEAR_SCALE,
    POLICY_NAMES,
    PRIORS,
    SAFE_POLICY_SUFFIXES,
    SHIPPED_PPO,
    PPOPolicy,
    ResidualPolicy,
    arena_diagonal,
    goal_features,
)
from safety_filter.safe_io import load_json, read_regular_bytes, write_atomic

#: Value of the spec's ``format`` key.
FORMAT_NAME = "risknav-policy"
#: The spec version this module writes and reads.
FORMAT_VERSION = 1
#: Observation transforms a spec may name (see :func:`agents.policies.goal_features`).
PREPROCESSING = ("goal_features", "none")
#: Hidden-layer activations a spec may name.
ACTIVATIONS = ("tanh", "relu")
#: Action squashes a spec may name.
SQUASHES = ("clip", "tanh")
#: Action distributions a spec may name.
DISTRIBUTIONS = ("diag_gaussian", "none")
#: Upper bound on the network's parameter count (a spec declaring more is rejected before any
#: array is read: a crafted file must not make the loader allocate gigabytes).
MAX_PARAMETERS = 10_000_000
#: Upper bound on the spec's size in bytes (it is a few hundred bytes; ``training`` is free-form).
MAX_SPEC_BYTES = 1_000_000
#: Allowance per array, in the weights' size caps, for its ``.npy`` header (numpy writes 128
#: bytes; numpy refuses headers over 10,000 bytes).
MAX_NPY_HEADER = 4096
#: Largest action difference :func:`export_policy` accepts between SB3 and the exported arrays.
#: torch runs in float32: on observations drawn over the whole observation box its rounding
#: reached 2.8e-5 for the unshielded run's policy (4e-7 for the shipped one), while a layer the
#: format does not describe changes actions by 1e-1 and more.
EXPORT_TOLERANCE = 1e-4

_SECTIONS = {
    "weights": ("file", "sha256"),
    "observation": ("size", "preprocessing", "goal_near_scale"),
    "network": ("input_size", "hidden_sizes", "activation", "output_size"),
    "action": ("squash", "low", "high"),
}
_TOP_KEYS = ("format", "format_version", *_SECTIONS, "distribution", "prior", "training")
_PRIOR_KEYS = ("law", "k_omega", "k_p")
_ACTIVATION_FNS = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}


def env_config_sha256(config: Any) -> str:
    """SHA-256 of a resolved env config: of ``json.dumps(to_dict(), sort_keys=True)``, compact.

    Args:
        config: anything :func:`risk_nav_env.load_env_config` accepts.
    """
    from risk_nav_env import load_env_config

    text = json.dumps(load_env_config(config).to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def unpickle_warning(path: str | os.PathLike) -> str:
    """The one-line warning printed when an SB3 ``.zip`` is loaded."""
    return (
        f"warning: loading {str(path)!r} with stable-baselines3 unpickles it, which can run "
        "arbitrary code: load only .zip files you trust (`risknav export-policy` converts one "
        "to the safe .json + .npz format)"
    )


def load_sb3_zip(path: str | os.PathLike, device: str = "cpu") -> Any:
    """Load an SB3 PPO ``.zip``. UNSAFE on untrusted files: it unpickles (warns on stderr).

    Raises:
        ValueError: ``path`` is missing, a directory or not a ``.zip``.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"policy file {str(path)!r} is a directory, not a stable-baselines3 .zip")
    if not path.is_file():
        raise ValueError(f"policy file {str(path)!r} does not exist")
    if path.suffix.lower() != ".zip":
        raise ValueError(f"policy file {str(path)!r} is not a stable-baselines3 .zip")
    from stable_baselines3 import PPO

    print(unpickle_warning(path), file=sys.stderr)
    return PPO.load(str(path), device=device)


def _spec_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    """``(NAME.json, NAME.npz)`` for ``NAME``, ``NAME.json`` or ``NAME.npz``."""
    path = Path(path)
    base = path.with_suffix("") if path.suffix.lower() in (".json", ".npz") else path
    return base.with_name(base.name + ".json"), base.with_name(base.name + ".npz")


# --- export ----------------------------------------------------------------------------------


def _activation_name(module: Any) -> str:
    from torch import nn

    for name, cls in (("tanh", nn.Tanh), ("relu", nn.ReLU)):
        if type(module) is cls:
            return name
    raise ValueError(
        f"unsupported activation {type(module).__name__} (the safe format supports {ACTIVATIONS})"
    )


def _actor_arrays(model: Any) -> tuple[list[NDArray[Any]], str, str, str, NDArray[Any] | None]:
    """The actor's layers ``[W_0, b_0, ...]``, activation, squash, distribution and log_std."""
    from gymnasium import spaces
    from stable_baselines3.common.distributions import (
        DiagGaussianDistribution,
        StateDependentNoiseDistribution,
    )
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from torch import nn

    policy = getattr(model, "policy", model)
    if not isinstance(policy, ActorCriticPolicy):
        raise ValueError(
            f"only SB3 ActorCriticPolicy (PPO/A2C MlpPolicy) models can be exported, got "
            f"{type(policy).__name__}"
        )
    obs_space, act_space = policy.observation_space, policy.action_space
    if not (isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1):
        raise ValueError(f"the observation space must be a 1-D Box, got {obs_space}")
    if not (isinstance(act_space, spaces.Box) and len(act_space.shape) == 1):
        raise ValueError(f"the action space must be a 1-D Box, got {act_space}")
    extractor = getattr(policy, "pi_features_extractor", policy.features_extractor)
    if type(extractor) is not FlattenExtractor:
        raise ValueError(
            f"unsupported features extractor {type(extractor).__name__} (only FlattenExtractor)"
        )
    arrays: list[NDArray[Any]] = []
    activations: set[str] = set()
    expect_linear = True
    for module in policy.mlp_extractor.policy_net:
        if expect_linear != isinstance(module, nn.Linear):
            raise ValueError("the actor must alternate Linear layers and activations")
        if isinstance(module, nn.Linear):
            arrays += [_numpy(module.weight), _numpy(module.bias)]
        else:
            activations.add(_activation_name(module))
        expect_linear = not expect_linear
    if not expect_linear:
        raise ValueError("the actor's last hidden Linear layer has no activation")
    if len(activations) > 1:
        raise ValueError(f"the actor mixes activations {sorted(activations)}")
    activation = activations.pop() if activations else "tanh"
    if not isinstance(policy.action_net, nn.Linear):
        raise ValueError("the action head must be one Linear layer")
    arrays += [_numpy(policy.action_net.weight), _numpy(policy.action_net.bias)]
    dist = policy.action_dist
    if isinstance(dist, DiagGaussianDistribution) and not policy.squash_output:
        return arrays, activation, "clip", "diag_gaussian", _numpy(policy.log_std)
    if isinstance(dist, StateDependentNoiseDistribution):  # gSDE: the mode is the mean
        return arrays, activation, "tanh" if policy.squash_output else "clip", "none", None
    raise ValueError(f"unsupported action distribution {type(dist).__name__}")


def _numpy(tensor: Any) -> NDArray[Any]:
    return tensor.detach().cpu().numpy().copy()


def _npz_bytes(arrays: Mapping[str, NDArray[Any]]) -> bytes:
    """``np.savez`` with fixed timestamps, so the same weights give the same bytes (and hash)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def export_policy(
    sb3_model_or_path: Any,
    out_path: str | os.PathLike,
    *,
    preprocessing: str = "goal_features",
    env_config: Any = None,
    metadata: Mapping[str, Any] | None = None,
    prior: str = "none",
) -> Path:
    """Write an SB3 model's actor as ``OUT.json`` + ``OUT.npz`` (the safe format, module doc).

    The export is checked: SB3's deterministic actions and the exported arrays' must agree within
    :data:`EXPORT_TOLERANCE` on 64 observations drawn from the model's observation space.

    Args:
        sb3_model_or_path: an SB3 PPO model (or its policy), or a path to its ``.zip``. A path is
            loaded with ``PPO.load``, which unpickles: trusted files only.
        out_path: ``OUT``, ``OUT.json`` or ``OUT.npz``; both files are written.
        preprocessing: the observation transform the model was trained behind:
            ``"goal_features"`` (every model ``agents.rl.training`` makes) or ``"none"``.
        env_config: the training env config (preset, YAML path, dict), recorded with its
            :func:`env_config_sha256` under ``training`` (informational).
        metadata: more JSON-serialisable entries for ``training``.
        prior: ``"none"`` or ``"go-to-goal"``: the model is a residual on the go-to-goal law
            (default gains; ``risknav train --residual``), recorded as the spec's ``prior``.

    Returns:
        The path of the JSON spec.

    Raises:
        ValueError: an unsupported model (the message says what), a bad ``preprocessing`` or
            ``out_path``, or an export that does not reproduce the model's actions.
    """
    import stable_baselines3

    if preprocessing not in PREPROCESSING:
        raise ValueError(f"preprocessing must be one of {PREPROCESSING}, got {preprocessing!r}")
    if prior not in PRIORS:
        raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
    spec_path, weights_path = _spec_paths(out_path)
    if Path(out_path).is_dir():  # OUT would write OUT.json and OUT.npz beside the folder
        raise ValueError(f"output {str(out_path)!r} is a directory; give a file name (OUT "
                         "writes OUT.json and OUT.npz)")
    for p in (spec_path, weights_path):
        if p.is_dir():
            raise ValueError(f"output {str(p)!r} is a directory; give a file name")
    training: dict[str, Any] = {"algorithm": "PPO", "sb3_version": stable_baselines3.__version__}
    if isinstance(sb3_model_or_path, (str, os.PathLike)):
        source = Path(sb3_model_or_path)
        model = load_sb3_zip(source)
        training["source"] = source.name
        training["source_sha256"] = hashlib.sha256(source.read_bytes()).hexdigest()
    else:
        model = sb3_model_or_path
    if env_config is not None:
        training["env_config"] = (
            dict(env_config) if isinstance(env_config, Mapping)
            else env_config.to_dict() if hasattr(env_config, "to_dict") else str(env_config)
        )
        training["env_config_sha256"] = env_config_sha256(env_config)
    training.update(metadata or {})

    layers, activation, squash, distribution, log_std = _actor_arrays(model)
    policy = getattr(model, "policy", model)
    n_in = int(policy.observation_space.shape[0])
    n_env = n_in - EXTRA_FEATURES if preprocessing == "goal_features" else n_in
    if n_env < 2:
        raise ValueError(f"a model with {n_in} inputs cannot take {preprocessing!r} features")
    arrays = {}
    for i in range(len(layers) // 2):
        arrays[f"weight_{i}"], arrays[f"bias_{i}"] = layers[2 * i], layers[2 * i + 1]
    if log_std is not None:
        arrays["log_std"] = log_std
    observation: dict[str, Any] = {"size": n_env, "preprocessing": preprocessing}
    if preprocessing == "goal_features":
        observation["goal_near_scale"] = GOAL_NEAR_SCALE
    spec: dict[str, Any] = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "weights": {"file": weights_path.name, "sha256": ""},
        "observation": observation,
        "network": {
            "input_size": n_in,
            "hidden_sizes": [int(w.shape[0]) for w in layers[0:-2:2]],
            "activation": activation,
            "output_size": int(layers[-2].shape[0]),
        },
        "action": {
            "squash": squash,
            "low": [float(v) for v in policy.action_space.low],
            "high": [float(v) for v in policy.action_space.high],
        },
        "distribution": distribution,
        "training": training,
    }
    if prior == "go-to-goal":
        gains = GoToGoalConfig()
        spec["prior"] = {"law": prior, "k_omega": gains.k_omega, "k_p": gains.k_p}
    safe = SafePolicy(_check_spec(spec, spec_path, check_hash=False), arrays, None)
    _check_export(policy, safe)

    spec_path.parent.mkdir(parents=True, exist_ok=True)
    data = _npz_bytes(arrays)
    spec["weights"]["sha256"] = hashlib.sha256(data).hexdigest()
    try:
        text = json.dumps(spec, indent=2, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"metadata must be JSON-serialisable and finite: {exc}") from None
    # Temporary files beside the targets, renamed onto them: a symlink planted at OUT.json or
    # OUT.npz is replaced, never written through.
    write_atomic(weights_path, data, what=f"output {str(weights_path)!r}")
    write_atomic(spec_path, text + "\n", what=f"output {str(spec_path)!r}")
    return spec_path


def _check_export(policy: Any, safe: SafePolicy) -> None:
    space = policy.observation_space
    rng = np.random.default_rng(0)
    low = np.where(np.isfinite(space.low), space.low, -10.0)
    high = np.where(np.isfinite(space.high), space.high, 10.0)
    feats = rng.uniform(low, high, size=(64, space.shape[0])).astype(np.float32)
    expected, _ = policy.predict(feats, deterministic=True)
    diff = float(np.max(np.abs(safe.actions_from_features(feats) - expected)))
    if not diff <= EXPORT_TOLERANCE:
        raise ValueError(
            f"the exported policy does not reproduce the model (max action difference {diff:.2e}"
            f" > {EXPORT_TOLERANCE}): an architecture the safe format does not describe?"
        )


# --- load ------------------------------------------------------------------------------------


def _field(spec: Mapping[str, Any], key: str, where: str, path: Path) -> Any:
    if key not in spec:
        raise ValueError(f"policy spec {str(path)!r}: missing field {where}{key!r}")
    return spec[key]


def _positive_int(value: Any, field: str, path: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"policy spec {str(path)!r}: {field} must be a positive integer, "
                         f"got {value!r}")
    return value


def _choice(value: Any, choices: tuple[str, ...], field: str, path: Path) -> str:
    if value not in choices:
        raise ValueError(f"policy spec {str(path)!r}: {field} must be one of {choices}, "
                         f"got {value!r}")
    return str(value)


def _finite_list(value: Any, n: int, field: str, path: Path) -> NDArray[np.float32]:
    ok = isinstance(value, list) and len(value) == n and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        for v in value
    )
    if not ok:
        raise ValueError(f"policy spec {str(path)!r}: {field} must be a list of {n} finite "
                         f"numbers, got {value!r}")
    return np.asarray(value, dtype=np.float32)


def _check_spec(raw: Any, path: Path, check_hash: bool = True) -> dict[str, Any]:
    """Validate a parsed spec; return it normalised (sizes as ints, bounds as arrays)."""
    if not isinstance(raw, dict):
        raise ValueError(f"policy spec {str(path)!r} must hold a JSON object")
    fmt = _field(raw, "format", "", path)
    if fmt != FORMAT_NAME:
        raise ValueError(f"policy spec {str(path)!r}: format must be {FORMAT_NAME!r}, got {fmt!r}")
    version = _field(raw, "format_version", "", path)
    if type(version) is not int or version != FORMAT_VERSION:
        raise ValueError(f"policy spec {str(path)!r}: format_version {version!r} is not supported "
                         f"(this risknav reads version {FORMAT_VERSION})")
    unknown = sorted(set(raw) - set(_TOP_KEYS))
    if unknown:
        raise ValueError(f"policy spec {str(path)!r}: unknown field(s) {unknown}")
    for section, keys in _SECTIONS.items():
        value = _field(raw, section, "", path)
        if not isinstance(value, dict):
            raise ValueError(f"policy spec {str(path)!r}: {section} must be a JSON object")
        unknown = sorted(set(value) - set(keys))
        if unknown:
            raise ValueError(f"policy spec {str(path)!r}: unknown field(s) {unknown} in {section}")
    w, obs, net, act = raw["weights"], raw["observation"], raw["network"], raw["action"]
    weights_file = _field(w, "file", "weights.", path)
    if (not isinstance(weights_file, str) or Path(weights_file).name != weights_file
            or not weights_file.endswith(".npz") or "\\" in weights_file):
        raise ValueError(f"policy spec {str(path)!r}: weights.file must be the name of an .npz "
                         f"beside the spec (no directories), got {weights_file!r}")
    sha = _field(w, "sha256", "weights.", path)
    if check_hash and not (isinstance(sha, str) and len(sha) == 64):
        raise ValueError(f"policy spec {str(path)!r}: weights.sha256 must be a SHA-256 hex "
                         f"digest, got {sha!r}")
    pre = _choice(_field(obs, "preprocessing", "observation.", path), PREPROCESSING,
                  "observation.preprocessing", path)
    size = _positive_int(_field(obs, "size", "observation.", path), "observation.size", path)
    near = None
    if pre == "goal_features":
        near = _field(obs, "goal_near_scale", "observation.", path)
        if (isinstance(near, bool) or not isinstance(near, (int, float))
                or not (math.isfinite(near) and near > 0)):
            raise ValueError(f"policy spec {str(path)!r}: observation.goal_near_scale must be "
                             f"finite and positive, got {near!r}")
        if size < 2:
            raise ValueError(f"policy spec {str(path)!r}: observation.size must be >= 2 (the "
                             f"goal) for goal_features, got {size}")
    n_in = _positive_int(_field(net, "input_size", "network.", path), "network.input_size", path)
    expected_in = size + EXTRA_FEATURES if pre == "goal_features" else size
    if n_in != expected_in:
        raise ValueError(f"policy spec {str(path)!r}: network.input_size {n_in} does not fit "
                         f"observation.size {size} with preprocessing {pre!r} ({expected_in})")
    hidden = _field(net, "hidden_sizes", "network.", path)
    if not isinstance(hidden, list):
        raise ValueError(f"policy spec {str(path)!r}: network.hidden_sizes must be a list")
    hidden = [_positive_int(h, "network.hidden_sizes[]", path) for h in hidden]
    activation = _choice(_field(net, "activation", "network.", path), ACTIVATIONS,
                         "network.activation", path)
    n_out = _positive_int(_field(net, "output_size", "network.", path), "network.output_size",
                          path)
    sizes = [n_in, *hidden, n_out]
    n_params = sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    if n_params > MAX_PARAMETERS:
        raise ValueError(f"policy spec {str(path)!r}: network has {n_params} parameters, more "
                         f"than the limit {MAX_PARAMETERS}")
    squash = _choice(_field(act, "squash", "action.", path), SQUASHES, "action.squash", path)
    low = _finite_list(_field(act, "low", "action.", path), n_out, "action.low", path)
    high = _finite_list(_field(act, "high", "action.", path), n_out, "action.high", path)
    if not np.all(low < high):
        raise ValueError(f"policy spec {str(path)!r}: action.low must be below action.high")
    distribution = _choice(_field(raw, "distribution", "", path), DISTRIBUTIONS, "distribution",
                           path)
    prior = _check_prior(raw.get("prior"), path)
    training = raw.get("training", {})
    if not isinstance(training, dict):
        raise ValueError(f"policy spec {str(path)!r}: training must be a JSON object")
    shapes = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        shapes[f"weight_{i}"], shapes[f"bias_{i}"] = (b, a), (b,)
    if distribution == "diag_gaussian":
        shapes["log_std"] = (n_out,)
    return {
        "path": path, "weights_file": weights_file, "sha256": sha, "preprocessing": pre,
        "size": size, "goal_near_scale": near, "sizes": sizes, "activation": activation,
        "squash": squash, "low": low, "high": high, "distribution": distribution,
        "training": training, "shapes": shapes, "prior": prior,
    }


def _check_prior(raw: Any, path: Path) -> GoToGoalConfig | None:
    """The spec's optional ``prior``: the go-to-goal gains, or None without one."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ValueError(f"policy spec {str(path)!r}: prior must be a JSON object")
    unknown = sorted(set(raw) - set(_PRIOR_KEYS))
    if unknown:
        raise ValueError(f"policy spec {str(path)!r}: unknown field(s) {unknown} in prior")
    _choice(_field(raw, "law", "prior.", path), PRIORS[1:], "prior.law", path)
    gains = []
    for key in ("k_omega", "k_p"):
        value = _field(raw, key, "prior.", path)
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)):
            raise ValueError(f"policy spec {str(path)!r}: prior.{key} must be finite and "
                             f"positive, got {value!r}")
        gains.append(float(value))
    return GoToGoalConfig(k_omega=gains[0], k_p=gains[1])


def _read_spec(spec_path: Path) -> dict[str, Any]:
    # A regular file of at most MAX_SPEC_BYTES, valid JSON without NaN / Infinity, a key at
    # most once per object, nested at most MAX_DEPTH deep.
    raw = load_json(spec_path, what=f"policy spec {str(spec_path)!r}", max_bytes=MAX_SPEC_BYTES)
    return _check_spec(raw, spec_path)


def _read_npy_header(fp: Any) -> tuple[tuple[int, ...], np.dtype[Any], bool]:
    """The ``.npy`` header of the stream ``fp``: shape, dtype and Fortran order.

    numpy caps the header at 10,000 bytes; the member it is read from is capped before.
    """
    version = np.lib.format.read_magic(fp)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
    else:
        raise ValueError(f".npy version {version} is not supported")
    return tuple(int(n) for n in shape), dtype, bool(fortran)


def _read_member(zf: zipfile.ZipFile, key: str, shape: tuple[int, ...], name: str
                 ) -> NDArray[Any]:
    """Array ``key`` of the archive, every size checked before anything is allocated.

    The member's declared uncompressed size (the zip directory) must fit the spec's array
    (float64 and a header of at most :data:`MAX_NPY_HEADER` bytes) before it is opened, so no
    decompression bomb is inflated; its ``.npy`` header must declare the spec's shape and a
    float dtype, and its data bytes must be exactly ``prod(shape) * itemsize``.
    """
    where = f"policy weights {name!r}: array {key!r}"
    info = zf.getinfo(f"{key}.npy")
    cap = 8 * math.prod(shape) + MAX_NPY_HEADER
    if info.file_size > cap:
        raise ValueError(f"{where} declares {info.file_size} bytes, more than its spec shape "
                         f"{shape} can take ({cap} bytes)")
    try:
        with zf.open(info) as fp:
            got, dtype, fortran = _read_npy_header(fp)
            if got != shape:
                raise ValueError(f"{where} has shape {got}, the spec needs {shape}")
            if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
                raise ValueError(f"{where} has dtype {dtype}, expected float32 or float64")
            nbytes = math.prod(got) * dtype.itemsize
            if info.file_size - fp.tell() != nbytes:
                raise ValueError(f"{where} holds {info.file_size - fp.tell()} data bytes; its "
                                 f"header declares {nbytes}")
            raw = fp.read(nbytes)
    except (OSError, EOFError, zipfile.BadZipFile, NotImplementedError,
            RuntimeError) as exc:  # a CRC error, an unsupported compression, encryption
        raise ValueError(f"{where}: {exc}") from None
    except ValueError as exc:
        text = str(exc)
        raise ValueError(text if text.startswith(where) else f"{where}: {text}") from None
    if len(raw) != nbytes:
        raise ValueError(f"{where} is truncated ({len(raw)} of {nbytes} bytes)")
    array = np.frombuffer(raw, dtype=dtype).reshape(shape, order="F" if fortran else "C")
    return np.array(array)  # owns its data, writable


def _read_weights(spec: dict[str, Any], weights_path: Path) -> dict[str, NDArray[np.float64]]:
    """The spec's arrays from ``weights_path``: hash, names, header shapes/dtypes, finiteness."""
    name = str(weights_path)
    if weights_path.is_dir():
        raise ValueError(f"policy weights {name!r} is a directory, not an .npz file")
    if not weights_path.exists():
        raise ValueError(f"policy weights {name!r} (weights.file of {str(spec['path'])!r}) does "
                         "not exist")
    shapes = spec["shapes"]
    # float64 data plus generous per-array zip and .npy headers: more is not these arrays.
    limit = sum(8 * math.prod(s) + MAX_NPY_HEADER for s in shapes.values()) + 65536
    if weights_path.stat().st_size > limit:
        raise ValueError(f"policy weights {name!r} is larger than the spec's arrays can be "
                         f"({limit} bytes)")
    # Hash and parse the same bytes: a regular file (no FIFO, no device), at most ``limit``.
    data = read_regular_bytes(weights_path, what=f"policy weights {name!r}", max_bytes=limit)
    digest = hashlib.sha256(data).hexdigest()
    if digest != spec["sha256"]:
        raise ValueError(f"policy weights {name!r}: SHA-256 {digest} does not match weights.sha256"
                         f" {spec['sha256']} of {str(spec['path'])!r}")
    if data[:6] == b"\x93NUMPY":
        raise ValueError(f"policy weights {name!r} is a single .npy array, not an .npz archive")
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"policy weights {name!r} is not a readable .npz: {exc}") from None
    with zf:
        names = zf.namelist()
        if len(names) != len(set(names)):
            raise ValueError(f"policy weights {name!r}: an array name appears twice in the "
                             "archive")
        members = set(names)
        expected = {f"{k}.npy" for k in shapes}
        if members != expected:
            missing = sorted(m[:-4] for m in expected - members)
            extra = sorted(members - expected)
            raise ValueError(f"policy weights {name!r}: arrays do not match the spec (missing "
                             f"{missing}, unexpected {extra})")
        arrays = {}
        for key, shape in shapes.items():
            array = _read_member(zf, key, tuple(shape), name)
            if not np.all(np.isfinite(array)):
                raise ValueError(f"policy weights {name!r}: array {key!r} has non-finite values")
            arrays[key] = array
    return arrays


class SafePolicy:
    """An exported actor in plain numpy, with SB3's ``predict`` on the env's raw observations.

    Deterministic actions equal ``PPOPolicy(model).predict(obs, deterministic=True)`` of the SB3
    model it came from (to float32 rounding). Build it with :func:`load_safe_policy`.

    Args:
        spec: a validated spec (from ``_check_spec``).
        arrays: the spec's arrays.
        diagonal: the env's arena diagonal (m), for ``goal_features``; None: unknown (only
            :meth:`actions_from_features` works).
        seed: seeds the sampling of ``predict(..., deterministic=False)``.
    """

    def __init__(
        self,
        spec: dict[str, Any],
        arrays: Mapping[str, NDArray[Any]],
        diagonal: float | None,
        seed: int | None = None,
    ) -> None:
        self.spec = spec
        self.arena_diagonal = diagonal
        n_layers = len(spec["sizes"]) - 1
        # Computed in float64 and rounded once: closer to torch's float32 than float32 numpy.
        self._layers = [
            (np.asarray(arrays[f"weight_{i}"], dtype=np.float64).T.copy(),
             np.asarray(arrays[f"bias_{i}"], dtype=np.float64))
            for i in range(n_layers)
        ]
        log_std = arrays.get("log_std")
        self._std = None if log_std is None else np.exp(np.asarray(log_std, dtype=np.float64))
        self._activation = _ACTIVATION_FNS[spec["activation"]]
        self._rng = np.random.default_rng(seed)

    def reseed(self, seed: Any) -> None:
        """Restart the sampling of ``predict(..., deterministic=False)`` from ``seed``."""
        self._rng = np.random.default_rng(seed)

    @property
    def observation_size(self) -> int:
        """Entries of the env observation the policy takes."""
        return int(self.spec["size"])

    def _mean(self, feats: NDArray[Any]) -> NDArray[np.float64]:
        h = np.asarray(feats, dtype=np.float64)
        for weight_t, bias in self._layers[:-1]:
            h = self._activation(h @ weight_t + bias)
        weight_t, bias = self._layers[-1]
        return h @ weight_t + bias

    def _squash(self, raw: NDArray[np.float64]) -> NDArray[np.float32]:
        low, high = self.spec["low"], self.spec["high"]
        if self.spec["squash"] == "tanh":
            out = low + 0.5 * (np.tanh(raw) + 1.0) * (high - low)
        else:
            out = np.clip(raw, low, high)
        return np.asarray(out, dtype=np.float32)

    def actions_from_features(
        self, feats: Any, deterministic: bool = True
    ) -> NDArray[np.float32]:
        """Actions ``(n, output_size)`` for network inputs ``(n, input_size)`` (no preprocessing).

        Raises:
            ValueError: ``deterministic=False`` for a spec without a sampling distribution.
        """
        raw = self._mean(feats)
        if not deterministic:
            if self._std is None:
                raise ValueError(f"policy {str(self.spec['path'])!r} has no sampling "
                                 "distribution (distribution: none); use deterministic actions")
            raw = raw + self._std * self._rng.standard_normal(raw.shape)
        return self._squash(raw)

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[NDArray[np.float32], Any]:
        """SB3's ``predict``: actions ``(output_size,)`` or ``(n, output_size)``, and ``state``.

        Raises:
            ValueError: an observation that is not ``(size,)`` or ``(n, size)``.
        """
        obs = np.asarray(observation, dtype=np.float32)
        n = self.observation_size
        if obs.ndim not in (1, 2) or obs.shape[-1] != n:
            raise ValueError(f"observation of shape {obs.shape}; policy "
                             f"{str(self.spec['path'])!r} takes ({n},) or (batch, {n})")
        if self.spec["preprocessing"] == "goal_features":
            if self.arena_diagonal is None:
                raise ValueError("goal_features need the env's arena diagonal")
            feats = goal_features(obs, self.arena_diagonal, self.spec["goal_near_scale"])
        else:
            feats = obs
        actions = self.actions_from_features(feats.reshape(-1, feats.shape[-1]), deterministic)
        return (actions[0] if obs.ndim == 1 else actions), state


def load_safe_policy(
    path: str | os.PathLike, env: Any, seed: int | None = None
) -> SafePolicy | ResidualPolicy:
    """Load a policy in the safe format (no unpickling, no torch): ``NAME.json`` or ``NAME.npz``.

    Args:
        path: the spec ``NAME.json`` or its weights ``NAME.npz`` (the other is found beside it).
        env: the (possibly wrapped) ``RiskNav-v0`` env the policy will act in; its observation
            size must match the spec, and its arena diagonal scales ``goal_features`` (and,
            with a ``prior``, its input box the go-to-goal law).
        seed: seeds the sampling of ``predict(..., deterministic=False)``.

    Raises:
        ValueError: naming the file and the field: a missing file or a directory, invalid JSON,
            a wrong ``format`` or ``format_version``, a missing or bad field, weights whose
            SHA-256 differs from the spec, missing or unexpected arrays, a shape or dtype that
            does not match the spec, non-finite weights, or an env with another observation size.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"policy file {str(path)!r} is a directory, not a .json spec or .npz")
    if path.suffix.lower() not in (".json", ".npz"):
        raise ValueError(f"policy file {str(path)!r}: expected a .json spec or its .npz weights")
    spec_path, weights_path = _spec_paths(path)
    if not path.exists():  # a FIFO or a device is refused by the reader, by name
        raise ValueError(f"policy file {str(path)!r} does not exist")
    if spec_path.is_dir():
        raise ValueError(f"policy spec {str(spec_path)!r} is a directory, not a .json file")
    if not spec_path.exists():
        raise ValueError(f"policy spec {str(spec_path)!r} (the spec of {str(path)!r}) does not "
                         "exist")
    spec = _read_spec(spec_path)
    if path.suffix.lower() == ".npz" and spec["weights_file"] != path.name:
        raise ValueError(f"policy spec {str(spec_path)!r}: weights.file is "
                         f"{spec['weights_file']!r}, not {path.name!r}")
    arrays = _read_weights(spec, spec_path.with_name(spec["weights_file"]))
    n_env = int(env.observation_space.shape[0])
    if n_env != spec["size"]:
        raise ValueError(f"policy spec {str(spec_path)!r}: observation.size is {spec['size']}; "
                         f"the env gives {n_env} (a different lidar_num_rays, or a policy trained "
                         "with --observe-filter, whose two filter features no wrapper supplies "
                         "yet?)")
    policy = SafePolicy(spec, arrays, arena_diagonal(env), seed)
    if spec["prior"] is None:
        return policy
    return ResidualPolicy(policy, GoToGoalPolicy.from_env(env, spec["prior"]))



def load_policy(spec: str | os.PathLike, env: Any, device: str = "cpu") -> Policy:
    """Resolve a policy spec: ``"go-to-goal"``, ``"ppo"`` (the shipped model) or a file.

    ``"ppo"`` and ``.json`` / ``.npz`` files are read in the safe format of this module
    (:func:`load_safe_policy`: no unpickling; needs neither torch nor stable-baselines3). A
    ``.zip`` is loaded by stable-baselines3's ``PPO.load``, which UNPICKLES it: a crafted file
    runs arbitrary code, so load only ``.zip`` files you trust (a one-line warning says so on
    stderr); ``risknav export-policy`` converts one to the safe format.

    Args:
        spec: the policy name or path.
        env: the (possibly wrapped) env the policy will act in (for the go-to-goal scales).
        device: torch device for an SB3 ``.zip``.

    Raises:
        ValueError: a missing file, a directory, an unknown file type, an invalid safe file
            (see :func:`load_safe_policy`) or a policy whose observation
            size does not fit the env.
    """
    if str(spec) == "go-to-goal":
        return GoToGoalPolicy.from_env(env)
    path = SHIPPED_PPO if str(spec) == "ppo" else Path(spec)
    if path.is_dir():
        raise ValueError(f"policy {str(spec)!r} is a directory, not a policy file")
    suffix = path.suffix.lower()
    if suffix in SAFE_POLICY_SUFFIXES:
        return load_safe_policy(path, env)
    if suffix != ".zip":
        raise ValueError(
            f"policy {str(spec)!r}: expected one of {POLICY_NAMES}, a safe policy file "
            f"({' or '.join(SAFE_POLICY_SUFFIXES)}) or a stable-baselines3 .zip (unpickled: "
            "trusted files only)"
        )
    model = load_sb3_zip(path, device=device)
    n_model = model.observation_space.shape[0]
    n_env = env.observation_space.shape[0]
    if n_model == n_env + EXTRA_FEATURES:  # trained by agents.rl.training, on goal features
        return PPOPolicy(model, arena_diagonal(env))
    if n_model != n_env:
        raise ValueError(
            f"policy {str(path)!r} expects observations of size {n_model}; the env gives {n_env}"
            f" (a different lidar_num_rays?)"
        )
    return model


__all__ = [
    "ACTIVATIONS",
    "DISTRIBUTIONS",
    "EXPORT_TOLERANCE",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAX_NPY_HEADER",
    "MAX_PARAMETERS",
    "MAX_SPEC_BYTES",
    "PREPROCESSING",
    "SQUASHES",
    "SafePolicy",
    "env_config_sha256",
    "export_policy",
    "load_policy",
    "load_safe_policy",
    "load_sb3_zip",
    "unpickle_warning",
]
