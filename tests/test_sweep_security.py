"""The study's Dask cluster runs code for nobody but its own client (issue 23, S1).

A LocalCluster listening on 127.0.0.1 without authentication let any local account call
``Client("tcp://127.0.0.1:PORT").run(...)`` and run code in the workers and the scheduler
as the user. The cluster now speaks TLS with credentials made for it alone.
"""

from __future__ import annotations

import asyncio
import ssl
import urllib.error
import urllib.request
from typing import Any

import pytest

from rwp_twin.cli import main
from rwp_twin.studies.dask_run import dask_client

REFUSED = (OSError, TimeoutError, ValueError)
"""What distributed raises when a connection is refused or its handshake fails."""
TIMEOUT = 5.0
"""Seconds a refused connection may take to fail: long enough on a loaded 2-core machine
(a TLS handshake is milliseconds), short enough to keep the test quick."""


def _plain(address: str) -> str:
    return "tcp://" + address.split("://", 1)[1]


async def _identity(address: str, security: Any) -> dict[str, Any]:
    """The ``identity`` handler of the server at ``address``: any caller that gets this
    far can call every other handler too (``run``, ``run_function``, ...)."""
    from distributed.comm import connect

    args = security.get_connection_args("client") if security is not None else {}
    comm = await connect(address, timeout=TIMEOUT, **args)
    try:
        await comm.write({"op": "identity", "reply": True})
        return await asyncio.wait_for(comm.read(), TIMEOUT)
    finally:
        comm.abort()


class _NoCertificate:
    """Connection arguments of a TLS client without a certificate."""

    def get_connection_args(self, role: str) -> dict[str, Any]:
        context = ssl.create_default_context()
        context.check_hostname = False
        context.verify_mode = ssl.CERT_NONE
        return {"ssl_context": context}


@pytest.fixture(scope="module")
def study_client():
    with dask_client(None, 1) as client:
        client.wait_for_workers(1, timeout=600)
        yield client


def _http_status(port: int, path: str) -> int:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=TIMEOUT) as page:
            return int(page.status)
    except urllib.error.HTTPError as exc:
        return exc.code


def test_the_local_cluster_speaks_tls_only_and_serves_no_page(study_client):
    info = study_client.scheduler_info()
    addresses = [study_client.scheduler.address, *info["workers"]]
    assert all(a.startswith("tls://127.0.0.1:") for a in addresses), addresses
    # distributed starts an HTTP server on the scheduler and on each worker whatever the
    # dashboard setting; by default it shows the study's workers, tasks and metrics to anyone.
    ports = [info["services"]["dashboard"]]
    ports += [w["services"]["dashboard"] for w in info["workers"].values()]
    for port in ports:
        for path in ("/status", "/info/main/workers.html", "/json/counts.json", "/metrics",
                     "/health"):
            assert _http_status(port, path) == 404, f"port {port} serves {path}"


def test_a_client_without_credentials_is_refused_by_scheduler_and_workers(study_client):
    from distributed import Client

    scheduler = study_client.scheduler.address
    with pytest.raises(REFUSED):
        Client(_plain(scheduler), timeout=TIMEOUT)
    for address in (scheduler, *study_client.scheduler_info()["workers"]):
        with pytest.raises(REFUSED):
            asyncio.run(_identity(_plain(address), None))
        # TLS that trusts any server but shows no certificate of its own.
        with pytest.raises(REFUSED):
            asyncio.run(_identity(address, _NoCertificate()))


def test_another_clusters_credentials_are_refused(study_client):
    from distributed import Client
    from distributed.security import Security

    stranger = Security.temporary()  # what another LocalCluster(security=True) would make
    scheduler = study_client.scheduler.address
    with pytest.raises(REFUSED):
        Client(scheduler, security=stranger, timeout=TIMEOUT)
    for address in (scheduler, *study_client.scheduler_info()["workers"]):
        with pytest.raises(REFUSED):
            asyncio.run(_identity(address, stranger))
    # The cluster's own credentials do get through (so the refusals above are not a
    # broken connection helper).
    assert asyncio.run(_identity(scheduler, study_client.security))["type"] == "Scheduler"


def test_a_plain_tcp_scheduler_is_refused_before_anything_runs(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text("[study]\nduration = 1.0\n", encoding="utf-8")
    status = main(["sweep", str(spec), "--scheduler", "tcp://127.0.0.1:8786",
                   "--out", str(tmp_path / "out")])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plain tcp authenticates nobody" in err[0], err
    assert not (tmp_path / "out").exists()


def test_tls_credentials_are_checked_before_connecting(tmp_path):
    from rwp_twin.errors import UserError
    from rwp_twin.studies.dask_run import scheduler_security

    with pytest.raises(UserError, match=r"--tls-ca-file .*: no such file"):
        scheduler_security("tls://127.0.0.1:1", str(tmp_path / "ca.pem"), str(tmp_path / "c"))
    with pytest.raises(UserError, match="need a tls:// address"):
        scheduler_security("tcp://127.0.0.1:1", str(tmp_path / "ca.pem"), None)
    assert scheduler_security("tcp://127.0.0.1:1", insecure=True) is None
