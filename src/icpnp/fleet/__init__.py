"""Fleet scale: many recordings at once (``icpnp batch``) and the extrinsic over a long
recording (``icpnp monitor``).

Nothing here imports Dask: :func:`run_batch` does when it runs (``pip install "icpnp[fleet]"``),
so ``import icpnp.fleet`` works without the extra. Names are loaded on first use.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from icpnp.fleet.batch import BatchOutcome, run_batch
    from icpnp.fleet.change import Change, detect_changes
    from icpnp.fleet.manifest import Manifest, Recording, read_manifest
    from icpnp.fleet.monitor import MonitorResult, WindowResult

_HOMES = {
    "BatchOutcome": "icpnp.fleet.batch",
    "run_batch": "icpnp.fleet.batch",
    "Manifest": "icpnp.fleet.manifest",
    "Recording": "icpnp.fleet.manifest",
    "read_manifest": "icpnp.fleet.manifest",
    "Change": "icpnp.fleet.change",
    "detect_changes": "icpnp.fleet.change",
    "MonitorResult": "icpnp.fleet.monitor",
    "WindowResult": "icpnp.fleet.monitor",
}


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'icpnp.fleet' has no attribute {name!r}")
    return getattr(importlib.import_module(home), name)


# (the monitor itself is icpnp.fleet.monitor.monitor: a name of the package would be shadowed
# by its module once imported)
__all__ = [
    "BatchOutcome",
    "Change",
    "Manifest",
    "MonitorResult",
    "Recording",
    "WindowResult",
    "detect_changes",
    "read_manifest",
    "run_batch",
]
