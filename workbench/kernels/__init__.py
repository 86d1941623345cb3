"""Compiled array kernels (numba) for the planner's inner loop.

Pure functions over numpy arrays: nothing here imports from `workbench`. The modules above build the arrays (joint
placements, sphere sets, boxes) from the scene once and call these kernels for whole batches of states.

numba's on-disk cache notices edits only to the file that defines a cached function, not to the files of the
functions it calls (projection.py calls into chart.py). So the cache lives in a folder named by a digest of every
kernel source file: an edit to any of them starts a fresh cache, never a stale mix. A `NUMBA_CACHE_DIR` set by the
user is kept as the parent folder.

Small helpers that run once or more per state (forward kinematics, SE(3) products and logarithms, the projection's
grasp error and its 6 x 6 solve, the sphere tests' primitives) carry `inline="always"`: numba otherwise calls each
as a function of its own, at a cost comparable to its work. Inlining changes no arithmetic (no fastmath anywhere),
so results stay the same bit for bit; it lengthens a fresh checkout's first compile, so it is kept to such helpers.
A helper called with `*args` cannot be inlined.
"""

import hashlib
from pathlib import Path

import numba

_HERE = Path(__file__).resolve().parent
_DIGEST = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(_HERE.glob("*.py")))).hexdigest()[:16]
numba.config.CACHE_DIR = str(Path(numba.config.CACHE_DIR or _HERE / "__pycache__") / f"numba-{_DIGEST}")
