"""What computed a session: the versions a determinism audit needs to explain a difference.

``environment()`` gives python, numpy, scipy, scikit-learn and OMPL versions and each
BLAS/OpenMP library threadpoolctl finds loaded (its version, kernel architecture and
thread count); a new session file records it in its metadata record (``environment``,
JSON). Metadata is not covered by the hash chain or a signature: it explains an audit,
it proves nothing.
"""

from __future__ import annotations

import json
import os
import platform
from importlib import metadata as _metadata
from typing import Any

PACKAGES = ("numpy", "scipy", "scikit-learn", "ompl")


def _version(name: str) -> str:
    try:
        return _metadata.version(name)
    except _metadata.PackageNotFoundError:
        return "not installed"


def environment() -> dict[str, str]:
    """Flat ``name -> version`` of what computes a session (see the module docstring)."""
    import numpy  # noqa: F401  (loads the BLAS threadpoolctl reports)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    out = {"python": platform.python_version(), "machine": platform.machine()}
    out.update({name: _version(name) for name in PACKAGES})
    for lib in threadpool_info():
        name = f"{lib.get('internal_api')} {os.path.basename(str(lib.get('filepath')))}"
        out[name] = f"{lib.get('version')} kernel {lib.get('architecture', '?')}, {lib.get('num_threads')} threads"
    return out


def record() -> str:
    """``environment()`` as the metadata value a session records."""
    return json.dumps(environment(), sort_keys=True)


def recorded_environment(meta: dict[str, str]) -> dict[str, Any]:
    """The environment a file's metadata records ({} for older files)."""
    try:
        data = json.loads(meta.get("environment", "{}"))
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}
