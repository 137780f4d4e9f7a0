"""The viser dashboard: a live 3D twin, tuning panels, live plots and replay (docs/dashboard.md).

Modules: :mod:`.scene` (the 3D twin), :mod:`.panels` with :mod:`.inputs` and
:mod:`.session` (GUI folders, their checks and how a change reaches the loop),
:mod:`.envelope` (the disturbances the configuration in force survives),
:mod:`.flywheel` (disk parameters and the sizing curve), :mod:`.plots` with
:mod:`.telemetry` and :mod:`.axes` (live uPlot charts and their axes),
:mod:`.publisher` (the 30 Hz publishing thread) with :mod:`.pace` (its rate kept to the
slowest page's), :mod:`.region_map` (the live
catching region), :mod:`.fit_monitor` (the Model fit tab's shadow model),
:mod:`.identify_panel` (the Identify folder), :mod:`.replay` with
:mod:`.replay_estimator` (the Replay tab), :mod:`.scope` (freeze, window, export, copy
as command), :mod:`.record` (the record button), :mod:`.rig_picker` (switching rigs
without a restart), :mod:`.health` (the
badge and the problem banner), :mod:`.phone` (the one chart a phone shows under E-STOP),
:mod:`.angles` (angles wrapped for people),
:mod:`.readouts` (poles, settling time, the tilt budget), :mod:`.carry` (what *Use for
the twin* keeps of the user's edits), :mod:`.limit_cycle` (whether the identified twin
cycles, and why), :mod:`.worker` (heavy work in a process
of its own), :mod:`.estop` (E-STOP apart from every other input), :mod:`.link` and
:mod:`.runtime_link` (the loop as the dashboard sees it), :mod:`.launch` (finding or
starting the loop process), :mod:`.access` (the per-launch secret in the address)
and :mod:`.address` (whether ``--host`` can be listened on), :mod:`.app` (the page
and ``rwp-twin serve``) and :mod:`.probe` (a scripted websocket client for tests
and benchmarks).
"""
