"""The catching probability over plants drawn from an identification, and the options of
``region``, ``simulate --monte-carlo`` and ``bench region`` that take the covariance."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.params import Uncertainty, params_to_toml, rig
from rwp_twin.region.map import catching_map, catching_probability

THETA = np.linspace(-0.2, 0.2, 5)
RATE = np.linspace(-1.0, 1.0, 5)
MAP = {"estimator": "true", "horizon": 2.0}


def weak_motor() -> object:
    """The rig with half its torque constant: the loop designed on the rig catches less
    (10 of the 5 × 5 cells it catches on the rig, 5 there)."""
    params = rig()
    return dataclasses.replace(params, motor=dataclasses.replace(
        params.motor, torque_constant=0.5 * params.motor.torque_constant))


def test_plants_equal_to_the_model_give_its_own_map():
    model = rig()
    result = catching_probability(model, [model, model], THETA, RATE, **MAP)
    assert result.probability is not None and result.plants == 2
    np.testing.assert_array_equal(result.probability, result.caught.astype(float))
    assert result.to_json()["probability"] == result.caught.astype(float).tolist()


def test_each_plant_runs_the_models_loop_and_counts_once():
    """The probability is the mean of the plants' own maps, each with the controller and the
    estimator of the model; the early stop proved per plant decides as the full horizon."""
    model, weak = rig(), weak_motor()
    result = catching_probability(model, [model, weak], THETA, RATE, **MAP)
    full_weak = catching_map(model, THETA, RATE, plant=weak, early=False, **MAP)
    own = catching_map(model, THETA, RATE, early=False, **MAP)
    np.testing.assert_array_equal(result.probability,
                                  (own.caught.astype(float) + full_weak.caught) / 2)
    # The weak motor loses cells the model catches: the probability is not the map.
    assert (full_weak.caught < own.caught).any()


def test_plants_beyond_viscous_run_in_one_batch_with_their_own_maps_counts():
    """With a Coulomb bearing no stop rule can run: every plant's grid goes into one batch
    (no rule designed per plant), and each cell still counts what that plant's own map
    (per-plant batch, the same noise stream per cell) catches. Noise makes the streams
    matter."""
    from rwp_twin.params import FrictionLaw
    from rwp_twin.region import map as region_map

    base = rig()
    noisy = dataclasses.replace(base, sensors=dataclasses.replace(base.sensors, noise_std=2e-4))
    coulomb = dataclasses.replace(noisy, friction=dataclasses.replace(
        noisy.friction, flywheel=FrictionLaw(law="viscous+coulomb", coulomb=0.003,
                                              coulomb_speed=0.1)))
    weak = dataclasses.replace(coulomb, motor=dataclasses.replace(
        coulomb.motor, torque_constant=0.5 * coulomb.motor.torque_constant))
    options = {"estimator": "homd-bias", "horizon": 2.0}
    designed = []
    original = region_map.design_stop_rule

    def counting(*args, **kwargs):
        designed.append(1)
        return original(*args, **kwargs)

    region_map.design_stop_rule = counting
    try:
        result = catching_probability(coulomb, [coulomb, weak], THETA, RATE, **options)
    finally:
        region_map.design_stop_rule = original
    assert len(designed) == 1  # the model's map alone (its rule is shown, not used)
    own = [catching_map(coulomb, THETA, RATE, plant=plant, **options).caught
           for plant in (coulomb, weak)]
    np.testing.assert_array_equal(result.probability, (own[0] + own[1].astype(float)) / 2)
    assert (own[1] < own[0]).any()


def test_plants_beyond_viscous_in_one_batch_read_the_pendulum_sensor_asked_for():
    """``pendulum_sensor`` reaches the one batch of every plant (``region --uncertainty`` of
    an identified file with a Coulomb bearing passes it): each cell counts what the plant's
    own map on the accelerometers catches."""
    from rwp_twin.params import FrictionLaw

    base = rig()
    coulomb = dataclasses.replace(base, friction=dataclasses.replace(
        base.friction, flywheel=FrictionLaw(law="viscous+coulomb", coulomb=0.003,
                                             coulomb_speed=0.1)))
    weak = dataclasses.replace(coulomb, motor=dataclasses.replace(
        coulomb.motor, torque_constant=0.5 * coulomb.motor.torque_constant))
    theta, rate = np.linspace(-0.2, 0.2, 3), np.linspace(-1.0, 1.0, 2)
    options = {"estimator": "homd-bias", "horizon": 1.5, "pendulum_sensor": "accelerometers"}
    result = catching_probability(coulomb, [coulomb, weak], theta, rate, **options)
    assert result.pendulum_sensor == "accelerometers"
    own = [catching_map(coulomb, theta, rate, plant=plant, **options).caught
           for plant in (coulomb, weak)]
    np.testing.assert_array_equal(result.probability, (own[0] + own[1].astype(float)) / 2)


@pytest.fixture
def uncertain_file(tmp_path):
    params = rig()
    table = Uncertainty(("a1", "b1", "b2"), (params.a1, params.b1, params.b2),
                        ((0.25, 0.0, 0.0), (0.0, 1e-3, 0.0), (0.0, 0.0, 0.04)))
    path = tmp_path / "twin.toml"
    path.write_text(params_to_toml(dataclasses.replace(params, uncertainty=table)))
    return path


def test_region_writes_the_probability_beside_caught(tmp_path, uncertain_file, capsys):
    out = tmp_path / "region.json"
    assert main(["region", "--uncertainty", str(uncertain_file), "--plants", "3",
                 "--theta=-0.2:0.2:3", "--theta-dot=-1:1:2", "--horizon", "2",
                 "--estimator", "true", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    probability = np.array(data["probability"])
    assert probability.shape == np.array(data["caught"]).shape == (2, 3)
    assert data["plants"] == 3
    assert set(np.round(probability * 3).ravel()) <= {0.0, 1.0, 2.0, 3.0}
    assert "probability over 3 plants" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--plants", "3"], "--plants: only with --uncertainty FILE"),
    (["--uncertainty", "{bare}"], "no [uncertainty] table"),
    (["--uncertainty", "{file}", "--plants", "0"], "--plants"),
    (["--uncertainty", "{missing}"], "missing.toml"),
])
def test_region_refuses_bad_uncertainty_options_in_one_line(tmp_path, uncertain_file, capsys,
                                                            monkeypatch, argv, message):
    from rwp_twin.region import map as region_map

    def reached(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("the work started before the options were checked")

    monkeypatch.setattr(region_map, "catching_map", reached)
    monkeypatch.setattr(region_map, "catching_probability", reached)
    bare = tmp_path / "bare.toml"
    bare.write_text(params_to_toml(rig()))
    names = {"bare": str(bare), "file": str(uncertain_file),
             "missing": str(tmp_path / "missing.toml")}
    argv = [a.format(**names) for a in argv]
    assert main(["region", "--theta=-0.2:0.2:3", "--theta-dot=-1:1:2", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0


def test_simulate_monte_carlo_draws_its_plants_from_the_file(tmp_path, uncertain_file, capsys):
    out = tmp_path / "mc.json"
    assert main(["simulate", "--monte-carlo", "2", "--uncertainty", str(uncertain_file),
                 "--within", "2", "--hold", "1", "--estimator", "true",
                 "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["uncertainty"]["names"] == ["a1", "b1", "b2"]
    draws = np.array(data["uncertainty"]["draws"])
    assert draws.shape == (2, 3) and data["spread"] is None
    # The model is the file's parameters: its a1, b1, b2 are the table's centre.
    assert data["runs"] == 2
    assert "drawn from the covariance of" in capsys.readouterr().out


def test_simulate_takes_uncertainty_only_with_monte_carlo(uncertain_file, capsys):
    assert main(["simulate", "--uncertainty", str(uncertain_file)]) == 2
    assert "--uncertainty: only with --monte-carlo N" in capsys.readouterr().err
