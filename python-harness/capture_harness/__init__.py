"""Python cross-check harness for capture-solver.

It drives the Rust binary and compares what it computes with OpenCV (and COLMAP) references.
"""

from .centroids import CENTROID_DTYPE, read_centroids, write_centroids
from .cli import CaptureSolver, CliError, default_binary_path
from .pose2sim import load_pose2sim
from .rig import Camera, Rig, load_rig, random_camera, random_rig, save_rig

__all__ = [
    "CENTROID_DTYPE",
    "Camera",
    "CaptureSolver",
    "CliError",
    "Rig",
    "default_binary_path",
    "load_pose2sim",
    "load_rig",
    "random_camera",
    "random_rig",
    "read_centroids",
    "save_rig",
    "write_centroids",
]
