"""Griffe extension of the docs build: a Google-style ``Example:`` section is read as ``Examples:``.

Griffe knows only the plural as the examples section; a singular ``Example:`` becomes an
admonition whose ``>>>`` lines are read as Markdown (where ``x[:3]`` followed by ``['a', ...]``
looks like a reference link and fails the strict build). The source keeps its wording.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_SINGULAR = re.compile(r"^(\s*)Example:[ \t]*$", re.M)


class ExampleSections(griffe.Extension):
    """Rename ``Example:`` section titles to ``Examples:`` in every docstring."""

    def on_object(self, *, obj: Any, **kwargs: Any) -> None:
        """Rewrite the object's docstring once the tree is built."""
        if obj.docstring is not None:
            obj.docstring.value = _SINGULAR.sub(r"\1Examples:", obj.docstring.value)
