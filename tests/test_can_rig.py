"""Rig files: the two shipped ones load, bad ones fail with one line naming file, key, reason."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rwp_twin.can.errors import CanConfigError
from rwp_twin.can.odrive.emulator import DEFAULT_BUS, EmulatorConfig
from rwp_twin.can.rig import load_rig
from rwp_twin.params import load_params, rig

HARDWARE_DIR = Path(__file__).resolve().parents[1] / "hardware"
EMULATED = HARDWARE_DIR / "emulated-odrive.toml"
AUTHORS = HARDWARE_DIR / "authors-rig-odrive.toml"

MINIMAL = """
[rig]
preset = "rig"
[bus]
interface = "virtual"
channel = "x"
[wheel]
node = 3
[pendulum]
node = 4
"""


def _write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_emulated_rig_file_is_what_emulate_serves_by_default() -> None:
    loaded = load_rig(EMULATED)
    assert loaded.bus == DEFAULT_BUS
    assert EmulatorConfig.from_rig(loaded) == EmulatorConfig()
    assert loaded.params == rig()


def test_authors_rig_file_is_the_rig_preset_on_socketcan() -> None:
    loaded = load_rig(AUTHORS)
    assert loaded.params == rig()
    assert (loaded.bus.interface, loaded.bus.channel, loaded.bus.bitrate) == (
        "socketcan",
        "can0",
        1_000_000,
    )
    assert loaded.wheel.torque_constant == rig().motor.torque_constant
    assert loaded.wheel.current_limit == rig().motor.max_current
    assert loaded.messages.encoder == 0.001


def test_defaults_come_from_the_parameter_preset(tmp_path: Path) -> None:
    loaded = load_rig(_write(tmp_path, MINIMAL))
    assert loaded.wheel.node == 3 and loaded.pendulum.node == 4
    assert loaded.wheel.sign == loaded.pendulum.sign == 1
    assert loaded.wheel.torque_constant == 0.0369
    assert loaded.wheel.current_limit == 5.0
    assert loaded.protocol == "odrive" and loaded.pendulum.source == "odrive"
    assert loaded.name == "rig"


def test_params_file_is_resolved_next_to_the_rig_file(tmp_path: Path) -> None:
    params_text = (HARDWARE_DIR / "params" / "rig.toml").read_text(encoding="utf-8")
    (tmp_path / "sub").mkdir()
    _write(tmp_path / "sub", params_text.replace("mass = 0.578", "mass = 0.6"), "mine.toml")
    text = MINIMAL.replace('preset = "rig"', 'params = "sub/mine.toml"')
    loaded = load_rig(_write(tmp_path, text))
    assert loaded.params.pendulum.mass == 0.6
    assert loaded.params_file == (tmp_path / "sub" / "mine.toml").resolve()
    assert loaded.params == load_params(tmp_path / "sub" / "mine.toml")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (MINIMAL.encode("utf-16"), r"not UTF-8 text \(byte 0 is 0xff\)"),
        ("# résumé\n".encode("latin-1") + MINIMAL.encode(), r"not UTF-8 text \(byte 3 is 0xe9\)"),
        (bytes(range(256)), "not UTF-8 text"),
        (b"x = " + b"[" * 5000 + b"]" * 5000, "not valid TOML: nested too deeply"),
    ],
)
def test_undecodable_or_too_deep_rig_files_give_one_line(
    tmp_path: Path, content: bytes, message: str
) -> None:
    """Probe: UnicodeDecodeError / RecursionError tracebacks, exit 1."""
    path = tmp_path / "rig.toml"
    path.write_bytes(content)
    with pytest.raises(CanConfigError, match=message) as info:
        load_rig(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 64"),
            r"\[wheel\] node: 64 is outside \[0, 63\]",
        ),
        (("node = 4", "node = 3"), r"\[pendulum\] node: 3 is the wheel's node"),
        (("[wheel]\nnode = 3", "[wheel]\nnode = 3\nsign = 2"), r"\[wheel\] sign: must be 1 or -1"),
        (("[wheel]\nnode = 3", "[wheel]\nnode = 3\nsign = true"), r"\[wheel\] sign: must be 1"),
        (
            ("[wheel]\nnode = 3", "[wheel]\nnod = 3"),
            r"\[wheel\] nod: unknown key \(expected one of node, sign",
        ),
        (("[pendulum]\nnode = 4", "[pendulum]\n"), r"\[pendulum\] node: missing key"),
        (("[wheel]\nnode = 3", "[wheel]\nnode = 3.0"), r"\[wheel\] node: expected a whole number"),
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 3\ncurrent_limit = -1"),
            r"\[wheel\] current_limit: must be positive",
        ),
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 3\nspeed_limit = nan"),
            r"\[wheel\] speed_limit: must be finite",
        ),
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 3\noffset = 'zero'"),
            r"\[wheel\] offset: expected a number",
        ),
        (('preset = "rig"', 'preset = "nope"'), r"\[rig\] preset: expected one of"),
        (('preset = "rig"', 'preset = "rig"\nparams = "x.toml"'), r"\[rig\] params: give preset"),
        (('preset = "rig"', 'protocol = "canopen"'), r"\[rig\] protocol: expected one of odrive"),
        (('channel = "x"', 'channel = "x"\ntimestamps = "adapter"'), r"\[bus\] timestamps"),
        (
            ('channel = "x"', 'channel = "x"\nbitrate = 5'),
            r"\[bus\] bitrate: 5 is outside \[10000, 1000000\]",
        ),
        # Probe: unknown bus options passed silently (python-can drops unknown keywords).
        (
            ('channel = "x"', 'channel = "x"\n[bus.options]\nrecieve_own_messages = true'),
            r"\[bus\] options\.recieve_own_messages: not an option of the 'virtual' interface "
            r"\(expected one of .*receive_own_messages",
        ),
        # Probe: 1e300 limits were accepted and Set_Limits went out as inf.
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 3\ncurrent_limit = 1e300"),
            r"\[wheel\] current_limit: 1e\+300 A is outside \(0, 5\] A",
        ),
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 3\ncurrent_limit = 5.5"),
            r"\[wheel\] current_limit: 5\.5 A is outside \(0, 5\] A",
        ),
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 3\nspeed_limit = 1e300"),
            r"\[wheel\] speed_limit: 1e\+300 rad/s is outside \(0, 650\.407\] rad/s",
        ),
        (
            ("[wheel]\nnode = 3", "[wheel]\nnode = 3\noffset = 1e39"),
            r"\[wheel\] offset: 1e\+39 is outside \[-3\.40282e\+38, 3\.40282e\+38\]",
        ),
        (('interface = "virtual"', ""), r"\[bus\] interface: missing key"),
        (("[bus]", "[buss]"), r"\[buss\]: unknown section"),
        (
            ("[pendulum]\nnode = 4", "[pendulum]\nnode = 4\nsource = 'imu'"),
            r"\[pendulum\] source: expected one of odrive",
        ),
    ],
)
def test_bad_rig_files_give_one_line_naming_file_key_and_reason(
    tmp_path: Path, edit: tuple[str, str], message: str
) -> None:
    old, new = edit
    assert old in MINIMAL
    path = _write(tmp_path, MINIMAL.replace(old, new, 1))
    with pytest.raises(CanConfigError, match=message) as info:
        load_rig(path)
    text = str(info.value)
    assert text.startswith(str(path)) and "\n" not in text


def test_missing_sections_and_files(tmp_path: Path) -> None:
    with pytest.raises(CanConfigError, match="no such rig file"):
        load_rig(tmp_path / "absent.toml")
    with pytest.raises(CanConfigError, match=r"\[wheel\]: missing section"):
        load_rig(_write(tmp_path, MINIMAL.replace("[wheel]\nnode = 3\n", "")))
    with pytest.raises(CanConfigError, match="not valid TOML"):
        load_rig(_write(tmp_path, "[rig\n"))


def test_a_bad_parameter_file_named_by_the_rig_is_reported_through_the_rig(
    tmp_path: Path,
) -> None:
    _write(tmp_path, "[pendulum]\nmass = -1\n", "bad-params.toml")
    path = _write(tmp_path, MINIMAL.replace('preset = "rig"', 'params = "bad-params.toml"'))
    with pytest.raises(CanConfigError, match=r"\[rig\] params: .*bad-params.toml") as info:
        load_rig(path)
    assert "\n" not in str(info.value)


def test_optional_sections_and_zero_periods(tmp_path: Path) -> None:
    udp = 'interface = "udp_multicast"\nchannel = "239.74.163.2"'
    text = MINIMAL.replace('interface = "virtual"\nchannel = "x"', udp) + (
        "[messages]\nencoder_period = 0.002\ntorques_period = 0\n"
        "[safety]\nshutdown = 'estop'\nstale_limit = 0.02\n"
        "[bus.options]\nport = 40000\n"
    )
    loaded = load_rig(_write(tmp_path, text))
    assert loaded.messages.encoder == 0.002 and loaded.messages.torques == 0.0
    assert loaded.safety.shutdown == "estop" and math.isclose(loaded.safety.stale_limit, 0.02)
    assert loaded.bus.options == {"port": 40000}
    with pytest.raises(CanConfigError, match=r"\[messages\] encoder_period: must be positive"):
        load_rig(_write(tmp_path, MINIMAL + "[messages]\nencoder_period = 0\n"))


EPOS2 = HARDWARE_DIR / "emulated-epos2.toml"


def _edited(tmp_path: Path, source: Path, *edits: tuple[str, str]) -> Path:
    """``source``'s text with each (old line, new line) swapped; every old line must be there."""
    text = source.read_text(encoding="utf-8")
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    return _write(tmp_path, text, "edited.toml")


@pytest.mark.parametrize(
    ("source", "edits", "message"),
    [
        # K1: 65.536 s wrapped 0x1016:01 to time 0 (off); 100 s (ms meant) gave 34.5 s.
        (EPOS2, [("watchdog_timeout = 0.05", "watchdog_timeout = 65.536")],
         r"\[wheel\] watchdog_timeout: 65.536 s is outside \[0.001, 1\] s; 0 = off"),
        (EPOS2, [("watchdog_timeout = 0.05", "watchdog_timeout = 100")],
         r"\[wheel\] watchdog_timeout: 100 s is outside"),
        (EPOS2, [("watchdog_timeout = 0.05", "watchdog_timeout = 100"),
                 ("host_node = 127", "host_node = 2")],
         r"\[wheel\] watchdog_timeout: 100 s is outside"),
        (EPOS2, [("watchdog_timeout = 0.05", "watchdog_timeout = 0.0004")],
         r"\[wheel\] watchdog_timeout: 0.0004 s is outside \[0.001, 1\] s"),
        (EMULATED, [("watchdog_timeout = 0.05", "watchdog_timeout = 1e30")],
         r"\[wheel\] watchdog_timeout: 1e\+30 s is outside \[0.001, 1\] s$"),
        (EMULATED, [("watchdog_timeout = 0.05", "watchdog_timeout = 0.0")],
         r"\[wheel\] watchdog_timeout: must be positive"),
        # a watchdog nobody feeds is off; one fed slower than it trips trips on a healthy rig
        (EPOS2, [("host_heartbeat_period = 0.01", "host_heartbeat_period = 0.0")],
         r"\[wheel\] watchdog_timeout: 0.05 s needs the twin's heartbeat"),
        (EPOS2, [("host_heartbeat_period = 0.01", "host_heartbeat_period = 0.05")],
         r"\[canopen\] host_heartbeat_period: 0.05 s is not shorter than \[wheel\] watchdog"),
        (EPOS2, [("host_heartbeat_period = 0.01", "host_heartbeat_period = 1e9")],
         r"\[canopen\] host_heartbeat_period: 1e\+09 s is outside \[0.001, 1\] s; 0 = off"),
        (EPOS2, [("host_node = 127", "host_node = 128")], r"\[canopen\] host_node: 128 is outside"),
        (EPOS2, [("host_node = 127", "host_node = 1")], r"\[canopen\] host_node: 1 is a drive's"),
        # every other period and timeout is bounded too
        (EMULATED, [("encoder_period = 0.001", "encoder_period = 1e300")],
         r"\[messages\] encoder_period: 1e\+300 s is outside \[0.001, 1\] s"),
        (EMULATED, [("encoder_period = 0.001", "encoder_period = 0.05")],
         r"\[messages\] encoder_period: 0.05 s is not shorter than \[safety\] stale_limit"),
        (EMULATED, [("heartbeat_period = 0.1", "heartbeat_period = 1e300")],
         r"\[messages\] heartbeat_period: 1e\+300 s is outside \[0.001, 10\] s$"),
        (EMULATED, [("heartbeat_period = 0.1", "heartbeat_period = 0.5")],
         r"\[messages\] heartbeat_period: 0.5 s is not shorter than \[safety\] heartbeat_timeout"),
        (EMULATED, [("torques_period = 0.001", "torques_period = 1e-9")],
         r"\[messages\] torques_period: 1e-09 s is outside \[0.001, 10\] s; 0 = off"),
        (EMULATED, [("errors_period = 0.0", "errors_period = 1e9")],
         r"\[messages\] errors_period: 1e\+09 s is outside"),
        (EMULATED, [("startup_timeout = 1.0", "startup_timeout = 1e30")],
         r"\[safety\] startup_timeout: 1e\+30 s is outside \[0.001, 60\] s$"),
        (EMULATED, [("heartbeat_timeout = 0.35", "heartbeat_timeout = 1e30")],
         r"\[safety\] heartbeat_timeout: 1e\+30 s is outside \[0.001, 5\] s$"),
        (EMULATED, [("stale_limit = 0.02", "stale_limit = 100")],
         r"\[safety\] stale_limit: 100 s is outside \[0.001, 1\] s$"),
        # K4: python-can would fail resolving it as a host name, deep in the socket set-up
        (EMULATED, [('channel = "239.74.163.2"', 'channel = "../../etc"')],
         r"\[bus\] channel: '../../etc' is not an IP address"),
        (EMULATED, [('channel = "239.74.163.2"', 'channel = "10.0.0.1"')],
         r"\[bus\] channel: 10.0.0.1 is not a multicast address"),
    ],
)  # fmt: skip
def test_times_out_of_their_physical_range_are_refused_in_one_line(
    tmp_path: Path, source: Path, edits: list[tuple[str, str]], message: str
) -> None:
    path = _edited(tmp_path, source, *edits)
    with pytest.raises(CanConfigError, match=message) as caught:
        load_rig(path)
    assert str(caught.value).startswith(str(path)) and "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("name", "off"),
    [("authors-rig-epos2", True), ("emulated-epos2", False), ("emulated-epos4", False),
     ("emulated-odrive", False), ("authors-rig-odrive", False)],
)  # fmt: skip
def test_drive_watchdog_off_names_the_rigs_nothing_on_the_drive_side_stops(
    name: str, off: bool
) -> None:
    loaded = load_rig(HARDWARE_DIR / f"{name}.toml")
    assert loaded.drive_watchdog_off is off
    warning = loaded.drive_watchdog_warning
    assert (warning is not None) is off
    if warning is not None:
        assert "no drive-side watchdog" in warning and "last current" in warning


def test_the_edges_of_the_watchdog_range_load(tmp_path: Path) -> None:
    for watchdog, host in (("1.0", "0.01"), ("0.002", "0.001")):
        path = _edited(
            tmp_path, EPOS2, ("watchdog_timeout = 0.05", f"watchdog_timeout = {watchdog}"),
            ("host_heartbeat_period = 0.01", f"host_heartbeat_period = {host}"),
        )
        loaded = load_rig(path)
        assert (loaded.wheel.watchdog_timeout, loaded.canopen.host_heartbeat_period) == (
            float(watchdog), float(host)
        )


def _imports(module: str) -> set[str]:
    """Every module ``module``'s source imports, type-only imports included."""
    import ast
    import importlib

    source = Path(importlib.import_module(module).__file__ or "").read_text(encoding="utf-8")
    tree = ast.parse(source)
    imported = {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    return imported | {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}


@pytest.mark.parametrize(
    ("module", "back"),
    [("rwp_twin.can.registry", "rwp_twin.can.rig"),  # rig.py imports the registry's tables
     ("rwp_twin.can.protocol", "rwp_twin.can.startup")],  # startup.py walks the protocol's steps
)  # fmt: skip
def test_the_can_modules_form_no_type_only_import_cycle(module: str, back: str) -> None:
    """Issue 20: both went back through a type-only import."""
    assert module in _imports(back) and back not in _imports(module)
