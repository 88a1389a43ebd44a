//! `capture_solver._native`: the Python bindings of capture-solver (PyO3).
//!
//! Every function calls the library function the `capture-solver` command line calls, so
//! results are the CLI's bit for bit; it adds no algorithm of its own. Arrays come in as
//! numpy arrays (read in place when C-contiguous float64) and go out as numpy arrays that
//! own the Rust buffers (no copy). Errors are raised as `CaptureSolverError` with the CLI's
//! message; the GIL is released during all work on takes and points.
//!
//! ## Conventions
//! As the library's: SI units (metres, seconds, radians), world frame Z up, camera frame
//! OpenCV's, pixels with OpenCV's origin. A missing value in an output array is NaN (numpy's
//! own marker for it) and is always described by a mask or a count beside it.

use std::path::PathBuf;

use calibration::{Camera, CameraRig, Intrinsics, Projector};
use capture_solver::cli::stages::{FillArgs, LabelArgs, ReconstructArgs, TrackArgs};
use capture_solver::cli::track::{self as cli_track, C3dSource};
use capture_solver::reconstruct::crlb::point_bound_m2;
use capture_solver::reconstruct::labelled::check_centroid;
use capture_solver::reconstruct::triangulate::{
    triangulate_robust_with, Observation, Triangulated, TriangulationConfig, Workspace,
};
use capture_solver::take::Centroid;
use capture_solver::track::take::{MarkerTake, Provenance};
use glam::{DVec2, DVec3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use rayon::prelude::*;

create_exception!(
    _native,
    CaptureSolverError,
    PyException,
    "An error of capture-solver, with the message the command line prints."
);

/// The CLI's message of an error (`error: {e:#}` without the prefix).
fn py_err(e: &anyhow::Error) -> PyErr {
    CaptureSolverError::new_err(format!("{e:#}"))
}

fn fail(msg: impl Into<String>) -> PyErr {
    CaptureSolverError::new_err(msg.into())
}

/// Settings of one stage from their JSON (the Python layer turns a dict into it): the same
/// fields as the stage's flags and `process.toml` section; an unknown field is an error.
fn settings<T: serde::de::DeserializeOwned + Default>(
    json: Option<&str>,
    what: &str,
) -> PyResult<T> {
    match json {
        None => Ok(T::default()),
        Some(text) => serde_json::from_str(text).map_err(|e| fail(format!("{what} settings: {e}"))),
    }
}

/// A camera rig: cameras with intrinsics, Brown–Conrady distortion (k1, k2, p1, p2, k3) and
/// `world_from_camera` poses.
#[pyclass(module = "capture_solver._native", name = "Rig", frozen)]
#[derive(Clone)]
pub struct PyRig {
    rig: CameraRig,
    /// Where it came from, for error messages (a path, or what built it).
    source: String,
}

impl PyRig {
    fn checked(rig: CameraRig, source: String) -> PyResult<Self> {
        rig.validate().map_err(|e| fail(format!("{source}: {e}")))?;
        Ok(Self { rig, source })
    }

    fn projectors(&self) -> Vec<Projector> {
        self.rig.cameras.iter().map(Camera::projector).collect()
    }
}

#[pymethods]
impl PyRig {
    /// Reads a rig.json file (schema `capture-solver/rig/v1`).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let rig = capture_solver::cli::load_rig(&path).map_err(|e| py_err(&e))?;
        Ok(Self {
            rig,
            source: path.display().to_string(),
        })
    }

    /// Parses rig.json text.
    #[staticmethod]
    fn from_json(text: &str) -> PyResult<Self> {
        let rig = CameraRig::from_json(text).map_err(|e| fail(format!("rig.json: {e}")))?;
        Ok(Self {
            rig,
            source: "rig.json text".into(),
        })
    }

    /// The rig as rig.json text.
    fn to_json(&self) -> String {
        self.rig.to_json()
    }

    /// Writes rig.json (to a temporary name, then renamed).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        capture_solver::io::write_text_atomic(&path, &self.rig.to_json())
            .map_err(|e| py_err(&e.into()))
    }

    /// Parses a Pose2Sim calibration TOML (as `capture-solver rig import --pose2sim`).
    #[staticmethod]
    fn from_pose2sim(text: &str) -> PyResult<Self> {
        let rig = calibration::pose2sim::rig_from_pose2sim_toml(text)
            .map_err(|e| fail(format!("Pose2Sim TOML: {e}")))?;
        Ok(Self {
            rig,
            source: "Pose2Sim TOML".into(),
        })
    }

    /// Reads a Pose2Sim calibration TOML file.
    #[staticmethod]
    fn load_pose2sim(path: PathBuf) -> PyResult<Self> {
        let text = capture_solver::io::read_text(&path).map_err(|e| py_err(&e.into()))?;
        let rig = calibration::pose2sim::rig_from_pose2sim_toml(&text)
            .map_err(|e| fail(format!("{}: {e}", path.display())))?;
        Ok(Self {
            rig,
            source: path.display().to_string(),
        })
    }

    /// The rig as Pose2Sim calibration TOML (as `capture-solver rig export`).
    fn to_pose2sim(&self) -> String {
        calibration::pose2sim::rig_to_pose2sim_toml(&self.rig)
    }

    /// A rig from OpenCV's conventions, one row per camera: `K` (n, 3, 3), `dist` (n, 4 or
    /// 5: k1, k2, p1, p2[, k3]), `rvec` and `tvec` (n, 3; `camera_from_world`, metres) and
    /// `image_size` (n, 2: width, height in pixels).
    #[staticmethod]
    fn from_opencv(
        names: Vec<String>,
        k: PyReadonlyArray3<'_, f64>,
        dist: PyReadonlyArray2<'_, f64>,
        rvec: PyReadonlyArray2<'_, f64>,
        tvec: PyReadonlyArray2<'_, f64>,
        image_size: PyReadonlyArray2<'_, i64>,
    ) -> PyResult<Self> {
        let n = names.len();
        let (k, dist, rvec, tvec, size) = (
            k.as_array(),
            dist.as_array(),
            rvec.as_array(),
            tvec.as_array(),
            image_size.as_array(),
        );
        let shape_err = |what: &str, want: String, got: &[usize]| {
            fail(format!(
                "from_opencv: {what} has shape {got:?}, expected {want}"
            ))
        };
        if k.shape() != [n, 3, 3] {
            return Err(shape_err("K", format!("({n}, 3, 3)"), k.shape()));
        }
        if dist.nrows() != n || !(4..=5).contains(&dist.ncols()) {
            return Err(shape_err(
                "dist",
                format!("({n}, 4) or ({n}, 5)"),
                dist.shape(),
            ));
        }
        for (what, a) in [("rvec", &rvec), ("tvec", &tvec)] {
            if a.shape() != [n, 3] {
                return Err(shape_err(what, format!("({n}, 3)"), a.shape()));
            }
        }
        if size.shape() != [n, 2] {
            return Err(shape_err("image_size", format!("({n}, 2)"), size.shape()));
        }
        let mut cameras = Vec::with_capacity(n);
        for (i, name) in names.into_iter().enumerate() {
            let px = |j: usize| -> PyResult<u32> {
                u32::try_from(size[[i, j]])
                    .ok()
                    .filter(|v| *v > 0)
                    .ok_or_else(|| fail(format!("from_opencv: camera {name:?}: image_size[{j}] {} is not a positive size", size[[i, j]])))
            };
            let intrinsics = Intrinsics {
                fx: k[[i, 0, 0]],
                fy: k[[i, 1, 1]],
                cx: k[[i, 0, 2]],
                cy: k[[i, 1, 2]],
            };
            let d: Vec<f64> = dist.row(i).to_vec();
            cameras.push(Camera::from_opencv(
                name.clone(),
                [px(0)?, px(1)?],
                intrinsics,
                &d,
                [rvec[[i, 0]], rvec[[i, 1]], rvec[[i, 2]]],
                [tvec[[i, 0]], tvec[[i, 1]], tvec[[i, 2]]],
            ));
        }
        Self::checked(CameraRig::new(cameras), "from_opencv".into())
    }

    /// The rig in OpenCV's conventions: a dict of `names`, `K` (n, 3, 3), `dist` (n, 5),
    /// `rvec`, `tvec` (n, 3; `camera_from_world`) and `image_size` (n, 2).
    fn to_opencv<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let n = self.rig.cameras.len();
        let (mut k, mut dist, mut rvec, mut tvec, mut size) = (
            Vec::with_capacity(n * 9),
            Vec::with_capacity(n * 5),
            Vec::with_capacity(n * 3),
            Vec::with_capacity(n * 3),
            Vec::with_capacity(n * 2),
        );
        for c in &self.rig.cameras {
            let i = c.intrinsics;
            k.extend([i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]);
            dist.extend(c.distortion.to_opencv());
            let (r, t) = c.to_opencv_rvec_tvec();
            rvec.extend(r);
            tvec.extend(t);
            size.extend(c.image_size_px.map(i64::from));
        }
        let d = pyo3::types::PyDict::new(py);
        d.set_item("names", self.names())?;
        d.set_item("K", k.into_pyarray(py).reshape([n, 3, 3])?)?;
        d.set_item("dist", dist.into_pyarray(py).reshape([n, 5])?)?;
        d.set_item("rvec", rvec.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("tvec", tvec.into_pyarray(py).reshape([n, 3])?)?;
        d.set_item("image_size", size.into_pyarray(py).reshape([n, 2])?)?;
        Ok(d)
    }

    /// Camera names, in rig order (the camera indices of `triangulate`).
    #[getter]
    fn names(&self) -> Vec<String> {
        self.rig.cameras.iter().map(|c| c.name.clone()).collect()
    }

    /// Projects world points (n, 3), metres, into every camera: pixels (cameras, n, 2),
    /// NaN where a point is behind a camera or beyond its lens model.
    fn project<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let pts = points.as_array();
        if pts.ncols() != 3 {
            return Err(fail(format!(
                "project: points has shape {:?}, expected (n, 3)",
                pts.shape()
            )));
        }
        let n = pts.nrows();
        let pts: Vec<DVec3> = pts
            .rows()
            .into_iter()
            .map(|r| DVec3::new(r[0], r[1], r[2]))
            .collect();
        let projectors = self.projectors();
        let c = projectors.len();
        let out = py.detach(|| {
            let mut out = Vec::with_capacity(c * n * 2);
            for p in &projectors {
                for x in &pts {
                    let px = p.project(*x).unwrap_or(DVec2::NAN);
                    out.extend([px.x, px.y]);
                }
            }
            out
        });
        out.into_pyarray(py).reshape([c, n, 2])
    }

    fn __len__(&self) -> usize {
        self.rig.cameras.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "Rig({} cameras from {})",
            self.rig.cameras.len(),
            self.source
        )
    }
}

/// The observations of point `i` from `pixels` (n, v, 2) and `cameras` (n, v), and in
/// `view_of` the column of each: views with a negative camera are absent; a centroid that is
/// not finite or lies outside its camera's image is left out, as the CLI's reconstruction does.
fn observations(
    projectors: &[Projector],
    pixels: &[f64],
    cameras: &[i64],
    v: usize,
    i: usize,
    obs: &mut Vec<Observation>,
    view_of: &mut Vec<usize>,
) -> Result<(), String> {
    obs.clear();
    view_of.clear();
    for j in 0..v {
        let c = cameras[i * v + j];
        if c < 0 {
            continue;
        }
        let Some(p) = projectors.get(c as usize) else {
            return Err(format!(
                "triangulate: cameras[{i}, {j}] = {c} is not a camera of the rig ({} cameras)",
                projectors.len()
            ));
        };
        let centroid = Centroid {
            x_px: pixels[(i * v + j) * 2],
            y_px: pixels[(i * v + j) * 2 + 1],
            radius_px: None,
            label: None,
        };
        if let Ok(px) = check_centroid(p, &centroid) {
            obs.push(Observation {
                camera: c as usize,
                px,
            });
            view_of.push(j);
        }
    }
    Ok(())
}

/// A borrowed array as a contiguous slice: in place when the layout allows, else copied.
fn contiguous<'a, T: numpy::Element + Copy, D: numpy::ndarray::Dimension>(
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
) -> std::borrow::Cow<'a, [T]> {
    match a.as_slice() {
        Ok(s) => std::borrow::Cow::Borrowed(s),
        Err(_) => std::borrow::Cow::Owned(a.as_array().iter().copied().collect()),
    }
}

/// Runs `f` in a pool of `threads` threads, or in the global pool (all cores) for `None`.
fn in_pool<T: Send>(threads: Option<usize>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    match threads {
        None => Ok(f()),
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n.max(1))
                .build()
                .map_err(|e| fail(format!("building a pool of {n} threads: {e}")))?;
            Ok(pool.install(f))
        }
    }
}

/// The triangulation settings of `triangulate` (the `[reconstruct]` defaults).
fn triangulation_config(
    sigma_px: f64,
    min_cameras: usize,
    gate_px: Option<f64>,
    gate_false_rejection: f64,
) -> PyResult<TriangulationConfig> {
    let config = TriangulationConfig {
        min_cameras,
        centroid_sigma_px: sigma_px,
        gate_px,
        gate_false_rejection,
        ..TriangulationConfig::default()
    };
    config.validate().map_err(|e| fail(e.to_string()))?;
    Ok(config)
}

type Triangulation<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray3<f64>>,
    Bound<'py, PyArray2<f64>>,
);

/// Points per parallel work item of `triangulate`.
const CHUNK: usize = 1024;

/// Triangulates `n` points, each from up to `v` views: `pixels` (n, v, 2) centroids in
/// pixels, `cameras` (n, v) rig camera indices (−1: no view). Each point is robustly
/// triangulated as the CLI's labelled reconstruction does (DLT, Gauss–Newton on the
/// reprojection error, χ² outlier gate at `sigma_px`); `start` (n, 3), when given, is the
/// Gauss–Newton start of each point (NaN rows: none). Returns `points` (n, 3, metres),
/// `covariance` (n, 3, 3, m²: σ² (JᵀJ)⁻¹) and `residuals_px` (n, v: each view's reprojection
/// residual, NaN for views absent or rejected as outliers); a point that could not be
/// triangulated is a NaN row.
#[pyfunction]
#[pyo3(signature = (rig, pixels, cameras, *, sigma_px=0.2, min_cameras=2, gate_px=None, gate_false_rejection=1e-4, start=None, threads=None))]
fn triangulate<'py>(
    py: Python<'py>,
    rig: &PyRig,
    pixels: PyReadonlyArray3<'py, f64>,
    cameras: PyReadonlyArray2<'py, i64>,
    sigma_px: f64,
    min_cameras: usize,
    gate_px: Option<f64>,
    gate_false_rejection: f64,
    start: Option<PyReadonlyArray2<'py, f64>>,
    threads: Option<usize>,
) -> PyResult<Triangulation<'py>> {
    let shape = pixels.shape();
    let (n, v) = (shape[0], shape[1]);
    if shape[2] != 2 {
        return Err(fail(format!(
            "triangulate: pixels has shape {shape:?}, expected (n, views, 2)"
        )));
    }
    if cameras.shape() != [n, v] {
        return Err(fail(format!(
            "triangulate: cameras has shape {:?}, expected ({n}, {v}) like pixels",
            cameras.shape()
        )));
    }
    if let Some(s) = &start {
        if s.shape() != [n, 3] {
            return Err(fail(format!(
                "triangulate: start has shape {:?}, expected ({n}, 3)",
                s.shape()
            )));
        }
    }
    let config = triangulation_config(sigma_px, min_cameras, gate_px, gate_false_rejection)?;
    let projectors = rig.projectors();
    let px = contiguous(&pixels);
    let cams = contiguous(&cameras);
    let starts = start.as_ref().map(contiguous);
    let (px, cams, starts) = (&*px, &*cams, starts.as_deref());
    let result = py.detach(|| {
        in_pool(threads, || {
            let mut points = vec![f64::NAN; n * 3];
            let mut cov = vec![f64::NAN; n * 9];
            let mut res = vec![f64::NAN; n * v];
            points
                .par_chunks_mut(CHUNK * 3)
                .zip(cov.par_chunks_mut(CHUNK * 9))
                .zip(res.par_chunks_mut(CHUNK * v.max(1)))
                .enumerate()
                .try_for_each(|(chunk, ((points, cov), res))| -> Result<(), String> {
                    let mut ws = Workspace::default();
                    let mut t = Triangulated::default();
                    let mut obs = Vec::with_capacity(v);
                    let mut view_of = Vec::with_capacity(v);
                    for k in 0..points.len() / 3 {
                        let i = chunk * CHUNK + k;
                        observations(&projectors, px, cams, v, i, &mut obs, &mut view_of)?;
                        let s = starts
                            .map(|s| DVec3::new(s[i * 3], s[i * 3 + 1], s[i * 3 + 2]))
                            .filter(|s| s.is_finite());
                        if triangulate_robust_with(&projectors, &obs, s, &config, &mut ws, &mut t)
                            .is_err()
                        {
                            continue;
                        }
                        points[k * 3..k * 3 + 3].copy_from_slice(&t.point.to_array());
                        cov[k * 9..k * 9 + 9]
                            .copy_from_slice(t.covariance_m2.transpose().as_slice());
                        // Observation `o` of the fit is column `view_of[o]` of the row.
                        for (&o, &r) in t.inliers.iter().zip(&t.residuals_px) {
                            if let Some(&j) = view_of.get(o) {
                                res[k * v + j] = r;
                            }
                        }
                    }
                    Ok(())
                })
                .map(|()| (points, cov, res))
        })
    })?;
    let (points, cov, res) = result.map_err(fail)?;
    Ok((
        points.into_pyarray(py).reshape([n, 3])?,
        cov.into_pyarray(py).reshape([n, 3, 3])?,
        res.into_pyarray(py).reshape([n, v])?,
    ))
}

/// The Cramér–Rao bound of each point's 3D error: `trace(F⁻¹)`, m², with
/// `F = Σ Jᵀ J / σ²` over the cameras (n, v; −1: none) that see the true point `points`
/// (n, 3) (see report.json's `crlb_mm`); NaN where the information is singular or the point
/// is behind a camera. The RMS bound over samples is `sqrt(mean)`.
#[pyfunction]
#[pyo3(signature = (rig, points, cameras, *, sigma_px=0.2))]
fn crlb<'py>(
    py: Python<'py>,
    rig: &PyRig,
    points: PyReadonlyArray2<'py, f64>,
    cameras: PyReadonlyArray2<'py, i64>,
    sigma_px: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let n = points.shape()[0];
    if points.shape()[1] != 3 || cameras.shape()[0] != n {
        return Err(fail(format!(
            "crlb: points {:?} and cameras {:?} must be (n, 3) and (n, views)",
            points.shape(),
            cameras.shape()
        )));
    }
    if !(sigma_px.is_finite() && sigma_px > 0.0) {
        return Err(fail(format!(
            "crlb: sigma_px must be positive, got {sigma_px}"
        )));
    }
    let v = cameras.shape()[1];
    let projectors = rig.projectors();
    let (pts, cams) = (contiguous(&points), contiguous(&cameras));
    let (pts, cams) = (&*pts, &*cams);
    let out = py.detach(|| -> Result<Vec<f64>, String> {
        (0..n)
            .into_par_iter()
            .map(|i| {
                let mut list = Vec::with_capacity(v);
                for &c in &cams[i * v..(i + 1) * v] {
                    if c >= 0 {
                        if c as usize >= projectors.len() {
                            return Err(format!("crlb: camera {c} of point {i} is not in the rig"));
                        }
                        list.push(c as usize);
                    }
                }
                let p = DVec3::new(pts[i * 3], pts[i * 3 + 1], pts[i * 3 + 2]);
                Ok(point_bound_m2(&projectors, &list, p, sigma_px).unwrap_or(f64::NAN))
            })
            .collect()
    });
    Ok(out.map_err(fail)?.into_pyarray(py))
}

/// A marker take: named trajectories (metres, Z up) with each sample's provenance.
#[pyclass(module = "capture_solver._native", name = "Take")]
pub struct PyTake {
    take: MarkerTake,
    /// The C3D file it was read from, whose parameters a C3D write keeps.
    source: Option<C3dSource>,
}

#[pymethods]
impl PyTake {
    /// Reads a take: C3D, TRC or points.csv (at `rate_hz`), as the CLI's take commands do
    /// (a `*.fills.csv` beside it restores each filled sample's method).
    #[staticmethod]
    #[pyo3(signature = (path, *, rate_hz=120.0))]
    fn load(py: Python<'_>, path: PathBuf, rate_hz: f64) -> PyResult<Self> {
        let (take, source) = py
            .detach(|| cli_track::load_take_at(&path, rate_hz))
            .map_err(|e| py_err(&e))?;
        Ok(Self { take, source })
    }

    /// Reads a C3D file (see `load`).
    #[staticmethod]
    fn from_c3d(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        if !path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("c3d"))
        {
            return Err(fail(format!("{}: not a .c3d file", path.display())));
        }
        Self::load(py, path, 120.0)
    }

    /// A take from arrays: `names` (m), `positions` (frames, m, 3) metres with NaN for
    /// missing samples, measured.
    #[staticmethod]
    #[pyo3(signature = (names, positions, *, rate_hz, first_frame=0))]
    fn from_arrays(
        names: Vec<String>,
        positions: PyReadonlyArray3<'_, f64>,
        rate_hz: f64,
        first_frame: u32,
    ) -> PyResult<Self> {
        let shape = positions.shape();
        if shape[1] != names.len() || shape[2] != 3 {
            return Err(fail(format!(
                "from_arrays: positions has shape {shape:?}, expected (frames, {}, 3)",
                names.len()
            )));
        }
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(fail(format!(
                "from_arrays: rate_hz must be positive, got {rate_hz}"
            )));
        }
        let frames = shape[0];
        let p = contiguous(&positions);
        let mut take = MarkerTake::new(names, frames, rate_hz);
        take.first_frame = first_frame;
        let m = take.markers();
        for f in 0..frames {
            for k in 0..m {
                let i = (f * m + k) * 3;
                let x = DVec3::new(p[i], p[i + 1], p[i + 2]);
                if x.is_finite() {
                    take.set(k, f, x, Provenance::MEASURED_UNKNOWN);
                }
            }
        }
        Ok(Self { take, source: None })
    }

    /// Writes the take (C3D, TRC or points.csv by extension; a temporary name, then renamed),
    /// keeping every parameter of the C3D it was read from, and its fill table beside it.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| cli_track::save_take(&path, &self.take, self.source.as_ref()))
            .map_err(|e| py_err(&e))
    }

    /// Writes the take as C3D (see `save`).
    fn to_c3d(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        if !path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("c3d"))
        {
            return Err(fail(format!("{}: not a .c3d file", path.display())));
        }
        self.save(py, path)
    }

    /// Marker names; unnamed trajectories are `*N`.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.take.names.clone()
    }

    /// Frame rate, Hz.
    #[getter]
    fn rate_hz(&self) -> f64 {
        self.take.rate_hz
    }

    /// Frame number of the first frame.
    #[getter]
    fn first_frame(&self) -> u32 {
        self.take.first_frame
    }

    /// Number of frames.
    #[getter]
    fn frames(&self) -> usize {
        self.take.frames
    }

    /// Positions (frames, markers, 3), metres; NaN where a sample is missing.
    #[getter]
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let (f, m) = (self.take.frames, self.take.markers());
        let mut out = vec![f64::NAN; f * m * 3];
        for k in 0..m {
            for (i, p) in self.take.trajectory(k).iter().enumerate() {
                if let Some(p) = p {
                    out[(i * m + k) * 3..(i * m + k) * 3 + 3].copy_from_slice(&p.to_array());
                }
            }
        }
        out.into_pyarray(py).reshape([f, m, 3])
    }

    /// Which samples were made by a gap fill (frames, markers).
    #[getter]
    fn filled<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        self.provenance_mask(py, |p| matches!(p, Provenance::Filled(_)))
    }

    /// Which samples were measured by cameras (frames, markers).
    #[getter]
    fn measured<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        self.provenance_mask(py, Provenance::is_measured)
    }

    /// Mean reprojection residual of each measured sample, pixels (frames, markers); NaN
    /// where unknown or not measured.
    #[getter]
    fn residual_px<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (f, m) = (self.take.frames, self.take.markers());
        let mut out = vec![f64::NAN; f * m];
        for k in 0..m {
            for (i, p) in self.take.trajectory_provenance(k).iter().enumerate() {
                if let Provenance::Measured {
                    residual_px: Some(r),
                    ..
                } = p
                {
                    out[i * m + k] = f64::from(*r);
                }
            }
        }
        out.into_pyarray(py).reshape([f, m])
    }

    fn __repr__(&self) -> String {
        format!(
            "Take({} markers, {} frames at {} Hz)",
            self.take.markers(),
            self.take.frames,
            self.take.rate_hz
        )
    }
}

impl PyTake {
    fn provenance_mask<'py>(
        &self,
        py: Python<'py>,
        f: impl Fn(Provenance) -> bool,
    ) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let (n, m) = (self.take.frames, self.take.markers());
        let mut out = vec![false; n * m];
        for k in 0..m {
            for (i, p) in self.take.trajectory_provenance(k).iter().enumerate() {
                out[i * m + k] = f(*p);
            }
        }
        out.into_pyarray(py).reshape([n, m])
    }
}

/// Reconstructs a centroid take (.cst) with `rig`, as `capture-solver reconstruct` does:
/// labelled or unlabelled by the settings' `mode`; `settings_json` holds `[reconstruct]`
/// fields. Returns the take (anonymous points in slots `*0`, `*1`, … in unlabelled mode)
/// and σ in pixels (given or estimated).
#[pyfunction]
#[pyo3(signature = (rig, centroids, settings_json=None, threads=None))]
fn reconstruct(
    py: Python<'_>,
    rig: &PyRig,
    centroids: PathBuf,
    settings_json: Option<&str>,
    threads: Option<usize>,
) -> PyResult<(PyTake, f64)> {
    let args: ReconstructArgs = settings(settings_json, "reconstruct")?;
    let rig_path = PathBuf::from(&rig.source);
    let (take, sigma) = py
        .detach(|| {
            in_pool(threads, || -> anyhow::Result<(MarkerTake, f64)> {
                let (info, points, report, mode) = capture_solver::cli::reconstruct_points(
                    &rig.rig, &rig_path, &centroids, &args,
                )?;
                let names = match mode {
                    capture_solver::reconstruct::pipeline::Mode::Labelled => info.labels.clone(),
                    capture_solver::reconstruct::pipeline::Mode::Unlabelled => Vec::new(),
                };
                let take = capture_solver::track::cloud::take_from_point_frames(
                    &points,
                    names,
                    info.rate_hz,
                );
                Ok((take, report.sigma_px))
            })
        })?
        .map_err(|e| py_err(&e))?;
    Ok((PyTake { take, source: None }, sigma))
}

/// Labels a take with a labelling model (model.json) or the subject's skeleton, as
/// `capture-solver label` does; `label_json` and `track_json` hold `[label]` and `[track]`
/// fields. Returns the labelled take.
#[pyfunction]
#[pyo3(signature = (take, *, model=None, skeleton=None, label_json=None, track_json=None))]
fn label(
    py: Python<'_>,
    take: &PyTake,
    model: Option<PathBuf>,
    skeleton: Option<PathBuf>,
    label_json: Option<&str>,
    track_json: Option<&str>,
) -> PyResult<PyTake> {
    let label: LabelArgs = settings(label_json, "label")?;
    let track: TrackArgs = settings(track_json, "track")?;
    let out = py
        .detach(|| -> anyhow::Result<MarkerTake> {
            label.validate()?;
            let link = track.config()?;
            match (model, skeleton) {
                (Some(m), _) => Ok(cli_track::relabel_with_fits(
                    &take.take,
                    &cli_track::load_model(&m)?,
                    &label,
                    &link,
                    &std::cell::RefCell::default(),
                )?
                .0),
                (None, Some(s)) => cli_track::relabel_with_skeleton(
                    &take.take,
                    &cli_track::load_skeleton(&s)?,
                    &label,
                    &link,
                ),
                (None, None) => anyhow::bail!("label needs --model or --skeleton"),
            }
        })
        .map_err(|e| py_err(&e))?;
    Ok(PyTake {
        take: out,
        source: take.source.clone(),
    })
}

/// Fills a take's gaps as `capture-solver fill` does (with `skeleton`, the skeleton fill is
/// offered too); `fill_json` holds `[fill]` fields. Returns the filled take and the number of
/// samples filled.
#[pyfunction]
#[pyo3(signature = (take, *, skeleton=None, fill_json=None))]
fn fill(
    py: Python<'_>,
    take: &PyTake,
    skeleton: Option<PathBuf>,
    fill_json: Option<&str>,
) -> PyResult<(PyTake, usize)> {
    let args: FillArgs = settings(fill_json, "fill")?;
    let (t, filled) = py
        .detach(|| -> anyhow::Result<(MarkerTake, usize)> {
            let config = args.config()?;
            let sk = skeleton
                .as_deref()
                .map(cli_track::load_skeleton)
                .transpose()?;
            let mut t = take.take.clone();
            let r = cli_track::fill_take(&mut t, &config, sk.as_ref())?;
            Ok((t, r.samples_filled.iter().sum()))
        })
        .map_err(|e| py_err(&e))?;
    Ok((
        PyTake {
            take: t,
            source: take.source.clone(),
        },
        filled,
    ))
}

/// A solved take: joint coordinates and marker errors per frame.
#[pyclass(module = "capture_solver._native", name = "Solution", frozen, get_all)]
pub struct PySolution {
    /// Joint coordinates (frames, dof): radians for rotations, metres for translations.
    coordinates: Py<PyArray2<f64>>,
    /// Coordinate names, in column order.
    coordinate_names: Vec<String>,
    /// RMS marker residual of each frame, metres (NaN: frame not solved).
    marker_rms_m: Py<PyArray1<f64>>,
    /// Largest marker residual of each frame, metres (NaN: frame not solved).
    marker_max_m: Py<PyArray1<f64>>,
    /// Markers used in each frame.
    markers_used: Py<PyArray1<u64>>,
    /// Marker RMS over the take, millimetres (report.json's `ik.marker_rms_mm`).
    rms_mm: Option<f64>,
    /// Largest marker residual over the take, millimetres.
    max_mm: Option<f64>,
    /// Warnings, as the CLI prints them.
    warnings: Vec<String>,
    /// Files written (solved.bvh, solved.glb, ik_frames.csv, …).
    written: Vec<String>,
}

/// Solves the skeleton (skeleton.json) on a labelled take as `capture-solver solve` does and
/// writes its outputs into `out`; `ik_json` holds `[solve.ik]` fields.
#[pyfunction]
#[pyo3(signature = (take, skeleton, out, *, calibrate_frames=None, ik_json=None, threads=None))]
fn solve(
    py: Python<'_>,
    take: &PyTake,
    skeleton: PathBuf,
    out: PathBuf,
    calibrate_frames: Option<usize>,
    ik_json: Option<&str>,
    threads: Option<usize>,
) -> PyResult<PySolution> {
    let ik: capture_solver::cli::solve::IkArgs = settings(ik_json, "solve.ik")?;
    let (summary, solved, sk) = py
        .detach(|| -> anyhow::Result<_> {
            let sk = cli_track::load_skeleton(&skeleton)?;
            let options = capture_solver::cli::solve::SolveOptions {
                marker_map: None,
                keep_prefixes: false,
                calibrate_frames,
                calibration: capture_solver::skeleton::calibrate::CalibrationConfig::default(),
                ik: ik.config(),
                threads,
                glb_markers: false,
            };
            capture_solver::cli::solve::solve_take_with_solution(
                &take.take, sk, &options, &out, "take",
            )
        })
        .map_err(|e| py_err(&e))?;
    let frames = solved.frame_count();
    let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
    let rms: Vec<f64> = solved.reports.iter().map(|r| nan(r.rms_m)).collect();
    let max: Vec<f64> = solved.reports.iter().map(|r| nan(r.max_m)).collect();
    let used: Vec<u64> = solved
        .reports
        .iter()
        .map(|r| r.markers_used as u64)
        .collect();
    let dof = solved.dof_count;
    Ok(PySolution {
        coordinates: solved
            .coordinates
            .into_pyarray(py)
            .reshape([frames, dof])?
            .unbind(),
        coordinate_names: sk.dof_names(),
        marker_rms_m: rms.into_pyarray(py).unbind(),
        marker_max_m: max.into_pyarray(py).unbind(),
        markers_used: used.into_pyarray(py).unbind(),
        rms_mm: summary.marker_rms_mm,
        max_mm: summary.marker_max_mm,
        warnings: summary.warnings,
        written: summary
            .written
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
    })
}

/// Runs `capture-solver process` on one take: centroids + rig (+ model, skeleton, config)
/// into `out` (cleaned.c3d, the solved skeleton, report.json, report.html), in a pool of
/// `threads` threads (all cores: `None`).
#[pyfunction]
#[pyo3(signature = (centroids, rig, out, *, model=None, skeleton=None, config=None, threads=None))]
fn process(
    py: Python<'_>,
    centroids: PathBuf,
    rig: PathBuf,
    out: PathBuf,
    model: Option<PathBuf>,
    skeleton: Option<PathBuf>,
    config: Option<PathBuf>,
    threads: Option<usize>,
) -> PyResult<()> {
    let args = capture_solver::cli::process::ProcessArgs {
        print_config: false,
        centroids: Some(centroids),
        rig: Some(rig),
        model,
        skeleton,
        config,
        out: Some(out),
    };
    py.detach(|| in_pool(threads, || capture_solver::cli::process::run(&args)))?
        .map_err(|e| py_err(&e))
}

/// The default `process.toml`, every field documented (`capture-solver process
/// --print-config`).
#[pyfunction]
fn default_config() -> String {
    capture_solver::cli::process::default_config_text()
}

/// The extension module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add(
        "CaptureSolverError",
        m.py().get_type::<CaptureSolverError>(),
    )?;
    m.add_class::<PyRig>()?;
    m.add_class::<PyTake>()?;
    m.add_class::<PySolution>()?;
    m.add_function(wrap_pyfunction!(triangulate, m)?)?;
    m.add_function(wrap_pyfunction!(crlb, m)?)?;
    m.add_function(wrap_pyfunction!(reconstruct, m)?)?;
    m.add_function(wrap_pyfunction!(label, m)?)?;
    m.add_function(wrap_pyfunction!(fill, m)?)?;
    m.add_function(wrap_pyfunction!(solve, m)?)?;
    m.add_function(wrap_pyfunction!(process, m)?)?;
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
