"""Synthetic infrared camera images of marker scenes: blobs with blur, sensor noise and vignetting.

Image model, per camera and frame (all intensities in digital numbers, DN, of an 8-bit sensor):

1. Every visible marker is a uniformly bright disc centred on the projection of the marker's
   centre (``cv2.projectPoints`` through the rig's camera, distortion included), of radius
   ``fx · (marker_diameter_m / 2) / depth`` pixels (the same radius capture-solver's synthetic
   takes give). The disc is integrated over each pixel's area by supersampling on a regular grid.
   A sphere seen off-axis projects to a slightly offset ellipse; for mocap markers (7 mm at metres)
   that offset is below 2e-3 px and is not modelled.
2. The optics blur each disc with a Gaussian point spread function (``psf_sigma_px``).
3. A uniform background is added and everything is multiplied by the vignetting falloff
   ``cos⁴(θ)^vignetting`` with ``tan θ`` the pinhole distance from the principal point.
4. Sensor noise: shot noise (Gaussian with variance ``gain · signal``) plus read noise
   (Gaussian, ``read_noise_dn``), then rounding and clipping to ``[0, 255]``.

Pixel ``(row i, column j)`` has its centre at ``(x, y) = (j, i)`` and covers
``[j - ½, j + ½] × [i - ½, i + ½]``, OpenCV's convention, so detected centroids are directly
comparable with projected pixels.

Scenes come from ``capture-solver synth`` output folders (:func:`load_synth_take`): the rig,
the true marker positions and the scene configuration (marker diameter), and, when present, the
synthetic centroid take, whose labelled centroids say which markers each camera saw in each frame
(occlusion by the body and dropouts included), so the images and the Rust take describe the same
scene. Noise is seeded per (seed, frame, camera) and is independent of the order of rendering.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .centroids import FLAG_LABEL, read_centroids
from .rig import Camera, Rig, load_rig

#: Largest value of the simulated 8-bit sensor.
FULL_SCALE_DN = 255


@dataclass(frozen=True)
class SensorModel:
    """Optics and sensor of the simulated infrared cameras."""

    marker_dn: float = 200.0
    """Brightness of a marker disc before blur and vignetting, DN above black."""
    background_dn: float = 6.0
    """Uniform background before vignetting, DN."""
    psf_sigma_px: float = 0.7
    """σ of the Gaussian blur of the optics, pixels (0 = none)."""
    read_noise_dn: float = 1.5
    """σ of the Gaussian read noise, DN (0 = none)."""
    shot_gain_dn: float = 0.1
    """Shot noise: variance in DN² per DN of signal (DN per photo-electron; 0 = none)."""
    vignetting: float = 1.0
    """Exponent on the cos⁴ falloff (0 = no vignetting, 1 = natural cos⁴)."""
    supersample: int = 8
    """Samples per pixel and axis when integrating the discs over the pixels."""

    @classmethod
    def clean(cls) -> SensorModel:
        """Blurred discs with no noise and no vignetting (quantisation to 8 bits remains)."""
        return cls(read_noise_dn=0.0, shot_gain_dn=0.0, vignetting=0.0)


@dataclass(frozen=True)
class ProjectedMarkers:
    """Markers as one camera sees them in one frame."""

    pixels: np.ndarray
    """(N, 2) projected centres, pixels."""
    radius_px: np.ndarray
    """(N,) disc radius, pixels."""
    in_view: np.ndarray
    """(N,) in front of the camera and inside the image."""


def project_markers(camera: Camera, points_world: np.ndarray, marker_radius_m: float) -> ProjectedMarkers:
    """Project (N, 3) marker centres through ``camera``; radius ``fx · r / depth``."""
    points = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    depth = camera.world_to_camera(points)[:, 2]
    rvec, tvec = camera.rvec_tvec
    if len(points):
        px, _ = cv2.projectPoints(points, rvec, tvec, camera.camera_matrix, camera.dist_coeffs)
        px = px.reshape(-1, 2)
    else:
        px = np.zeros((0, 2))
    width, height = camera.image_size_px
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.where(depth > 0.0, camera.fx * marker_radius_m / depth, 0.0)
    inside = (px[:, 0] >= 0.0) & (px[:, 0] <= width - 1.0) & (px[:, 1] >= 0.0) & (px[:, 1] <= height - 1.0)
    return ProjectedMarkers(px, radius, (depth > 0.0) & inside)


def vignetting_map(camera: Camera, strength: float) -> np.ndarray:
    """(H, W) float32 falloff ``(cos⁴ θ)^strength`` of ``camera`` (pinhole angle from the axis)."""
    width, height = camera.image_size_px
    x = ((np.arange(width) - camera.cx) / camera.fx).astype(np.float32)
    y = ((np.arange(height) - camera.cy) / camera.fy).astype(np.float32)
    r2 = y[:, None] ** 2 + x[None, :] ** 2
    return ((1.0 + r2) ** (-2.0 * strength)).astype(np.float32)


def render_discs(
    image_size_px: tuple[int, int],
    centers_px: np.ndarray,
    radii_px: np.ndarray,
    sensor: SensorModel,
) -> np.ndarray:
    """(H, W) float32 noiseless light of blurred discs of brightness ``sensor.marker_dn``.

    Each disc's pixel coverage is computed on a ``supersample²`` grid in a patch around it,
    blurred there with the PSF and added to the image; overlapping discs add up.
    """
    return _render_discs(image_size_px, centers_px, radii_px, sensor)[0]


Box = tuple[int, int, int, int]
"""Pixel box ``(x0, y0, x1, y1)``, end-exclusive."""


def _render_discs(
    image_size_px: tuple[int, int],
    centers_px: np.ndarray,
    radii_px: np.ndarray,
    sensor: SensorModel,
) -> tuple[np.ndarray, list[Box]]:
    """:func:`render_discs` and the boxes outside which the light is zero."""
    width, height = image_size_px
    image = np.zeros((height, width), dtype=np.float32)
    boxes: list[Box] = []
    s = int(sensor.supersample)
    offsets = (np.arange(s) + 0.5) / s - 0.5
    pad = int(np.ceil(4.0 * sensor.psf_sigma_px)) + 2
    for (cx, cy), radius in zip(np.asarray(centers_px, dtype=np.float64), radii_px, strict=True):
        radius = float(radius)
        if radius <= 0.0:
            continue
        half = int(np.ceil(radius)) + pad
        ix, iy = int(np.rint(cx)), int(np.rint(cy))
        x0, x1 = ix - half, ix + half + 1
        y0, y1 = iy - half, iy + half + 1
        if x1 <= 0 or y1 <= 0 or x0 >= width or y0 >= height:
            continue
        sx = (np.arange(x0, x1)[:, None] + offsets[None, :]).reshape(-1) - cx
        sy = (np.arange(y0, y1)[:, None] + offsets[None, :]).reshape(-1) - cy
        inside = (sy[:, None] ** 2 + sx[None, :] ** 2) <= radius * radius
        coverage = inside.reshape(y1 - y0, s, x1 - x0, s).mean(axis=(1, 3), dtype=np.float32)
        if sensor.psf_sigma_px > 0.0:
            coverage = cv2.GaussianBlur(
                coverage, (0, 0), sigmaX=sensor.psf_sigma_px, borderType=cv2.BORDER_CONSTANT
            )
        cx0, cy0 = max(x0, 0), max(y0, 0)
        cx1, cy1 = min(x1, width), min(y1, height)
        image[cy0:cy1, cx0:cx1] += sensor.marker_dn * coverage[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
        boxes.append((cx0, cy0, cx1, cy1))
    return image, boxes


class Exposure:
    """Background, vignetting and sensor noise of one camera, turning light into a uint8 image.

    ``signal = (light + background) · vignetting``; ``image = signal + σ(signal) · n`` with
    ``σ² = read_noise² + shot_gain · signal`` and ``n`` unit normal deviates, rounded to
    nearest and clipped to ``[0, 255]``. The deviates come from OpenCV's generator
    (``cv2.randn``, several times faster than numpy's on a full frame), seeded from the given
    numpy generator, so an image depends only on that generator's state (this reseeds OpenCV's
    generator of the calling thread). The background's
    signal and σ are cached; only the boxes where the light is non-zero are recomputed.
    """

    def __init__(
        self, sensor: SensorModel, image_size_px: tuple[int, int], vignetting: np.ndarray | None
    ) -> None:
        width, height = image_size_px
        self.sensor = sensor
        self.vignetting = vignetting
        shape = (height, width)
        v = np.ones(shape, dtype=np.float32) if vignetting is None else vignetting.astype(np.float32)
        self.base = (np.float32(sensor.background_dn) * v).astype(np.float32)
        self.sigma_base = self._sigma(self.base)
        self.noisy = sensor.read_noise_dn > 0.0 or sensor.shot_gain_dn > 0.0

    def _sigma(self, signal: np.ndarray) -> np.ndarray:
        s = self.sensor
        return np.sqrt(np.float32(s.read_noise_dn**2) + np.float32(s.shot_gain_dn) * signal, dtype=np.float32)

    def __call__(
        self, light_dn: np.ndarray, rng: np.random.Generator, boxes: list[Box] | None = None
    ) -> np.ndarray:
        """The uint8 image of ``light_dn`` (boxes: where it may be non-zero; None = anywhere)."""
        height, width = self.base.shape
        if light_dn.shape != (height, width):
            raise ValueError(f"light of shape {light_dn.shape} for an image of {(height, width)}")
        if boxes is None:
            boxes = [(0, 0, width, height)]
        if self.noisy:
            cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
            deviates = cv2.randn(np.empty((height, width), dtype=np.float32), 0.0, 1.0)
            image = np.multiply(self.sigma_base, deviates)
            image += self.base
        else:
            deviates, image = None, self.base.copy()
        for x0, y0, x1, y1 in boxes:
            light = light_dn[y0:y1, x0:x1].astype(np.float32) + np.float32(self.sensor.background_dn)
            if self.vignetting is not None:
                light *= self.vignetting[y0:y1, x0:x1]
            if deviates is not None:
                light += self._sigma(light) * deviates[y0:y1, x0:x1]
            image[y0:y1, x0:x1] = light
        # Negative values to 0 first: convertScaleAbs then rounds to nearest and saturates at 255.
        return cv2.convertScaleAbs(cv2.max(image, 0.0))


def expose(
    light_dn: np.ndarray, sensor: SensorModel, rng: np.random.Generator, vignetting: np.ndarray | None
) -> np.ndarray:
    """Add background, vignetting and sensor noise to noiseless light (see :class:`Exposure`)."""
    height, width = light_dn.shape
    return Exposure(sensor, (width, height), vignetting)(light_dn, rng)


def frame_rng(seed: int, frame: int, camera: int) -> np.random.Generator:
    """The noise stream of one (frame, camera) image."""
    return np.random.default_rng([int(seed), int(frame), int(camera)])


class Renderer:
    """Renders the images of one rig, caching each camera's vignetting map and exposure."""

    def __init__(self, rig: Rig, sensor: SensorModel, seed: int) -> None:
        self.rig = rig
        self.sensor = sensor
        self.seed = seed
        self._vignetting: dict[int, np.ndarray] = {}
        self._exposure: dict[int, Exposure] = {}

    def vignetting(self, camera: int) -> np.ndarray | None:
        """Falloff map of camera ``camera`` (None without vignetting)."""
        if self.sensor.vignetting == 0.0:
            return None
        if camera not in self._vignetting:
            self._vignetting[camera] = vignetting_map(self.rig.cameras[camera], self.sensor.vignetting)
        return self._vignetting[camera]

    def render(self, frame: int, camera: int, centers_px: np.ndarray, radii_px: np.ndarray) -> np.ndarray:
        """The uint8 image of camera ``camera`` in frame ``frame`` showing the given discs."""
        cam = self.rig.cameras[camera]
        if camera not in self._exposure:
            self._exposure[camera] = Exposure(self.sensor, cam.image_size_px, self.vignetting(camera))
        light, boxes = _render_discs(cam.image_size_px, centers_px, radii_px, self.sensor)
        return self._exposure[camera](light, frame_rng(self.seed, frame, camera), boxes)


def merge_boxes(boxes: list[Box]) -> list[Box]:
    """Union rectangles of the boxes that overlap or touch, repeatedly, until none do."""
    out = list(boxes)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                    out[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return sorted(out, key=lambda b: (b[1], b[0]))


@dataclass(frozen=True)
class Window:
    """A rectangular part of an image: pixels ``image[y0:y0+h, x0:x0+w]``."""

    x0: int
    y0: int
    pixels: np.ndarray
    """(h, w) uint8."""


def render_windows(
    camera: Camera,
    centers_px: np.ndarray,
    radii_px: np.ndarray,
    sensor: SensorModel,
    rng: np.random.Generator,
    vignetting: np.ndarray | None,
) -> list[Window]:
    """The image only in the windows around the discs (merged where they touch).

    Statistically the same pixels as :meth:`Renderer.render` there (noise is drawn only in
    the windows, so not the same values); elsewhere the image is background and noise, which
    never exceed a detection threshold far above the noise. For long takes, where full
    frames would dominate the run time.
    """
    centers = np.asarray(centers_px, dtype=np.float64).reshape(-1, 2)
    radii = np.asarray(radii_px, dtype=np.float64).reshape(-1)
    out = []
    for x0, y0, x1, y1 in merge_boxes(_disc_boxes(camera.image_size_px, centers, radii, sensor)):
        # Every disc's patch lies inside one merged window: the one holding its centre.
        mine = (np.rint(centers[:, 0]) >= x0) & (np.rint(centers[:, 0]) < x1)
        mine &= (np.rint(centers[:, 1]) >= y0) & (np.rint(centers[:, 1]) < y1)
        light = render_discs((x1 - x0, y1 - y0), centers[mine] - (x0, y0), radii[mine], sensor)
        v = None if vignetting is None else vignetting[y0:y1, x0:x1]
        out.append(Window(x0, y0, Exposure(sensor, (x1 - x0, y1 - y0), v)(light, rng)))
    return out


def _disc_boxes(
    image_size_px: tuple[int, int], centers_px: np.ndarray, radii_px: np.ndarray, sensor: SensorModel
) -> list[Box]:
    """The patch boxes :func:`render_discs` draws into, without drawing."""
    width, height = image_size_px
    pad = int(np.ceil(4.0 * sensor.psf_sigma_px)) + 2
    boxes = []
    for (cx, cy), radius in zip(
        np.asarray(centers_px, dtype=np.float64).reshape(-1, 2), radii_px, strict=True
    ):
        if radius <= 0.0:
            continue
        half = int(np.ceil(float(radius))) + pad
        ix, iy = int(np.rint(cx)), int(np.rint(cy))
        x0, y0, x1, y1 = (
            max(ix - half, 0),
            max(iy - half, 0),
            min(ix + half + 1, width),
            min(iy + half + 1, height),
        )
        if x0 < x1 and y0 < y1:
            boxes.append((x0, y0, x1, y1))
    return boxes


@dataclass(frozen=True)
class SynthTake:
    """A ``capture-solver synth`` output folder: the scene every image is rendered from."""

    rig: Rig
    truth_markers_m: np.ndarray
    """(F, M, 3) true marker centres, world metres."""
    labels: tuple[str, ...]
    """Marker names, index = marker id."""
    rate_hz: float
    marker_diameter_m: float
    visible: np.ndarray | None
    """(F, C, M) which markers each camera reported in each frame in the Rust take, or None."""

    @property
    def frame_count(self) -> int:
        """Number of frames."""
        return int(self.truth_markers_m.shape[0])


def load_synth_take(folder: Path) -> SynthTake:
    """Read ``rig.json``, ``truth.json``, ``truth_markers.npy`` and, if present, ``centroids.cst``.

    The marker diameter is the scene configuration's ``marker_diameter_m`` (``truth.json`` →
    ``scene``). Missing files raise :class:`FileNotFoundError` naming the file.
    """
    folder = Path(folder)
    for name in ("rig.json", "truth.json", "truth_markers.npy"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder / name}: missing from the synthetic take folder")
    rig = load_rig(folder / "rig.json")
    truth = json.loads((folder / "truth.json").read_text(encoding="utf-8"))
    try:
        diameter = float(truth["scene"]["marker_diameter_m"])
    except (KeyError, TypeError) as err:
        raise ValueError(f"{folder / 'truth.json'}: no scene.marker_diameter_m") from err
    markers = np.load(folder / "truth_markers.npy")
    if markers.ndim != 3 or markers.shape[2] != 3:
        raise ValueError(f"{folder / 'truth_markers.npy'}: shape {markers.shape}, expected (F, M, 3)")
    labels = tuple(str(m["name"]) for m in truth.get("markers", [])) or tuple(
        f"m{i}" for i in range(markers.shape[1])
    )
    visible = None
    cst = folder / "centroids.cst"
    if cst.is_file():
        header, records = read_centroids(cst)
        if list(header["cameras"]) != [c.name for c in rig.cameras]:
            raise ValueError(f"{cst}: cameras {header['cameras']} differ from rig.json's")
        visible = np.zeros((markers.shape[0], len(rig.cameras), markers.shape[1]), dtype=bool)
        lab = records[(records["flags"] & FLAG_LABEL) != 0]
        lab = lab[(lab["frame"] < markers.shape[0]) & (lab["label"] < markers.shape[1])]
        visible[lab["frame"], lab["camera"], lab["label"]] = True
    return SynthTake(
        rig=rig,
        truth_markers_m=markers,
        labels=labels,
        rate_hz=float(truth["rate_hz"]),
        marker_diameter_m=diameter,
        visible=visible,
    )


@dataclass(frozen=True)
class RenderedImage:
    """One rendered image with the truth it was rendered from."""

    frame: int
    camera: int
    image: np.ndarray
    """(H, W) uint8."""
    marker_ids: np.ndarray
    """(N,) ids of the markers drawn."""
    truth_px: np.ndarray
    """(N, 2) their projected centres."""
    truth_radius_px: np.ndarray
    """(N,) their disc radii."""


def render_take(
    take: SynthTake,
    sensor: SensorModel,
    seed: int,
    frames: range | list[int] | None = None,
    cameras: list[int] | None = None,
) -> Iterator[RenderedImage]:
    """Render every (frame, camera) image of ``take``, frame-major.

    A marker is drawn when it is in view and, if the take has a centroid file, when the Rust
    take reports it in that camera and frame.
    """
    renderer = Renderer(take.rig, sensor, seed)
    frames = range(take.frame_count) if frames is None else frames
    cameras = list(range(len(take.rig.cameras))) if cameras is None else cameras
    radius_m = take.marker_diameter_m / 2.0
    for f in frames:
        for c in cameras:
            proj = project_markers(take.rig.cameras[c], take.truth_markers_m[f], radius_m)
            keep = proj.in_view if take.visible is None else proj.in_view & take.visible[f, c]
            ids = np.flatnonzero(keep)
            image = renderer.render(f, c, proj.pixels[ids], proj.radius_px[ids])
            yield RenderedImage(f, c, image, ids, proj.pixels[ids], proj.radius_px[ids])
