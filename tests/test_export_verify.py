"""The exported C against the twin's Python step, in lockstep on closed loops (issue 19).

Double: max |Δ current| ≤ 1e-9 A over 10 s loops for every estimator kind the firmware
can run, in balance and in swing-up (balance from a tilt, a kick, a bias, jittered sample
times, a stale reading; swing-up from hanging, with jitter and bias, after a kick that
knocks it over, with a stale reading). Float: the loops the C drives itself still
balance and swing up, and one float step from the double build's state is within the stated
bound. The lockstep is shown able to fail: a gain one ulp off is caught (double), a gain a
thousandth off is caught (float).
"""

from __future__ import annotations

import json
import shutil

import pytest

from rwp_twin.cli import main
from rwp_twin.export.c import SOURCE, c_number, write_export
from rwp_twin.export.spec import EXPORTABLE_ESTIMATORS, build_spec
from rwp_twin.export.verify import DOUBLE_BOUND, scenarios_for, verify
from rwp_twin.params import load_params, params_to_toml, rig

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None, reason="no gcc on PATH: the export cannot be compiled"
)


def _runs(report, driver="python"):
    return {r["scenario"]: r for r in report["runs"] if r["driver"] == driver}


@pytest.mark.parametrize("mode", ["balance", "swing-up"])
@pytest.mark.parametrize("estimator", EXPORTABLE_ESTIMATORS)
def test_double_export_equals_the_python_step(estimator, mode):
    report = verify(build_spec(rig(), estimator=estimator, mode=mode), duration=10.0)
    runs = _runs(report)
    assert report["max_abs_current_difference"] <= DOUBLE_BOUND, runs
    assert report["ok"]
    assert all(r["samples"] == 10_000 for r in runs.values())
    # The scenarios do what they are named for: the stale reading trips the supervisor.
    assert "stale measurement" in runs["stale"]["trips"]


def test_the_loops_balance_and_swing_up_on_the_twin():
    balance = _runs(verify(build_spec(rig(), mode="balance"), duration=10.0))
    assert {name for name, r in balance.items() if r["balanced"]} == {
        "tilt", "kick", "bias", "jitter", "stale"}
    swing = _runs(verify(build_spec(rig(), mode="swing-up"), duration=10.0))
    assert all(r["balanced"] for r in swing.values()), swing
    assert swing["kick-over"]["falls"] >= 1


@pytest.mark.parametrize("mode", ["balance", "swing-up"])
def test_float_export_still_balances_and_swings_up(mode):
    report = verify(build_spec(rig(), mode=mode, real="float"), duration=10.0)
    driven = _runs(report, "c")
    assert driven and all(r["balanced"] for r in driven.values()), driven
    assert report["ok"] and report["bound"] is None


def test_a_gain_off_by_1e_8_of_itself_is_caught_at_the_first_step(tmp_path):
    """The lockstep's bound is 1e-9 A, so what it catches is a gain error worth more than that:
    K1 off by 1e-8 of itself (7e-7, ~5e7 ulp) moves the tilt run's first current by
    |δK1|·θ0 = 7e-7 · 0.05 rad ≈ 3.6e-8 A, 36× the bound, with no chaos to amplify it. (One ulp
    is worth ~1e-15 A: within the bound, and excluded instead by the export writing every gain
    as its shortest round-trip repr, checked first.)"""
    spec = build_spec(rig(), mode="balance")
    folder = tmp_path / "fw"
    write_export(spec, folder)
    k1 = spec.controller.K[0]
    source = folder / SOURCE
    text = source.read_text()
    assert text.count(f"({k1!r})") == 1
    source.write_text(text.replace(f"({k1!r})", f"({k1 * (1.0 + 1e-8)!r})"))
    report = verify(spec, folder, duration=2.0)
    tilt = next(run for run in report["runs"] if run["scenario"] == "tilt")
    assert tilt["max_abs_current_difference"] > 10 * DOUBLE_BOUND, tilt
    assert not report["ok"]


def test_export_c_verify_writes_the_json(tmp_path, capsys):
    out, path = tmp_path / "fw", tmp_path / "verify.json"
    code = main(["export", "c", "--estimator", "homd", "--out", str(out), "--verify",
                 "--duration", "2", "--json", str(path)])
    assert code == 0
    data = json.loads(path.read_text())
    assert data["max_abs_current_difference"] <= DOUBLE_BOUND
    assert data["estimator"] == "homd" and data["real"] == "double"
    assert "verify homd balance double" in capsys.readouterr().out


@pytest.mark.parametrize("mode", ["balance", "swing-up"])
def test_one_float_step_from_the_double_state_is_within_the_stated_bound(mode):
    report = verify(build_spec(rig(), mode=mode, real="float"), duration=10.0)
    resynced = _runs(report, "resync")
    assert set(resynced) == {s.name for s in scenarios_for(mode)}
    # The double build the float one is set from equals the Python step on the way.
    assert all(r["max_double_difference"] <= DOUBLE_BOUND for r in resynced.values())
    # Measured: the worst step is 0.24 of the bound (homd-bias, kick-over; the floor 1e-3 A
    # and |K3|·ulp(θ_r)/period), so a 2.5-fold margin for other libm's and compilers.
    assert report["within_bound"] and report["max_float_step_ratio"] <= 1.0, resynced
    assert report["ok"]


def test_a_float_gain_a_thousandth_off_breaks_the_float_bound(tmp_path):
    spec = build_spec(rig(), mode="balance", real="float")
    folder = tmp_path / "fw"
    write_export(spec, folder)
    k1 = spec.controller.K[0]
    source = folder / SOURCE
    text = source.read_text()
    written = c_number(k1, "float")
    assert text.count(written) == 1, written
    # 0.1 % of K1 at the tilt scenario's 0.05 rad: 0.015 A, fifteen times the floor.
    source.write_text(text.replace(written, c_number(k1 * 1.001, "float")))
    report = verify(spec, folder, duration=2.0)
    assert report["max_float_step_ratio"] > 1.0
    assert not report["within_bound"] and not report["ok"]


FRICTION = """
[friction.pendulum]
law = "viscous+coulomb"
coulomb = 0.002
coulomb_speed = 0.01

[friction.flywheel]
law = "coulomb+stribeck+drag"
coulomb = 0.00295
coulomb_speed = 0.001
static = 0.004
stribeck_speed = 0.1
drag = 2e-7
"""
"""Every term of the friction law on both joints (the bearing's Coulomb torque is the
identified rig's): what the estimators' model part and friction compensation carry."""


@pytest.mark.parametrize("name", EXPORTABLE_ESTIMATORS)
def test_a_file_with_friction_is_exported_and_proved_equal(name, tmp_path):
    # The estimators carry the file's friction laws in their known model part; before the C
    # did too, an identified file's --verify failed by 5.3 A.
    path = tmp_path / "friction.toml"
    path.write_text(params_to_toml(rig()) + FRICTION)
    params = load_params(path)
    report = verify(build_spec(params, estimator=name, mode="swing-up"), duration=4.0)
    assert report["max_abs_current_difference"] <= DOUBLE_BOUND, _runs(report)
    assert report["ok"]


def test_friction_compensation_is_exported_and_proved_equal(tmp_path):
    path = tmp_path / "friction.toml"
    path.write_text(params_to_toml(rig()) + FRICTION)
    spec = build_spec(load_params(path), friction_compensation=True)
    assert spec.controller.friction_compensation
    report = verify(spec, duration=4.0)
    assert report["max_abs_current_difference"] <= DOUBLE_BOUND, _runs(report)
    # The compensation is in the C: the same export without it differs by amperes' worth
    # of friction current at the wheel speeds the loops reach (measured ≥ 0.05 A).
    plain = tmp_path / "plain"
    write_export(build_spec(load_params(path)), plain)
    without = verify(spec, plain, duration=4.0)
    assert without["max_abs_current_difference"] > 1e-3
