"""The interactive web workbench (viser): scene, panel, overlays, playback, export and replay.

Layout: `server` (serve, build_app, `python -m workbench.app.server`), `controller` (the App: what the buttons
do), `panel` (GUI and callbacks), `scene_view` (robots, shelf, book, labels), `overlays` (book paths, velocity
ellipsoids, ghost arms), `playback`, `export` (sessions, recordings, HTML replay, the `replay` server), `runner`
(one planning job at a time), `worker` (plan -> smooth -> retime in spawned worker processes, one kept warm),
`motions` (results as plain data and their session form), `inputs` (what the panel accepts, refusals in words),
`live` (the anytime display's bookkeeping: which progress message carries a path to draw, the cost curve),
`plots` (the Plots tab's figures and the trajectory CSV), `smoothing` (the guarded smoother hook), `headless`
(Chromium/playwright helpers for tests) and `measure` (`python -m workbench.app.measure --budget 3 --json FILE`:
real Chromium against `workbench serve`: page ready, Plan -> first path, Plan -> final motion, GUI round trip while
planning, playback frames per second; the docs screenshot).

This package file imports nothing heavy: spawned workers import `workbench.app.worker` and must not pull in viser.
"""
