"""``rwp-twin export c|gains``: the files, their provenance, a clean C99 build, bad requests.

The C is compiled here only for its warnings and its symbols (``-c``, every estimator
kind and both real types); what it computes is tests/test_export_verify.py's.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tomllib

import pytest

from rwp_twin.cli import main
from rwp_twin.control import layout as control_layout
from rwp_twin.control.lqr import design_lqr
from rwp_twin.errors import UserError
from rwp_twin.estimators import layout as estimator_layout
from rwp_twin.export.build import LIBM, WARNINGS, check_symbols
from rwp_twin.export.c import FILES, HEADER, SOURCE, render, write_export
from rwp_twin.export.spec import EXPORTABLE_ESTIMATORS, build_spec
from rwp_twin.params import rig

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="no gcc on PATH (apt-get install gcc)")


@pytest.fixture(scope="module")
def spec():
    return build_spec(rig(), estimator="homd-bias", rate=1000.0)


def test_header_opens_with_its_provenance(spec):
    header = render(spec)[HEADER]
    head = header[: header.index("#ifndef")]
    k = [float(v) for v in design_lqr(rig(), dt=1e-3)]
    for needed in ("rwp-twin 0.1.0", "command: rwp-twin", f"sha256 {spec.params_digest}",
                   "rate 1000 Hz", "estimator homd-bias", f"{k[0]!r} A/rad",
                   "P_HOMD_BIAS_L", "CP_SLAB_REACH", "stale_limit", "UTC"):
        assert needed in head, needed
    assert len(spec.params_digest) == 64


def test_the_sources_include_only_math_and_stdint(spec):
    files = render(spec)
    includes = {
        name: re.findall(r'^#include\s+(\S+)', text, re.MULTILINE) for name, text in files.items()
    }
    assert includes == {HEADER: ["<stdint.h>"], SOURCE: ['"rwp_controller.h"', "<math.h>"]}
    code = files[SOURCE]
    for banned in ("malloc", "printf", "free(", "static rwp_real buffer"):
        assert banned not in code


def test_slot_indices_are_the_twins(spec):
    source = render(spec)[SOURCE]
    defines = dict(re.findall(r"^#define RWP_(\w+) (\d+)$", source, re.MULTILINE))
    for module, names in ((estimator_layout, ("S_BIAS", "P_HOMD_BIAS_L", "KIND_REDUCED")),
                          (control_layout, ("CS_ENERGY_HELD", "CP_WHEEL_TERM_LIMIT",
                                            "AFTER_FALL_DISARM"))):
        for name in names:
            assert int(defines[name]) == getattr(module, name), name
    header = render(spec)[HEADER]
    for index, name in enumerate(control_layout.MODE_NAMES):
        macro = "RWP_MODE_" + name.upper().replace("-", "_")
        assert f"#define {macro} {index}" in header


def test_numbers_are_written_exactly(spec):
    source = render(spec)[SOURCE]
    body = source[source.index("rwp_ctrl_p["):]
    k1 = spec.controller.K[0]
    assert f"({k1!r})" in body
    assert float(repr(k1)) == k1


@needs_gcc
@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("estimator", EXPORTABLE_ESTIMATORS)
def test_compiles_cleanly_with_only_libm_left_undefined(tmp_path, estimator, real):
    spec = build_spec(rig(), estimator=estimator, mode="swing-up", real=real)
    write_export(spec, tmp_path / "out")
    obj = tmp_path / "c.o"
    result = subprocess.run(
        [GCC, *WARNINGS, "-O2", "-c", str(tmp_path / "out" / SOURCE), "-o", str(obj)],
        capture_output=True, text=True, check=False,
    )
    assert result.returncode == 0, result.stderr
    assert check_symbols(obj) <= LIBM


def test_export_c_writes_both_files(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export", "c", "--estimator", "reduced", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    assert "RWP_ESTIMATOR_NAME \"reduced\"" in (out / HEADER).read_text()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--estimator", "true"], "--estimator true: it reads the simulated plant"),
        (["--estimator", "nope"], "--estimator: unknown estimator 'nope'"),
        (["--gains", "1,1,1"], "--gains: K = (1, 1, 1) is unstable at 1000 Hz"),
        (["--gains", "1,2"], "--gains: expected 3 comma-separated numbers"),
        (["--rate", "5"], "--rate"),
    ],
)
def test_bad_requests_are_one_line_and_write_nothing(tmp_path, capsys, options, message):
    out = tmp_path / "fw"
    assert main(["export", "c", *options, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1
    assert not out.exists()


def test_an_out_that_is_a_file_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "fw"
    out.write_text("mine")
    assert main(["export", "c", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a file, not a folder" in err and len(err.splitlines()) == 1
    assert out.read_text() == "mine"


def test_unknown_estimator_in_the_api_is_a_user_error():
    with pytest.raises(UserError, match="unknown estimator 'nope'"):
        build_spec(rig(), estimator="nope")


def test_gains_in_every_format_carry_the_design_and_provenance(tmp_path, capsys):
    k = [float(v) for v in design_lqr(rig(), dt=1e-3)]
    assert main(["export", "gains", "--format", "json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["K"] == list(k)
    assert data["provenance"][0].startswith("rwp-twin 0.1.0")
    path = tmp_path / "gains.toml"
    assert main(["export", "gains", "--format", "toml", "--out", str(path)]) == 0
    table = tomllib.loads(path.read_text())["controller"]
    assert table["K"] == list(k)
    assert "# parameters: preset rig, sha256" in path.read_text()
    assert main(["export", "gains", "--format", "c"]) == 0
    text = capsys.readouterr().out
    assert f"rwp_K[3] = {{{k[0]!r}, {k[1]!r}, {k[2]!r}}}" in text

