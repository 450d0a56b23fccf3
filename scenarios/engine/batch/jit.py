"""How the batched engine's kernels are compiled and cached.

numba's cache (``cache=True``) is keyed by the cached function's own source file: a cached
function that calls a jitted function of another file keeps its stale machine code when only
that other file changes (numba does not track the dependency). So the engine caches only its
entry points (the per-step phases and each law's ``step`` / ``resync``); every helper is a plain
``njit`` compiled into the entry points that call it. Each entry point is made by a factory that
closes over :data:`FINGERPRINT`, a hash of every source its machine code depends on (this
package and the scheduling estimator's kernel): numba keys a cached closure by its cells'
contents, so any change of those sources compiles the entry points again, once per machine.

The compiled code is written next to the sources (``__pycache__``) or in numba's user cache;
processes and Dask workers load it instead of compiling (the first run on a machine compiles,
some tens of seconds; later ones take about a second).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import scheduling_estimator.kernel as estimator_kernel


def _fingerprint() -> str:
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for path in sorted(here.rglob("*.py")) + [Path(estimator_kernel.__file__).resolve()]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


#: hash of the sources the compiled entry points depend on (closed over by each of them)
FINGERPRINT = _fingerprint()
