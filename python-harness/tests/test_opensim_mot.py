"""OpenSim, the real client of ``.mot``, reads the demo's ``solved.mot`` as ``joint_angles.csv``.

The demo writes the solved skeleton's coordinates twice (``capture-solver/src/io/mot.rs``):
``solved.mot`` (OpenSim Storage text, header version 1, ``inDegrees=yes``, rotations in
degrees, translations in metres) and ``joint_angles.csv`` (``time_s,frame,<name>_deg|_m,…``,
the same values, the unit a suffix of each column name). OpenSim 4.6 reads ``solved.mot`` both
ways it reads motions — ``opensim.Storage`` (what the IK/ID tools and the GUI load) and
``opensim.TimeSeriesTable`` — and must find the CSV's columns, rows, times and values.

`tests/run.sh` installs OpenSim: ``pip install -r python-harness/requirements-opensim.txt``
(PyPI ``opensim``, a Python 3.11 wheel). The test fails (never skips) when it is absent.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

HARNESS = Path(__file__).resolve().parents[1]

# The writer formats every value (and time) with Rust's `{}` for f64, which prints the
# shortest decimal that parses back to the same double: no digits are dropped, and the .mot and
# the CSV carry the identical decimal string for each value. A correctly rounded parser (OpenSim
# 4.6 on this machine is: it reads back bit-identical doubles) therefore gives exact equality.
# 1e-9 leaves room for a parser that is off by a few ulps (values here are at most ~360 deg or a
# few metres, so an ulp is below 1e-13) yet is far below what a lossy writer would lose: printing
# with 6 decimals (`%.6f`) errs by up to 5e-7 and `%g` (6 significant digits) by up to 5e-5 deg,
# both of which a ~1e-6 tolerance would let through.
TOL = 1e-9
# Units in joint_angles.csv column names (mot.rs `write_joint_angles_csv`): rotations `_deg`,
# translations `_m`; the .mot label is the CSV name without that suffix.
UNIT_SUFFIXES = ("_deg", "_m")


@pytest.fixture(scope="module")
def osim() -> ModuleType:
    try:
        import opensim
    except ImportError as e:
        pytest.fail(
            f"opensim not installed: `pip install -r {HARNESS / 'requirements-opensim.txt'}` "
            f"(Python 3.11): {e}",
            pytrace=False,
        )
    # OpenSim otherwise appends its log to ./opensim.log, wherever pytest was started.
    opensim.Logger.removeFileSink()
    return opensim


@pytest.fixture(scope="module")
def demo_out(solver, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    solver.run("demo", "--out", out)
    for f in ("solved.mot", "joint_angles.csv", "report.json"):
        assert (out / f).is_file(), f
    return out


@dataclass(frozen=True)
class JointAngles:
    """``joint_angles.csv``: coordinate names without their unit suffix, and the values."""

    names: list[str]
    time_s: np.ndarray
    frame: np.ndarray
    values: np.ndarray
    """(frames, coordinates)"""


def read_joint_angles(path: Path) -> JointAngles:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], [r for r in rows[1:] if r]
    assert header[:2] == ["time_s", "frame"], header[:4]
    names = []
    for col in header[2:]:
        suffix = next((s for s in UNIT_SUFFIXES if col.endswith(s)), None)
        assert suffix is not None, f"joint_angles.csv column {col!r}: no unit suffix {UNIT_SUFFIXES}"
        names.append(col[: -len(suffix)])
    assert names, "joint_angles.csv has no coordinate columns"
    table = np.array([[float(v) for v in r] for r in data])
    return JointAngles(names, table[:, 0], table[:, 1], table[:, 2:])


def check_opensim_reads_as_csv(
    osim: ModuleType, mot: Path, ours: JointAngles, frames: int, rate_hz: float
) -> None:
    """Asserts that OpenSim reads ``mot`` as the coordinates ``ours`` over ``frames`` frames."""
    assert len(ours.time_s) == frames, "joint_angles.csv rows vs report.json input.frames"
    np.testing.assert_array_equal(ours.frame, np.arange(frames))
    np.testing.assert_allclose(ours.time_s, np.arange(frames) / rate_hz, rtol=0, atol=TOL)

    # Storage: the reader of OpenSim's tools (IK, ID, the GUI's "load motion").
    sto = osim.Storage(str(mot))
    labels = [sto.getColumnLabels().get(i) for i in range(sto.getColumnLabels().getSize())]
    assert labels[:1] == ["time"], labels[:3]
    assert labels[1:] == ours.names
    assert sto.isInDegrees(), "Storage reads inDegrees as no"
    assert sto.getSize() == frames
    t = osim.ArrayDouble()
    sto.getTimeColumn(t)
    np.testing.assert_allclose([t.get(i) for i in range(t.getSize())], ours.time_s, rtol=0, atol=TOL)
    for c, name in enumerate(ours.names):
        col = osim.ArrayDouble()
        sto.getDataColumn(name, col)
        got = np.array([col.get(i) for i in range(col.getSize())])
        np.testing.assert_allclose(
            got, ours.values[:, c], rtol=0, atol=TOL, err_msg=f"Storage column {name}"
        )

    # TimeSeriesTable: the newer table API (header key=value pairs become metadata).
    tab = osim.TimeSeriesTable(str(mot))
    assert list(tab.getColumnLabels()) == ours.names
    assert tab.getTableMetaDataAsString("inDegrees") == "yes"
    assert tab.getNumRows() == frames
    assert int(tab.getTableMetaDataAsString("nRows")) == frames
    assert int(tab.getTableMetaDataAsString("nColumns")) == len(ours.names) + 1
    np.testing.assert_allclose(np.array(tab.getIndependentColumn()), ours.time_s, rtol=0, atol=TOL)
    for c, name in enumerate(ours.names):
        got = tab.getDependentColumn(name).to_numpy()
        np.testing.assert_allclose(
            got, ours.values[:, c], rtol=0, atol=TOL, err_msg=f"TimeSeriesTable column {name}"
        )


def demo_inputs(out: Path) -> tuple[JointAngles, int, float]:
    report = json.loads((out / "report.json").read_text())
    frames, rate_hz = int(report["input"]["frames"]), float(report["input"]["rate_hz"])
    return read_joint_angles(out / "joint_angles.csv"), frames, rate_hz


def test_opensim_reads_solved_mot_as_joint_angles_csv(osim: ModuleType, demo_out: Path) -> None:
    ours, frames, rate_hz = demo_inputs(demo_out)
    check_opensim_reads_as_csv(osim, demo_out / "solved.mot", ours, frames, rate_hz)


def _set_value(lines: list[str], row: int, col: int, delta: float) -> None:
    """Adds ``delta`` to data row ``row``, field ``col`` (0 = time) of a .mot's lines."""
    start = lines.index("endheader") + 2
    fields = lines[start + row].split("\t")
    fields[col] = repr(float(fields[col]) + delta)
    lines[start + row] = "\t".join(fields)


def _drop_last_row(lines: list[str]) -> None:
    n = next(i for i, ln in enumerate(lines) if ln.startswith("nRows="))
    lines[n] = f"nRows={int(lines[n].split('=')[1]) - 1}"
    lines.pop()


def _swap_labels(lines: list[str]) -> None:
    i = lines.index("endheader") + 1
    labels = lines[i].split("\t")
    labels[4], labels[5] = labels[5], labels[4]
    lines[i] = "\t".join(labels)


def _csv_names(lines: list[str]) -> None:
    i = lines.index("endheader") + 1
    lines[i] = "\t".join([lines[i].split("\t")[0]] + [f"{c}_deg" for c in lines[i].split("\t")[1:]])


def _six_decimals(lines: list[str]) -> None:
    start = lines.index("endheader") + 2
    for r in range(start, len(lines)):
        lines[r] = "\t".join(f"{float(v):.6f}" for v in lines[r].split("\t"))


# Ways the writer could go wrong; each must make the check fail.
MUTATIONS = {
    "radians_flag": lambda ls: ls.__setitem__(ls.index("inDegrees=yes"), "inDegrees=no"),
    "value_off_by_1e-6": lambda ls: _set_value(ls, 600, 10, 1e-6),
    "time_off_by_1e-6": lambda ls: _set_value(ls, 3, 0, 1e-6),
    "missing_last_frame": _drop_last_row,
    "swapped_labels": _swap_labels,
    "csv_names_with_unit_suffix": _csv_names,
    "six_decimals": _six_decimals,
}


@pytest.mark.parametrize("mutation", sorted(MUTATIONS))
def test_the_check_fails_on_a_corrupted_mot(
    osim: ModuleType, demo_out: Path, tmp_path: Path, mutation: str
) -> None:
    ours, frames, rate_hz = demo_inputs(demo_out)
    lines = (demo_out / "solved.mot").read_text().splitlines()
    MUTATIONS[mutation](lines)
    bad = tmp_path / "solved.mot"
    bad.write_text("\n".join(lines) + "\n")
    assert bad.read_text() != (demo_out / "solved.mot").read_text()
    # OpenSim either rejects the file (RuntimeError from its C++ reader) or the check catches it.
    with pytest.raises((AssertionError, RuntimeError)):
        check_opensim_reads_as_csv(osim, bad, ours, frames, rate_hz)
