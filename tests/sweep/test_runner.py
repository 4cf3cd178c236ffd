"""`refgov sweep` end to end: local workers, a real Dask cluster on 127.0.0.1 (plain and
TLS), Ctrl-C and SIGKILL with resume, failing cases, kept runs, reproduce commands.

Every table is checked against the reference: the same cases run one by one with
``run(RunConfig(...))`` in this process, and the uninterrupted local sweep.
"""

from __future__ import annotations

import contextlib
import datetime
import gc
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pyarrow as pa
import pytest

from helpers.cli import call
from refgov.cli import main
from refgov.errors import ConfigError
from refgov.simulation import RunConfig, run
from refgov.sweep.case import metric_columns
from refgov.sweep.cluster import LOOPBACK_FLAGS, DaskBackend, dask_security
from refgov.sweep.command import python_command, reproduce_command
from refgov.sweep.journal import lock
from refgov.sweep.report import case_command
from refgov.sweep.results import read_results, timing_columns
from refgov.sweep.spec import load_spec

pytestmark = pytest.mark.slow  # end-to-end sweeps: worker processes, Dask clusters, kills

SPEC = """
name = "mismatch"
cases = {cases}
seed = 11

[base]
scenario = "governor-constrained"
duration_s = 1.0

[vary]
target_rad = {{ uniform = [[-0.6, -3.0], [1.3, 3.0]] }}
initial_rad = {{ uniform = [[-0.3, -1.0], [0.9, 1.0]] }}
plant_inertia_scale = {{ uniform = [0.7, 1.3] }}
payload_kg = {{ choice = [0.0, 0.5] }}
solver = {{ grid = ["clarabel", "daqp"] }}
"""
DRAWS = 10  # x 2 solvers = 20 cases of 1 s


def _write_spec(folder: Path, cases: int = DRAWS, name: str = "mismatch") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}-{cases}.toml"
    path.write_text(SPEC.format(cases=cases).replace('"mismatch"', f'"{name}"'))
    return path


def _comparable(table: pa.Table) -> pa.Table:
    """The table without the measured times (the only columns allowed to differ)."""
    names = table.schema.names
    return table.select([n for n in names if n not in timing_columns(names)])


def _finish(proc: subprocess.Popen[str], timeout_s: float) -> tuple[str, str]:
    """``proc.communicate()``; a process still running after ``timeout_s`` is killed."""
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        for child in psutil.Process(proc.pid).children(recursive=True):
            child.kill()
        proc.kill()
        proc.communicate()
        pytest.fail(f"{proc.args} did not finish within {timeout_s} s")


@pytest.fixture
def spawned():
    """Processes a test starts; any still running at its end is killed, children first."""
    procs: list[subprocess.Popen[str]] = []
    yield procs
    for proc in procs:
        if proc.poll() is None:
            with contextlib.suppress(psutil.NoSuchProcess):
                for child in psutil.Process(proc.pid).children(recursive=True):
                    child.kill()
            proc.kill()
            proc.wait(timeout=30)


def _journal_lines(out: Path) -> int:
    try:
        return (out / "journal.jsonl").read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> tuple[Path, pa.Table]:
    """The uninterrupted local sweep of SPEC (2 worker processes)."""
    folder = tmp_path_factory.mktemp("local")
    spec = _write_spec(folder)
    out = folder / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2"]) == 0
    return spec, read_results(out / "results.parquet")


def test_local_sweep_equals_single_runs(local) -> None:
    spec_path, table = local
    spec = load_spec(spec_path)
    rows = table.to_pylist()
    assert [r["case"] for r in rows] == list(range(spec.n_cases)) == list(range(2 * DRAWS))
    assert all(r["status"] == "ok" for r in rows)
    for row in rows:
        case = spec.case(row["case"])
        expected = metric_columns(run(RunConfig(**case.config)).metrics)
        expected.pop("_zero_fill", None)
        assert row["seed"] == case.seed
        assert row["solver"] == case.config["solver"]
        assert row["target_rad"] == list(case.config["target_rad"])
        for key, value in expected.items():
            if key not in timing_columns([key]):
                assert row[key] == value, (row["case"], key)
    assert {"step_ms_median", "step_ms_p99", "step_ms_max", "qp_failures"} <= set(rows[0])


def test_resume_after_ctrl_c_and_sigkill_gives_the_same_table(
    local, tmp_path: Path, spawned
) -> None:
    spec_path, reference = local
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "refgov.cli", "sweep", str(spec_path), "--out", str(out)]
    argv += ["--workers", "2"]

    def start() -> subprocess.Popen[str]:
        # Ctrl-C acts in the sweep even where the test runs with SIGINT ignored (a job a
        # non-interactive shell put in the background passes SIG_IGN on to its children)
        spawned.append(
            subprocess.Popen(
                argv,
                stderr=subprocess.PIPE,
                text=True,
                cwd=tmp_path,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
            )
        )
        return spawned[-1]

    def stop_after(proc: subprocess.Popen[str], lines: int, sig: int) -> int:
        deadline = time.monotonic() + 120
        while _journal_lines(out) < lines and proc.poll() is None:
            assert time.monotonic() < deadline, "the sweep made no progress"
            time.sleep(0.005)
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        children = psutil.Process(proc.pid).children(recursive=True)
        proc.send_signal(sig)
        proc.wait(timeout=60)
        at = _journal_lines(out)
        assert at < reference.num_rows, "stopped too late to test a resume"
        # the local workers do not outlive the coordinator, however it died
        _, alive = psutil.wait_procs(children, timeout=10)
        assert not alive, alive
        return at

    first = start()
    at_int = stop_after(first, 2, signal.SIGINT)
    err = first.stderr.read() if first.stderr else ""
    assert first.returncode == 130, err
    assert "run the same command again to resume" in err and "cases, 0 failed" in err
    second = start()
    at_kill = stop_after(second, at_int + 3, signal.SIGKILL)
    assert second.returncode == -signal.SIGKILL and at_kill > at_int
    third = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path
    )
    spawned.append(third)
    while _journal_lines(out) < at_kill + 2 and third.poll() is None:
        time.sleep(0.005)
    # a local worker dies: it is replaced and its cases are sent again
    workers = [
        p for p in psutil.Process(third.pid).children() if "spawn_main" in " ".join(p.cmdline())
    ]
    assert len(workers) == 2 and third.poll() is None, workers
    workers[0].kill()
    stdout, err = _finish(third, 120)
    assert third.returncode == 0, err
    n = reference.num_rows  # the finished cases were not run again
    assert f"; {n - at_kill} run now, {at_kill} from the journal)" in stdout
    assert f"resuming, {at_kill} of {reference.num_rows} cases already done" in err
    lines = [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines()]
    assert sorted(r["case"] for r in lines) == list(range(reference.num_rows))  # each once
    resumed = read_results(out / "results.parquet")
    assert _comparable(resumed).equals(_comparable(reference))


def _start(cmd: list[str], cwd: Path) -> subprocess.Popen[bytes]:
    log = open(cwd / f"{cmd[1]}-{len(list(cwd.iterdir()))}.log", "wb")  # noqa: SIM115
    return subprocess.Popen(cmd, cwd=cwd, stdout=log, stderr=log, start_new_session=True)


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in reversed(procs):
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
    for proc in reversed(procs):
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=15)


def _cluster(folder: Path, tls: list[str], nworkers: int):
    """Start `dask scheduler` and `dask worker` on 127.0.0.1; returns (address, procs)."""
    dask = str(Path(sys.executable).with_name("dask"))
    sched_file = folder / "scheduler.json"
    protocol = ["--protocol", "tls"] if tls else []
    scheduler = _start(
        [dask, "scheduler", *LOOPBACK_FLAGS, "--port", "0",
         "--scheduler-file", str(sched_file), *protocol, *tls],
        folder,
    )  # fmt: skip
    procs = [scheduler]
    deadline = time.monotonic() + 60
    while not sched_file.exists():
        if scheduler.poll() is not None or time.monotonic() > deadline:
            _stop(procs)
            pytest.fail(f"dask scheduler did not start (see {folder})")
        time.sleep(0.05)
    time.sleep(0.1)  # the file is written in one go, but be sure it is complete
    address = json.loads(sched_file.read_text())["address"]
    procs.append(
        _start(
            [
                dask,
                "worker",
                address,
                "--nthreads",
                "1",
                "--nworkers",
                str(nworkers),
                *LOOPBACK_FLAGS,
                "--local-directory",
                str(folder / "worker"),
                *tls,
            ],
            folder,
        )
    )
    return address, procs


def _listeners(procs: list[subprocess.Popen[bytes]], count: int) -> set[tuple[str, int]]:
    """(address, port) of every listening TCP socket of the processes and their
    children, once there are at least ``count`` (the workers open theirs as they start)."""
    deadline = time.monotonic() + 60
    while True:
        found: set[tuple[str, int]] = set()
        for proc in procs:
            with contextlib.suppress(psutil.NoSuchProcess):
                root = psutil.Process(proc.pid)
                for p in [root, *root.children(recursive=True)]:
                    with contextlib.suppress(psutil.NoSuchProcess):
                        for c in p.net_connections(kind="tcp"):
                            if c.status == psutil.CONN_LISTEN:
                                found.add((c.laddr.ip, c.laddr.port))
        if len(found) >= count or time.monotonic() > deadline:
            return found
        time.sleep(0.2)


def _check_loopback_only(procs: list[subprocess.Popen[bytes]], nworkers: int) -> None:
    """The scheduler (its port and HTTP server), each nanny and each worker process (its
    port and HTTP server) listen on 127.0.0.1 only: nothing on 0.0.0.0 or ::."""
    found = _listeners(procs, 2 + 3 * nworkers)
    assert len(found) >= 2 + 3 * nworkers, found
    assert {ip for ip, _ in found} == {"127.0.0.1"}, sorted(found)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dask")
    address, procs = _cluster(folder, [], nworkers=2)
    try:
        _check_loopback_only(procs, nworkers=2)
    except BaseException:
        _stop(procs)
        raise
    yield address, procs[1]
    _stop(procs)


def test_dask_cluster_gives_the_local_table_even_when_a_worker_dies(
    local, dask_cluster, tmp_path: Path, spawned
) -> None:
    spec_path, reference = local
    address, worker_cli = dask_cluster
    assert address.startswith("tcp://127.0.0.1:")
    out = tmp_path / "out"
    sweep = subprocess.Popen(
        [sys.executable, "-m", "refgov.cli", "sweep", str(spec_path), "--out", str(out),
         "--scheduler", address],
        cwd=tmp_path, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    spawned.append(sweep)
    deadline = time.monotonic() + 120
    while _journal_lines(out) < 3 and sweep.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    # a worker process dies in the middle (its nanny restarts it; Dask reruns its cases)
    workers = [  # the nannies live in the `dask worker` process; each spawns a worker
        p
        for p in psutil.Process(worker_cli.pid).children()
        if "spawn_main" in " ".join(p.cmdline())
    ]
    assert workers and sweep.poll() is None, "the sweep ended before a worker could be killed"
    workers[0].kill()
    killed_at = _journal_lines(out)
    _, err = _finish(sweep, 180)
    assert sweep.returncode == 0, err
    assert killed_at < reference.num_rows
    lines = (out / "journal.jsonl").read_text().splitlines()
    assert sorted(json.loads(x)["case"] for x in lines) == list(range(reference.num_rows))
    table = read_results(out / "results.parquet")
    assert _comparable(table).equals(_comparable(reference))


def _certificates(folder: Path) -> tuple[Path, Path, Path]:
    """A throwaway CA and one certificate for 127.0.0.1 / localhost signed by it."""
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (
        x509.CertificateBuilder()
        .subject_name(name("refgov test CA"))
        .issuer_name(name("refgov test CA"))
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(hours=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name("localhost"))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(hours=1))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            ),
            critical=False,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    folder.mkdir(parents=True, exist_ok=True)
    paths = folder / "ca.pem", folder / "cert.pem", folder / "key.pem"
    paths[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths[1].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    paths[2].write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return paths


def test_tls_cluster_on_localhost(local, tmp_path: Path, capfd) -> None:
    _, reference = local
    ca, cert, key = _certificates(tmp_path)
    tls = ["--tls-ca-file", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)]
    address, procs = _cluster(tmp_path, tls, nworkers=1)
    try:
        assert address.startswith("tls://127.0.0.1:")
        _check_loopback_only(procs, nworkers=1)
        spec = _write_spec(tmp_path / "spec", cases=3)  # cases 0-5 of the local sweep
        out = tmp_path / "out"
        # without certificates the client refuses at once; with another CA's the
        # scheduler refuses it
        code, _, err = call(["sweep", spec, "--out", out, "--scheduler", address], capfd)
        assert code == 2 and "TLS needs --tls-ca-file" in err and not out.exists(), err
        other = _certificates(Path(tmp_path / "other"))
        with pytest.raises(ConfigError, match="cannot connect"):
            DaskBackend(address, dask_security(*map(str, other)), connect_timeout_s=5)
        gc.collect()  # a Client that never connected is closed without a traceback
        assert "Traceback" not in capfd.readouterr().err
        code, _, err = call(["sweep", spec, "--out", out, "--scheduler", address, *tls], capfd)
        assert code == 0, err
    finally:
        _stop(procs)
    table = _comparable(read_results(out / "results.parquet"))
    expected = _comparable(reference.slice(0, 6))
    # columns of fallback kinds that none of these 6 cases had are absent here
    assert set(table.schema.names) <= set(expected.schema.names)
    assert table.equals(expected.select(table.schema.names))
    for name in set(expected.schema.names) - set(table.schema.names):
        assert set(expected.column(name).to_pylist()) <= {None, 0}, name


FAILING = """
name = "failing"
cases = 5
seed = 3

[base]
scenario = "pd-saturated"

[vary]
target_rad = { uniform = [[-0.4, -2.0], [1.2, 2.0]] }
initial_rad = { choice = [[0, 0], [0.1, -0.1]] }
duration_s = { normal = [0.4, 0.3] }
"""


def test_failing_cases_kept_runs_rerun_and_other_spec(tmp_path: Path, capsys) -> None:
    spec_path = tmp_path / "failing.toml"
    spec_path.write_text(FAILING)
    spec = load_spec(spec_path)
    out = tmp_path / "out"
    args = ["sweep", spec_path, "--out", out, "--workers", "1"]
    out.mkdir()
    held = lock(out)  # another coordinator is running there
    code, _, err = call(args, capsys)
    assert code == 2 and "another refgov sweep is running" in err, err
    os.close(held)
    code, stdout, err = call([*args, "--keep-runs"], capsys)
    assert code == 0, err
    rows = read_results(out / "results.parquet").to_pylist()
    failed = [r for r in rows if r["status"] == "error"]
    ran = [r for r in rows if r["status"] == "ok"]
    assert failed and ran, "the spec should give both outcomes"
    for row in failed:
        assert row["duration_s"] <= 0 and "duration" in row["error"]
        assert row["joint_violation_rad"] is None
        assert not (out / "runs" / f"case-{row['case']:06d}").exists()
    for row in ran:
        folder = out / "runs" / f"case-{row['case']:06d}"
        assert sorted(p.name for p in folder.iterdir()) == [
            "config.json", "metrics.json", "trajectory.npz",
        ]  # fmt: skip
        metrics = json.loads((folder / "metrics.json").read_text())
        assert metrics["torque_violation_nm"] == row["torque_violation_nm"]
    summary = (out / "summary.md").read_text()
    assert f"## Failed cases ({len(failed)};" in summary
    # a choice's bins hold every case, whether the spec wrote 0 or 0.0
    part = summary.split("### initial_rad")[1].split("###")[0]
    counts = [int(line.split("|")[2]) for line in part.splitlines() if line.startswith("| `")]
    assert len(counts) == 2 and sum(counts) == len(rows)
    # the worst case's command (a refgov run line here) reproduces its row
    worst = max(ran, key=lambda r: max(r["torque_violation_nm"]))
    command = case_command(spec, worst["case"])
    assert command in summary and command.startswith("refgov run pd-saturated --target=")
    code, _, err = call([*shlex.split(command)[1:], "--no-recording"], capsys)
    assert code == 0, err
    again = json.loads(Path(shlex.split(command)[-1].split("=", 1)[1], "metrics.json").read_text())
    for key, value in metric_columns(again).items():
        if key not in timing_columns([key]):
            assert worst[key] == value, key
    # a failed case's command fails the same way
    bad = reproduce_command(spec.case(failed[0]["case"]).config)
    code, _, err = call(shlex.split(bad)[1:], capsys)
    assert code == 2 and "duration" in err
    # a finished sweep: nothing to do
    before = (out / "results.parquet").stat().st_mtime_ns
    code, stdout, _ = call(args, capsys)
    assert code == 0 and "already finished" in stdout and "nothing to do" in stdout
    assert (out / "results.parquet").stat().st_mtime_ns == before
    # another spec on the same folder: refused, unless --overwrite
    spec_path.write_text(FAILING.replace("cases = 5", "cases = 2"))
    code, _, err = call(args, capsys)
    assert code == 2 and "different spec" in err and err.count("\n") == 1
    assert (out / "results.parquet").stat().st_mtime_ns == before
    code, _, err = call([*args, "--overwrite"], capsys)
    assert code == 0, err
    assert read_results(out / "results.parquet").num_rows == 2
    assert not (out / "runs").exists()  # the old sweep's kept runs went with it


def test_python_command_of_a_case_reproduces_its_row(local) -> None:
    spec_path, table = local
    spec = load_spec(spec_path)
    row = table.slice(3, 1).to_pylist()[0]
    config = spec.case(3).config
    # every varied field has a refgov run flag: the shortest command is a refgov run line
    assert reproduce_command(config).startswith("refgov run ")
    assert f"--plant-inertia-scale={config['plant_inertia_scale']!r}" in reproduce_command(config)
    command = python_command(config)  # the Python one-liner, for fields without a flag
    assert command.startswith('python -c "')
    argv = shlex.split(command)
    done = subprocess.run(
        [sys.executable, *argv[1:]], capture_output=True, text=True, timeout=120, check=True
    )
    assert done.stdout.strip() == f"{row['joint_violation_rad']} {row['torque_violation_nm']}"
