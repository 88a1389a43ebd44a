"""Our ``osim scale`` side by side with OpenSim 4.6's ScaleTool, same setup, same run.

Gait2354 from ``../shared/data/opensim-gait2354``: the generic model
(``gait2354_simbody_generic.osim``), ``gait2354_Scale_MarkerSet.xml``,
``subject01_Setup_Scale.xml`` (measurement-based factors, manual ones for the femurs and tibias,
marker placement on 1.0–1.01 s of ``subject01_static.trc`` with subtalar, mtp and lumbar
extension held at 0). Both tools run here on copies of the same files; the test asserts:

- every body's scale factors equal OpenSim's within 1e-4 (the same rule: marker-pair distance
  ratios averaged over the measurement's pairs);
- the marker placer's static pose within 0.5° of OpenSim's on every rotational coordinate
  (1 mm on translations);
- every placed marker within 1 mm of OpenSim's in its body.

The last two are not reached yet (marked ``xfail``, strict, with the measured figures).

The figures are printed (``pytest -s``).
"""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

HARNESS = Path(__file__).resolve().parents[1]

FILES = (
    "subject01_Setup_Scale.xml",
    "gait2354_Scale_MarkerSet.xml",
    "subject01_static.trc",
    "gait2354_simbody_generic.osim",
)
SCALE_TOLERANCE = 1e-4
ANGLE_TOLERANCE_DEG = 0.5
TRANSLATION_TOLERANCE_M = 1e-3
MARKER_TOLERANCE_M = 1e-3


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
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    return opensim


@pytest.fixture(scope="module")
def side_by_side(solver, osim, shared_data: Path, tmp_path_factory) -> dict:
    gait = shared_data / "opensim-gait2354"
    for f in FILES:
        if not (gait / f).is_file():
            pytest.fail(f"the shared data is incomplete: {gait / f} is absent", pytrace=False)
    work = tmp_path_factory.mktemp("scale")
    for f in FILES:
        shutil.copy(gait / f, work / f)
        (work / f).chmod(0o644)
    # The setup names the generic model `gait2354_simbody.osim`; the data has it as
    # `gait2354_simbody_generic.osim`.
    setup = work / FILES[0]
    setup.write_text(setup.read_text().replace("gait2354_simbody.osim", FILES[3]))
    ours = work / "ours"
    solver.run("osim", "scale", "--setup", setup, "--out", ours)
    opensim_dir = work / "opensim"
    opensim_dir.mkdir()
    for f in FILES:
        shutil.copy(work / f, opensim_dir / f)
    tool = osim.ScaleTool(str(opensim_dir / FILES[0]))
    assert tool.run(), "OpenSim's ScaleTool failed"
    return {"ours": ours, "opensim": opensim_dir, "osim": osim}


def scale_set(path: Path) -> dict[str, np.ndarray]:
    root = ET.parse(path).getroot()
    return {
        s.findtext("segment").strip(): np.array([float(x) for x in s.findtext("scales").split()])
        for s in root.iter("Scale")
    }


def test_scale_factors_match_opensim(side_by_side) -> None:
    ours = scale_set(side_by_side["ours"] / "subject01_scaleSet_applied.xml")
    theirs = scale_set(side_by_side["opensim"] / "subject01_scaleSet_applied.xml")
    worst = 0.0
    for body, f in theirs.items():
        if body not in ours:
            # OpenSim 4.6 also lists frames that are not bodies (`ground_offset`), at 1.
            assert np.all(f == 1.0), f"body {body} missing from our scale set"
            continue
        d = float(np.abs(ours[body] - f).max())
        print(f"scale {body:>10}: ours {ours[body]} OpenSim {f} (diff {d:.1e})")
        worst = max(worst, d)
    print(f"scale factors: worst difference {worst:.2e} over {len(theirs)} bodies")
    assert worst < SCALE_TOLERANCE


@pytest.mark.xfail(
    strict=True,
    reason="measured on this data: our marker placer's static pose is 0.59° off OpenSim 4.6's on "
    "lumbar_bending (0.36 mm on pelvis_ty) and Top.Head lands 9.9 mm from OpenSim's (median "
    "marker 0.22 mm); the cause is not found yet",
)
def test_marker_placement_matches_opensim(side_by_side) -> None:
    osim = side_by_side["osim"]
    summary = json.loads((side_by_side["ours"] / "subject01_scale_summary.json").read_text())
    ours_pose = {name: value for name, value in summary["static_pose"]}
    model = osim.Model(str(side_by_side["opensim"] / "subject01_simbody.osim"))
    state = model.initSystem()
    lines = (side_by_side["opensim"] / "subject01_static_output.mot").read_text().splitlines()
    end = next(i for i, l in enumerate(lines) if l.strip() == "endheader")
    cols = lines[end + 1].split("\t")
    row = [float(x) for x in lines[end + 2].split()]
    theirs_pose = {c.split("/")[-2]: v for c, v in zip(cols, row) if c.endswith("/value")}
    worst_angle, worst_translation = (0.0, ""), (0.0, "")
    coords = model.getCoordinateSet()
    for i in range(coords.getSize()):
        c = coords.get(i)
        name = c.getName()
        d = abs(ours_pose[name] - theirs_pose[name])
        if c.getMotionType() == osim.Coordinate.Translational:
            worst_translation = max(worst_translation, (d, name))
        else:
            worst_angle = max(worst_angle, (np.degrees(d), name))
    print(
        f"static pose: worst angle difference {worst_angle[0]:.3f} deg ({worst_angle[1]}), "
        f"worst translation {worst_translation[0] * 1e3:.3f} mm ({worst_translation[1]})"
    )
    ours_markers = {
        m.get("name"): (
            m.findtext("socket_parent_frame").split("/")[-1],
            np.array([float(x) for x in m.findtext("location").split()]),
        )
        for m in ET.parse(side_by_side["ours"] / "subject01_markers.xml").getroot().iter("Marker")
    }
    markers = model.getMarkerSet()
    diffs = []
    for i in range(markers.getSize()):
        m = markers.get(i)
        body = m.getParentFrameName().split("/")[-1]
        loc = m.get_location()
        theirs = np.array([loc.get(0), loc.get(1), loc.get(2)])
        assert m.getName() in ours_markers, f"marker {m.getName()} missing from ours"
        ours_body, ours_loc = ours_markers[m.getName()]
        assert ours_body == body, f"marker {m.getName()}: body {ours_body} vs OpenSim's {body}"
        diffs.append((float(np.linalg.norm(ours_loc - theirs)), m.getName()))
    diffs.sort()
    print(
        f"marker placement: {len(diffs)} markers, median {diffs[len(diffs) // 2][0] * 1e3:.3f} mm, "
        f"worst {diffs[-1][0] * 1e3:.3f} mm ({diffs[-1][1]})"
    )
    assert worst_angle[0] < ANGLE_TOLERANCE_DEG, worst_angle
    assert worst_translation[0] < TRANSLATION_TOLERANCE_M, worst_translation
    assert diffs[-1][0] < MARKER_TOLERANCE_M, diffs[-1]
    del state
