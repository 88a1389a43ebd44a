"""Batch processing of a session's takes on Dask distributed.

``python -m capture_solver.batch SESSION --out OUT`` runs ``process`` on every take of a
session, one task per take, on a local Dask cluster (``--workers N``, one process per worker)
or on an existing one (``--address tcp://scheduler:8786``, e.g. started by dask-jobqueue on
Slurm/PBS, or ``dask scheduler`` + ``dask worker``).

Why Dask distributed (and not Ray): its wheels are pure Python (eight small packages, which
pin and install in seconds), a local cluster of two worker processes starts in about a fifth of a
second on a 2-core machine, a task whose worker dies is rescheduled on another worker by the
scheduler itself (``distributed.scheduler.allowed-failures``, 3 by default; ``--retries``),
and an existing cluster is one address away. Each take is a self-contained call into the
Rust library that releases the GIL, so nothing here needs Ray's actors or object store.

A session is a folder holding ``session.toml`` (a manifest; see :func:`read_manifest`) or
takes matched by ``--glob`` (default ``*/centroids.cst``: one folder per take). Each take's
outputs go into ``OUT/<take>/``, written under a temporary name and renamed when complete,
so a folder that exists is a finished take: a re-run skips it (resumable); what each run
prints goes to ``OUT/logs/<take>.log``. A take that fails
is reported with its error while the others finish. At the end a table (per take: frames,
labelling, IK RMS, time) is printed and ``OUT/report.json`` (schema
``capture-solver/session-report/v1``) is written; the exit code is 1 when a take failed.

The same manifest runs without Dask: ``--print-commands`` prints one shell command per take
(``capture-solver process`` with the same atomic rename and skip), for a shell loop or a
Slurm job array (``capture-solver-py/examples/slurm_session.sh``).
"""

from __future__ import annotations

import argparse
import contextlib
import glob as globlib
import json
import os
import shlex
import shutil
import signal
import sys
import time
import tomllib
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

SESSION_SCHEMA = "capture-solver/session-report/v1"
MANIFEST = "session.toml"
# Keys of a take (and of [defaults]) in session.toml; paths are relative to the manifest.
_PATH_KEYS = ("centroids", "rig", "model", "skeleton", "config")
# Dask's monitoring that a batch of takes has no use for. Its defaults sample every worker's
# stacks every 10 ms (the profiler), check every event loop every 20 ms (tick), poll each
# process's CPU and memory every 500 ms (system monitor) and each worker's memory every
# 100 ms (the nanny), and look for tasks to steal every second: on 40 takes of 2 s (6.6
# CPU-seconds of the takes' own work) that came to 3.0 CPU-seconds more with one worker and
# 4.6 with two (benches/bench_batch.py's session), 1.0 and 1.6 with these settings. With two
# workers on two cores it competes with the takes for the cores. A take runs for seconds, so a tick or a memory
# check a second apart is still in time; stealing does nothing for tasks without
# dependencies, which the scheduler queues and hands to whichever worker is free. Workers
# started by the local cluster get these settings from the nanny; an existing cluster keeps
# its own.
_ENGINE_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.work-stealing": False,
}
# How the local cluster starts its worker processes. Dask's default, spawn, starts a fresh
# interpreter per worker that imports distributed and then, in its first take, this package:
# about 0.5 s to start a cluster of one or two workers and 0.1-0.2 s to stop it on this
# project's 2-core machine, against 0.15 s and 0.04 s forked (benches/bench_batch.py, 40 takes
# of 2 s: median 2 vs 1 worker 1.66x spawned, 1.80x and 2.00x forked). A batch pays it once,
# but a batch of short takes lasts seconds. Fork is Linux's long-standing default for
# multiprocessing; the nanny forks from the thread running the cluster's event loop while the
# batch's main thread waits on it. On macOS (where forking a process with threads is unsafe)
# and Windows workers are spawned. An existing cluster (--address) keeps its own.
_START_METHOD = "fork" if sys.platform.startswith("linux") else "spawn"


@dataclass(frozen=True)
class TakeJob:
    """One take of a session: its name (the output folder) and its input files."""

    name: str
    centroids: str
    rig: str
    model: str | None = None
    skeleton: str | None = None
    config: str | None = None


class SessionError(Exception):
    """A session that cannot be read (manifest, glob, missing files)."""


def _check_name(name: str, where: str) -> str:
    if not name or name.startswith(".") or "/" in name or "\\" in name:
        raise SessionError(f"{where}: take name {name!r} must be a plain folder name")
    return name


def read_manifest(path: Path) -> list[TakeJob]:
    """Reads ``session.toml``::

        [defaults]                 # optional; any key of a take
        rig = "rig.json"
        model = "model.json"
        skeleton = "skeleton.json"
        config = "process.toml"

        [[take]]
        name = "walk01"            # output folder; default: the centroids' folder name
        centroids = "walk01/centroids.cst"
        # rig = "walk01/rig.json"  # overrides [defaults]

    Paths are relative to the manifest's folder. Errors name the file and the take.
    """
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise SessionError(f"{path}: {e}") from e
    unknown = set(data) - {"defaults", "take"}
    if unknown:
        raise SessionError(f"{path}: unknown keys {sorted(unknown)} (expected [defaults] and [[take]])")
    base = path.parent
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict) or set(defaults) - set(_PATH_KEYS[1:]):
        raise SessionError(f"{path}: [defaults] may hold {', '.join(_PATH_KEYS[1:])}; got {sorted(defaults)}")
    takes = data.get("take", [])
    if not isinstance(takes, list) or not takes:
        raise SessionError(f"{path}: no [[take]] entries")
    jobs, seen = [], set()
    for i, t in enumerate(takes):
        where = f"{path}: take {i + 1}"
        unknown = set(t) - set(_PATH_KEYS) - {"name"}
        if unknown:
            raise SessionError(f"{where}: unknown keys {sorted(unknown)}")
        merged = {**defaults, **t}
        if "centroids" not in merged:
            raise SessionError(f"{where}: no centroids")
        if "rig" not in merged:
            raise SessionError(f"{where}: no rig (set it in the take or in [defaults])")
        files = {k: str((base / merged[k]).resolve()) for k in _PATH_KEYS if k in merged}
        name = _check_name(str(t.get("name", Path(merged["centroids"]).parent.name)), where)
        if name in seen:
            raise SessionError(f"{where}: take name {name!r} appears twice")
        seen.add(name)
        jobs.append(TakeJob(name=name, **files))
    return jobs


def glob_session(session: Path, pattern: str) -> list[TakeJob]:
    """Takes matched by ``pattern`` under ``session``: each match is a centroid take named by
    its folder; its rig (and model, skeleton, process.toml) is the one beside it, else the
    session's own."""
    matches = sorted(globlib.glob(str(session / pattern)))
    if not matches:
        raise SessionError(f"{session}: no take matches {pattern!r} (and no {MANIFEST})")
    jobs, seen = [], set()
    for m in matches:
        c = Path(m).resolve()
        name = _check_name(c.parent.name if c.parent != session.resolve() else c.stem, m)
        if name in seen:
            raise SessionError(f"{m}: take name {name!r} appears twice")
        seen.add(name)

        def beside(file: str) -> str | None:
            for d in (c.parent, session):
                if (d / file).is_file():
                    return str((d / file).resolve())
            return None

        rig = beside("rig.json")
        if rig is None:
            raise SessionError(f"{m}: no rig.json beside it or in {session}")
        jobs.append(
            TakeJob(
                name=name,
                centroids=str(c),
                rig=rig,
                model=beside("model.json"),
                skeleton=beside("skeleton.json"),
                config=beside("process.toml"),
            )
        )
    return jobs


def session_takes(session: Path, pattern: str | None = None) -> list[TakeJob]:
    """The takes of a session: ``SESSION/session.toml`` (or SESSION itself when it is a TOML
    file), else the takes matched by ``pattern``."""
    if session.is_file():
        return read_manifest(session)
    if not session.is_dir():
        raise SessionError(f"{session}: no such session folder or manifest")
    if pattern is None and (session / MANIFEST).is_file():
        return read_manifest(session / MANIFEST)
    return glob_session(session, pattern or "*/centroids.cst")


def take_summary(name: str, out: Path) -> dict[str, Any]:
    """A finished take's row of the summary, from its report.json."""
    report = json.loads((out / "report.json").read_text())
    get = lambda section, key: (report.get(section) or {}).get(key)  # noqa: E731
    return {
        "name": name,
        "frames": get("input", "frames"),
        "markers": get("input", "markers"),
        "unnamed_trajectories": get("labelling", "unnamed_trajectories"),
        "ik_marker_rms_mm": get("ik", "marker_rms_mm"),
        "process_seconds": get("timing", "total_seconds"),
    }


@contextlib.contextmanager
def _output_to(log: Path) -> Iterator[None]:
    """What the take's run prints (the CLI's lines, on file descriptors 1 and 2) goes to
    ``log`` (appended: a retried take keeps its first attempt's lines), not to the worker's
    terminal. A worker runs one task at a time (one thread), so nothing else is caught."""
    log.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with log.open("ab") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def run_take(job: dict[str, Any], out_dir: str, threads: int | None, fault_kill_once: str | None = None) -> dict[str, Any]:
    """The task: ``process`` one take into ``out_dir/<name>`` (skipped when that folder
    exists). Returns its summary row with ``status`` ``done``, ``skipped`` or ``failed``
    (with ``error``, the CLI's message).

    ``fault_kill_once`` (tests only) names a take whose first attempt kills its own worker
    process, as a lost machine would, to show that the take is retried elsewhere."""
    import capture_solver  # on the worker

    name = job["name"]
    out = Path(out_dir)
    final = out / name
    if final.is_dir():
        return {**take_summary(name, final), "status": "skipped", "seconds": 0.0, "worker_pid": os.getpid()}
    if fault_kill_once == name:
        marker = out / f".fault-{name}"
        if not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
    tmp = out / f".{name}.partial-{uuid.uuid4().hex}"
    start, cpu_start = time.perf_counter(), time.process_time()
    try:
        with _output_to(out / "logs" / f"{name}.log"):
            capture_solver.process(
                job["centroids"],
                job["rig"],
                tmp,
                model=job.get("model"),
                skeleton=job.get("skeleton"),
                config=job.get("config"),
                threads=threads,
            )
    except capture_solver.CaptureSolverError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        return {"name": name, "status": "failed", "error": str(e), "seconds": time.perf_counter() - start}
    os.rename(tmp, final)  # atomic: the folder appears complete or not at all
    return {
        **take_summary(name, final),
        "status": "done",
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu_start,
        "worker_pid": os.getpid(),
    }


def _fmt(v: Any, spec: str = "") -> str:
    return "-" if v is None else format(v, spec)


def summary_table(rows: list[dict[str, Any]]) -> str:
    """The per-take table: frames, labelling (named markers / unnamed trajectories), IK RMS,
    time and status."""
    lines = [f"{'take':<20} {'frames':>7} {'labelling':>14} {'IK RMS mm':>10} {'time s':>8}  status"]
    for r in rows:
        labelling = (
            "-" if r.get("markers") is None else f"{r['markers']} / {_fmt(r.get('unnamed_trajectories'))} *N"
        )
        status = r["status"] + (f": {r['error']}" if r.get("error") else "")
        lines.append(
            f"{r['name']:<20} {_fmt(r.get('frames')):>7} {labelling:>14} "
            f"{_fmt(r.get('ik_marker_rms_mm'), '.3f'):>10} {_fmt(r.get('seconds'), '.2f'):>8}  {status}"
        )
    return "\n".join(lines)


def _write_json_atomic(path: Path, value: Any) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    tmp.write_text(json.dumps(value, indent=2) + "\n")
    os.replace(tmp, path)


def shell_command(job: TakeJob, out: Path, binary: str = "capture-solver") -> str:
    """One take as a POSIX shell command: ``capture-solver process`` into a temporary
    folder, renamed when complete (removed when the run fails); skipped when the take's
    folder exists."""
    final = out.resolve() / job.name
    tmp = out.resolve() / f".{job.name}.partial-$$"
    args = [binary, "process", "--centroids", job.centroids, "--rig", job.rig]
    for flag, value in (("--model", job.model), ("--skeleton", job.skeleton), ("--config", job.config)):
        if value is not None:
            args += [flag, value]
    q = shlex.quote
    cmd = " ".join(q(a) for a in args)
    # A failed run leaves nothing behind: its temporary folder is removed, the status is 1.
    return (
        f'[ -d {q(str(final))} ] || {{ {cmd} --out "{tmp}" && mv "{tmp}" {q(str(final))}'
        f' || {{ rm -rf "{tmp}"; false; }}; }}'
    )


def run_batch(
    jobs: list[TakeJob],
    out: Path,
    *,
    address: str | None = None,
    workers: int = 2,
    threads_per_take: int | None = 1,
    retries: int = 3,
    fault_kill_once: str | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Runs every take on Dask (a local cluster of ``workers`` processes, or the scheduler at
    ``address``) and returns the session report (also written to ``OUT/report.json``)."""
    try:
        import dask
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as e:
        raise SessionError(
            f"the batch runs on Dask distributed, which is not installed ({e}): "
            "pip install -r capture-solver-py/requirements.txt (or dask distributed)"
        ) from e

    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows: dict[str, dict[str, Any]] = {}
    settings = {**_ENGINE_CONFIG, "distributed.scheduler.allowed-failures": retries}
    if address is None:
        settings["distributed.worker.multiprocessing-method"] = _START_METHOD
    with dask.config.set(settings):
        if address is None:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=50,
            )
            client = Client(cluster)
        else:
            cluster = None
            client = Client(address)
        try:
            engine_workers = len(client.scheduler_info()["workers"])
            futures = {
                client.submit(
                    run_take, asdict(j), str(out), threads_per_take, fault_kill_once, key=f"take-{j.name}", pure=False
                ): j.name
                for j in jobs
            }
            for fut in as_completed(futures):
                name = futures[fut]
                try:
                    row = fut.result()
                except Exception as e:  # a lost worker beyond the retries, or a crash
                    row = {"name": name, "status": "failed", "error": f"{type(e).__name__}: {e}"}
                rows[name] = row
                if not quiet:
                    print(f"{name}: {row['status']}" + (f": {row['error']}" if row.get("error") else ""), flush=True)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    for stale in out.glob(".*.partial-*"):
        shutil.rmtree(stale, ignore_errors=True)
    ordered = [rows[j.name] for j in jobs]
    report = {
        "schema": SESSION_SCHEMA,
        "engine": "dask",
        "address": address,
        "workers": engine_workers,
        "threads_per_take": threads_per_take,
        "takes": ordered,
        "totals": {
            "takes": len(ordered),
            "done": sum(r["status"] == "done" for r in ordered),
            "skipped": sum(r["status"] == "skipped" for r in ordered),
            "failed": sum(r["status"] == "failed" for r in ordered),
            "wall_seconds": time.perf_counter() - start,
        },
    }
    _write_json_atomic(out / "report.json", report)
    return report


def main(argv: list[str] | None = None) -> int:
    """The command line (see the module's doc)."""
    p = argparse.ArgumentParser(
        prog="python -m capture_solver.batch",
        description="Runs `process` on every take of a session on Dask distributed.",
        epilog="Example:\n  python -m capture_solver.batch shoot-day --out shoot-day-out --workers 2\n"
        "  python -m capture_solver.batch shoot-day --out shoot-day-out --print-commands > takes.sh",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("session", type=Path, help="session folder (with session.toml, or takes for --glob) or a manifest")
    p.add_argument("--out", type=Path, required=True, help="output folder: one folder per take and report.json")
    p.add_argument("--glob", help="takes' centroid files under SESSION (default */centroids.cst without a manifest)")
    p.add_argument("--address", help="an existing Dask scheduler (tcp://host:8786); default: a local cluster")
    p.add_argument("--workers", type=int, default=2, help="worker processes of the local cluster (default 2)")
    p.add_argument(
        "--threads-per-take", type=int, default=1, help="threads each take uses (default 1; 0: all cores)"
    )
    p.add_argument("--retries", type=int, default=3, help="times a take is retried after losing its worker")
    p.add_argument("--print-commands", action="store_true", help="print one shell command per take and exit")
    p.add_argument("--binary", default="capture-solver", help="the CLI in --print-commands lines")
    p.add_argument("--fault-kill-once", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    try:
        jobs = session_takes(a.session, a.glob)
    except SessionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.print_commands:
        for j in jobs:
            print(shell_command(j, a.out, a.binary))
        return 0
    try:
        report = run_batch(
            jobs,
            a.out,
            address=a.address,
            workers=a.workers,
            threads_per_take=a.threads_per_take or None,
            retries=a.retries,
            fault_kill_once=a.fault_kill_once,
        )
    except SessionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print()
    print(summary_table(report["takes"]))
    t = report["totals"]
    print(
        f"\n{t['done']} done, {t['skipped']} skipped, {t['failed']} failed of {t['takes']} takes "
        f"in {t['wall_seconds']:.1f} s on {report['workers']} workers; wrote {a.out / 'report.json'}"
    )
    return 1 if t["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
