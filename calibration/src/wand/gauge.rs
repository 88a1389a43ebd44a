//! The world frame of a calibrated rig: from an L-frame, a floor plane, or (approximately)
//! the cameras' image-up directions.
//!
//! **L-frame**: four markers at known world positions, three of them on a line (the long
//! arm, with an off-centre middle marker so its ends can be told apart). In every camera the
//! long arm is identified like a 3-marker wand and averaged over the (static) take; the
//! fourth marker is the static blob whose triangulation is at the spec's distances from the
//! arm's ends. The rigid transform `world_from_ba` minimises `Σ ‖R q_k + t − p_k‖²` (Kabsch)
//! between the triangulated `q_k` and the spec's `p_k`; no scale (the wand fixed it), so the
//! L-frame's measured size is a check of the scale: a long arm `k` times its spec means a
//! wand `1/k` times its spec (measured against the L-frame), reported as such before the
//! fourth marker is searched (at the spec's distances, which a wrong scale defeats).
//!
//! **Floor**: the wand lying on the floor (≥ 2 placements that are not parallel span the
//! plane): a plane fitted to all its triangulated markers, lowered by `floor_height_m`,
//! normal towards the cameras is +Z; origin below the first frame's first marker, +X along
//! the first frame's wand. With one placement only, Z is the cameras' mean image-up
//! direction made perpendicular to the wand.

use glam::{DMat3, DQuat, DVec2, DVec3};
use nalgebra::Matrix3;

use super::identify::{identify_wand, normalize, spec_ratios, Outcome};
use super::{BlobFrame, WandConfig, WandSpec};
use crate::bundle::{WandObservation, WandPose};
use crate::camera::{Projector, RigidTransform};
use crate::convert;
use crate::triangulate::triangulate;

/// An L-frame spec: the long arm's three markers (corner first) and the fourth marker.
#[derive(Debug, Clone, PartialEq)]
pub struct LFrame {
    /// Long-arm markers in world, corner first.
    pub arm_m: [DVec3; 3],
    /// The off-arm marker in world.
    pub short_m: DVec3,
    /// Positions along the long arm from the corner, metres.
    pub arm_positions_m: [f64; 3],
}

impl LFrame {
    /// Reads the four marker positions of a spec.
    pub fn from_spec(points: &[[f64; 3]]) -> Result<Self, String> {
        if points.len() != 4 {
            return Err(format!("needs 4 markers, has {}", points.len()));
        }
        let p: Vec<DVec3> = points.iter().map(|q| DVec3::from_array(*q)).collect();
        if p.iter().any(|q| !q.is_finite()) {
            return Err("must be finite".into());
        }
        let mut found = None;
        for off in 0..4 {
            let arm: Vec<DVec3> = (0..4).filter(|i| *i != off).map(|i| p[i]).collect();
            let dir = (arm[2] - arm[0]).try_normalize();
            let Some(dir) = dir else { continue };
            let dist = (arm[1] - arm[0]).cross(dir).length();
            if dist < 1e-3 {
                if found.is_some() {
                    return Err("more than one collinear triple".into());
                }
                found = Some((off, arm));
            }
        }
        let Some((off, mut arm)) = found else {
            return Err("needs three collinear markers (the long arm)".into());
        };
        let short = p[off];
        // Order along the line, then the corner is the end nearest the fourth marker.
        let dir = (arm[2] - arm[0]).normalize();
        let a0 = arm[0];
        arm.sort_by(|a, b| (*a - a0).dot(dir).total_cmp(&(*b - a0).dot(dir)));
        if (arm[2] - short).length() < (arm[0] - short).length() {
            arm.reverse();
        }
        let pos = [0.0, (arm[1] - arm[0]).length(), (arm[2] - arm[0]).length()];
        if pos[1] < 0.01 || pos[2] - pos[1] < 0.01 {
            return Err("long-arm markers closer than 10 mm".into());
        }
        if (pos[1] / pos[2] - 0.5).abs() < 0.1 {
            return Err(format!(
                "the long arm's middle marker must be off-centre (ratio {:.3}, need < 0.4 or > 0.6)",
                pos[1] / pos[2]
            ));
        }
        if (short - arm[0]).cross(dir).length() < 0.05 {
            return Err("the fourth marker must be ≥ 50 mm off the long arm".into());
        }
        Ok(Self {
            arm_m: [arm[0], arm[1], arm[2]],
            short_m: short,
            arm_positions_m: pos,
        })
    }

    /// The four markers, corner first, then the arm, then the off-arm marker.
    pub fn markers(&self) -> [DVec3; 4] {
        [self.arm_m[0], self.arm_m[1], self.arm_m[2], self.short_m]
    }
}

/// The gauge that was applied.
#[derive(Debug, Clone)]
pub struct Gauge {
    /// `lframe`, `floor`, `floor_single_placement` or `approximate`.
    pub kind: String,
    /// The transform from the bundle's frame to the world.
    pub world_from_ba: RigidTransform,
    /// Warnings for the report.
    pub warnings: Vec<String>,
    /// Failures for the report.
    pub failures: Vec<String>,
    /// RMS distance of the L-frame's triangulated markers from its spec after the fit,
    /// metres (L-frame gauge only).
    pub fit_rms_m: Option<f64>,
}

/// Rigid `b_from_a` minimising `Σ ‖R a_k + t − b_k‖²` (Kabsch).
pub fn kabsch(a: &[DVec3], b: &[DVec3]) -> Option<RigidTransform> {
    if a.len() < 3 || a.len() != b.len() {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().copied().sum::<DVec3>() / n;
    let cb = b.iter().copied().sum::<DVec3>() / n;
    let mut h = Matrix3::<f64>::zeros();
    for (p, q) in a.iter().zip(b) {
        h += convert::vector3(*q - cb) * convert::vector3(*p - ca).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = convert::dmat3(&(u * d * vt));
    let q = DQuat::from_mat3(&r).normalize();
    Some(RigidTransform {
        rotation_xyzw: q,
        translation_m: cb - q * ca,
    })
}

fn frame_from_axes(origin: DVec3, x: DVec3, z: DVec3) -> Option<RigidTransform> {
    let z = z.try_normalize()?;
    let x = (x - z * x.dot(z)).try_normalize()?;
    let y = z.cross(x);
    // world_from_ba: rows are the world axes in ba coordinates.
    let r = DMat3::from_cols(x, y, z).transpose();
    let q = DQuat::from_mat3(&r).normalize();
    Some(RigidTransform {
        rotation_xyzw: q,
        translation_m: -(q * origin),
    })
}

fn approximate(
    cameras: &[(usize, Projector)],
    wand: &[Option<WandPose>],
) -> Option<RigidTransform> {
    let up: DVec3 = cameras.iter().map(|(_, p)| -p.rotation.row(1)).sum();
    let x = cameras.first().map(|(_, p)| p.rotation.row(0))?;
    let centres: Vec<DVec3> = wand.iter().flatten().map(|w| w.center_m).collect();
    let origin = centres.iter().copied().sum::<DVec3>() / centres.len().max(1) as f64;
    frame_from_axes(origin, x, up)
}

/// Chooses and computes the gauge (see the module doc).
pub fn world_from_ba(
    cameras: &[(usize, Projector)],
    spec: &WandSpec,
    lframe: Option<&[BlobFrame]>,
    floor: Option<&[BlobFrame]>,
    wand: &[Option<WandPose>],
    config: &WandConfig,
) -> Gauge {
    let mut g = Gauge {
        kind: "approximate".into(),
        world_from_ba: approximate(cameras, wand).unwrap_or(RigidTransform::IDENTITY),
        warnings: Vec::new(),
        failures: Vec::new(),
        fit_rms_m: None,
    };
    if let Some(frames) = lframe {
        match (&spec.lframe_markers_m, frames.is_empty()) {
            (None, _) => g
                .failures
                .push("an L-frame take was given but the wand spec has no lframe_markers_m".into()),
            (Some(_), true) => g.failures.push("the L-frame take has no frames".into()),
            (Some(points), false) => match LFrame::from_spec(points)
                .map_err(|e| format!("L-frame spec: {e}"))
                .and_then(|l| lframe_gauge(cameras, &l, spec, frames, config))
            {
                Ok((t, warnings, rms)) => {
                    g.kind = "lframe".into();
                    g.fit_rms_m = Some(rms);
                    g.world_from_ba = t;
                    g.warnings.extend(warnings);
                    return g;
                }
                Err(e) => g.failures.push(e),
            },
        }
    }
    if let Some(frames) = floor {
        match floor_gauge(cameras, spec, frames, config) {
            Ok((t, kind, warnings)) => {
                g.kind = kind;
                g.world_from_ba = t;
                g.warnings.extend(warnings);
                return g;
            }
            Err(e) => g.failures.push(e),
        }
    }
    if lframe.is_none() && floor.is_none() {
        g.warnings.push(
            "no L-frame or floor take: the axes are approximate (Z from the cameras' image-up \
             directions, origin at the centre of the wave)"
                .into(),
        );
    }
    g
}

/// The L-frame gauge; the wand spec's length set the bundle's scale: an L-frame that
/// measures `k` times its spec means a wand `1/k` times its spec.
fn lframe_gauge(
    cameras: &[(usize, Projector)],
    l: &LFrame,
    spec: &WandSpec,
    frames: &[BlobFrame],
    config: &WandConfig,
) -> Result<(RigidTransform, Vec<String>, f64), String> {
    let ratios = spec_ratios(&l.arm_positions_m);
    // Per camera: mean arm positions and static candidate blobs for the fourth marker.
    let mut arm_views: [Vec<(Projector, DVec2)>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    let mut candidates: Vec<(Projector, Vec<DVec2>)> = Vec::new();
    for (c, p) in cameras {
        let mut sums = [DVec2::ZERO; 3];
        let mut found = 0usize;
        let mut others: Vec<Vec<DVec2>> = Vec::new();
        for f in frames {
            let blobs = f.camera(*c);
            if let Outcome::Found(set) =
                identify_wand(&normalize(p, blobs), p.intrinsics.fx, &ratios, config)
            {
                for (s, i) in sums.iter_mut().zip(&set) {
                    *s += blobs.get(*i).copied().unwrap_or_default();
                }
                found += 1;
                others.push(
                    blobs
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| !set.contains(i))
                        .map(|(_, b)| *b)
                        .collect(),
                );
            }
        }
        if found < 3 || found * 2 < frames.len() {
            continue;
        }
        for (v, s) in arm_views.iter_mut().zip(sums) {
            v.push((*p, s / found as f64));
        }
        // Static blobs: present (within 1.5 px) in ≥ 60 % of the frames.
        let mut stat: Vec<DVec2> = Vec::new();
        for seed in others.iter().flatten() {
            if stat.iter().any(|s| (*s - *seed).length() < 3.0) {
                continue;
            }
            let near: Vec<DVec2> = others
                .iter()
                .filter_map(|o| o.iter().find(|b| (**b - *seed).length() < 1.5).copied())
                .collect();
            if near.len() * 10 >= others.len() * 6 {
                stat.push(near.iter().copied().sum::<DVec2>() / near.len() as f64);
            }
        }
        candidates.push((*p, stat));
    }
    if arm_views[0].len() < 2 {
        return Err(format!(
            "L-frame: its long arm was identified in {} camera(s); 2 are needed",
            arm_views[0].len()
        ));
    }
    let arm: Vec<DVec3> = arm_views
        .iter()
        .map(|v| triangulate(v))
        .collect::<Option<_>>()
        .ok_or("L-frame: the long arm could not be triangulated")?;
    // The scale first: the fourth marker is searched at the spec's distances, which a
    // wand spec of the wrong length makes fail, blaming the L-frame for the wand.
    let spec_len = l.arm_positions_m[2];
    let len = (arm[2] - arm[0]).length();
    let ratio = len / spec_len;
    if (ratio - 1.0).abs() > 0.005 {
        let wand_length_m = spec.length_m();
        let name = spec.name();
        return Err(format!(
            "scale off: the wand's measured length is {:.3}× its spec ({:.1} mm in {name}, \
             {:.1} mm measured against the L-frame, whose long arm measures {:.1} mm where \
             lframe_markers_m says {:.1} mm): check markers_m in {name} (or, if the wand is \
             right, its lframe_markers_m)",
            1.0 / ratio,
            wand_length_m * 1e3,
            wand_length_m / ratio * 1e3,
            len * 1e3,
            spec_len * 1e3,
        ));
    }
    let d_corner = (l.short_m - l.arm_m[0]).length();
    let d_end = (l.short_m - l.arm_m[2]).length();
    let mut best: Option<(usize, DVec3)> = None;
    for (ia, (pa, ca)) in candidates.iter().enumerate() {
        for (pb, cb) in candidates.iter().skip(ia + 1) {
            for xa in ca {
                for xb in cb {
                    let Some(x) = triangulate(&[(*pa, *xa), (*pb, *xb)]) else {
                        continue;
                    };
                    if ((x - arm[0]).length() - d_corner).abs() > 0.01
                        || ((x - arm[2]).length() - d_end).abs() > 0.01
                    {
                        continue;
                    }
                    let support = candidates
                        .iter()
                        .filter(|(p, c)| {
                            p.project(x)
                                .is_some_and(|px| c.iter().any(|b| (*b - px).length() < 3.0))
                        })
                        .count();
                    if best.is_none_or(|(s, _)| support > s) {
                        best = Some((support, x));
                    }
                }
            }
        }
    }
    let (_, guess) = best.ok_or("L-frame: its fourth marker was not found in 2 cameras")?;
    let views: Vec<(Projector, DVec2)> = candidates
        .iter()
        .filter_map(|(p, c)| {
            let px = p.project(guess)?;
            c.iter()
                .find(|b| (**b - px).length() < 3.0)
                .map(|b| (*p, *b))
        })
        .collect();
    let short = triangulate(&views).unwrap_or(guess);
    let measured = [arm[0], arm[1], arm[2], short];
    let spec_points = l.markers();
    let t = kabsch(&measured, &spec_points).ok_or("L-frame: degenerate marker positions")?;
    let mut warnings = Vec::new();
    let rms = (measured
        .iter()
        .zip(&spec_points)
        .map(|(q, p)| (t.transform_point(*q) - *p).length_squared())
        .sum::<f64>()
        / 4.0)
        .sqrt();
    if rms > 0.003 {
        warnings.push(format!(
            "the L-frame's markers fit its spec to {:.2} mm RMS only",
            rms * 1e3
        ));
    }
    Ok((t, warnings, rms))
}

fn floor_gauge(
    cameras: &[(usize, Projector)],
    spec: &WandSpec,
    frames: &[BlobFrame],
    config: &WandConfig,
) -> Result<(RigidTransform, String, Vec<String>), String> {
    let ratios = spec_ratios(&spec.markers_m);
    let k = ratios.len();
    let mut per_frame: Vec<Vec<DVec3>> = Vec::new();
    for f in frames {
        let mut views: Vec<Vec<(Projector, DVec2)>> = vec![Vec::new(); k];
        for (c, p) in cameras {
            let blobs = f.camera(*c);
            if let Outcome::Found(set) =
                identify_wand(&normalize(p, blobs), p.intrinsics.fx, &ratios, config)
            {
                for (v, i) in views.iter_mut().zip(&set) {
                    if let Some(b) = blobs.get(*i) {
                        v.push((*p, *b));
                    }
                }
            }
        }
        if let Some(pts) = views
            .iter()
            .map(|v| triangulate(v))
            .collect::<Option<Vec<_>>>()
        {
            per_frame.push(pts);
        }
    }
    if per_frame.is_empty() {
        return Err("floor take: the wand was not triangulated in any frame".into());
    }
    let all: Vec<DVec3> = per_frame.iter().flatten().copied().collect();
    let centroid = all.iter().copied().sum::<DVec3>() / all.len() as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for p in &all {
        let v = convert::vector3(*p - centroid);
        cov += v * v.transpose();
    }
    let cov = cov / all.len() as f64;
    let eig = cov.symmetric_eigen();
    let mut order: Vec<usize> = (0..3).collect();
    order.sort_by(|a, b| eig.eigenvalues[*a].total_cmp(&eig.eigenvalues[*b]));
    let normal = convert::dvec3(&eig.eigenvectors.column(order[0]).into_owned());
    let second = eig.eigenvalues[order[1]].max(0.0).sqrt();
    let cam_mean = cameras
        .iter()
        .map(|(_, p)| p.center_in_world())
        .sum::<DVec3>()
        / cameras.len().max(1) as f64;
    let first = &per_frame[0];
    let x_dir = first[k - 1] - first[0];
    let mut warnings = Vec::new();
    let (z, kind) = if second < 0.05 {
        // One placement: the plane is not determined; use image-up, made ⟂ to the wand.
        let up: DVec3 = cameras.iter().map(|(_, p)| -p.rotation.row(1)).sum();
        let w = x_dir.normalize_or_zero();
        warnings.push(
            "floor take: the wand lay in one place only, so the floor's tilt about the wand \
             is taken from the cameras' image-up directions"
                .into(),
        );
        (up - w * up.dot(w), "floor_single_placement".to_owned())
    } else {
        let n = if normal.dot(cam_mean - centroid) < 0.0 {
            -normal
        } else {
            normal
        };
        (n, "floor".to_owned())
    };
    let z = z.try_normalize().ok_or("floor take: degenerate")?;
    let plane_point = centroid - z * spec.floor_height_m;
    let origin = first[0] - z * (first[0] - plane_point).dot(z);
    let t = frame_from_axes(origin, x_dir, z).ok_or("floor take: degenerate wand direction")?;
    Ok((t, kind, warnings))
}

/// Index ranges of the observations of each frame seen by ≥ 2 cameras (`obs` sorted by
/// frame).
pub fn multi_view_frames(obs: &[WandObservation]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < obs.len() {
        let mut j = i;
        while j < obs.len() && obs[j].frame == obs[i].frame {
            j += 1;
        }
        if j - i >= 2 {
            out.push(i..j);
        }
        i = j;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kabsch_recovers_a_rigid_transform() {
        let t = RigidTransform {
            rotation_xyzw: DQuat::from_euler(glam::EulerRot::XYZ, 0.3, -0.2, 1.1),
            translation_m: DVec3::new(1.0, -2.0, 0.5),
        };
        let a = [
            DVec3::ZERO,
            DVec3::X,
            DVec3::new(0.0, 0.7, 0.2),
            DVec3::new(0.3, 0.1, -0.4),
        ];
        let b: Vec<DVec3> = a.iter().map(|p| t.transform_point(*p)).collect();
        let k = kabsch(&a, &b).unwrap();
        for p in a {
            assert!((k.transform_point(p) - t.transform_point(p)).length() < 1e-12);
        }
    }

    #[test]
    fn lframe_spec_finds_its_long_arm() {
        let l = LFrame::from_spec(&[
            [0.0, 0.4, 0.0],
            [0.6, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.2, 0.0, 0.0],
        ])
        .unwrap();
        assert_eq!(l.arm_m[0], DVec3::ZERO);
        assert_eq!(l.short_m, DVec3::new(0.0, 0.4, 0.0));
        assert!((l.arm_positions_m[1] - 0.2).abs() < 1e-12);
        assert!(
            LFrame::from_spec(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
                .is_err()
        );
    }
}
