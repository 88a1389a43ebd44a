"""Wand calibration scenes from ``capture-solver synth-wand``, made renderable, and the CLI calls.

``synth-wand`` writes the true rig, the wand spec (``wand.json``, schema
``capture-solver/wand/v1``), the intrinsics handed to ``calibrate`` and the centroid takes of a
wand wave and a static L-frame, but not the wand's 3D positions. Written without centroid noise,
its take gives them back exactly (:func:`load_rust_wand_scene`), so the rendered images show the
same wave as the Rust take.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .render import SynthTake
from .rig import Rig

#: Diameter of the rendered wand and L-frame markers (synth-wand's scene has no marker size).
WAND_MARKER_DIAMETER_M = 0.02
#: The report ``calibrate`` writes beside ``rig.json`` in its output folder.
CALIBRATION_REPORT = "calibration-report.json"


@dataclass(frozen=True)
class RustWandScene:
    """A ``capture-solver synth-wand`` folder turned into scenes that can be rendered."""

    true_rig: Rig
    wave: SynthTake
    """The wave: true marker positions recovered from the exact centroids (see :func:`load_rust_wand_scene`)."""
    lframe: SynthTake | None
    config: dict
    """``wand-scene.json``."""
    untriangulated: int
    """(frame, marker) pairs seen by fewer than 2 cameras, hence not drawn."""
    truth_residual_px: float
    """Largest reprojection residual of the recovered truth on the exact centroids."""


def load_rust_wand_scene(folder: Path, marker_diameter_m: float = WAND_MARKER_DIAMETER_M) -> RustWandScene:
    """Read a ``synth-wand`` folder written with ``centroid_sigma_px = 0``.

    ``synth-wand`` writes the true rig and noiseless labelled centroids but not the wand's 3D
    positions; those are recovered by triangulating every labelled (frame, marker) seen by two
    or more cameras with the true rig (exact to round-off, checked by ``truth_residual_px``).
    Which markers each camera saw (dropouts, merges into unlabelled blobs, visibility limits)
    is taken from the labelled centroids, so the rendered images show what the Rust take
    reports. The L-frame's true positions are the config's ``lframe_markers_m``.
    """
    from .centroids import FLAG_LABEL, read_centroids
    from .colmap_check import reprojection_residuals, tracks_from_records, triangulate
    from .rig import load_rig

    folder = Path(folder)
    for name in ("rig.json", "wand-scene.json", "wand.cst"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder / name}: missing from the synth-wand folder")
    config = json.loads((folder / "wand-scene.json").read_text(encoding="utf-8"))
    if float(config.get("centroid_sigma_px", 0.0)) != 0.0:
        raise ValueError(
            f"{folder / 'wand-scene.json'}: centroid_sigma_px must be 0 to recover the true wand positions"
        )
    rig = load_rig(folder / "rig.json")
    header, records = read_centroids(folder / "wand.cst")
    if list(header["cameras"]) != [c.name for c in rig.cameras]:
        raise ValueError(f"{folder / 'wand.cst'}: cameras differ from rig.json's")
    wand_labels = [i for i, name in enumerate(header["labels"]) if name.startswith("wand_")]
    markers = len(wand_labels)
    frames = int(header.get("frame_count") or (int(records["frame"].max()) + 1))
    records = records[((records["flags"] & FLAG_LABEL) != 0) & (records["label"] < markers)]
    tracks = tracks_from_records(records, min_views=2)
    points = triangulate(rig, tracks)
    residual = reprojection_residuals(rig, tracks, points)
    truth = np.full((frames, markers, 3), np.nan)
    truth[tracks.point_keys[:, 0], tracks.point_keys[:, 1]] = points
    visible = np.zeros((frames, len(rig.cameras), markers), dtype=bool)
    visible[records["frame"], records["camera"], records["label"]] = True
    known = ~np.isnan(truth[..., 0])
    untriangulated = int((visible.any(axis=1) & ~known).sum())
    visible &= known[:, None, :]
    wave = SynthTake(
        rig=rig,
        truth_markers_m=np.nan_to_num(truth),
        labels=tuple(header["labels"][i] for i in wand_labels),
        rate_hz=float(header["rate_hz"]),
        marker_diameter_m=marker_diameter_m,
        visible=visible,
    )
    lframe = None
    lf_points = config.get("lframe_markers_m")
    lf_frames = int(config.get("lframe_frames", 0))
    if lf_points and lf_frames:
        pts = np.asarray(lf_points, dtype=np.float64)
        lframe = SynthTake(
            rig=rig,
            truth_markers_m=np.repeat(pts[None], lf_frames, axis=0),
            labels=tuple(f"lframe_{i}" for i in range(len(pts))),
            rate_hz=float(header["rate_hz"]),
            marker_diameter_m=marker_diameter_m,
            visible=None,
        )
    return RustWandScene(
        true_rig=rig,
        wave=wave,
        lframe=lframe,
        config=config,
        untriangulated=untriangulated,
        truth_residual_px=float(np.abs(residual).max()) if len(residual) else 0.0,
    )


def run_synth_wand(solver, config: dict, out_dir: Path) -> None:
    """``capture-solver synth-wand --config CONFIG --out DIR`` with ``config`` written beside DIR."""
    out_dir = Path(out_dir)
    config_path = out_dir.parent / f"{out_dir.name}-scene.json"
    config_path.write_text(json.dumps(config, indent=2) + "\n", encoding="utf-8")
    solver.run("synth-wand", "--config", config_path, "--out", out_dir)


def run_calibrate(
    solver,
    wand_take: Path,
    wand_spec: Path,
    intrinsics: Path,
    out_dir: Path,
    lframe_take: Path | None = None,
    truth: Path | None = None,
    sigma_px: float | None = None,
    allow_failed: bool = False,
) -> tuple[str, dict]:
    """``capture-solver calibrate … --out DIR``; returns its stdout and the parsed report.

    The command writes ``DIR/rig.json`` and ``DIR/calibration-report.json`` (see
    :data:`CALIBRATION_REPORT`). It exits non-zero when its verdict is ``failed``; that raises
    the solver's :class:`~capture_harness.cli.CliError`, unless ``allow_failed`` and the report
    says ``failed`` (then the stdout returned is the error text). A failed calibration writes no
    ``rig.json`` unless ``--write-failed``, which ``allow_failed`` passes (the failed rig is then
    there to compare).
    """
    out_dir = Path(out_dir)
    rig, report = out_dir / "rig.json", out_dir / CALIBRATION_REPORT
    args: list = ["calibrate", "--wand", wand_take, "--wand-spec", wand_spec, "--intrinsics", intrinsics]
    if lframe_take is not None:
        args += ["--lframe", lframe_take]
    if truth is not None:
        args += ["--truth", truth]
    if sigma_px is not None:
        args += ["--sigma-px", repr(float(sigma_px))]
    if allow_failed:
        args += ["--write-failed"]
    args += ["--out", out_dir]
    # a report left by an earlier run must not pass for this run's
    report.unlink(missing_ok=True)
    try:
        stdout = solver.run(*args)
    except RuntimeError as err:
        if not allow_failed or not report.is_file():
            raise
        doc = json.loads(report.read_text(encoding="utf-8"))
        if doc.get("verdict") != "failed":
            raise
        return str(err), doc
    for path in (rig, report):
        if not path.is_file() or str(path) not in stdout:
            raise RuntimeError(f"calibrate exited 0 but did not write (or name) {path}:\n{stdout.rstrip()}")
    return stdout, json.loads(report.read_text(encoding="utf-8"))
