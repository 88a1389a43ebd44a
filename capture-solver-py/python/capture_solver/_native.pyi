"""Type stubs of the extension module (see the package's functions for the documented API)."""

from os import PathLike
from typing import Any

import numpy as np
import numpy.typing as npt

_Path = str | PathLike[str]

__version__: str

class CaptureSolverError(Exception):
    """An error of capture-solver, with the message the command line prints."""

class Rig:
    """A camera rig: intrinsics, Brown–Conrady distortion (k1, k2, p1, p2, k3), poses."""

    @staticmethod
    def load(path: _Path) -> Rig: ...
    @staticmethod
    def from_json(text: str) -> Rig: ...
    def to_json(self) -> str: ...
    def save(self, path: _Path) -> None: ...
    @staticmethod
    def from_pose2sim(text: str) -> Rig: ...
    @staticmethod
    def load_pose2sim(path: _Path) -> Rig: ...
    def to_pose2sim(self) -> str: ...
    @staticmethod
    def from_opencv(
        names: list[str],
        k: npt.NDArray[np.float64],
        dist: npt.NDArray[np.float64],
        rvec: npt.NDArray[np.float64],
        tvec: npt.NDArray[np.float64],
        image_size: npt.NDArray[np.int64],
    ) -> Rig: ...
    def to_opencv(self) -> dict[str, Any]: ...
    @property
    def names(self) -> list[str]: ...
    def project(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...
    def __len__(self) -> int: ...

class Take:
    """A marker take: named trajectories (metres, Z up) with each sample's provenance."""

    @staticmethod
    def load(path: _Path, *, rate_hz: float = 120.0) -> Take: ...
    @staticmethod
    def from_c3d(path: _Path) -> Take: ...
    @staticmethod
    def from_arrays(
        names: list[str], positions: npt.NDArray[np.float64], *, rate_hz: float, first_frame: int = 0
    ) -> Take: ...
    def save(self, path: _Path) -> None: ...
    def to_c3d(self, path: _Path) -> None: ...
    @property
    def names(self) -> list[str]: ...
    @property
    def rate_hz(self) -> float: ...
    @property
    def first_frame(self) -> int: ...
    @property
    def frames(self) -> int: ...
    @property
    def positions(self) -> npt.NDArray[np.float64]: ...
    @property
    def filled(self) -> npt.NDArray[np.bool_]: ...
    @property
    def measured(self) -> npt.NDArray[np.bool_]: ...
    @property
    def residual_px(self) -> npt.NDArray[np.float64]: ...

class Solution:
    """A solved take: joint coordinates and marker errors per frame."""

    coordinates: npt.NDArray[np.float64]
    coordinate_names: list[str]
    marker_rms_m: npt.NDArray[np.float64]
    marker_max_m: npt.NDArray[np.float64]
    markers_used: npt.NDArray[np.uint64]
    rms_mm: float | None
    max_mm: float | None
    warnings: list[str]
    written: list[str]

def triangulate(
    rig: Rig,
    pixels: npt.NDArray[np.float64],
    cameras: npt.NDArray[np.int64],
    *,
    sigma_px: float = 0.2,
    min_cameras: int = 2,
    gate_px: float | None = None,
    gate_false_rejection: float = 1e-4,
    start: npt.NDArray[np.float64] | None = None,
    threads: int | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
def crlb(
    rig: Rig, points: npt.NDArray[np.float64], cameras: npt.NDArray[np.int64], *, sigma_px: float = 0.2
) -> npt.NDArray[np.float64]: ...
def reconstruct(
    rig: Rig, centroids: _Path, settings_json: str | None = None, threads: int | None = None
) -> tuple[Take, float]: ...
def label(
    take: Take,
    *,
    model: _Path | None = None,
    skeleton: _Path | None = None,
    label_json: str | None = None,
    track_json: str | None = None,
) -> Take: ...
def fill(take: Take, *, skeleton: _Path | None = None, fill_json: str | None = None) -> tuple[Take, int]: ...
def solve(
    take: Take,
    skeleton: _Path,
    out: _Path,
    *,
    calibrate_frames: int | None = None,
    ik_json: str | None = None,
    threads: int | None = None,
) -> Solution: ...
def process(
    centroids: _Path,
    rig: _Path,
    out: _Path,
    *,
    model: _Path | None = None,
    skeleton: _Path | None = None,
    config: _Path | None = None,
    threads: int | None = None,
) -> None: ...
def default_config() -> str: ...
