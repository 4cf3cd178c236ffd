"""The sweep's Dask client side (refgov.sweep.cluster) as the README documents it: the
commands it gives keep every listener on the loopback where they say so."""

from __future__ import annotations

from pathlib import Path

from refgov.sweep.cluster import LOOPBACK_FLAGS


def test_the_readmes_dask_commands_keep_every_http_server_off_the_network():
    """Each ``dask scheduler`` / ``dask worker`` command of the sweep README binds its HTTP
    server (served even with --no-dashboard) to the loopback, as LOOPBACK_FLAGS does, and
    the one-machine commands bind the scheduler and workers there too."""
    assert "--dashboard-address" in LOOPBACK_FLAGS  # the flags refgov itself starts Dask with
    text = (Path(__file__).resolve().parents[2] / "src/refgov/sweep/README.md").read_text()
    commands = " ".join(text.split("\\\n")).splitlines()  # continuation lines joined
    dask = [c for c in commands if c.startswith(("dask scheduler", "dask worker"))]
    assert len(dask) == 4, dask
    for command in dask:
        assert "--dashboard-address 127.0.0.1:0" in command, command
        if "tls" not in command:
            assert "--host 127.0.0.1" in command, command
