"""Synthetic wand waves and L-frames for calibration, and the ``wand.json`` spec file.

A wand is a rigid bar with collinear markers at known positions along its axis
(capture-solver's ``wand.json``, schema ``capture-solver/wand/v1``: ``markers_m``,
optional ``lframe_markers_m`` (the L-frame's 4 marker centres in world coordinates) and
``floor_height_m``). :func:`wand_wave` waves it through the capture volume: the wand's centre
follows a smooth random path (sums of sinusoids, seeded) and its axis turns smoothly through
all directions, as an operator sweeping the volume would. The result is a
:class:`~capture_harness.render.SynthTake` that can be rendered and detected like any other.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .render import SynthTake
from .rig import Rig

WAND_SCHEMA = "capture-solver/wand/v1"


@dataclass(frozen=True)
class WandSpec:
    """The wand (and L-frame) spec."""

    markers_m: tuple[float, ...] = (0.0, 0.15, 0.5)
    """Marker positions along the wand's axis, metres, strictly increasing."""
    lframe_markers_m: tuple[tuple[float, float, float], ...] | None = (
        (0.0, 0.0, 0.007),
        (0.25, 0.0, 0.007),
        (0.6, 0.0, 0.007),
        (0.0, 0.4, 0.007),
    )
    """World positions of the L-frame's markers (three on the long arm, one off it)."""
    floor_height_m: float = 0.007
    marker_diameter_m: float = 0.02
    """Marker size, for rendering (not part of ``wand.json``)."""

    def to_json(self) -> dict:
        """The ``wand.json`` document."""
        doc: dict = {
            "schema": WAND_SCHEMA,
            "markers_m": list(self.markers_m),
            "floor_height_m": self.floor_height_m,
        }
        if self.lframe_markers_m is not None:
            doc["lframe_markers_m"] = [list(p) for p in self.lframe_markers_m]
        return doc

    def save(self, path: Path) -> None:
        """Write ``wand.json``."""
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n", encoding="utf-8")


@dataclass(frozen=True)
class WaveConfig:
    """How the wand is waved."""

    frames: int = 600
    rate_hz: float = 100.0
    centre_min_m: tuple[float, float, float] = (-1.5, -1.5, 0.4)
    centre_max_m: tuple[float, float, float] = (1.5, 1.5, 2.0)
    harmonics: int = 4
    """Sinusoids per coordinate of the path; more gives a busier path."""
    turns: float = 3.0
    """Rough number of full turns of the wand's axis over the take."""


def wand_wave(rig: Rig, spec: WandSpec, config: WaveConfig, seed: int) -> SynthTake:
    """A seeded wave: (frames, markers, 3) true marker positions and the rig that sees them."""
    rng = np.random.default_rng(seed)
    t = np.arange(config.frames) / config.frames
    lo, hi = np.array(config.centre_min_m), np.array(config.centre_max_m)
    centre = np.empty((config.frames, 3))
    for k in range(3):
        freq = rng.uniform(0.5, 3.0 * config.harmonics / 2.0, config.harmonics)
        phase = rng.uniform(0.0, 2.0 * np.pi, config.harmonics)
        amp = rng.uniform(0.5, 1.0, config.harmonics)
        wave = (amp[:, None] * np.sin(2.0 * np.pi * freq[:, None] * t[None, :] + phase[:, None])).sum(axis=0)
        wave = (wave - wave.min()) / max(wave.max() - wave.min(), 1e-12)
        centre[:, k] = lo[k] + wave * (hi[k] - lo[k])
    # Axis direction: azimuth turns steadily, elevation swings, so all directions are visited.
    azimuth = 2.0 * np.pi * config.turns * t + rng.uniform(0, 2 * np.pi)
    elevation = 1.2 * np.sin(2.0 * np.pi * (config.turns * 0.7) * t + rng.uniform(0, 2 * np.pi))
    axis = np.column_stack(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    )
    offsets = np.asarray(spec.markers_m) - np.mean(spec.markers_m)
    markers = centre[:, None, :] + offsets[None, :, None] * axis[:, None, :]
    return SynthTake(
        rig=rig,
        truth_markers_m=markers,
        labels=tuple(f"wand{i}" for i in range(len(spec.markers_m))),
        rate_hz=config.rate_hz,
        marker_diameter_m=spec.marker_diameter_m,
        visible=None,
    )


def lframe_take(rig: Rig, spec: WandSpec, frames: int = 10, rate_hz: float = 100.0) -> SynthTake:
    """The static L-frame, ``frames`` identical frames."""
    if spec.lframe_markers_m is None:
        raise ValueError("the wand spec has no L-frame")
    pts = np.asarray(spec.lframe_markers_m, dtype=np.float64)
    return SynthTake(
        rig=rig,
        truth_markers_m=np.repeat(pts[None], frames, axis=0),
        labels=tuple(f"lframe{i}" for i in range(len(pts))),
        rate_hz=rate_hz,
        marker_diameter_m=spec.marker_diameter_m,
        visible=None,
    )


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


def load_rust_wand_scene(
    folder: Path, marker_diameter_m: float = WandSpec.marker_diameter_m
) -> RustWandScene:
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
    out_rig: Path,
    report: Path,
    lframe_take: Path | None = None,
    truth: Path | None = None,
    sigma_px: float | None = None,
) -> tuple[str, dict]:
    """``capture-solver calibrate …``; returns its stdout and the parsed report.

    The command exits non-zero when its verdict is ``failed``; that raises the solver's
    :class:`~capture_harness.cli.CliError`.
    """
    args: list = ["calibrate", "--wand", wand_take, "--wand-spec", wand_spec, "--intrinsics", intrinsics]
    if lframe_take is not None:
        args += ["--lframe", lframe_take]
    if truth is not None:
        args += ["--truth", truth]
    if sigma_px is not None:
        args += ["--sigma-px", repr(float(sigma_px))]
    args += ["--out", out_rig, "--report", report]
    stdout = solver.run(*args)
    return stdout, json.loads(Path(report).read_text(encoding="utf-8"))
