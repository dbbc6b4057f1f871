"""The sweep on a real Dask cluster: a ``dask scheduler`` and ``dask worker`` started as processes on
127.0.0.1, the worker in another working folder; unreachable, malformed and workerless schedulers;
the missing ``dask`` extra."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_sweep import SPEC, TINY  # tests/ is on sys.path (pytest rootdir conftest)

DASK = Path(sys.executable).with_name("dask")
pytestmark = pytest.mark.skipif(not DASK.is_file(), reason=f"the dask command is not installed beside {sys.executable}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    cwd.mkdir(parents=True, exist_ok=True)
    with log.open("wb") as fh:
        return subprocess.Popen([str(DASK), *args], cwd=cwd, stdout=fh, stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


@pytest.fixture
def scheduler(tmp_path):
    """Address of a fresh ``dask scheduler`` process (no workers)."""
    port = _free_port()
    proc = _start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                  tmp_path / "scheduler", tmp_path / "scheduler.log")
    deadline = time.monotonic() + 30
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                _stop(proc)
                pytest.fail(f"dask scheduler did not start: {(tmp_path / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.2)
    yield f"tcp://127.0.0.1:{port}"
    _stop(proc)


def _sparsenav(args: list[str], cwd: Path, timeout: float = 120, pre: str = "") -> subprocess.CompletedProcess:
    code = f"import sys\n{pre}\nfrom sparsenav.cli import main\nsys.argv = ['sparsenav'] + sys.argv[1:]\nmain()\n"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def _tiny_sets() -> list[str]:
    return [x for kv in TINY for x in ("--set", kv)]


def _assert_one_line(err: str) -> None:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err


@pytest.mark.realdata
def test_worker_in_another_folder_relative_paths(tmp_path, kitti_root, scheduler):
    """Relative --kitti and --out: the worker (cwd elsewhere) reads the data at the client's absolute
    path and writes nothing; the client writes every cell's model under its own --out."""
    from sparsenav.training.model import NavigationModel

    client_dir, worker_dir = tmp_path / "client", tmp_path / "worker"
    (client_dir / "data").mkdir(parents=True)
    (client_dir / "data" / "kitti").symlink_to(kitti_root.resolve(), target_is_directory=True)
    worker = _start(["worker", scheduler, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                     "--local-directory", str(tmp_path / "worker-scratch")], worker_dir, tmp_path / "worker.log")
    try:
        r = _sparsenav(["sweep", "--kitti", "data/kitti", "--sequence", "07[0:30]", "--nus", "0.6", "--k1s", "2,3",
                        *_tiny_sets(), "--scheduler", scheduler, "--worker-timeout", "60", "--out", "runs/sweep",
                        "--no-progress"], cwd=client_dir)
    finally:
        _stop(worker)
    assert r.returncode == 0, r.stdout + r.stderr + (tmp_path / "worker.log").read_text()[-3000:]
    out = client_dir / "runs" / "sweep"
    assert "wrote runs/sweep/table.md" in r.stdout
    for k1 in (2, 3):
        cell = out / "cells" / f"0.6_{k1}"
        model = NavigationModel.load(cell / "model.npz")
        assert model.config.extractor.k1 == k1 and model.config.extractor.gscng.nu == pytest.approx(0.6)
        assert (cell / "summary.json").is_file()
    assert "(best)" in (out / "table.md").read_text() and "failed" not in (out / "table.md").read_text()
    assert sorted(p.name for p in worker_dir.iterdir()) == []  # nothing written in the worker's folder


def test_no_worker_waits_then_gives_up(tmp_path, scheduler):
    t0 = time.monotonic()
    r = _sparsenav(["sweep", "--synthetic", "--length", "36", "--scheduler", scheduler, "--worker-timeout", "2",
                    "--out", "sw", "--no-progress"], cwd=tmp_path, timeout=60)
    assert r.returncode == 1, r.stderr
    assert "waiting for Dask workers to join the scheduler" in r.stderr and "up to 2 s" in r.stderr
    assert "No Dask worker joined the scheduler" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "sw").exists()
    assert time.monotonic() - t0 < 30


def test_workers_gone_mid_sweep_fail_the_pending_cells(tmp_path, scheduler):
    """Cells submitted to a scheduler whose workers are gone become failed rows after worker_timeout."""
    from dask.distributed import Client

    from sparsenav.config import load_config
    from sparsenav.experiments.sweep import run_sweep

    notices: list[str] = []
    with Client(scheduler, set_as_default=False) as client:
        rows = run_sweep(load_config(None, TINY, preset="paper"), [SPEC], nus=[0.6], k1s=[2, 3], out_dir=tmp_path / "sw",
                         scheduler=client, progress=False, worker_timeout=2, notice=notices.append)
    assert [r["k1"] for r in rows] == [2, 3]
    assert all("no Dask worker was on the scheduler for 2 s" in r["error"] for r in rows)
    assert any("no Dask worker left on the scheduler" in n for n in notices)
    assert "failed" in (tmp_path / "sw" / "table.md").read_text() and not (tmp_path / "sw" / "cells").exists()


def test_unreachable_scheduler_is_one_sentence(tmp_path):
    addr = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    t0 = time.monotonic()
    r = _sparsenav(["sweep", "--synthetic", "--scheduler", addr, "--connect-timeout", "2", "--out", "sw"], cwd=tmp_path,
                   timeout=60)
    assert r.returncode == 1
    _assert_one_line(r.stderr)
    assert f"No Dask scheduler answered at {addr} within 2 s" in r.stderr
    assert not (tmp_path / "sw").exists()
    assert time.monotonic() - t0 < 20


def test_peer_that_is_not_a_scheduler(tmp_path):
    """Something listens but never answers as a Dask scheduler: the connect timeout still applies."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        addr = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
        r = _sparsenav(["sweep", "--synthetic", "--scheduler", addr, "--connect-timeout", "2", "--out", "sw"],
                       cwd=tmp_path, timeout=60)
    assert r.returncode == 1
    _assert_one_line(r.stderr)
    assert "No Dask scheduler answered" in r.stderr and not (tmp_path / "sw").exists()


@pytest.mark.parametrize("addr", ["nonsense", "foo://host:1", ""])
def test_malformed_address_is_a_usage_error(tmp_path, addr):
    r = _sparsenav(["sweep", "--synthetic", "--scheduler", addr, "--out", "sw"], cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    _assert_one_line(r.stderr)
    assert "--scheduler" in r.stderr and not (tmp_path / "sw").exists()


def test_missing_dask_extra_names_it(tmp_path):
    block = "sys.modules['distributed'] = None\nsys.modules['dask.distributed'] = None"
    r = _sparsenav(["sweep", "--synthetic", "--scheduler", "tcp://127.0.0.1:8786", "--out", "sw"], cwd=tmp_path,
                   pre=block, timeout=60)
    assert r.returncode == 2
    _assert_one_line(r.stderr)
    assert "pip install 'sparsenav[dask]'" in r.stderr and not (tmp_path / "sw").exists()


@pytest.mark.parametrize("opt,val", [("--connect-timeout", "0"), ("--worker-timeout", "-1")])
def test_timeouts_are_checked(tmp_path, opt, val):
    r = _sparsenav(["sweep", "--synthetic", "--scheduler", "tcp://127.0.0.1:8786", opt, val, "--out", "sw"],
                   cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    _assert_one_line(r.stderr)
    assert opt in r.stderr and not (tmp_path / "sw").exists()


def test_paths_are_made_absolute(tmp_path, monkeypatch):
    from sparsenav.experiments.sweep import absolute_specs

    monkeypatch.chdir(tmp_path)
    specs = absolute_specs([{"kind": "kitti", "path": "data/kitti", "sequence": "07"},
                            {"kind": "images", "path": "imgs", "poses": "p.txt", "calib": "../c.yaml"},
                            {"kind": "synthetic", "path": None}])
    assert specs[0]["path"] == os.path.join(str(tmp_path), "data", "kitti")
    assert specs[1]["poses"] == str(tmp_path / "p.txt") and specs[1]["calib"] == str(tmp_path.parent / "c.yaml")
    assert specs[2]["path"] is None
