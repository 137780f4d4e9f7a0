"""Parameters: presets, derived constants, TOML loading and the errors of bad files."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rwp_twin import params as P
from rwp_twin.cli import main

HARDWARE = Path(__file__).resolve().parents[1] / "hardware" / "params"


def test_design_study_derived_constants_by_hand() -> None:
    p = P.design_study()
    r = 0.113 / 2
    disk = 2698.9 * 0.020 * math.pi * r**2
    jr = 1.81e-5 + 0.5 * disk * r**2
    ml = 0.350 * 0.35 + disk * 0.5
    j = 0.005 + 0.350 * 0.35**2 + disk * 0.5**2
    assert p.flywheel.total_mass == pytest.approx(disk, rel=1e-15)
    assert p.rotor_inertia == pytest.approx(jr, rel=1e-15)
    assert p.ml == pytest.approx(ml, rel=1e-15)
    assert p.J == pytest.approx(j, rel=1e-15)
    assert p.a1 == pytest.approx(ml * 9.81 / j, rel=1e-15)
    assert p.b1 == pytest.approx(-0.0369 / j, rel=1e-15)
    assert p.b2 == pytest.approx((j + jr) * 0.0369 / (j * jr), rel=1e-15)


def test_rig_preset_uses_explicit_rotor() -> None:
    p = P.rig()
    assert p.rotor_inertia == 0.001248
    assert p.flywheel.total_mass == 0.35
    assert p.J == pytest.approx(0.0038 + 0.578 * 0.10**2 + 0.35 * 0.22**2, rel=1e-15)
    # a disk of the same mass and inertia: J = m r^2 / 2
    r = p.flywheel.display_diameter / 2
    assert 0.5 * 0.35 * r**2 == pytest.approx(0.001248, rel=1e-12)


def test_rig_wheel_geometry_is_the_equivalent_disk_of_its_identified_rotor() -> None:
    """The disk alone (explicit mass and inertia dropped) gives the same model to 1e-9."""
    p = P.rig()
    disk = p.with_flywheel(mass=None, inertia=None)
    assert disk.flywheel.total_mass == pytest.approx(0.35, rel=1e-12)
    assert disk.rotor_inertia == pytest.approx(0.001248, rel=1e-12)
    assert p.flywheel.diameter == pytest.approx(0.169, abs=5e-4)
    for name in ("a1", "b1", "b2"):
        assert getattr(disk, name) == pytest.approx(getattr(p, name), rel=1e-9), name
    # The shipped file carries the same disk to full precision (J_r grows as D⁴).
    shipped = P.load_params(HARDWARE / "rig.toml").with_flywheel(mass=None, inertia=None)
    assert shipped.b2 == pytest.approx(p.b2, rel=1e-9)
    disk_geometry = P.equivalent_disk(P.RIG_ROTOR_MASS, P.RIG_ROTOR_INERTIA, P.ALUMINIUM_DENSITY)
    assert (p.flywheel.diameter, p.flywheel.thickness) == pytest.approx(disk_geometry, rel=1e-12)


def test_hub_mass_adds_to_rotor_mass_and_diameter_zero_is_bare_hub() -> None:
    p = P.design_study().with_flywheel(hub_mass=0.1)
    assert p.flywheel.total_mass == pytest.approx(p.flywheel.disk_mass + 0.1)
    bare = P.design_study().with_diameter(0.0)
    assert bare.flywheel.total_mass == 0.0
    assert bare.rotor_inertia == 1.81e-5


@pytest.mark.parametrize("name", ["design-study", "rig"])
def test_shipped_parameter_files_equal_presets(name: str) -> None:
    assert P.load_params(HARDWARE / f"{name}.toml") == P.preset(name)


def test_round_trip_through_toml(tmp_path: Path) -> None:
    p = P.design_study().with_flywheel(friction=1e-4, hub_mass=0.05)
    path = tmp_path / "p.toml"
    path.write_text(P.params_to_toml(p))
    assert P.load_params(path) == p


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


def _rig_text(**overrides: str) -> str:
    text = P.params_to_toml(P.rig())
    for old, new in overrides.items():
        assert old in text
        text = text.replace(old, new)
    return text


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("mass = 0.578", "mass = -0.578", "[pendulum] mass: must be positive"),
        ("com_distance = 0.1", "com_distance = nan", "[pendulum] com_distance: must be finite"),
        ("inertia = 0.0038", "inertia = inf", "[pendulum] inertia: must be finite"),
        ("resistance = 0.608", "resistance = 0.0", "[motor] resistance: must be positive"),
        ("inertia = 0.001248", "inertia = -1e-3", "[flywheel] inertia: must be positive"),
        (
            "hub_mass = 0.0\nfriction = 0.0",
            "hub_mass = 0.0\nfriction = -0.1",
            "[flywheel] friction",
        ),
        ("distance = 0.22", "distance = 0.22\ncolour = 1", "[flywheel] colour: unknown key"),
        ("max_current = 5.0\n", "", "[motor] max_current: missing key"),
        ("torque_constant = 0.0369", 'torque_constant = "big"', "expected a number"),
        ("wheel_cpr = 48", "wheel_cpr = 48.5", "[sensors] wheel_cpr: must be a whole number"),
        ("[sensors]", "[sensor]", "[sensor]: unknown section"),
        ("mass = 0.35\n", "", "[flywheel] mass: missing key"),
        # Probe: these overflowed (OverflowError, LinAlgError) or printed a1 = inf.
        ("com_distance = 0.1", "com_distance = 1e200",
         "[pendulum] com_distance: 1e+200 m is outside (0, 10] m"),
        ("distance = 0.22", "distance = 1e300", "[flywheel] distance: 1e+300 m is outside"),
        ("mass = 0.578", "mass = 1e308", "[pendulum] mass: 1e+308 kg is outside (0, 1000] kg"),
        ("[pendulum]", "gravity = 1e308\n[pendulum]", "gravity: 1e+308 m/s² is outside"),
        ("wheel_cpr = 48", "wheel_cpr = 9223372036854775808",
         "[sensors] wheel_cpr: 9223372036854775808 is outside [0, 16777216]"),
        ("pendulum_bias = 0.0", "pendulum_bias = 7.0", "[sensors] pendulum_bias: 7 rad is outside"),
    ],
)
def test_bad_files_rejected_with_one_line(tmp_path: Path, old: str, new: str, message: str) -> None:
    path = _write(tmp_path, _rig_text(**{old: new}))
    with pytest.raises(P.ParameterError) as info:
        P.load_params(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(str(path))
    assert message in text


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (P.params_to_toml(P.rig()).encode("utf-16"), "not UTF-8 text (byte 0 is 0xff)"),
        ("# é\n".encode("latin-1"), "not UTF-8 text (byte 2 is 0xe9)"),
        (b"\x00\x01\xfe\xff", "not UTF-8 text (byte 2 is 0xfe)"),
        (b"a = " + b"[" * 5000 + b"]" * 5000, "not valid TOML: nested too deeply"),
    ],
)
def test_undecodable_or_too_deep_files_rejected_with_one_line(
    tmp_path: Path, content: bytes, message: str
) -> None:
    """Probe: UnicodeDecodeError and RecursionError tracebacks with exit status 1."""
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(P.ParameterError) as info:
        P.load_params(path)
    assert str(info.value).startswith(f"{path}: {message}") and "\n" not in str(info.value)


def test_missing_section_and_bad_toml(tmp_path: Path) -> None:
    path = _write(tmp_path, "[pendulum]\nmass = 1\n")
    with pytest.raises(P.ParameterError, match=r"\[flywheel\]: missing section"):
        P.load_params(path)
    path = _write(tmp_path, _rig_text(**{"com_distance = 0.1\n": ""}))
    with pytest.raises(P.ParameterError, match=r"\[pendulum\] com_distance: missing key"):
        P.load_params(path)
    path = _write(tmp_path, "[pendulum\n")
    with pytest.raises(P.ParameterError, match="not valid TOML"):
        P.load_params(path)
    with pytest.raises(P.ParameterError, match="no such parameter file"):
        P.load_params(tmp_path / "absent.toml")


def test_geometry_or_explicit_rotor_required(tmp_path: Path) -> None:
    text = P.params_to_toml(P.design_study()).replace("density = 2698.9\n", "")
    with pytest.raises(P.ParameterError, match=r"\[flywheel\] density: missing key"):
        P.load_params(_write(tmp_path, text))


def test_unknown_preset() -> None:
    with pytest.raises(P.ParameterError, match="unknown preset 'nope'"):
        P.preset("nope")


def test_cli_bad_file_exits_2_without_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write(tmp_path, _rig_text(**{"mass = 0.578": "mass = -1.0"}))
    assert main(["params", "--params", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "Traceback" not in err
    assert f"{path}: [pendulum] mass: must be positive" in err


def test_cli_params_json(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    assert main(["params", "--preset", "rig", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["params"]["flywheel"]["inertia"] == 0.001248
    assert data["derived"]["a1"] == pytest.approx(P.rig().a1)
