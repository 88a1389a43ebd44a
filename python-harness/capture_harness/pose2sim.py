"""Pose2Sim calibration files (TOML), read with :mod:`tomllib`.

Each camera is a table with ``name``, ``size = [w, h]``, ``matrix`` (3×3 K),
``distortions = [k1, k2, p1, p2]``, ``rotation`` (Rodrigues vector of camera_from_world),
``translation`` (tvec, metres) and ``fisheye``; a ``[metadata]`` table may follow.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .rig import Camera, Rig


@dataclass(frozen=True)
class Pose2SimCamera:
    """One camera table of a Pose2Sim calibration, values exactly as written in the file."""

    section: str
    name: str
    size: tuple[float, float]
    matrix: np.ndarray
    """(3, 3) camera matrix K."""
    distortions: np.ndarray
    """(4,) ``k1, k2, p1, p2``."""
    rotation: np.ndarray
    """(3,) OpenCV rvec of camera_from_world."""
    translation: np.ndarray
    """(3,) OpenCV tvec of camera_from_world, metres."""
    fisheye: bool

    def to_camera(self) -> Camera:
        """The same camera in capture-solver's convention (k3 = 0)."""
        width, height = self.size
        if width != int(width) or height != int(height):
            raise ValueError(f"camera {self.name!r}: non-integer image size {self.size}")
        if self.fisheye:
            raise ValueError(f"camera {self.name!r}: fisheye cameras are not supported")
        return Camera.from_opencv(
            self.name,
            (int(width), int(height)),
            self.matrix,
            self.distortions,
            self.rotation,
            self.translation,
        )


@dataclass(frozen=True)
class Pose2SimCalibration:
    """A whole Pose2Sim calibration file."""

    cameras: tuple[Pose2SimCamera, ...]
    metadata: dict

    def to_rig(self) -> Rig:
        """All cameras as a :class:`Rig`, in file order."""
        return Rig(tuple(c.to_camera() for c in self.cameras))


def load_pose2sim(path: Path) -> Pose2SimCalibration:
    """Parse a Pose2Sim calibration TOML file."""
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    cameras = []
    for section, table in doc.items():
        if section == "metadata":
            continue
        width, height = table["size"]
        cameras.append(
            Pose2SimCamera(
                section=section,
                name=str(table["name"]),
                size=(float(width), float(height)),
                matrix=np.array(table["matrix"], dtype=np.float64).reshape(3, 3),
                distortions=np.array(table["distortions"], dtype=np.float64).reshape(4),
                rotation=np.array(table["rotation"], dtype=np.float64).reshape(3),
                translation=np.array(table["translation"], dtype=np.float64).reshape(3),
                fisheye=bool(table["fisheye"]),
            )
        )
    return Pose2SimCalibration(tuple(cameras), dict(doc.get("metadata", {})))
