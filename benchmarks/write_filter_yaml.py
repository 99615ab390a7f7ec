"""Write ``configs/filter/<preset>.yaml`` from ``safety_filter.config.FILTER_PRESETS``.

The presets live in Python (the installed package needs no ``configs`` folder); this mirrors them
key for key with each field's comment, and ``tests/test_filter_config.py`` checks the mirror.
Run after changing a preset: ``python benchmarks/write_filter_yaml.py``.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from safety_filter import config as filter_config

HEADERS = {
    "paper": "Filter preset 'paper': exactly the paper's method and parameters (M = I).",
    "recommended": "Filter preset 'recommended': the best measured stack (README, issue 8).",
    "predictive": "Filter preset 'predictive': the recommended stack for moving obstacles "
                  "(issue 12).",
    "predictive-v2": "Filter preset 'predictive-v2': 'predictive' with velocities over 15 "
                     "sightings (its earlier tables).",
    "predictive-v1": "Filter preset 'predictive-v1': 'predictive-v2' before view fits and "
                     "shrunk velocities (its earlier tables).",
}


def main() -> None:
    """Write one YAML file per preset."""
    source = Path(filter_config.__file__).read_text()
    comments = dict(re.findall(r"^\s+(\w+): [^=\n]+= [^#\n]*#\s*(.*)$", source, re.M))
    out = Path(__file__).resolve().parents[1] / "configs" / "filter"
    out.mkdir(parents=True, exist_ok=True)
    for name, cfg in filter_config.FILTER_PRESETS.items():
        lines = [f"# {HEADERS.get(name, name)}\n",
                 f"# Mirrors safety_filter.config.FILTER_PRESETS[{name!r}] key for key "
                 "(benchmarks/write_filter_yaml.py).\n"]
        for key, value in cfg.to_dict().items():
            text = yaml.safe_dump({key: value}, default_flow_style=True).strip()[1:-1]
            lines.append(f"{text}  # {comments.get(key, '')}\n")
        (out / f"{name}.yaml").write_text("".join(lines))
        print(f"wrote {out / f'{name}.yaml'}")


if __name__ == "__main__":
    main()
