"""Batches of takes on a local Dask cluster: the serial CLI loop's outputs, a corrupt take
reported while the others finish, a re-run that skips what is done, a lost worker's take
retried."""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
from pathlib import Path

import pytest

from capture_solver import batch

from conftest import Cli

TAKES = 4
# Outputs that carry the run's timing: report.json is compared without it.
TIMED = {"report.json", "report.html"}


def _assert_same_outputs(ours: Path, theirs: Path) -> None:
    """Both folders hold the same files, byte for byte but for the timed ones."""
    names = sorted(p.name for p in theirs.iterdir())
    assert sorted(p.name for p in ours.iterdir()) == names
    assert "cleaned.c3d" in names and "joint_angles.csv" in names
    for f in set(names) - TIMED:
        assert (ours / f).read_bytes() == (theirs / f).read_bytes(), (ours, f)
    assert _untimed(json.loads((ours / "report.json").read_text())) == _untimed(
        json.loads((theirs / "report.json").read_text())
    )


def _untimed(report: dict) -> dict:
    """report.json without what measures time (total seconds, frames per second)."""
    out = {}
    for k, v in report.items():
        if isinstance(v, dict):
            v = _untimed(v)
        if not (k == "timing" or k.endswith("frames_per_second")):
            out[k] = v
    return out


@pytest.fixture(scope="module")
def session(cli: Cli, demo: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A session of TAKES short synthetic takes (own seeds) and one corrupt take, with a
    manifest naming the subject's skeleton."""
    root = tmp_path_factory.mktemp("session")
    lines = ['[defaults]', f'skeleton = "{demo / "skeleton.json"}"', ""]
    for i in range(TAKES):
        cli.synth(root / f"take{i}", seed=100 + i, duration_secs=1.0, rig={"cameras": 8})
        lines += ["[[take]]", f'centroids = "take{i}/centroids.cst"', f'rig = "take{i}/rig.json"', ""]
    bad = root / "corrupt"
    bad.mkdir()
    good = (root / "take0" / "centroids.cst").read_bytes()
    (bad / "centroids.cst").write_bytes(good[:12] + b"{not json" + good[40:200])
    lines += ["[[take]]", 'centroids = "corrupt/centroids.cst"', 'rig = "take0/rig.json"', ""]
    (root / "session.toml").write_text("\n".join(lines))
    return root


@pytest.fixture(scope="module")
def serial(cli: Cli, session: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same manifest as a serial loop of `capture-solver process` runs: the printed
    commands, each run by the documented Slurm array script as array task i would."""
    out = tmp_path_factory.mktemp("serial")
    commands = out.parent / "takes.sh"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert batch.main([str(session), "--out", str(out), "--print-commands", "--binary", str(cli.path)]) == 0
    commands.write_text(printed.getvalue())
    lines = printed.getvalue().splitlines()
    script = Path(__file__).resolve().parents[1] / "examples" / "slurm_session.sh"
    codes = []
    for i in range(1, len(lines) + 1):
        done = subprocess.run(["bash", str(script), str(commands)], env={**os.environ, "SLURM_ARRAY_TASK_ID": str(i)},
                              capture_output=True, text=True, check=False)
        codes.append(done.returncode)
        if i == len(lines):
            assert "corrupt/centroids.cst" in done.stderr
    assert codes == [0] * TAKES + [1]  # the corrupt take's run fails, the others do not
    assert not list(out.glob(".*partial*"))
    return out


def test_batch_gives_the_serial_cli_loop_s_outputs_and_reports_the_corrupt_take(
    session: Path, serial: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = batch.main([str(session), "--out", str(out), "--workers", "2"])
    printed = capsys.readouterr().out
    assert code == 1  # one take failed
    report = json.loads((out / "report.json").read_text())
    assert report["schema"] == batch.SESSION_SCHEMA and report["workers"] == 2
    rows = {r["name"]: r for r in report["takes"]}
    assert [r["status"] for r in report["takes"]] == ["done"] * TAKES + ["failed"]
    assert "corrupt/centroids.cst" in rows["corrupt"]["error"]
    assert not (out / "corrupt").exists() and not list(out.glob(".*partial*"))
    for i in range(TAKES):
        name = f"take{i}"
        assert rows[name]["frames"] == 120 and 0 < rows[name]["ik_marker_rms_mm"] < 5
        _assert_same_outputs(out / name, serial / name)
        assert name in printed
    assert "1 failed of 5 takes" in printed
    assert "wrote" in (out / "logs" / "take0.log").read_text()  # the CLI's lines, not the terminal's
    assert "cleaned.c3d" not in printed

    # A re-run, here on an existing cluster (--address), skips every finished take and tries
    # the failed one again.
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as existing:
        assert batch.main([str(session), "--out", str(out), "--address", existing.scheduler_address]) == 1
    again = json.loads((out / "report.json").read_text())
    assert again["address"] == existing.scheduler_address and again["workers"] == 1
    assert [r["status"] for r in again["takes"]] == ["skipped"] * TAKES + ["failed"]
    assert [r["frames"] for r in again["takes"][:TAKES]] == [120] * TAKES


def test_a_killed_worker_s_take_is_retried_and_completed(session: Path, serial: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    jobs = [j for j in batch.session_takes(session) if j.name != "corrupt"][:3]
    report = batch.run_batch(jobs, out, workers=2, fault_kill_once="take1", quiet=True)
    marker = out / ".fault-take1"
    assert marker.exists(), "the fault was not injected"
    rows = {r["name"]: r for r in report["takes"]}
    assert all(r["status"] == "done" for r in rows.values()), rows
    # The first attempt's process died; the take was completed by a live one.
    assert rows["take1"]["worker_pid"] != int(marker.read_text())
    _assert_same_outputs(out / "take1", serial / "take1")


def test_a_manifest_error_names_the_file_and_take(tmp_path: Path) -> None:
    (tmp_path / "session.toml").write_text('[[take]]\ncentroids = "a/centroids.cst"\n')
    with pytest.raises(batch.SessionError, match=r"session.toml: take 1: no rig"):
        batch.session_takes(tmp_path)
    (tmp_path / "session.toml").write_text('[[take]]\ncentroids = "a.cst"\nrig = "r.json"\nspeed = 2\n')
    with pytest.raises(batch.SessionError, match=r"take 1: unknown keys \['speed'\]"):
        batch.session_takes(tmp_path)


def test_a_glob_session_finds_takes_and_their_rigs(session: Path) -> None:
    jobs = batch.session_takes(session, "take*/centroids.cst")
    assert [j.name for j in jobs] == [f"take{i}" for i in range(TAKES)]
    assert all(j.rig.endswith(f"{j.name}/rig.json") for j in jobs)
