"""`workbench scene check`: is the scene's data sound and are its problems real?

Checks every compartment's stored configuration (collision-free, within limits, |h| <= 1e-10, on the chart's branch),
the clearance between what passes through each opening (book, hands, fingers) and the shelf (at most
MAX_OPENING_CLEARANCE: a tight opening), and which problems' chords in u collide: a scene is meant to make at least
MIN_COLLIDING_SHARE of its problems' chords collide, so that a planner has something to do (the shipped scene: 6 of
6). Every compartment and problem comes from the scene (`Scene.compartment_names`, `Scene.problems`).
"""

from __future__ import annotations

import numpy as np

from workbench.bench.equivalence import densify
from workbench.geometry.explicit import branch_label
from workbench.workspace import Workspace

PASSING = ("book", "panda_hand", "panda_leftfinger", "panda_rightfinger")
MAX_OPENING_CLEARANCE = 0.08  # m
MIN_COLLIDING_SHARE = 2 / 3  # of the scene's problems (4 of 6)


def opening_clearance(ws: Workspace, q: np.ndarray) -> float:
    """Smallest distance (m) between the book or a hand and any shelf box at q."""
    dists = [d.distance for d in ws.collision.distances(q)
             if (d.a.startswith("shelf_") or d.b.startswith("shelf_"))
             and any(p in d.a or p in d.b for p in PASSING)]
    return min(dists)


def chord_collides(ws: Workspace, a: str, b: str) -> bool:
    """True when the straight chord in u from compartment a to b leaves the chart or collides."""
    ex = ws.explicit
    U = densify(np.stack([ex.chart(ws.scene.compartments[a].q), ex.chart(ws.scene.compartments[b].q)]), 0.02)
    Q, ok = ex.phi_batch(U)
    return not ok.all() or not ws.collision.valid_batch(Q).all()


def report(ws: Workspace) -> tuple[str, bool]:
    """A printable report (one line per compartment, one for the chords) and whether every check passed."""
    lines, ok = [], True
    scene = ws.scene
    for c in scene.compartment_names:
        q = scene.compartments[c].q
        if q is None:
            lines.append(f"{c}: no resolved configuration (run `workbench scene resolve`)")
            ok = False
            continue
        h = float(np.max(np.abs(ws.implicit.constraint(q))))
        valid = ws.collision.valid(q)
        on_branch = branch_label(q[7:]) == (scene.branch_shoulder, scene.branch_wrist)
        clearance = opening_clearance(ws, q)
        good = valid and h <= 1e-10 and on_branch and clearance <= MAX_OPENING_CLEARANCE
        ok &= good
        lines.append(f"{c}: valid {valid}, |h| {h:.1e}, on branch {on_branch}, "
                     f"opening clearance {clearance * 100:.1f} cm {'ok' if good else 'FAIL'}")
    if ok:
        colliding = [f"{a}->{b}" for a, b in scene.problems if chord_collides(ws, a, b)]
        needed = int(np.ceil(MIN_COLLIDING_SHARE * len(scene.problems) - 1e-9))
        enough = len(colliding) >= needed
        lines.append(f"chords in u that collide: {len(colliding)} of {len(scene.problems)} ({', '.join(colliding)})"
                     + ("" if enough else f" FAIL: at least {needed} must collide, or the problems are trivial"))
        ok &= enough
    return "\n".join(lines), ok
