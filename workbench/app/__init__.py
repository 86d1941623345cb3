"""The interactive web workbench (viser): scene, panel, overlays, playback, custom goals, sessions and replay.

Layout: `server` (serve, build_app, `python -m workbench.app.server`), `controller` (the App: what the buttons do),
`panel` (GUI and callbacks), `scene_view` (robots, shelf, book, labels), `overlays` (book paths, velocity
ellipsoids, ghost arms), `playback`, `sessions` (export, list, load and upload sessions), `replay` (recordings, HTML
replay, the `replay` server), `runner` (one planning job at a time), `worker` (plan -> smooth -> retime in spawned
worker processes, one kept warm), `motions` (the view state beside each motion, timelines, the results table),
`inputs` (what the panel accepts, refusals in words), `live` (the anytime display's bookkeeping: which progress
message carries a path to draw, the cost curve), `plots` (the Plots tab's figures and the trajectory CSV), `goals`
(custom endpoints: a dragged book pose resolved off the callback thread, the configuration 'Plan from here' takes),
`headless` (Chromium/playwright helpers for tests), `measure` (`python -m workbench.app.measure --budget 3 --json
FILE`: real Chromium against `workbench serve`: page ready, Plan -> first path, Plan -> final motion, GUI round trip
while planning, playback frames per second; the docs screenshot) and `acceptance` (`python -m
workbench.app.acceptance --out docs/browser/`: issue 15's acceptance run in Chromium, a screenshot per step).

This package file imports nothing heavy: spawned workers import `workbench.app.worker` and must not pull in viser.
"""
