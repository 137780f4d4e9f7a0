"""The pendulum on the accelerometers through the one sensor block: the fused runner, its
tick-by-tick path and the batch (region, Monte Carlo) run the same compiled model."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.control.pendulum_sensor import sensor_block
from rwp_twin.control.step import ControlStep
from rwp_twin.errors import UserError
from rwp_twin.params import Accelerometers, Params, rig
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.runner import ClosedLoop


def quiet_rig() -> Params:
    # Ideal encoders and noiseless boards: no noise is drawn, so a batch scenario and a
    # single run see the very same readings whatever their seeds.
    return dataclasses.replace(rig(), sensors=dataclasses.replace(rig().sensors, noise_std=0.0))


def loop_on_accelerometers(params: Params, theta0: float) -> ClosedLoop:
    loop = ClosedLoop(SimulatedPlant(params, rng_seed=0), ControlStep(params, "homd-bias"),
                      sensor_block(params, "accelerometers"))
    loop.reset(theta0=theta0)
    return loop


def test_tick_by_tick_is_the_fused_run_on_the_accelerometers():
    params = dataclasses.replace(quiet_rig(), accelerometers=Accelerometers(noise_std=0.01))
    fused = loop_on_accelerometers(params, 0.03)
    fused.run(400)
    ticked = loop_on_accelerometers(params, 0.03)
    for _ in range(400):
        ticked.tick()
    assert np.array_equal(fused.plant.state, ticked.plant.state)
    assert np.array_equal(fused.step.estimate, ticked.step.estimate)
    assert np.array_equal(fused.sensor.state, ticked.sensor.state)


def test_batch_scenarios_are_single_runs_on_the_accelerometers():
    params, theta0 = quiet_rig(), np.array([0.04, -0.03])
    result = run_batch(params, theta0=theta0, duration=1.0, pendulum_sensor="accelerometers")
    encoder = run_batch(params, theta0=theta0, duration=1.0)
    for i in range(2):
        loop = loop_on_accelerometers(params, float(theta0[i]))
        loop.run(1000)
        assert np.array_equal(result.final_state[i], loop.plant.state)
        assert np.array_equal(result.final_estimate[i], loop.step.estimate)
        # The accelerometer path is another measurement: not the encoder's run.
        assert not np.array_equal(result.final_state[i], encoder.final_state[i])


def test_the_stop_rule_refuses_the_accelerometers():
    with pytest.raises(ValueError, match="encoder"):
        run_batch(rig(), duration=1.0, stop_rule=np.zeros(3), pendulum_sensor="accelerometers")


def test_a_bad_sensor_name_is_one_line():
    with pytest.raises(UserError, match="pendulum sensor must be one of"):
        sensor_block(rig(), "gyro")


def test_region_on_the_accelerometers_is_no_larger_than_on_the_encoder(capsys, tmp_path):
    # The target: the catching region with accelerometers is computed and is no
    # larger than with the encoder.
    import json

    cells = {}
    for sensor in ("encoder", "accelerometers"):
        out = tmp_path / f"{sensor}.json"
        assert main(["region", "--preset", "rig", "--theta", "-0.2:0.2:5", "--theta-dot",
                     "-1:1:3", "--horizon", "1.5", "--pendulum-sensor", sensor,
                     "--json", str(out)]) == 0
        document = json.loads(out.read_text())
        assert document["pendulum_sensor"] == sensor
        cells[sensor] = np.array(document["caught"])
    assert "pendulum on the accelerometers" in capsys.readouterr().out
    assert cells["accelerometers"].sum() <= cells["encoder"].sum()
    assert cells["accelerometers"].sum() > 0
    assert not (cells["accelerometers"] & ~cells["encoder"]).any()


def test_monte_carlo_runs_on_the_accelerometers(tmp_path, capsys):
    out = tmp_path / "mc.json"
    assert main(["simulate", "--preset", "rig", "--monte-carlo", "2", "--within", "2",
                 "--hold", "1", "--pendulum-sensor", "accelerometers", "--json", str(out)]) == 0
    assert "Monte Carlo        2 swing-ups" in capsys.readouterr().out
    # Swing-ups indeed (--monte-carlo starts in swing-up mode): the pumping spins the wheel
    # (measured 70 rad/s in 3 s; a controller left in balance mode sent nothing: 0 rad/s).
    assert json.loads(out.read_text())["max_wheel_speed"] > 10.0


def test_bench_accelerometers_prints_both_paths(capsys):
    assert main(["bench", "accelerometers", "--preset", "rig", "--repeats", "1", "--steps", "50",
                 "--batch-size", "4", "--batch-steps", "5"]) == 0
    out = capsys.readouterr().out
    for label in ("fused runner, encoder", "fused runner, accelerometers", "accelerometers add",
                  "target ≤ 2×", "scenario-steps/s  (cost ratio"):
        assert label in out


def test_a_study_sweeps_the_pendulum_sensor(tmp_path):
    from rwp_twin.studies.chunk import run_chunk
    from rwp_twin.studies.dask_run import chunk_input, core_of
    from rwp_twin.studies.expand import chunks, expand
    from rwp_twin.studies.spec import load_spec

    spec_file = tmp_path / "spec.toml"
    spec_file.write_text('[study]\npreset = "rig"\nduration = 1.5\n\n[success]\n'
                         'steady_window = 0.5\n\n[factors]\n'
                         'pendulum_sensor = { grid = ["encoder", "accelerometers"] }\n'
                         'theta0 = { grid = [0.02, 0.04] }\n', encoding="utf-8")
    spec = load_spec(spec_file)
    scenarios = expand(spec)
    groups = chunks(spec, scenarios)
    assert len(groups) == 2  # one compiled batch per sensor
    settled = {}
    for group in groups:
        sensor = str(scenarios.values["pendulum_sensor"][group.rows[0]])
        assert {str(v) for v in scenarios.values["pendulum_sensor"][group.rows]} == {sensor}
        figures = run_chunk(core_of(spec, scenarios), chunk_input(scenarios, group), None)
        settled[sensor] = figures["rms_current"]
    assert not np.array_equal(settled["encoder"], settled["accelerometers"])


def test_a_study_refuses_an_unknown_pendulum_sensor(tmp_path):
    from rwp_twin.studies.spec import SpecError, load_spec

    spec_file = tmp_path / "spec.toml"
    spec_file.write_text('[study]\npreset = "rig"\n\n[factors]\npendulum_sensor = "gyro"\n',
                         encoding="utf-8")
    with pytest.raises(SpecError, match="unknown pendulum sensor 'gyro'"):
        load_spec(spec_file)
