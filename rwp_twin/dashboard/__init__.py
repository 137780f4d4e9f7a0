"""The viser dashboard: a live 3D twin, tuning panels, live plots and replay (docs/dashboard.md).

Modules: :mod:`.scene` (the 3D twin), :mod:`.panels` with :mod:`.inputs`,
:mod:`.validation` and :mod:`.session` (GUI folders, their checks and how a
change reaches the loop), :mod:`.flywheel` (disk parameters and the sizing
curve), :mod:`.plots` with :mod:`.telemetry` (live uPlot charts),
:mod:`.publisher` (the 30 Hz publishing thread), :mod:`.replay`, :mod:`.link`
and :mod:`.runtime_link` (the loop as the dashboard sees it), :mod:`.launch`
(finding or starting the loop process), :mod:`.app` (the page and ``rwp-twin
serve``) and :mod:`.probe` (a scripted websocket client for tests and benchmarks).
"""
