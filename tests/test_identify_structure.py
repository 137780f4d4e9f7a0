"""``identify --model`` (issue 17, item 3): candidate structures fitted, cross-validated and
chosen by the one-standard-error rule; the table, the JSON, a forced structure, the rows
that could not be predicted; and the issue's own measurement on the three clamped logs."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from rwp_twin.cli import main
from rwp_twin.identify import choose as choose_module
from rwp_twin.identify.choose import Candidate, evaluate, one_standard_error, score
from rwp_twin.identify.fit import FitResult
from rwp_twin.identify.logs import read_csv
from rwp_twin.identify.model import Lumped
from rwp_twin.identify.physical import lumped_of
from rwp_twin.identify.structure import CANDIDATES, by_name
from rwp_twin.params import rig

DATA = Path(__file__).parent / "data" / "rig-2018"
CLAMPED = [str(DATA / f"vise-constant-{a}a.csv") for a in ("0.25", "0.5", "0.625")]
CANDIDATE_KEYS = {"name", "parameters", "fit_rms", "cv_rms", "cv_se", "status", "reason",
                  "chosen", "absent", "lumped", "model_lag", "held_out", "seconds"}


def _candidate(name: str, cv: float | None, se: float | None, status: str = "ok") -> Candidate:
    result = FitResult(Lumped(49.0, -1.5, 31.0), {}, {}, [], [], None, None, [])
    return Candidate(by_name(name), result, [], [], 1.0, cv, se, status, None, 0.0)


def test_the_one_standard_error_rule_takes_the_simplest_within_one_error():
    # viscous+coulomb+drag is best; viscous+drag (one constant fewer) is within its s.e.
    candidates = [_candidate("viscous", 5.0, 0.5), _candidate("viscous+coulomb", 2.0, 0.3),
                  _candidate("viscous+drag", 1.05, 0.2),
                  _candidate("viscous+coulomb+drag", 1.0, 0.1),
                  _candidate("viscous+coulomb+drag+lag", 1.2, 0.1)]
    chosen = one_standard_error(candidates, {})
    assert chosen.structure.name == "viscous+drag" and chosen.chosen
    assert sum(c.chosen for c in candidates) == 1
    # Outside one error the better one wins.
    candidates = [_candidate("viscous+drag", 1.15, 0.2), _candidate("viscous+coulomb+drag",
                                                                    1.0, 0.1)]
    assert one_standard_error(candidates, {}).structure.name == "viscous+coulomb+drag"


def test_a_structure_that_cannot_be_predicted_is_never_chosen():
    candidates = [_candidate("viscous", None, None, "diverged"),
                  _candidate("viscous+coulomb", 3.0, 1.0)]
    assert one_standard_error(candidates, {}).structure.name == "viscous+coulomb"
    from rwp_twin.errors import UserError

    with pytest.raises(UserError, match="no candidate structure could be cross-validated"):
        one_standard_error([_candidate("viscous", None, None, "diverged")], {})


def test_structures_are_compared_on_the_logs_all_of_them_predicted():
    a, b = _candidate("viscous", 9.0, 1.0), _candidate("viscous+coulomb", 9.0, 1.0)
    a.scores, b.scores = [1.0, 3.0, None], [2.0, 4.0, 0.5]
    choose_module.on_common_logs([a, b])
    assert (a.cv_rms, b.cv_rms) == (2.0, 3.0)
    assert a.cv_se == pytest.approx(math.sqrt(2.0) / math.sqrt(2.0))  # s.d. √2 over √2 logs


def test_a_diverged_fold_is_reported_not_averaged(monkeypatch):
    logs = [read_csv(Path(p)) for p in CLAMPED[:2]]
    real = choose_module.cross_validate

    def one_diverges(*args, **kwargs):
        rows = real(*args, **kwargs)
        rows[0].update(status="diverged", reason="the open-loop prediction left the finite "
                       "numbers at sample 7", theta_rms=None, wheel_rms=None)
        return rows

    monkeypatch.setattr(choose_module, "cross_validate", one_diverges)
    candidate = evaluate(by_name("viscous+coulomb"), logs, lumped_of(rig()), {})
    assert candidate.status == "diverged" and candidate.cv_rms is None
    assert "left the finite numbers" in (candidate.reason or "")
    entry = candidate.as_dict()
    assert entry["held_out"][0]["score"] is None
    assert all(v is None or not (isinstance(v, float) and math.isnan(v))
               for v in (entry["cv_rms"], entry["cv_se"], entry["fit_rms"]))


def test_the_score_is_the_fits_weighting():
    assert score("clamped", 0.0, 2.0) == 2.0
    assert score("free-swing", 0.03, 4.0) == pytest.approx(5.0)
    assert score("free-swing", None, 4.0) is None


@pytest.fixture(scope="module")
def auto(tmp_path_factory):
    """``identify`` (the default --model auto) on the three clamped logs, with --json."""
    out = tmp_path_factory.mktemp("auto") / "auto.json"
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        status = main(["identify", *CLAMPED, "--cross-validate", "--json", str(out)])
    (out.parent / "stdout.txt").write_text(text.getvalue())
    return out, status


def test_auto_writes_every_candidate_and_chooses_one(auto, capsys):
    out, status = auto
    assert status == 0
    data = json.loads(out.read_text())
    candidates = data["candidates"]
    assert [c["name"] for c in candidates] == [s.name for s in CANDIDATES]
    for c in candidates:
        assert set(c) == CANDIDATE_KEYS
        assert c["status"] == "ok" and c["cv_rms"] is not None and np.isfinite(c["cv_rms"])
        assert len(c["held_out"]) == 3
        # Clamped logs: the score is the held-out wheel-angle RMS itself.
        assert c["cv_rms"] == pytest.approx(np.mean([r["wheel_rms"] for r in c["held_out"]]))
    (chosen,) = [c for c in candidates if c["chosen"]]
    assert data["structure"] == chosen["name"]
    best = min(candidates, key=lambda c: c["cv_rms"])
    assert chosen["cv_rms"] <= best["cv_rms"] + best["cv_se"]
    assert len(chosen["parameters"]) <= len(best["parameters"])
    # The chosen structure's cross-validation is the --cross-validate table.
    assert [r["wheel_rms"] for r in data["cross_validation"]] == [
        r["wheel_rms"] for r in chosen["held_out"]]
    # Clamped logs cannot determine the pendulum's constants: fixed and reported so.
    assert {"a1", "b1", "pendulum_viscous"} <= set(data["not_identifiable"])


def test_the_text_prints_the_table(auto):
    out, _ = auto
    text = (out.parent / "stdout.txt").read_text()
    data = json.loads(out.read_text())
    assert "model structures" in text
    for c in data["candidates"]:
        (line,) = [ln for ln in text.splitlines() if ln.split()[:1] == [c["name"]]]
        assert f"{c['cv_rms']:.3f}" in line and line.rstrip().endswith("*") == c["chosen"]
    assert f"model structure: {data['structure']} (chosen by cross-validation)" in text


def test_the_issues_clamped_measurement_is_reproduced(auto):
    # Issue 17: leave-one-out over the three clamped logs, viscous + Coulomb predicts the
    # held-out wheel angle within 1.2–3.6 rad RMS, adding ω·|ω| within 0.3–1.3 rad.
    out, _ = auto
    by = {c["name"]: c for c in json.loads(out.read_text())["candidates"]}
    coulomb = [r["wheel_rms"] for r in by["viscous+coulomb"]["held_out"]]
    drag = [r["wheel_rms"] for r in by["viscous+coulomb+drag"]["held_out"]]
    assert 1.0 < min(coulomb) and max(coulomb) < 4.0
    assert max(drag) < 1.5
    assert all(d < c for d, c in zip(drag, coulomb, strict=True))


def test_a_forced_structure_and_a_bad_name(tmp_path, capsys):
    out = tmp_path / "forced.json"
    assert main(["identify", *CLAMPED[:2], "--model", "viscous+drag", "--json",
                 str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["structure"] == "viscous+drag" and "candidates" not in data
    assert data["lumped"]["wheel_coulomb"] == 0.0 and data["lumped"]["wheel_drag"] > 0
    assert "wheel_coulomb" in data["absent"]
    capsys.readouterr()
    assert main(["identify", CLAMPED[0], "--model", "quadratic"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--model 'quadratic'" in err
