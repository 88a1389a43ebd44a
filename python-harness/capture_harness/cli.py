"""Locate and drive the ``capture-solver`` binary, and read/write the CSV files it exchanges."""

from __future__ import annotations

import csv
import os
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .rig import Rig, load_rig, save_rig

#: Environment variable that overrides where the binary is looked for.
BINARY_ENV_VAR = "CAPTURE_SOLVER_BIN"
#: The cargo workspace root: the parent of ``python-harness``.
REPO_ROOT = Path(__file__).resolve().parents[2]


class CliError(RuntimeError):
    """``capture-solver`` exited with a non-zero status."""

    def __init__(self, args: list[str], returncode: int, stderr: str) -> None:
        super().__init__(f"`{' '.join(args)}` exited with status {returncode}:\n{stderr.rstrip()}")
        self.returncode = returncode
        self.stderr = stderr


def default_binary_path() -> Path:
    """``$CAPTURE_SOLVER_BIN`` if set, else ``<repo>/target/release/capture-solver``."""
    override = os.environ.get(BINARY_ENV_VAR)
    return Path(override) if override else REPO_ROOT / "target" / "release" / "capture-solver"


@dataclass(frozen=True)
class Projection:
    """Output of ``capture-solver project``, indexed ``[camera, point]`` in the rig's camera order."""

    cameras: tuple[str, ...]
    pixels: np.ndarray
    """(C, N, 2) projected pixels; NaN where the binary left them empty (depth <= 0)."""
    in_front: np.ndarray
    """(C, N) bool."""
    in_image: np.ndarray
    """(C, N) bool."""


@dataclass(frozen=True)
class Rays:
    """Output of ``capture-solver unproject``, one row per input pixel, in input order."""

    cameras: tuple[str, ...]
    normalized: np.ndarray
    """(N, 2) undistorted normalised image coordinates ``(x_n, y_n)``."""
    directions: np.ndarray
    """(N, 3) unit ray directions in the world frame."""


class CaptureSolver:
    """Runs subcommands of one ``capture-solver`` binary."""

    def __init__(self, binary: Path) -> None:
        self.binary = Path(binary)

    def run(self, *args: str | Path) -> str:
        """Run ``capture-solver ARGS…`` and return its stdout; raise :class:`CliError` on failure."""
        argv = [str(self.binary), *map(str, args)]
        done = subprocess.run(argv, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise CliError(argv, done.returncode, done.stderr)
        return done.stdout

    def project_files(self, rig: Path, points: Path, out_dir: Path) -> Path:
        """``capture-solver project --rig RIG --points POINTS --out DIR``; returns ``DIR/pixels.csv``."""
        stdout = self.run("project", "--rig", rig, "--points", points, "--out", out_dir)
        return _written(stdout, Path(out_dir) / "pixels.csv")

    def unproject_files(self, rig: Path, pixels: Path, out_dir: Path) -> Path:
        """``capture-solver unproject --rig RIG --pixels PIXELS --out DIR``; returns ``DIR/rays.csv``."""
        stdout = self.run("unproject", "--rig", rig, "--pixels", pixels, "--out", out_dir)
        return _written(stdout, Path(out_dir) / "rays.csv")

    def rig_import_pose2sim(self, calib_toml: Path, out_dir: Path) -> Path:
        """``capture-solver rig import --pose2sim CALIB --out DIR``; returns ``DIR/rig.json``."""
        stdout = self.run("rig", "import", "--pose2sim", calib_toml, "--out", out_dir)
        return _written(stdout, Path(out_dir) / "rig.json")

    def rig_export_pose2sim(self, rig: Path, out_dir: Path) -> Path:
        """``capture-solver rig export --rig RIG --out DIR``; returns ``DIR/Calib.toml``."""
        stdout = self.run("rig", "export", "--rig", rig, "--out", out_dir)
        return _written(stdout, Path(out_dir) / "Calib.toml")

    def synth(self, scene_config: Path, out_dir: Path) -> None:
        """``capture-solver synth --config SCENE --out DIR``."""
        self.run("synth", "--config", scene_config, "--out", out_dir)

    def reconstruct_files(
        self,
        rig: Path,
        centroids: Path,
        out_dir: Path,
        mode: str = "labelled",
        min_cameras: int | None = None,
        sigma_px: float | None = None,
        points_csv: bool = False,
    ) -> str:
        """``capture-solver reconstruct --rig RIG --centroids TAKE --out DIR --mode MODE [--points-csv]``.

        Returns the binary's stdout. The points are in ``DIR/points.c3d`` and, with
        ``points_csv``, also in ``DIR/points.csv``.
        """
        args: list[str | Path] = ["reconstruct", "--rig", rig, "--centroids", centroids, "--out", out_dir]
        args += ["--mode", mode]
        if min_cameras is not None:
            args += ["--min-cameras", str(min_cameras)]
        if sigma_px is not None:
            args += ["--sigma-px", repr(float(sigma_px))]
        if points_csv:
            args.append("--points-csv")
        stdout = self.run(*args)
        _written(stdout, Path(out_dir) / "points.c3d")
        if points_csv:
            _written(stdout, Path(out_dir) / "points.csv")
        return stdout

    def project(self, rig: Rig | Path, points_world: np.ndarray, workdir: Path) -> Projection:
        """Project (N, 3) world points through every camera of ``rig`` (a :class:`Rig` or a path)."""
        workdir = Path(workdir)
        rig_path = _rig_file(rig, workdir)
        points_path = workdir / "points.csv"
        write_points_csv(points_path, points_world)
        out_path = self.project_files(rig_path, points_path, workdir)
        names = [c.name for c in load_rig(rig_path).cameras]
        return read_projection_csv(out_path, names, len(points_world))

    def unproject(self, rig: Rig | Path, cameras: list[str], pixels: np.ndarray, workdir: Path) -> Rays:
        """Unproject (N, 2) pixels, pixel ``i`` seen by camera ``cameras[i]``."""
        workdir = Path(workdir)
        rig_path = _rig_file(rig, workdir)
        pixels_path = workdir / "unproject_in.csv"
        write_pixels_csv(pixels_path, cameras, pixels)
        out_path = self.unproject_files(rig_path, pixels_path, workdir)
        rays = read_rays_csv(out_path)
        if list(rays.cameras) != list(cameras):
            raise ValueError(f"{out_path}: rows do not follow the input's cameras and order")
        return rays


def write_points_csv(path: Path, points_world: np.ndarray) -> None:
    """Write (N, 3) world points as ``x_m,y_m,z_m`` (floats in shortest round-trip form)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["x_m", "y_m", "z_m"])
        writer.writerows([repr(float(v)) for v in p] for p in np.asarray(points_world, dtype=np.float64))


def write_pixels_csv(path: Path, cameras: list[str], pixels: np.ndarray) -> None:
    """Write ``camera,x_px,y_px`` rows, the input of ``unproject``."""
    pixels = np.asarray(pixels, dtype=np.float64)
    if len(cameras) != len(pixels):
        raise ValueError(f"{len(cameras)} camera names for {len(pixels)} pixels")
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(["camera", "x_px", "y_px"])
        writer.writerows(
            [cam, repr(float(x)), repr(float(y))] for cam, (x, y) in zip(cameras, pixels, strict=True)
        )


POINTS_CSV_HEADER = [
    "frame", "label", "x_m", "y_m", "z_m", "sigma_mm", "residual_3d_mm", "cameras", "residuals_px",
]


@dataclass(frozen=True)
class ReconstructedPoints:
    """``points.csv`` of ``capture-solver reconstruct``, one entry per row, in file order."""

    frame: np.ndarray
    """(P,) frame index."""
    label: np.ndarray
    """(P,) label id (index into the take's ``labels``), -1 for an unlabelled point."""
    xyz_m: np.ndarray
    """(P, 3) world position, metres."""
    sigma_mm: np.ndarray
    """(P,) RMS 1-σ position uncertainty, mm (NaN when empty)."""
    cameras: tuple[tuple[str, ...], ...]
    """Names of the cameras used by each point."""
    residuals_px: tuple[tuple[float, ...], ...]
    """Reprojection residual of each of those cameras, pixels."""

    def __len__(self) -> int:
        return len(self.frame)


def read_points_csv(path: Path, labels: Sequence[str]) -> ReconstructedPoints:
    """Parse ``points.csv`` (``frame,label,x_m,y_m,z_m,sigma_mm,residual_3d_mm,cameras,residuals_px``).

    Labels are marker names. They are mapped to their index in ``labels`` (the take header's
    ``labels``), and an empty label maps to -1.
    """
    rows = _read_csv(path, POINTS_CSV_HEADER)
    index = {name: i for i, name in enumerate(labels)}
    label = []
    for row in rows:
        if row["label"] == "":
            label.append(-1)
        elif row["label"] in index:
            label.append(index[row["label"]])
        else:
            raise ValueError(f"{path}: unknown label {row['label']!r}")
    return ReconstructedPoints(
        frame=np.array([int(r["frame"]) for r in rows], dtype=np.int64),
        label=np.array(label, dtype=np.int64),
        xyz_m=np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in rows]).reshape(-1, 3),
        sigma_mm=np.array([float(r["sigma_mm"]) if r["sigma_mm"] else np.nan for r in rows]),
        cameras=tuple(tuple(r["cameras"].split(";")) if r["cameras"] else () for r in rows),
        residuals_px=tuple(
            tuple(float(v) for v in r["residuals_px"].split(";")) if r["residuals_px"] else () for r in rows
        ),
    )


def read_projection_csv(path: Path, cameras: Sequence[str], point_count: int) -> Projection:
    """Parse ``project`` output into ``cameras`` order, whatever the order of its rows.

    Every (camera, point) must appear exactly once.
    """
    rows = _read_csv(path, ["camera", "point", "x_px", "y_px", "in_front", "in_image"])
    index = {name: i for i, name in enumerate(cameras)}
    pixels = np.full((len(cameras), point_count, 2), np.nan)
    in_front = np.zeros((len(cameras), point_count), dtype=bool)
    in_image = np.zeros((len(cameras), point_count), dtype=bool)
    seen = np.zeros((len(cameras), point_count), dtype=bool)
    for row in rows:
        if row["camera"] not in index:
            raise ValueError(f"{path}: unknown camera {row['camera']!r}")
        c, p = index[row["camera"]], int(row["point"])
        if not 0 <= p < point_count or seen[c, p]:
            raise ValueError(f"{path}: unexpected or repeated row for camera {row['camera']!r}, point {p}")
        seen[c, p] = True
        if row["x_px"] != "" or row["y_px"] != "":
            pixels[c, p] = (float(row["x_px"]), float(row["y_px"]))
        in_front[c, p] = _parse_flag(row["in_front"])
        in_image[c, p] = _parse_flag(row["in_image"])
    if not seen.all():
        raise ValueError(f"{path}: {int((~seen).sum())} (camera, point) rows are missing")
    return Projection(tuple(cameras), pixels, in_front, in_image)


def read_rays_csv(path: Path) -> Rays:
    """Parse ``unproject`` output."""
    rows = _read_csv(path, ["camera", "x_n", "y_n", "dir_x", "dir_y", "dir_z"])
    return Rays(
        cameras=tuple(row["camera"] for row in rows),
        normalized=np.array([[float(row["x_n"]), float(row["y_n"])] for row in rows]).reshape(-1, 2),
        directions=np.array([[float(row[k]) for k in ("dir_x", "dir_y", "dir_z")] for row in rows]).reshape(
            -1, 3
        ),
    )


def _read_csv(path: Path, header: list[str]) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != header:
            raise ValueError(f"{path}: header {reader.fieldnames}, expected {header}")
        return list(reader)


def _parse_flag(text: str) -> bool:
    if text not in ("0", "1"):
        raise ValueError(f"flag must be 0 or 1, got {text!r}")
    return text == "1"


def _written(stdout: str, path: Path) -> Path:
    """``path``, once checked that the command wrote it and said so on stdout."""
    if not path.is_file():
        raise RuntimeError(f"capture-solver exited 0 but did not write {path}:\n{stdout.rstrip()}")
    if str(path) not in stdout:
        raise RuntimeError(f"capture-solver wrote {path} without naming it on stdout:\n{stdout.rstrip()}")
    return path


def _rig_file(rig: Rig | Path, workdir: Path) -> Path:
    if isinstance(rig, Rig):
        path = workdir / "rig.json"
        save_rig(rig, path)
        return path
    return Path(rig)
