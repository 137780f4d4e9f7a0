"""How a log is judged clamped or free (probe I14, I15): by a robust spread of the
pendulum angle, so that a noisy encoder is no swing; a log declared clamped that swung is
named in a warning."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from rwp_twin.identify.logs import CLAMPED_SPREAD, read_log

DATA = Path(__file__).parent / "data" / "rig-2018"


def test_a_noisy_clamped_encoder_is_judged_clamped():
    # The probe's vise_noisy: ±1.1 mrad flicker every 500 rows spans 2.2 mrad peak to peak,
    # above the old 2 mrad span; the robust spread is what a swing would raise.
    vise = read_log(DATA / "vise-constant-0.5a.csv")
    flicker = np.where((np.arange(len(vise.t)) // 500) % 2 == 0, 0.0011, -0.0011)
    noisy = replace(vise, theta=vise.theta + flicker)
    assert noisy.kind == "clamped"
    assert "below 0.005 rad is clamped" in noisy.kind_reason()
    assert read_log(DATA / "chirp-a.csv").kind == "free-swing"
    spiky = replace(vise, theta=vise.theta + np.where(np.arange(len(vise.t)) == 10, 0.05, 0.0))
    assert spiky.kind == "clamped" and "not a swing" in (spiky.kind_warning() or "")
    assert CLAMPED_SPREAD < 0.2  # far below the chirps' swing


def test_a_log_declared_clamped_that_swung_is_named():
    chirp = read_log(DATA / "chirp-a.csv")
    lie = replace(chirp, declared_kind="clamped")
    warning = lie.kind_warning()
    assert warning is not None and "declared clamped" in warning and "it swung" in warning
    assert replace(chirp, declared_kind="free-swing").kind_warning() is None
