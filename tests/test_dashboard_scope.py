"""The Scope folder's parts without a browser: the 60 s history, the CSV of the shown data,
the command line (parsed by the CLI's own parser) and the rig picker's list and refusals."""

from __future__ import annotations

import csv
import io
import shlex
from dataclasses import MISSING, fields

import numpy as np
import pytest

from rwp_twin.cli import build_parser
from rwp_twin.dashboard.rig_picker import rig_choices
from rwp_twin.dashboard.scope import History, command_line, configuration_command, shown_csv
from rwp_twin.dashboard.telemetry import TelemetryWindow
from rwp_twin.params import load_params, rig
from rwp_twin.shipped import rig_names


def _window(first_tick: int, n: int, dt: float = 1e-3) -> TelemetryWindow:
    tick = np.arange(first_tick, first_tick + n, dtype=np.int64)
    # The required channels only (the optional ones default to None).
    values = {f.name: np.zeros(n) for f in fields(TelemetryWindow)
              if f.default is MISSING and f.name not in ("tick", "t", "armed")}
    lateness = np.zeros(n)
    lateness[tick % 10 == 3] = 0.002  # a spike between kept ticks
    values["lateness"] = lateness
    return TelemetryWindow(tick=tick, t=tick * dt, armed=np.ones(n, bool), **values)


def test_the_history_joins_overlapping_windows_thins_them_and_keeps_60_s():
    history = History(seconds=60.0, every=10)
    for start in range(0, 90_000, 5_000):  # 10 s windows every 5 s: overlapping by half
        history.add(_window(max(start - 5_000, 0), 10_000))
    joined = history.window()
    assert joined is not None
    assert np.all(np.diff(joined.tick) == 10), "a tick twice or a gap"
    assert joined.t[-1] - joined.t[0] == pytest.approx(60.0, abs=5.0 + 1e-9)
    assert joined.lateness.max() == 0.002, "the thinning lost a lateness spike"


def test_a_restarted_loop_starts_the_history_afresh():
    history = History(seconds=60.0, every=10)
    history.add(_window(50_000, 10_000))
    history.add(_window(0, 2_000))  # tick count went backwards: another loop
    joined = history.window()
    assert joined is not None and joined.tick[0] == 0 and joined.tick[-1] < 2_000


def test_the_csv_holds_the_shown_series_under_their_charts_names():
    x = np.array([-1.0, -0.5, 0.0])
    shown = {"theta": ("θ [rad]", ("θ̂", "y, measured"), (x, x * 2, x * 3)),
             "current": ("current [A]", ("I",), (x, x + 1))}
    rows = list(csv.reader(io.StringIO(shown_csv(shown))))
    assert rows[0] == ["t [s]", "θ [rad]: θ̂", "θ [rad]: y, measured", "current [A]: I"]
    np.testing.assert_allclose(np.array(rows[1:], dtype=float),
                               np.column_stack([x, 2 * x, 3 * x, x + 1]))


@pytest.mark.parametrize(("backend", "rig_path"), [("sim", None), ("can", "my rig.toml")])
def test_the_command_line_parses_with_the_cli_and_says_what_runs(backend, rig_path):
    line = command_line(backend, None if rig_path is None else rig_path, "rig", None,
                        "bench-2", 500.0)
    words = shlex.split(line)
    assert words[:2] == ["rwp-twin", "serve"]
    args = build_parser(words[1:]).parse_args(words[1:])
    assert (args.backend, args.preset, args.name, args.rate) == (backend, "rig", "bench-2",
                                                                 500.0)
    assert (args.rig is None) == (rig_path is None)


def test_parameters_no_preset_has_are_written_to_a_new_file_named_in_the_line(tmp_path):
    edited = rig().with_diameter(0.2)
    line, written = configuration_command("sim", None, edited, "default", 1000.0, tmp_path)
    assert written is not None and written.parent == tmp_path
    args = build_parser(shlex.split(line)[1:]).parse_args(shlex.split(line)[1:])
    assert args.params == str(written) and load_params(written) == edited
    _, second = configuration_command("sim", None, edited, "default", 1000.0, tmp_path)
    assert second != written and written.exists()  # a new file each time, none overwritten
    line, none = configuration_command("sim", None, rig(), "default", 1000.0, tmp_path)
    assert none is None and "--preset rig" in line


def test_the_rig_list_is_the_shipped_rigs_then_a_folders_files(tmp_path):
    (tmp_path / "b.toml").write_text("")
    (tmp_path / "a.toml").write_text("")
    (tmp_path / "notes.txt").write_text("")
    assert rig_choices(None) == tuple(rig_names())
    assert rig_choices(tmp_path) == (*rig_names(), str(tmp_path / "a.toml"),
                                     str(tmp_path / "b.toml"))


def test_a_rig_file_that_does_not_load_is_refused_before_the_loop_is_touched(tmp_path):
    from types import SimpleNamespace

    from rwp_twin.dashboard.app import BackendSwitcher
    from rwp_twin.dashboard.launch import LoopRequest
    from rwp_twin.errors import UserError

    bad = tmp_path / "broken.toml"
    bad.write_text("[drive\nfamily = 3\n", encoding="utf-8")
    request = LoopRequest(name="x", params=rig())
    switcher = BackendSwitcher(request)
    # A dashboard whose loop it owns (a process); any touch of the loop would need more.
    switcher.dashboard = SimpleNamespace(link=SimpleNamespace(process=object(), backend="sim"))
    with pytest.raises(UserError, match=r"broken\.toml") as refused:
        switcher.switch_rig(str(bad))
    assert "\n" not in str(refused.value)
    assert switcher.request is request  # nothing changed: the loop keeps running as it was
