"""What a study writes, and what --resume trusts (issue 23, S2-S5, S13).

A spec cannot name a path; the command writes only into a new or empty folder, or its own
study's with --resume, never over an input; each chunk file carries its identity and a bad
one is named and run again; --report on a damaged study is one line.
"""

from __future__ import annotations

import json
import os
import shutil
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rwp_twin.cli import main
from rwp_twin.params import params_to_toml, rig
from rwp_twin.studies.dask_run import run_study
from rwp_twin.studies.spec import load_spec

SPEC = """
[study]
name = "outputs-test"
preset = "rig"
seed = 5
draws = 12
duration = 0.3
chunk_size = 6

[success]
steady_window = 0.1

[factors]
rate = 200
theta0 = { grid = [0.03, 0.12] }
"sensors.noise_std" = { uniform = [0.0, 1e-4] }
"""
CHUNKS = 4
# A fresh source tree compiles the kernels first: minutes on a loaded 2-core machine.
pytestmark = pytest.mark.timeout(1800)


def write(folder: Path, text: str, name: str = "spec.toml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def one_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rwp-twin sweep: error: "), err
    return err[0]


# --- S2: the spec's name is no path ------------------------------------------------------


@pytest.mark.parametrize("name", ["/an/absolute/folder", "../../..", "a/b", ".", "..", ""])
def test_a_spec_name_that_is_a_path_is_refused_before_anything_is_written(
    tmp_path, capsys, monkeypatch, name
):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "summary.csv").write_text("mine\n")
    monkeypatch.chdir(tmp_path / "victim")
    spec = write(tmp_path, SPEC.replace('name = "outputs-test"', f"name = {json.dumps(name)}"))
    assert main(["sweep", str(spec)]) == 2
    line = one_error(capsys)
    assert f"{spec}: [study] name: must be a plain name" in line and "not a path" in line
    assert sorted(p.name for p in victim.rglob("*")) == ["summary.csv"]
    assert (victim / "summary.csv").read_text() == "mine\n"


# --- S3: never into a folder that is not empty and not this study's ----------------------


def test_an_out_folder_holding_other_files_is_refused_and_left_as_it_was(tmp_path, capsys):
    out = tmp_path / "userdir"
    (out / "plots").mkdir(parents=True)
    files = {"summary.csv": b"a,b\n1,2\n", "spec.toml": b"# mine\n", "plots/success.png": b"png"}
    for name, data in files.items():
        (out / name).write_bytes(data)
    spec = write(tmp_path, SPEC)
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    assert f"{out}: not empty and holds no study" in one_error(capsys)
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == sorted(files)
    for name, data in files.items():
        assert (out / name).read_bytes() == data, name
    # --resume does not change that: there is no study of ours to resume.
    assert main(["sweep", str(spec), "--out", str(out), "--resume"]) == 2
    assert "not empty and holds no study" in one_error(capsys)


@pytest.mark.parametrize("where", ["spec", "params"])
def test_an_input_inside_the_out_folder_is_refused(tmp_path, capsys, where):
    folder = tmp_path / "work"
    folder.mkdir()
    text = SPEC
    if where == "params":
        (folder / "base.toml").write_text(params_to_toml(rig()), encoding="utf-8")
        text = SPEC.replace('preset = "rig"', 'params = "base.toml"')
    spec = write(folder, text)
    assert main(["sweep", str(spec), "--out", str(folder)]) == 2
    line = one_error(capsys)
    assert "an input of the study lies inside the output folder" in line, line
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["spec.toml", *(["base.toml"] if where == "params" else [])]
    )


# --- S4/S5: --resume checks every chunk file first ---------------------------------------


@pytest.fixture(scope="module")
def threads_address() -> Iterator[str]:
    """A cluster of two worker threads in this process (inproc://: nothing listens)."""
    import dask
    from distributed import LocalCluster

    from rwp_twin.studies.dask_run import NO_HTTP_ROUTES

    with dask.config.set(NO_HTTP_ROUTES):
        cluster = LocalCluster(
            n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
        )
    with cluster:
        yield cluster.scheduler_address


@pytest.fixture(scope="module")
def finished(tmp_path_factory, threads_address) -> tuple[Path, Path, pa.Table]:
    """A finished study: its spec, its folder and its results table."""
    folder = tmp_path_factory.mktemp("finished")
    spec_path = write(folder, SPEC)
    out = folder / "out"
    spec = load_spec(spec_path)
    run = run_study(spec, SPEC, out, scheduler=threads_address, progress=False)
    assert (run.scenarios, run.chunks) == (24, CHUNKS)
    return spec_path, out, pq.read_table(out / "results.parquet")


def same(a: pa.Table, b: pa.Table) -> bool:
    """Equal tables, NaN equal to NaN (a settling time that never happened)."""
    if a.column_names != b.column_names or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x = a.column(name).to_numpy(zero_copy_only=False)
        y = b.column(name).to_numpy(zero_copy_only=False)
        if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            return False
    return True


def _copy(out: Path, folder: Path) -> Path:
    copy = folder / "copy"
    shutil.copytree(out, copy)
    (copy / "results.parquet").unlink()
    return copy


def _chunk(out: Path, index: int) -> Path:
    return out / "chunks" / f"chunk-{index:06d}.parquet"


def _resume(spec_path: Path, out: Path, address: str) -> Any:
    return run_study(load_spec(spec_path), spec_path.read_text(), out, scheduler=address,
                     resume=True, progress=False)


def test_bad_chunks_are_named_and_run_again_before_the_merge(finished, tmp_path, capsys,
                                                             threads_address):
    spec_path, out, expected = finished
    copy = _copy(out, tmp_path)
    shutil.copyfile(_chunk(copy, 0), _chunk(copy, 1))  # the probe's "copied over another"
    _chunk(copy, 2).write_bytes(_chunk(copy, 2).read_bytes()[:100])  # truncated
    _chunk(copy, 3).write_bytes(b"")  # empty
    capsys.readouterr()
    run = _resume(spec_path, copy, threads_address)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert run.chunks_run == 3, warnings
    assert len(warnings) == 3, warnings
    assert f"{_chunk(copy, 1)}: holds chunk 0" in warnings[0] and "not chunk 1" in warnings[0]
    assert f"{_chunk(copy, 2)}: unreadable" in warnings[1]
    assert f"{_chunk(copy, 3)}: unreadable" in warnings[2]
    assert all(line.endswith("again") for line in warnings)
    merged = pq.read_table(copy / "results.parquet")
    assert np.array_equal(merged.column("scenario").to_numpy(), np.arange(24))
    assert same(merged, expected)


def test_a_chunk_changed_after_writing_or_without_identity_is_run_again(
    finished, tmp_path, capsys, threads_address
):
    spec_path, out, expected = finished
    copy = _copy(out, tmp_path)
    table = pq.read_table(_chunk(copy, 0))
    flipped = pa.array(~table.column("success").to_numpy())
    changed = table.set_column(table.column_names.index("success"), "success", flipped)
    pq.write_table(changed.replace_schema_metadata(table.schema.metadata), _chunk(copy, 0))
    pq.write_table(pq.read_table(_chunk(copy, 2)).replace_schema_metadata(None), _chunk(copy, 2))
    capsys.readouterr()
    run = _resume(spec_path, copy, threads_address)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert run.chunks_run == 2, warnings
    assert "content does not match its digest" in warnings[0]
    assert "carries no chunk identity" in warnings[1]
    assert same(pq.read_table(copy / "results.parquet"), expected)


def test_a_finished_study_resumed_runs_nothing_and_says_so(finished, tmp_path, capsys,
                                                           threads_address):
    spec_path, out, expected = finished
    copy = _copy(out, tmp_path)
    capsys.readouterr()
    run = _resume(spec_path, copy, threads_address)
    assert run.chunks_run == 0
    assert same(pq.read_table(copy / "results.parquet"), expected)
    # Without --resume the study's own folder is refused too, with the way out named.
    assert main(["sweep", str(spec_path), "--out", str(copy)]) == 2
    assert "already holds this study; pass --resume" in one_error(capsys)


def test_chunks_run_again_in_one_client_scatter_a_core_of_their_own(finished, threads_address):
    """`bench sweep` runs the same chunks several times in one client. Scattered under its
    content's key, the second run's core could meet the first's release, and the scheduler
    cancelled every chunk for "lost dependencies" (CI, stop 29; dask/distributed#3703)."""
    from distributed import Client

    from rwp_twin.studies.dask_run import run_chunks
    from rwp_twin.studies.expand import chunks, expand

    spec_path, _, expected = finished
    spec = load_spec(spec_path)
    scenarios = expand(spec)
    plan = chunks(spec, scenarios)
    keys: list[str] = []
    with Client(threads_address) as client:
        scatter = client.scatter

        def spy(*args, **kwargs):
            future = scatter(*args, **kwargs)
            keys.append(future.key)
            return future

        client.scatter = spy  # type: ignore[method-assign]
        results = [run_chunks(client, spec, scenarios, plan, None, progress=False)
                   for _ in range(4)]
    assert len(set(keys)) == 4, f"the runs scattered their core under the keys {keys}"
    for kept in results[1:]:
        for index, figures in kept.items():
            for name in ("success", "max_abs_theta"):
                assert np.array_equal(figures[name], results[0][index][name], equal_nan=True)
    assert sorted(results[0]) == [c.index for c in plan]
    assert expected.num_rows == sum(len(c.rows) for c in plan)


def test_a_killed_writers_partial_files_are_removed_on_resume_a_live_ones_kept(
    finished, tmp_path, capsys, threads_address
):
    """A run killed by SIGKILL mid-write leaves its ``.NAME.PID.tmp`` (no handler runs):
    --resume removes it and says so; a file of a process still running is left alone."""
    import subprocess
    import sys

    spec_path, out, expected = finished
    copy = _copy(out, tmp_path)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # its pid no longer runs
    partial = copy / "chunks" / f".chunk-000001.parquet.{gone.pid}.tmp"
    partial.write_bytes(_chunk(copy, 1).read_bytes()[:100])
    merged = copy / f".results.parquet.{gone.pid}.tmp"
    merged.write_bytes(b"PAR1")
    live = copy / "chunks" / f".chunk-000002.parquet.{os.getpid()}.tmp"
    live.write_bytes(b"")
    capsys.readouterr()
    run = _resume(spec_path, copy, threads_address)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert not partial.exists() and not merged.exists(), warnings
    assert live.exists(), "the file of a running process was removed"
    assert sum("partial file of a run killed mid-write, removed" in w for w in warnings) == 2, \
        warnings
    assert run.chunks_run == 0
    assert same(pq.read_table(copy / "results.parquet"), expected)


# --- S13: --report on a damaged study ----------------------------------------------------


@pytest.mark.parametrize(
    ("manifest", "wanted"),
    [
        ([], "study.json: damaged: expected a JSON object, got list"),
        ({"digest": "x", "name": "y"}, "study.json: damaged: 'factors' missing or not a list"),
        ({"digest": "x", "name": "y", "factors": [{"name": "no.such", "kind": "grid"}]},
         "results.parquet has no column 'no.such'"),
        ("{not json", "study.json: unreadable"),
    ],
)
def test_report_on_a_damaged_study_is_one_line(finished, tmp_path, capsys, manifest, wanted):
    _, out, _ = finished
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    text = manifest if isinstance(manifest, str) else json.dumps(manifest)
    (copy / "study.json").write_text(text)
    assert main(["sweep", "--report", str(copy)]) == 2
    assert wanted in one_error(capsys)
