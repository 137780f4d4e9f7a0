"""Study specs: validation messages, expansion, seeds and chunking (no cluster needed)."""

from __future__ import annotations

import dataclasses
import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.params import design_study, rig
from rwp_twin.studies.chunk import model_params, plant_params
from rwp_twin.studies.expand import chunks, expand, noise_seeds, scenario_count
from rwp_twin.studies.spec import SpecError, load_spec, parse_spec

GOOD = """
[study]
preset = "rig"
seed = 4
draws = 3
duration = 1.0

[factors]
rate = { grid = [250, 500] }
theta0 = { linspace = [0.0, 0.1, 3] }
"sensors.noise_std" = { uniform = [0.0, 1e-4] }
"error.pendulum.mass" = { normal = [0.0, 0.05] }
estimator = "homd-bias"
"estimator.bias_gain" = -0.03
"""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def test_a_spec_with_several_mistakes_gets_one_line_each(tmp_path, capsys):
    path = write(
        tmp_path,
        """
        [study]
        preset = "rigg"
        draws = 0
        colour = "red"

        [success]
        settle_band = -1

        [factors]
        "flywheel.diameter" = { grid = [0.1, -0.2] }
        "pendulum.mas" = 0.5
        rate = { uniform = [100, 200] }
        theta0 = { linspace = [0, 0.1] }
        estimator = { grid = ["homd", "kalman"] }
        "estimator.bias_gain" = { grid = [-0.01, -0.02] }
        "error.sensors.noise_std" = { uniform = [0, 0.1] }
        "sensors.wheel_cpr" = 47.5
        """,
    )
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert all(line.startswith(f"rwp-twin sweep: error: {path}: [") for line in lines), lines
    expected = [
        "[study] colour: unknown key",
        "[study] preset: unknown preset 'rigg'",
        "[study] draws: must be positive, got 0",
        "[study] duration: missing key",
        "[success] settle_band: must be positive, got -1",
        '"flywheel.diameter": grid value must not be negative, got -0.2',
        '"pendulum.mas": unknown factor',
        '"rate": a whole-number factor or one that is one value per compiled batch takes a '
        "grid or linspace, not uniform",
        '"theta0": linspace must be [start, stop, count]',
        "\"estimator\": grid value unknown estimator 'kalman'",
        '"error.sensors.noise_std": model error applies to positive quantities',
        '"sensors.wheel_cpr": must be a whole number, got 47.5',
    ]
    assert len(lines) == len(expected), lines
    for fragment in expected:
        assert sum(fragment in line for line in lines) == 1, (fragment, lines)
    assert not (tmp_path / "out").exists()


def test_estimator_options_are_checked_against_every_swept_estimator(tmp_path):
    path = write(
        tmp_path,
        """
        [study]
        duration = 1
        [factors]
        estimator = { grid = ["homd-bias", "homd"] }
        "estimator.bias_gain" = -0.02
        """,
    )
    with pytest.raises(SpecError, match="estimator 'homd' has no option 'bias_gain'"):
        load_spec(path)


def test_a_draw_outside_the_range_of_a_factor_is_a_spec_error(tmp_path):
    path = write(
        tmp_path,
        """
        [study]
        duration = 1
        draws = 200
        [factors]
        "pendulum.mass" = { normal = [0.1, 0.1] }
        """,
    )
    with pytest.raises(SpecError, match=r'"pendulum\.mass": a normal draw must be positive'):
        expand(load_spec(path))


def test_expansion_is_the_grid_times_the_draws_and_reproducible(tmp_path):
    spec = load_spec(write(tmp_path, GOOD))
    scenarios = expand(spec)
    assert scenario_count(spec) == len(scenarios) == 2 * 3 * 3
    # The last grid factor varies fastest; the draws of a grid point are adjacent.
    assert scenarios.values["rate"].tolist() == [250] * 9 + [500] * 9
    assert scenarios.values["theta0"][:9].tolist() == [0.0] * 3 + [0.05] * 3 + [0.1] * 3
    assert scenarios.draw.tolist() == [0, 1, 2] * 6
    assert set(scenarios.constants) == {"estimator", "estimator.bias_gain"}
    again = expand(load_spec(write(tmp_path, GOOD, "copy.toml")))
    for name, column in scenarios.values.items():
        assert np.array_equal(column, again.values[name])
    assert np.array_equal(scenarios.noise_seed, again.noise_seed)
    assert len(set(scenarios.noise_seed.tolist())) == len(scenarios)
    # A scenario's seed depends on its number only, not on the study's size.
    assert np.array_equal(noise_seeds(4, np.arange(5)), scenarios.noise_seed[:5])
    other = dataclasses.replace(spec, seed=5)
    assert not np.array_equal(expand(other).noise_seed, scenarios.noise_seed)


def test_chunks_cover_every_scenario_once_and_never_mix_loop_rates(tmp_path):
    spec = dataclasses.replace(load_spec(write(tmp_path, GOOD)), chunk_size=4)
    scenarios = expand(spec)
    plan = chunks(spec, scenarios)
    rows = np.concatenate([c.rows for c in plan])
    assert sorted(rows.tolist()) == list(range(len(scenarios)))
    assert [c.index for c in plan] == list(range(len(plan)))
    for chunk in plan:
        assert len(chunk.rows) <= 4
        assert len(set(scenarios.values["rate"][chunk.rows].tolist())) == 1
    assert len(plan) == 6  # 9 scenarios per rate → 4 + 4 + 1, twice


def test_design_factors_change_the_model_and_errors_only_the_plant():
    base = rig()
    model = model_params(base, {"pendulum.mass": 0.6, "motor.max_current": 4.0})
    assert model.pendulum.mass == 0.6 and model.motor.max_current == 4.0
    plant = plant_params(
        model,
        {"error.pendulum.mass": 0.1, "error.flywheel.inertia": -0.2, "sensors.wheel_cpr": 512.0},
    )
    assert plant.pendulum.mass == pytest.approx(0.66, rel=1e-15)
    assert plant.flywheel.inertia == pytest.approx(0.8 * base.flywheel.inertia, rel=1e-15)
    assert plant.sensors.wheel_cpr == 512 and isinstance(plant.sensors.wheel_cpr, int)
    assert model.sensors.wheel_cpr == base.sensors.wheel_cpr
    # A disk factor on the design-study geometry; a material sets the density.
    steel = model_params(design_study(), {"flywheel.material": "steel", "flywheel.diameter": 0.1})
    assert steel.flywheel.density == 7850.0 and steel.flywheel.diameter == 0.1
    assert steel.rotor_inertia == pytest.approx(
        1.81e-5 + 0.5 * 7850.0 * 0.02 * np.pi * 0.05**2 * 0.05**2, rel=1e-12
    )
    # Model error on a disk flywheel: its mass and inertia become explicit, then scaled.
    scaled = plant_params(steel, {"error.flywheel.inertia": 0.1})
    assert scaled.rotor_inertia == pytest.approx(1.1 * steel.rotor_inertia, rel=1e-14)
    assert scaled.flywheel.total_mass == pytest.approx(steel.flywheel.total_mass, rel=1e-15)


def test_a_good_spec_parses_from_data_with_defaults():
    data = {"study": {"duration": 2.0}, "factors": {"theta0": 0.05}}
    spec = parse_spec(data, "<data>", Path.cwd())
    assert spec.draws == 1 and spec.seed == 0 and spec.success.settle_band == 0.01
    assert spec.base == rig()
    assert len(expand(spec)) == 1


def test_a_bad_estimator_option_value_is_caught_before_the_run(tmp_path):
    path = write(
        tmp_path,
        """
        [study]
        duration = 1
        [factors]
        estimator = "homd"
        "estimator.discretization" = "trapezoid"
        """,
    )
    with pytest.raises(SpecError, match=r"\[factors\] estimator options: .*trapezoid"):
        load_spec(path)


def test_an_output_folder_is_reused_only_by_resume_of_the_same_study(tmp_path):
    from rwp_twin.errors import UserError
    from rwp_twin.studies import store

    spec = load_spec(write(tmp_path, GOOD))
    scenarios = expand(spec)
    info = store.manifest(spec, scenarios, len(chunks(spec, scenarios)))
    out = tmp_path / "out"
    store.prepare(out, spec, GOOD, info, resume=False)
    assert json.loads((out / "study.json").read_text())["digest"] == spec.digest
    with pytest.raises(UserError, match="already holds this study; pass --resume"):
        store.prepare(out, spec, GOOD, info, resume=False)
    store.prepare(out, spec, GOOD, info, resume=True)  # the same study: accepted
    other = load_spec(write(tmp_path, GOOD.replace("seed = 4", "seed = 5"), "other.toml"))
    assert other.digest != spec.digest
    with pytest.raises(UserError, match="holds another study"):
        store.prepare(out, other, GOOD, info, resume=True)
    # Comments and layout are not part of the study.
    assert load_spec(write(tmp_path, "# note\n" + GOOD, "commented.toml")).digest == spec.digest
