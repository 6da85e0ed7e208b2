"""The controller architectures, each one module that registers itself (D30).

Adding one is a new module here and one line below: see CONTRIBUTING.md. The registry's
API (:class:`Architecture`, :func:`register`, :func:`kinds`, :func:`architecture`,
:func:`space`...) is in :mod:`studies.controllers._registry`.
"""

from __future__ import annotations

import importlib

from ._registry import (
    KINDS,
    Architecture,
    Context,
    Knob,
    Model,
    architecture,
    attitude_kinds,
    design,
    kinds,
    moved_keys,
    register,
    registered,
    space,
    unregister,
)

#: The built-in architectures' modules, in the order the study lists them (each registers
#: on import; a table another uses comes first). Adding an architecture: its module here.
BUILTIN = ("mpc", "tube", "hybrid", "pd", "pid_attitude", "pid", "lqr", "nmpc")

for _name in BUILTIN:
    importlib.import_module(f".{_name}", __name__)

__all__ = ["BUILTIN", "KINDS", "Architecture", "Context", "Knob", "Model", "architecture",
           "attitude_kinds", "design", "kinds", "moved_keys", "register", "registered", "space",
           "unregister"]
