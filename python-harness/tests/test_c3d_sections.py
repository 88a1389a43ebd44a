"""Every section of a real C3D file is carried through the commands that rewrite it.

A Vicon Plug-in-Gait walk from the C3D.org collection (``sample_03/gait-pig.c3d``: 142 frames,
30 analog channels at 16 samples per frame, 2 force plates, 9 events in the EVENT group, the
ANALYSIS, EVENT_CONTEXT and SEG groups) goes
through ``c3d copy`` (as is, and through the marker model), ``track``, ``label``, ``fill``,
``filter`` and ``clean``. Read by ezc3d (the reference client), each output holds the input's
analog samples (values equal after ezc3d's scale and offset), header events, EVENT,
FORCE_PLATFORM and ANALOG parameters, and every other group, unchanged; no command warns
(nothing was dropped).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from capture_harness.cli import REPO_ROOT, CaptureSolver

SAMPLE = REPO_ROOT.parent / "shared" / "data" / "c3d-samples" / "sample_03" / "gait-pig.c3d"

#: Parameters the writer derives from the data (module docs of io::c3d), so compared apart.
DERIVED = {
    "POINT": {"USED", "SCALE", "RATE", "DATA_START", "FRAMES", "LABELS", "DESCRIPTIONS", "UNITS"},
    "ANALOG": {"USED", "RATE"},
}


def run(solver: CaptureSolver, *args: str | Path) -> subprocess.CompletedProcess[str]:
    done = subprocess.run([str(solver.binary), *map(str, args)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, f"{args}: {done.stderr}"
    return done


def values(p: dict) -> dict:
    """A group's parameters as name -> value (lists and arrays compared alike)."""
    return {k: v["value"] for k, v in p.items() if isinstance(v, dict) and "value" in v}


def assert_same_value(a, b, where: str) -> None:
    if isinstance(a, list) or isinstance(b, list):
        assert list(a) == list(b), f"{where}: {a!r} != {b!r}"
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)


@pytest.fixture(scope="module")
def outputs(solver: CaptureSolver, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    if not SAMPLE.is_file():
        pytest.fail(f"the shared data is absent: expected {SAMPLE}", pytrace=False)
    tmp = tmp_path_factory.mktemp("sections")
    made: dict[str, tuple[Path, str]] = {}
    d = run(solver, "c3d", "copy", SAMPLE, "--out", tmp / "copy")
    made["copy"] = (tmp / "copy" / "gait-pig.c3d", d.stderr)
    d = run(solver, "c3d", "copy", SAMPLE, "--via-markers", "--out", tmp / "via")
    made["copy --via-markers"] = (tmp / "via" / "gait-pig.c3d", d.stderr)
    run(solver, "label-train", SAMPLE, "--out", tmp / "model")
    for name, stem, extra in [
        ("track", "tracked", []),
        ("label", "labelled", ["--model", tmp / "model" / "model.json"]),
        ("fill", "filled", []),
        ("filter", "filtered", []),
        ("clean", "cleaned", []),
    ]:
        d = run(solver, name, SAMPLE, *extra, "--out", tmp / name)
        made[name] = (tmp / name / f"{stem}.c3d", d.stderr)
    return made


COMMANDS = ["copy", "copy --via-markers", "track", "label", "fill", "filter", "clean"]


@pytest.mark.parametrize("command", COMMANDS)
def test_ezc3d_reads_the_inputs_sections_in_the_output(outputs, command: str) -> None:
    path, stderr = outputs[command]
    assert "warning" not in stderr, f"{command}: {stderr}"
    before, after = ezc3d.c3d(str(SAMPLE)), ezc3d.c3d(str(path))
    a_in, a_out = before["data"]["analogs"], after["data"]["analogs"]
    assert a_in.shape == (1, 30, 142 * 16), a_in.shape
    assert a_out.shape == a_in.shape, f"{command}: analogs {a_out.shape} vs {a_in.shape}"
    np.testing.assert_array_equal(a_out, a_in, err_msg=f"{command}: analog values")
    assert after["header"]["analogs"]["frame_rate"] == before["header"]["analogs"]["frame_rate"]
    for key in ("events_time", "events_label"):
        assert after["header"]["events"][key] == before["header"]["events"][key], f"{command}: header {key}"
    p_in, p_out = before["parameters"], after["parameters"]
    assert int(p_in["FORCE_PLATFORM"]["USED"]["value"][0]) == 2
    assert int(p_in["EVENT"]["USED"]["value"][0]) == 9
    groups = [g for g in p_in if g not in ("header",)]
    for g in groups:
        assert g in p_out, f"{command}: group {g} not in the output"
        v_in, v_out = values(p_in[g]), values(p_out[g])
        for name, v in v_in.items():
            if name in DERIVED.get(g, set()):
                continue
            assert name in v_out, f"{command}: {g}:{name} not in the output"
            assert_same_value(v_out[name], v, f"{command}: {g}:{name}")
    assert_same_value(p_out["ANALOG"]["USED"]["value"], p_in["ANALOG"]["USED"]["value"], "ANALOG:USED")
    assert_same_value(p_out["ANALOG"]["RATE"]["value"], p_in["ANALOG"]["RATE"]["value"], "ANALOG:RATE")
