"""FGO Studio core: frequency operators, schedules, networks, DP3/FGO policies, traced sampling,
datasets, simulation tasks, metrics and the CLI front door. No UI lives here.

Heavy submodules (torch, robosuite) are imported lazily so that ``fgo-studio --help`` is fast.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "low_pass": "fgo_studio.frequency",
    "high_pass": "fgo_studio.frequency",
    "dct": "fgo_studio.frequency",
    "idct": "fgo_studio.frequency",
    "dct_spectrum": "fgo_studio.frequency",
    "haar_decompose": "fgo_studio.frequency",
    "FGOStudioError": "fgo_studio.errors",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fgo_studio' has no attribute {name!r}")


__all__ = sorted(_LAZY) + ["__version__"]
