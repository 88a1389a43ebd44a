"""Camera rigs in capture-solver's `rig.json` format, and their OpenCV equivalents.

Conventions (identical to the Rust side):

* World frame: metres, right-handed, Z up.
* Camera frame: OpenCV optical frame (x right, y down, z forward); pixels follow OpenCV.
* Lens: pinhole + Brown–Conrady distortion in OpenCV order ``(k1, k2, p1, p2, k3)``.
* ``world_from_camera`` maps camera-frame points to world: ``p_world = R @ p_cam + t``, with
  ``R`` given by the unit quaternion ``(x, y, z, w)``. OpenCV's ``rvec``/``tvec`` are the
  inverse, ``camera_from_world``: ``R_cw = R.T``, ``t_cw = -R.T @ t``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

RIG_SCHEMA = "capture-solver/rig/v1"

#: Sensor of the simulated mocap cameras, ``(width, height)`` in pixels.
MOCAP_IMAGE_SIZE_PX = (2048, 1088)
#: Nominal focal length of the simulated mocap cameras, in pixels.
MOCAP_FOCAL_PX = 1600.0
#: Capture volume the random cameras look at: a 4 m cube standing on the floor (world metres).
VOLUME_MIN_M = np.array([-2.0, -2.0, 0.0])
VOLUME_MAX_M = np.array([2.0, 2.0, 4.0])


@dataclass(frozen=True)
class Camera:
    """One calibrated camera: intrinsics, OpenCV distortion and its pose in the world."""

    name: str
    image_size_px: tuple[int, int]
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]
    """``(k1, k2, p1, p2, k3)``, OpenCV order."""
    rotation_xyzw: tuple[float, float, float, float]
    """Unit quaternion of ``world_from_camera``."""
    translation_m: tuple[float, float, float]
    """Translation of ``world_from_camera``: the camera centre in world coordinates."""

    @property
    def camera_matrix(self) -> np.ndarray:
        """OpenCV 3×3 intrinsic matrix ``K``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """OpenCV distortion vector ``(k1, k2, p1, p2, k3)``."""
        return np.array(self.distortion, dtype=np.float64)

    @property
    def world_from_camera_rotation(self) -> np.ndarray:
        """3×3 rotation ``R`` of ``world_from_camera``."""
        return quaternion_xyzw_to_matrix(np.array(self.rotation_xyzw))

    @property
    def center_m(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return np.array(self.translation_m, dtype=np.float64)

    @property
    def rvec_tvec(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV ``(rvec, tvec)`` of ``camera_from_world``, each of shape (3,)."""
        r_cw = self.world_from_camera_rotation.T
        rvec, _ = cv2.Rodrigues(r_cw)
        return rvec.reshape(3), -r_cw @ self.center_m

    def world_to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """Transform (N, 3) world points into the camera frame."""
        return (np.asarray(points_world) - self.center_m) @ self.world_from_camera_rotation

    def camera_to_world(self, points_cam: np.ndarray) -> np.ndarray:
        """Transform (N, 3) camera-frame points into the world frame."""
        return np.asarray(points_cam) @ self.world_from_camera_rotation.T + self.center_m

    @classmethod
    def from_opencv(
        cls,
        name: str,
        image_size_px: tuple[int, int],
        camera_matrix: np.ndarray,
        dist_coeffs: np.ndarray,
        rvec: np.ndarray,
        tvec: np.ndarray,
    ) -> Camera:
        """Build a camera from OpenCV ``K``, distortion (4 or 5 coefficients) and ``rvec``/``tvec``.

        A 4-coefficient distortion vector (as Pose2Sim stores) means ``k3 = 0``.
        """
        k = np.asarray(camera_matrix, dtype=np.float64)
        if k[0, 1] != 0.0:
            raise ValueError(f"camera {name!r}: skewed camera matrices are not supported")
        dist = [float(v) for v in np.asarray(dist_coeffs, dtype=np.float64).reshape(-1)]
        if len(dist) == 4:
            dist.append(0.0)
        if len(dist) != 5:
            raise ValueError(f"camera {name!r}: expected 4 or 5 distortion coefficients, got {len(dist)}")
        r_cw, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
        r_wc = r_cw.T
        center = -r_wc @ np.asarray(tvec, dtype=np.float64).reshape(3)
        return cls(
            name=name,
            image_size_px=(int(image_size_px[0]), int(image_size_px[1])),
            fx=float(k[0, 0]),
            fy=float(k[1, 1]),
            cx=float(k[0, 2]),
            cy=float(k[1, 2]),
            distortion=(dist[0], dist[1], dist[2], dist[3], dist[4]),
            rotation_xyzw=_tuple4(matrix_to_quaternion_xyzw(r_wc)),
            translation_m=_tuple3(center),
        )

    def to_json(self) -> dict:
        """This camera as a ``rig.json`` camera object."""
        k1, k2, p1, p2, k3 = self.distortion
        return {
            "name": self.name,
            "image_size_px": list(self.image_size_px),
            "intrinsics": {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy},
            "distortion": {"k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3},
            "world_from_camera": {
                "rotation_xyzw": list(self.rotation_xyzw),
                "translation_m": list(self.translation_m),
            },
        }

    @classmethod
    def from_json(cls, obj: dict) -> Camera:
        """Parse a ``rig.json`` camera object."""
        intr, dist, pose = obj["intrinsics"], obj["distortion"], obj["world_from_camera"]
        width, height = obj["image_size_px"]
        quat = np.array(pose["rotation_xyzw"], dtype=np.float64)
        return cls(
            name=obj["name"],
            image_size_px=(int(width), int(height)),
            fx=float(intr["fx"]),
            fy=float(intr["fy"]),
            cx=float(intr["cx"]),
            cy=float(intr["cy"]),
            distortion=(
                float(dist["k1"]),
                float(dist["k2"]),
                float(dist["p1"]),
                float(dist["p2"]),
                float(dist["k3"]),
            ),
            rotation_xyzw=_tuple4(quat),
            translation_m=_tuple3(np.array(pose["translation_m"], dtype=np.float64)),
        )


@dataclass(frozen=True)
class Rig:
    """An ordered set of uniquely named cameras."""

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")

    def camera(self, name: str) -> Camera:
        """The camera called ``name``."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(name)

    def to_json(self) -> dict:
        """This rig as a ``rig.json`` document."""
        return {"schema": RIG_SCHEMA, "cameras": [c.to_json() for c in self.cameras]}

    @classmethod
    def from_json(cls, doc: dict) -> Rig:
        """Parse a ``rig.json`` document, checking its schema tag."""
        if doc.get("schema") != RIG_SCHEMA:
            raise ValueError(f"expected schema {RIG_SCHEMA!r}, got {doc.get('schema')!r}")
        return cls(tuple(Camera.from_json(c) for c in doc["cameras"]))


def load_rig(path: Path) -> Rig:
    """Read a ``rig.json`` file."""
    return Rig.from_json(json.loads(Path(path).read_text(encoding="utf-8")))


def save_rig(rig: Rig, path: Path) -> None:
    """Write a ``rig.json`` file (floats in shortest round-trip form, so nothing is lost)."""
    Path(path).write_text(json.dumps(rig.to_json(), indent=2) + "\n", encoding="utf-8")


def quaternion_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion ``(x, y, z, w)``; the quaternion is normalised first."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion_xyzw(r: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix (Shepperd's method)."""
    m = np.asarray(r, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0.0 else q


def look_at_world_from_camera(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """``world_from_camera`` rotation of a camera at ``eye`` whose optical axis points at ``target``.

    Without roll the image x axis is horizontal and image y points down (world Z up).
    """
    forward = np.asarray(target, dtype=np.float64) - np.asarray(eye, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    rolled_right, rolled_down = c * right + s * down, -s * right + c * down
    return np.column_stack([rolled_right, rolled_down, forward])


def distortion_is_well_posed(
    distortion: tuple[float, float, float, float, float],
    max_distorted_radius: float,
    max_contraction: float = 0.6,
) -> bool:
    """Whether the radial model is invertible, with margin, over an image of the given extent.

    With ``f(r) = 1 + k1 r² + k2 r⁴ + k3 r⁶`` (undistorted radius ``r``, distorted radius
    ``r·f(r)``), require ``f > 0.5`` and ``|r f'(r) / f(r)| <= max_contraction`` on ``[0, R]``,
    where ``R`` covers both the image corners after undistortion (+5 %) and 1.1× the corner
    radius. That keeps ``r·f(r)`` strictly increasing (the lens model is one-to-one, as a
    calibrated lens is) and makes OpenCV's fixed-point undistortion, our reference, a
    contraction that converges. Tangential terms (|p| <= 1e-3) are too small to matter here.
    """
    k1, k2, _, _, k3 = distortion
    r = np.linspace(0.0, 3.0 * max_distorted_radius, 6001)
    r2 = r * r
    f = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    r_fprime = r2 * (2 * k1 + r2 * (4 * k2 + r2 * 6 * k3))
    bad = (f < 0.5) | (np.abs(r_fprime / f) > max_contraction)
    valid = r[: np.argmax(bad)] if bad.any() else r
    distorted = valid * f[: valid.size]
    return bool(valid[-1] >= 1.1 * max_distorted_radius and distorted[-1] >= 1.05 * max_distorted_radius)


def random_camera(rng: np.random.Generator, name: str) -> Camera:
    """A realistic mocap camera looking into the capture volume.

    2048×1088 px, f ≈ 1600 px, principal point near the centre, distortion
    k1 ∈ [-0.2, 0.2], k2 ∈ [-0.1, 0.1], p1, p2 ∈ [-1e-3, 1e-3], k3 ∈ [-0.05, 0.05] (redrawn
    until :func:`distortion_is_well_posed`), mounted 3–6 m from a point near the middle of
    the volume, 15–45° above it, with a few degrees of roll.
    """
    width, height = MOCAP_IMAGE_SIZE_PX
    fx = MOCAP_FOCAL_PX * rng.uniform(0.95, 1.05)
    fy = fx * rng.uniform(0.999, 1.001)
    cx = (width - 1) / 2 + rng.uniform(-20.0, 20.0)
    cy = (height - 1) / 2 + rng.uniform(-20.0, 20.0)
    corner_radius = max(
        np.hypot((u - cx) / fx, (v - cy) / fy) for u in (0.0, width - 1.0) for v in (0.0, height - 1.0)
    )
    while True:
        distortion = (
            rng.uniform(-0.2, 0.2),
            rng.uniform(-0.1, 0.1),
            rng.uniform(-1e-3, 1e-3),
            rng.uniform(-1e-3, 1e-3),
            rng.uniform(-0.05, 0.05),
        )
        if distortion_is_well_posed(distortion, corner_radius):
            break

    middle = (VOLUME_MIN_M + VOLUME_MAX_M) / 2
    target = middle + rng.uniform(-1.0, 1.0, 3) * np.array([1.0, 1.0, 0.5])
    azimuth = rng.uniform(0.0, 2 * np.pi)
    elevation = np.deg2rad(rng.uniform(15.0, 45.0))
    distance = rng.uniform(3.0, 6.0)
    direction = np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    )
    eye = target + distance * direction
    r_wc = look_at_world_from_camera(eye, target, np.deg2rad(rng.uniform(-5.0, 5.0)))
    return Camera(
        name=name,
        image_size_px=(width, height),
        fx=fx,
        fy=fy,
        cx=cx,
        cy=cy,
        distortion=distortion,
        rotation_xyzw=_tuple4(matrix_to_quaternion_xyzw(r_wc)),
        translation_m=_tuple3(eye),
    )


def random_rig(rng: np.random.Generator, count: int) -> Rig:
    """``count`` independent :func:`random_camera` cameras named ``cam00``, ``cam01``, and so on."""
    return Rig(tuple(random_camera(rng, f"cam{i:02d}") for i in range(count)))


def sample_points_in_view(
    camera: Camera,
    rng: np.random.Generator,
    count: int,
    depth_range_m: tuple[float, float] = (1.0, 8.0),
    margin: float = 0.1,
) -> np.ndarray:
    """(count, 3) world points in front of ``camera`` that land in or near its image.

    Normalised (undistorted) coordinates are drawn uniformly over the image's pinhole extent
    widened by ``margin`` on each side, depths uniformly from ``depth_range_m``.
    """
    width, height = camera.image_size_px
    x_lo, x_hi = -camera.cx / camera.fx, (width - 1 - camera.cx) / camera.fx
    y_lo, y_hi = -camera.cy / camera.fy, (height - 1 - camera.cy) / camera.fy
    pad_x, pad_y = margin * (x_hi - x_lo), margin * (y_hi - y_lo)
    x = rng.uniform(x_lo - pad_x, x_hi + pad_x, count)
    y = rng.uniform(y_lo - pad_y, y_hi + pad_y, count)
    depth = rng.uniform(*depth_range_m, count)
    return camera.camera_to_world(np.column_stack([x * depth, y * depth, depth]))


def _tuple3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _tuple4(v: np.ndarray) -> tuple[float, float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))
