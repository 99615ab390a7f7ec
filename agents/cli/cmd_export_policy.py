"""``risknav export-policy``: convert an SB3 ``.zip`` to the safe policy format (.json + .npz)."""

from __future__ import annotations

import argparse
import zipfile
from pathlib import Path
from typing import Any

from agents.cli.cmd_common import check_config, check_out_file, check_sb3_installed
from agents.policies import PRIORS


def add_parser(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    """Register ``risknav export-policy``."""
    p = subparsers.add_parser(
        name,
        help=help_text,
        description=(
            "Write the actor of a stable-baselines3 PPO model as OUT.json (spec: format version, "
            "layer sizes, activation, observation preprocessing, action bounds) and OUT.npz "
            "(the weights), a format that --policy loads without unpickling and without torch "
            "(agents/policies/policy_format.py). The export is checked against the model's "
            "deterministic actions. Reading IN.zip unpickles it (it can run code): convert "
            "only files you trust. Needs stable-baselines3."
        ),
    )
    p.add_argument("input", metavar="IN.zip", help="the SB3 model (trusted: it is unpickled)")
    p.add_argument(
        "output", metavar="OUT", help="output name: writes OUT.json and OUT.npz (a .json or .npz "
        "suffix is dropped)"
    )
    p.add_argument(
        "--config", default=None,
        help="the env config the model was trained on (preset or YAML path), recorded in the "
        "spec with its SHA-256 (informational)",
    )
    p.add_argument(
        "--raw-observations", action="store_true",
        help="the model takes the env's raw observations, not agents.policies.goal_features "
        "(default: goal features, as `risknav train` makes them)",
    )
    p.add_argument(
        "--residual", choices=PRIORS, default="none",
        help="the model was trained as a residual on the go-to-goal law (`risknav train "
        "--residual go-to-goal`); recorded in the spec so the law is added back on load "
        "(default: none)",
    )
    return p


def check_arguments(args: argparse.Namespace) -> None:
    """Check every argument before any work (``ValueError`` naming the argument)."""
    src = Path(args.input)
    if src.is_dir():
        raise ValueError(f"IN.zip {args.input!r} is a directory, not a stable-baselines3 .zip")
    if not src.exists():
        raise ValueError(f"IN.zip {args.input!r} does not exist")
    if not src.is_file():  # a FIFO would block the zip check, a device never end
        raise ValueError(f"IN.zip {args.input!r} is not a regular file")
    if src.suffix.lower() != ".zip" or not zipfile.is_zipfile(src):
        raise ValueError(f"IN.zip {args.input!r} is not a stable-baselines3 .zip")
    if args.config is not None:
        check_config(args.config)
    check_sb3_installed("risknav export-policy")
    base = Path(args.output)  # OUT, OUT.json or OUT.npz: both files are written
    if base.is_dir():  # OUT.json and OUT.npz would land beside the folder, not in it
        raise ValueError(f"OUT {args.output!r} is a directory; give a file name (OUT writes "
                         "OUT.json and OUT.npz)")
    if base.suffix.lower() in (".json", ".npz"):
        base = base.with_suffix("")
    for suffix in (".json", ".npz"):
        check_out_file(base.with_name(base.name + suffix), name="OUT")


def run(args: argparse.Namespace) -> int:
    """Export and report the files written."""
    check_arguments(args)
    from agents.policies.policy_format import export_policy

    spec = export_policy(
        args.input, args.output, env_config=args.config,
        preprocessing="none" if args.raw_observations else "goal_features",
        prior=args.residual,
    )
    print(f"wrote {spec} and {spec.with_suffix('.npz')}")
    return 0
