"""The bias observers hanging as well as upright (issue 18 item 5).

Before the fix the HOMD-bias observer's replay of the rig's hanging chirp-b ended at a
bias of 3.55 rad and the constant-gain observer's at −2.01 rad: their bias injection has
one sign, stable only above the horizontal. Both now switch it with sign(cos q), as the
reduced-order observer does, so the estimate of δ does not depend on the equilibrium.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from plant_harness import settling_time, simulate

from rwp_twin.bench.chatter import run_estimator as replay_motion
from rwp_twin.control.step import ControlStep
from rwp_twin.estimators import make_estimator
from rwp_twin.identify.logs import read_log
from rwp_twin.identify.offline import run_estimator
from rwp_twin.params import rig
from rwp_twin.plant.simulated import SimulatedPlant

DATA = Path(__file__).parent / "data" / "rig-2018"
BIAS_KINDS = ("homd-bias", "constant-gain", "canonical", "reduced")
DT = 1e-3
DELTA = 0.02


@pytest.mark.parametrize("name", BIAS_KINDS)
@pytest.mark.parametrize("log", ["chirp-a.csv", "chirp-b.csv"])
def test_replay_of_a_hanging_chirp_gives_the_encoders_offset(name, log):
    # The encoder is its own reference: its offset is 0 (the target: within 0.01 rad).
    data = read_log(DATA / log)
    estimator = make_estimator(name, rig(), float(np.median(np.diff(data.t))))
    bias = run_estimator(data, estimator)[:, 3]
    late = data.t > data.t[0] + 2.0
    # Measured: final 0.002–0.004 rad (homd-bias, reduced), −0.005 to −0.003 (constant-gain),
    # 0.015–0.017 (canonical, whose faster poles (−10, −12, −14) follow the chirp's model
    # error most: its mean after 2 s is 0.003–0.004 rad); before the fix 3.55 and −2.01 rad.
    limit = 0.02 if name == "canonical" else 0.01
    assert abs(bias[-1]) < limit, f"{name} on {log}: final bias {bias[-1]:.4g} rad"
    assert abs(np.mean(bias[late])) < 0.01, f"{name} on {log}: mean bias after 2 s"
    assert np.max(np.abs(bias[late])) < 0.05, f"{name} on {log}: the estimate wanders"


@pytest.mark.parametrize("name", ["homd-bias", "constant-gain"])
def test_a_known_offset_is_found_hanging(name):
    # Swinging ±0.3 rad about the bottom with δ = 0.02 rad; upright convergence is
    # tests/test_estimators_bias.py's (the gains there are the note's, unchanged).
    motion = simulate(rig(), (0.0, math.pi - 0.3, 0.0, 0.0), 12.0, DT)
    with np.errstate(all="ignore"):
        estimates = replay_motion(make_estimator(name, rig(), DT), motion, 0, 0, bias=DELTA)
    assert settling_time(DT, estimates[:, 3] - DELTA, 0.01 * DELTA) < 10.0


NO_TRUTH = np.zeros(5)
"""The true state the ``true`` estimator kind alone reads."""


@pytest.mark.parametrize("name", ["homd-bias", "constant-gain", "canonical"])
@pytest.mark.parametrize("theta0", [math.pi, 2.9], ids=["at-rest", "swinging"])
def test_the_loops_step_disarmed_below_learns_no_bias(name, theta0):
    # What the real-time loop runs while disarmed (issue 22, item 2): the controller in
    # balance mode lets the bias be learned, and the loop adds no gate of its own (its
    # Python gate went once the observers switched gain with sign(cos q)). Before that
    # fix, homd-bias learned d̂ ≈ π here in a few seconds (θ̂ ≈ 0: a ghost upright).
    params = rig()
    plant = SimulatedPlant(params, rng_seed=1)
    plant.reset(theta0=theta0)
    step = ControlStep(params, name, dt=1e-3)
    y_theta, y_wheel, _ = plant.reading()
    step.reset(y_theta, y_wheel, timestamp=0.0)
    bias, error = [], []
    for k in range(1, 8001):
        plant.advance(0.0, 1e-3)
        y_theta, y_wheel, _ = plant.reading()
        step.tick(y_theta, y_wheel, 0.0, NO_TRUTH, timestamp=k * 1e-3)
        bias.append(step.estimate[3])
        error.append(math.remainder(step.estimate[0] - y_theta, 2 * math.pi))
    assert step.mode_name == "balance", "the gate under test is the balance mode's"
    # Measured: |d̂| ≤ 3e-4 rad, |θ̂ − y| ≤ 2e-4 rad at the end (8 s, the rig's noise).
    assert np.nanmax(np.abs(bias)) < 0.01, f"{name}: learned a bias hanging disarmed"
    assert abs(error[-1]) < 0.01, f"{name}: θ̂ does not follow the reading"


# The lumped constants `rwp-twin identify LOG --out` fits on each chirp alone (viscous and
# Coulomb friction chosen by cross-validation): a1 [1/s²], b1 [rad/(s²·A)], b2.
FITTED = {"chirp-a.csv": (48.863, -1.48758, 31.3658), "chirp-b.csv": (48.8875, -1.48852, 31.3405)}


@pytest.mark.parametrize(("log", "fitted_on"), [("chirp-a.csv", "chirp-b.csv"),
                                                ("chirp-b.csv", "chirp-a.csv")])
def test_canonical_ends_within_a_hundredth_on_the_model_of_the_rig(log, fitted_on):
    # Why the canonical observer ends at 0.015–0.017 rad on the preset (issue 18 item 5):
    # its bias mode (poles −10, −12, −14: about 0.1 s) follows the model error w of the
    # chirp's ±5 A as d̃ ≈ w/(a1·cos q), and the preset's b1 = −1.391 is 7 % off the chirps'
    # −1.488: w ≈ 0.1·5 rad/s², d̃ ≈ 0.01–0.018 rad at the last sample, mid-chirp. With the
    # model fitted on the other chirp (left out: no fit to the log replayed) it is the
    # encoder's offset, 0, to within 0.01 rad, like the slow observers on the preset.
    from rwp_twin.identify.model import Lumped
    from rwp_twin.identify.physical import params_of

    a1, b1, b2 = FITTED[fitted_on]
    model = params_of(Lumped(a1=a1, b1=b1, b2=b2), rig())
    assert model.a1 == pytest.approx(a1) and model.b1 == pytest.approx(b1)
    data = read_log(DATA / log)
    dt = float(np.median(np.diff(data.t)))
    on_model = run_estimator(data, make_estimator("canonical", model, dt))[:, 3]
    on_preset = run_estimator(data, make_estimator("canonical", rig(), dt))[:, 3]
    # Measured: 0.0029 (chirp-a), 0.0046 (chirp-b) on the fitted model; 0.0149, 0.0171 preset.
    assert abs(on_model[-1]) < 0.01, f"final bias {on_model[-1]:.4g} rad on the fitted model"
    late = data.t > data.t[-1] - 2.0
    # The ripple is the model error: it halves, at least, on the fitted model.
    assert np.std(on_model[late]) < 0.6 * np.std(on_preset[late])
