"""A batch of synthetic takes on a local Dask cluster with 1 and with 2 workers (one thread
per take); prints JSON with both wall times, the speed-up and whether the outputs agree.

    python capture-solver-py/benches/bench_batch.py [--takes 40] [--repeats 3] [--binary target/release/capture-solver]

Takes are short seeded synthetic captures (8 cameras, 2 s at 120 Hz), processed with the
subject's skeleton from `capture-solver demo` (labelling by skeleton, gap fill, IK). The CPU
seconds of the takes and the machine's load average (before and after each run) are printed
too: on a machine shared with other work, two workers get less than two cores. Each repeat
runs 1 worker then 2 on fresh output folders; the median speed-up ends the output.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from capture_solver import batch

TIMED = {"report.json", "report.html"}


def same_outputs(a: Path, b: Path) -> bool:
    for take in sorted(p for p in b.iterdir() if p.is_dir() and p.name != "logs"):
        other = a / take.name
        names = sorted(f.name for f in take.iterdir())
        if sorted(f.name for f in other.iterdir()) != names:
            return False
        if any((take / f).read_bytes() != (other / f).read_bytes() for f in set(names) - TIMED):
            return False
    return True


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--takes", type=int, default=40)
    p.add_argument("--secs", type=float, default=2.0)
    p.add_argument("--repeats", type=int, default=3, help="pairs of runs (1 worker, then 2), each printed")
    p.add_argument("--binary", default=str(Path(__file__).resolve().parents[2] / "target/release/capture-solver"))
    a = p.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    try:
        run = lambda *args: subprocess.run([a.binary, *map(str, args)], check=True, capture_output=True)  # noqa: E731
        run("demo", "--out", root / "demo")
        session = root / "session"
        lines = ["[defaults]", f'skeleton = "{root / "demo" / "skeleton.json"}"', ""]
        for i in range(a.takes):
            d = session / f"take{i:02}"
            d.mkdir(parents=True)
            (d / "scene.json").write_text(json.dumps({"seed": 1000 + i, "duration_secs": a.secs, "rig": {"cameras": 8}}))
            run("synth", "--config", d / "scene.json", "--out", d)
            lines += ["[[take]]", f'centroids = "take{i:02}/centroids.cst"', f'rig = "take{i:02}/rig.json"', ""]
        (session / "session.toml").write_text("\n".join(lines))
        jobs = batch.session_takes(session)
        runs = []
        for repeat in range(a.repeats):
            result = {"repeat": repeat + 1, "takes": a.takes, "take_secs": a.secs}
            for workers in (1, 2):
                out = root / f"out{workers}"
                shutil.rmtree(out, ignore_errors=True)
                result[f"load_average_before_{workers}_worker"] = os.getloadavg()[0]
                t = time.perf_counter()
                report = batch.run_batch(jobs, out, workers=workers, threads_per_take=1, quiet=True)
                result[f"wall_s_{workers}_worker"] = time.perf_counter() - t
                result[f"failed_{workers}_worker"] = report["totals"]["failed"]
                result[f"sum_take_s_{workers}_worker"] = sum(r["seconds"] for r in report["takes"])
                result[f"sum_take_cpu_s_{workers}_worker"] = sum(r["cpu_seconds"] for r in report["takes"])
                result[f"load_average_after_{workers}_worker"] = os.getloadavg()[0]
            result["speedup_2_vs_1_worker"] = result["wall_s_1_worker"] / result["wall_s_2_worker"]
            result["outputs_identical"] = same_outputs(root / "out1", root / "out2")
            print(json.dumps(result, indent=2), flush=True)
            runs.append(result)
        speedups = sorted(r["speedup_2_vs_1_worker"] for r in runs)
        print(json.dumps({"speedups_2_vs_1_worker": speedups, "median": speedups[len(speedups) // 2]}))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
