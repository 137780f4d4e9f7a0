"""rwp-twin as an installed package: shipped files, a built wheel run from an empty directory.

The wheel test builds the wheel from a copy of the sources, installs it with
``--no-deps`` into a fresh venv made without pip (fast, offline), and lends
that venv the development venv's dependencies through a ``.pth`` line, so
nothing is downloaded but the build backend. ``.pth`` files inside the lent
folder are not run, so the checkout's editable install stays out of sight and
``import rwp_twin`` finds the wheel's copy, which the test asserts.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import random
import re
import select
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from rwp_twin.can.errors import CanConfigError
from rwp_twin.can.odrive.dbc import load_dbc
from rwp_twin.can.rig import load_rig
from rwp_twin.params import PRESETS, load_params, preset
from rwp_twin.shipped import DATA_PACKAGE, preset_names, rig_names
from tests.rig_files import with_slack
from tests.runtime_helpers import children_of

# Serial (docs/testing.md): a wheel build and installed commands started on a cold numba cache.
pytestmark = pytest.mark.serial


REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "rwp_twin" / "data"
HARDWARE = REPO / "hardware"
_USER_FILES = {"BRINGUP.md"}
"""Files of hardware/ that only people read: the code never needs them."""


def _shipped_files() -> list[Path]:
    return sorted(p.relative_to(DATA) for p in DATA.rglob("*")
                  if p.is_file() and p.suffix != ".py" and "__pycache__" not in p.parts)


# --- one source of truth ------------------------------------------------------------


def test_hardware_holds_byte_identical_copies_of_every_shipped_file() -> None:
    shipped = _shipped_files()
    assert Path("odrive-cansimple.dbc") in shipped and Path("params/rig.toml") in shipped
    for relative in shipped:
        copy = HARDWARE / relative
        assert copy.is_file(), f"hardware/{relative} is missing: copy rwp_twin/data/{relative}"
        assert copy.read_bytes() == (DATA / relative).read_bytes(), (
            f"hardware/{relative} differs from rwp_twin/data/{relative}, the copy the code "
            "reads: edit both (the package data is the source)"
        )
    for extra in HARDWARE.rglob("*"):
        relative = extra.relative_to(HARDWARE)
        if extra.is_file() and relative.name not in _USER_FILES:
            assert relative in shipped, f"hardware/{relative} is not shipped in rwp_twin/data/"


def test_every_preset_is_a_shipped_file_and_reads_back_as_its_file() -> None:
    assert preset_names() == sorted(PRESETS)
    for name in PRESETS:
        assert preset(name) == load_params(HARDWARE / "params" / f"{name}.toml")
    assert rig_names() == [
        "authors-rig-epos2", "authors-rig-odrive", "emulated-accelerometers", "emulated-ak",
        "emulated-epos2", "emulated-epos4", "emulated-moteus", "emulated-odrive",
    ]


def test_the_default_dbc_is_the_shipped_one() -> None:
    assert load_dbc().get_message_by_name("Set_Input_Torque").frame_id == 0x0E
    def layout(db):
        return [(m.name, m.frame_id, m.length, [(s.name, s.start, s.length) for s in m.signals])
                for m in db.messages]

    assert layout(load_dbc(str(HARDWARE / "odrive-cansimple.dbc"))) == layout(load_dbc())


def test_a_shipped_rig_is_found_by_name_from_any_directory(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    rig = load_rig("emulated-odrive")
    assert rig.bus.interface == "udp_multicast" and rig.preset == "rig"
    assert rig == dataclasses.replace(load_rig(HARDWARE / "emulated-odrive.toml"), path=rig.path)
    assert rig.path.parent != HARDWARE
    # A file of that name in the working directory is what the user means.
    (tmp_path / "emulated-odrive").write_text("[rig]\n", encoding="utf-8")
    with pytest.raises(CanConfigError, match=r"^emulated-odrive: \[bus\]: missing section"):
        load_rig("emulated-odrive")
    with pytest.raises(CanConfigError, match="shipped rigs, usable by name: authors-rig-epos2, "
                       "authors-rig-odrive, emulated-accelerometers, emulated-ak, emulated-epos2, "
                       "emulated-epos4, emulated-moteus, emulated-odrive"):
        load_rig("no-such-rig")


# --- the wheel, installed ---------------------------------------------------------


@dataclass(frozen=True)
class Installed:
    venv: Path
    empty: Path

    @property
    def command(self) -> str:
        return str(self.venv / "bin" / "rwp-twin")

    def run(self, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
        return subprocess.run([self.command, *args], cwd=self.empty, capture_output=True,
                              text=True, timeout=timeout, env=_clean_env())

    def start(self, *args: str, cold_cache: Path | None = None) -> subprocess.Popen[str]:
        """``rwp-twin ARGS`` from the empty directory; with ``cold_cache``, on a numba cache
        of its own there (empty, as on a fresh machine)."""
        env = _clean_env()
        if cold_cache is not None:
            env.pop("NUMBA_CACHE_DIR", None)
            env["XDG_CACHE_HOME"] = str(cold_cache)
        return subprocess.Popen([self.command, *args], cwd=self.empty, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env)


def _clean_env() -> dict[str, str]:
    """The environment without anything that would point Python back at the checkout."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


def _copy_sources(target: Path) -> Path:
    """What the sdist would hold: a build in the checkout could pick up a stale build/."""
    source = target / "source"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    shutil.copytree(REPO / "rwp_twin", source / "rwp_twin", ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    return source


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Installed:
    root = tmp_path_factory.mktemp("installed")
    source = _copy_sources(root)
    wheels = root / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--wheel-dir", str(wheels), str(source)], check=True, timeout=500)
    (wheel,) = wheels.glob("rwp_twin-*.whl")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet",
                    "--no-deps", "--no-index", str(wheel)], check=True, timeout=300)
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()"
                           "['purelib'])"], check=True, capture_output=True, text=True)
    lent = sysconfig.get_paths()["purelib"]  # this venv's: numpy, viser, cantools, …
    Path(site.stdout.strip(), "dependencies-of-the-dev-venv.pth").write_text(lent + "\n")
    empty = root / "empty"
    empty.mkdir()
    where = subprocess.run([str(python), "-c", "import rwp_twin, rwp_twin.data as d; "
                            "print(rwp_twin.__file__); print(d.__file__)"],
                           cwd=empty, check=True, capture_output=True, text=True)
    assert all(line.startswith(str(venv)) for line in where.stdout.split()), (
        f"the installed venv imports rwp_twin from elsewhere: {where.stdout}"
    )
    return Installed(venv, empty)


def test_the_wheel_carries_the_shipped_files(installed: Installed) -> None:
    package = Path(
        subprocess.run([str(installed.venv / "bin" / "python"), "-c",
                        f"import {DATA_PACKAGE} as d; print(d.__file__)"], cwd=installed.empty,
                       check=True, capture_output=True, text=True).stdout.strip()
    ).parent
    for relative in _shipped_files():
        assert (package / relative).read_bytes() == (DATA / relative).read_bytes(), relative
    done = installed.run("params", "--preset", "rig", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["derived"]["rotor_inertia"] == pytest.approx(0.001248)


def _read_line(stream, deadline: float, pattern: str) -> str:
    """The first line of ``stream`` matching ``pattern`` before ``deadline`` (monotonic)."""
    seen = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], max(deadline - time.monotonic(), 0.0))
        if not ready:
            break
        line = stream.readline()
        if not line:
            break
        seen.append(line)
        if re.search(pattern, line):
            return line
    raise AssertionError(f"no line matching {pattern!r} in time; got: {''.join(seen)!r}")


@contextlib.contextmanager
def _stopped_at_exit(process: subprocess.Popen[str]) -> Iterator[subprocess.Popen[str]]:
    try:
        yield process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=10)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def test_emulate_and_run_on_the_can_backend_from_an_empty_directory(installed) -> None:
    port = random.Random(f"packaging-{os.getpid()}").randrange(40_000, 60_000)
    # The shipped rig, moved to a port of this test's own and given a loaded machine's
    # slack (the tight limits are for a quiet one; bench loop measures those).
    text = load_rig("emulated-odrive").path.read_text(encoding="utf-8")
    assert "port = 43113" in text and "stale_limit = 0.02" in text
    text = with_slack(text.replace("port = 43113", f"port = {port}"))
    (installed.empty / "rig.toml").write_text(text, encoding="utf-8")
    emulator = installed.start("emulate", "--rig", "emulated-odrive", "--port", str(port),
                               "--watchdog", "0.5", "--duration", "120")
    with _stopped_at_exit(emulator):
        # Deadlines, not expectations: a cold numba cache compiles in both processes, which
        # takes minutes on a 2-core machine shared with other work.
        _read_line(emulator.stderr, time.monotonic() + 300, r"^emulate: ODrive node 0")
        # The first run also finishes the cold compilation in both processes (under a
        # loaded suite it has stalled the feedback for over 0.5 s once): it must work,
        # and the second, with everything compiled, is held to a clean run.
        for _ in range(2):
            done = installed.run("run", "--backend", "can", "--rig", "rig.toml", "--arm",
                                 "--rate", "200", "--duration", "1", "--rt-priority", "0",
                                 "--no-status", "--json", "summary.json", timeout=300)
            assert done.returncode == 0, f"run failed ({done.returncode}): {done.stderr}"
    summary = json.loads((installed.empty / "summary.json").read_text(encoding="utf-8"))
    assert summary["stop_reason"] == "duration reached", summary["stop_reason"]
    assert [e["what"] for e in summary["safety_events"]] == ["zero current on exit"]
    assert abs(summary["final"]["measured"]["theta"]) < 0.1, "the emulated rig did not balance"


def test_serve_answers_over_http_from_an_empty_directory(installed, tmp_path) -> None:
    """`make serve` on a fresh machine: numba's cache is empty, so the loop compiles first
    (seconds). It once announced itself before that and the dashboard's first request
    failed: 'rwp-twin serve: error: …/default.sock: no reply within 5 s'."""
    server = installed.start("serve", "--port", "0", cold_cache=tmp_path / "cache")
    with _stopped_at_exit(server):
        # A deadline, not an expectation: the compile takes minutes on a loaded 2-core machine.
        try:
            line = _read_line(server.stdout, time.monotonic() + 300, r"http://[\d.]+:\d+")
        except AssertionError as exc:
            ready, _, _ = select.select([server.stderr], [], [], 1.0)
            said = os.read(server.stderr.fileno(), 65536).decode() if ready else ""
            raise AssertionError(f"{exc}; stderr: {said!r}") from None
        url = re.search(r"http://[\d.]+:\d+", line).group(0)
        deadline = time.monotonic() + 30
        page, error = None, None
        while page is None and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(url, timeout=5) as response:
                    page = response.read().decode("utf-8", "replace")
            except OSError as exc:
                error = exc
                time.sleep(0.2)
        assert page is not None, f"{url} gave no page within 30 s: {error}"
        assert "<html" in page.lower()
        loops = children_of(server.pid)
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0, server.stderr.read()
    deadline = time.monotonic() + 30
    while any(Path(f"/proc/{pid}").exists() for pid in loops) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [pid for pid in loops if Path(f"/proc/{pid}").exists()]
    for pid in left:  # a loop of ours must never outlive the test, even when it fails
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"serve's loop processes {left} outlived it by 30 s"
