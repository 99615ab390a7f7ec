"""Deprecated: use :mod:`agents.cli.cmd_warm_up` (this path goes in 0.4.0).

A shim for one release (:mod:`agents._moved`): the old name is the new module.
"""

import agents.cli.cmd_warm_up as _new
from agents._moved import alias

alias(__name__, _new)
