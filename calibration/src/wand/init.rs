//! Initial extrinsics: pairwise essential matrices chained over a camera graph.
//!
//! For each camera pair with ≥ `MIN_PAIR_FRAMES` shared wand frames, the essential matrix
//! `x_bᵀ E x_a = 0` (normalized coordinates) is estimated by RANSAC over minimal 8-point
//! samples (Sampson error, threshold 2 px), refitted by linear least squares on the inliers
//! and projected onto the essential manifold; of its four decompositions the one with the
//! most points in front of both cameras is kept. The baseline's scale is the wand's length
//! over the median triangulated length. The cameras are then chained over the maximum
//! spanning tree of the pair graph (edge weight: inliers), from the camera with the most
//! wand samples. Cameras outside the root's connected component are not reached.

use glam::{DMat3, DVec2, DVec3};
use nalgebra::{Matrix3, SMatrix, Vector3};
use rayon::prelude::*;

use super::{WandConfig, WandSpec};
use crate::bundle::WandObservation;
use crate::camera::Projector;
use crate::convert;

/// Fewest shared wand frames for a pair's relative pose.
pub const MIN_PAIR_FRAMES: usize = 10;
const RANSAC_ITERATIONS: usize = 200;
const RANSAC_THRESHOLD_PX: f64 = 2.0;

/// The result of initialization.
#[derive(Debug, Clone, Default)]
pub struct InitialPoses {
    /// The camera whose frame is the initial world (`None` when no pair could be solved).
    pub root: Option<usize>,
    /// Per camera: `camera_from_world` rotation and translation, for reached cameras.
    pub camera_from_world: Vec<Option<(DMat3, DVec3)>>,
    /// Cameras not reached, with the reason.
    pub unreached: Vec<(usize, String)>,
}

/// A relative pose `p_b = R p_a + t` between two cameras.
#[derive(Debug, Clone, Copy)]
struct Edge {
    a: usize,
    b: usize,
    rotation: DMat3,
    translation: DVec3,
    inliers: usize,
}

/// A small deterministic generator (SplitMix64) for RANSAC samples.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn homog(p: DVec2) -> Vector3<f64> {
    Vector3::new(p.x, p.y, 1.0)
}

/// Linear 8-point estimate from correspondences (least squares, any count ≥ 8), projected
/// onto the essential manifold.
fn essential_linear(pairs: &[(DVec2, DVec2)]) -> Option<Matrix3<f64>> {
    if pairs.len() < 8 {
        return None;
    }
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (a, b) in pairs {
        let (xa, xb) = (homog(*a), homog(*b));
        let mut row = SMatrix::<f64, 9, 1>::zeros();
        for i in 0..3 {
            for j in 0..3 {
                row[i * 3 + j] = xb[i] * xa[j];
            }
        }
        ata += row * row.transpose();
    }
    let eig = ata.symmetric_eigen();
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let e = eig.eigenvectors.column(imin);
    let m = Matrix3::new(e[0], e[1], e[2], e[3], e[4], e[5], e[6], e[7], e[8]);
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let s = nalgebra::Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0));
    Some(u * s * vt)
}

fn sampson(e: &Matrix3<f64>, a: DVec2, b: DVec2) -> f64 {
    let (xa, xb) = (homog(a), homog(b));
    let ea = e * xa;
    let etb = e.transpose() * xb;
    let num = xb.dot(&ea);
    let den = ea[0] * ea[0] + ea[1] * ea[1] + etb[0] * etb[0] + etb[1] * etb[1];
    if den <= 0.0 {
        return f64::INFINITY;
    }
    num * num / den
}

/// Depths `(λa, λb)` of the two-view midpoint triangulation of `λb x_b = R λa x_a + t`.
fn depths(r: &Matrix3<f64>, t: &Vector3<f64>, a: DVec2, b: DVec2) -> Option<(f64, f64)> {
    let ra = r * homog(a);
    let xb = homog(b);
    // [ra, −xb] [λa; λb] = −t, least squares.
    let m00 = ra.dot(&ra);
    let m01 = -ra.dot(&xb);
    let m11 = xb.dot(&xb);
    let r0 = -ra.dot(t);
    let r1 = xb.dot(t);
    let det = m00 * m11 - m01 * m01;
    if det.abs() < 1e-15 {
        return None;
    }
    Some(((m11 * r0 - m01 * r1) / det, (m00 * r1 - m01 * r0) / det))
}

/// Decomposes `E` into the `(R, t̂)` with the most points in front of both cameras.
fn decompose(e: &Matrix3<f64>, pairs: &[(DVec2, DVec2)]) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let svd = e.svd(true, true);
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if vt.determinant() < 0.0 {
        vt = -vt;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let t = u.column(2).into_owned();
    let candidates = [
        (u * w * vt, t),
        (u * w * vt, -t),
        (u * w.transpose() * vt, t),
        (u * w.transpose() * vt, -t),
    ];
    let step = (pairs.len() / 200).max(1);
    candidates
        .into_iter()
        .map(|(r, t)| {
            let front = pairs
                .iter()
                .step_by(step)
                .filter(|(a, b)| {
                    depths(&r, &t, *a, *b).is_some_and(|(la, lb)| la > 0.0 && lb > 0.0)
                })
                .count();
            (front, r, t)
        })
        .max_by_key(|(front, _, _)| *front)
        .map(|(_, r, t)| (r, t))
}

struct PairData {
    corr: Vec<(DVec2, DVec2)>,
    /// Per shared frame, the correspondences of the first and last marker (indices into corr).
    ends: Vec<(usize, usize)>,
}

fn relative_pose(
    a: usize,
    b: usize,
    data: &PairData,
    focal_px: f64,
    spec: &WandSpec,
    seed: u64,
) -> Option<Edge> {
    let corr = &data.corr;
    let n = corr.len();
    let thr = (RANSAC_THRESHOLD_PX / focal_px).powi(2);
    let mut rng =
        SplitMix(seed ^ ((a as u64) << 32 | b as u64).wrapping_mul(0x2545_F491_4F6C_DD1D));
    let mut best: Option<(usize, Matrix3<f64>)> = None;
    for _ in 0..RANSAC_ITERATIONS {
        let mut idx = [0usize; 8];
        for v in &mut idx {
            *v = rng.below(n);
        }
        let sample: Vec<(DVec2, DVec2)> = idx.iter().map(|i| corr[*i]).collect();
        let Some(e) = essential_linear(&sample) else {
            continue;
        };
        let inliers = corr
            .iter()
            .filter(|(x, y)| sampson(&e, *x, *y) < thr)
            .count();
        if best.as_ref().is_none_or(|(k, _)| inliers > *k) {
            best = Some((inliers, e));
        }
    }
    let (_, e) = best?;
    let inl: Vec<(DVec2, DVec2)> = corr
        .iter()
        .copied()
        .filter(|(x, y)| sampson(&e, *x, *y) < thr)
        .collect();
    let e = essential_linear(&inl)?;
    let inl: Vec<(DVec2, DVec2)> = corr
        .iter()
        .copied()
        .filter(|(x, y)| sampson(&e, *x, *y) < thr)
        .collect();
    if inl.len() < 8 || inl.len() * 2 < n {
        return None;
    }
    let (r, t) = decompose(&e, &inl)?;
    // Scale from the wand's length.
    let mut ratios: Vec<f64> = data
        .ends
        .iter()
        .filter_map(|(i0, i1)| {
            let p = |i: usize| -> Option<Vector3<f64>> {
                let (xa, xb) = corr.get(i)?;
                let (la, lb) = depths(&r, &t, *xa, *xb)?;
                (la > 0.0 && lb > 0.0).then(|| homog(*xa) * la)
            };
            let len = (p(*i0)? - p(*i1)?).norm();
            (len > 1e-9).then(|| spec.length_m() / len)
        })
        .collect();
    if ratios.is_empty() {
        return None;
    }
    ratios.sort_by(f64::total_cmp);
    let scale = ratios[ratios.len() / 2];
    Some(Edge {
        a,
        b,
        rotation: convert::dmat3(&r),
        translation: convert::dvec3(&(t * scale)),
        inliers: inl.len(),
    })
}

/// Initial `camera_from_world` of every camera that can be reached (see the module doc).
pub fn initial_poses(
    projectors: &[Projector],
    spec: &WandSpec,
    obs: &[WandObservation],
    points_px: &[DVec2],
    config: &WandConfig,
) -> InitialPoses {
    let n = projectors.len();
    let k = spec.markers_m.len();
    let frames = obs.iter().map(|o| o.frame as usize + 1).max().unwrap_or(0);
    // Normalized marker coordinates per (frame, camera).
    let mut table: Vec<Option<u32>> = vec![None; frames * n];
    for (i, o) in obs.iter().enumerate() {
        if let Some(slot) = table.get_mut(o.frame as usize * n + o.camera as usize) {
            *slot = Some(i as u32);
        }
    }
    let normalized: Vec<Option<DVec2>> = obs
        .iter()
        .flat_map(|o| {
            let p = projectors.get(o.camera as usize);
            (0..k).map(move |m| {
                let px = points_px.get(o.start as usize + m)?;
                p?.undistort(*px)
            })
        })
        .collect();
    let samples: Vec<usize> = (0..n)
        .map(|c| obs.iter().filter(|o| o.camera as usize == c).count())
        .collect();
    let pairs: Vec<(usize, usize)> = (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .collect();
    let edges: Vec<Edge> = pairs
        .par_iter()
        .filter_map(|&(a, b)| {
            let mut data = PairData {
                corr: Vec::new(),
                ends: Vec::new(),
            };
            let mut shared = 0usize;
            for f in 0..frames {
                let (Some(ia), Some(ib)) = (table[f * n + a], table[f * n + b]) else {
                    continue;
                };
                let base = data.corr.len();
                let mut all = true;
                for m in 0..k {
                    match (
                        normalized.get(ia as usize * k + m).copied().flatten(),
                        normalized.get(ib as usize * k + m).copied().flatten(),
                    ) {
                        (Some(x), Some(y)) => data.corr.push((x, y)),
                        _ => all = false,
                    }
                }
                if all {
                    data.ends.push((base, base + k - 1));
                    shared += 1;
                } else {
                    data.corr.truncate(base);
                }
            }
            if shared < MIN_PAIR_FRAMES {
                return None;
            }
            let focal = projectors[a].intrinsics.fx.min(projectors[b].intrinsics.fx);
            relative_pose(a, b, &data, focal, spec, config.seed)
        })
        .collect();

    // Maximum spanning tree (Kruskal, ties broken by camera indices).
    let mut sorted = edges.clone();
    sorted.sort_by(|x, y| {
        y.inliers
            .cmp(&x.inliers)
            .then(x.a.cmp(&y.a))
            .then(x.b.cmp(&y.b))
    });
    let mut parent: Vec<usize> = (0..n).collect();
    let mut tree: Vec<Edge> = Vec::new();
    for e in sorted {
        let (ra, rb) = (find(&mut parent, e.a), find(&mut parent, e.b));
        if ra != rb {
            parent[ra] = rb;
            tree.push(e);
        }
    }
    let mut out = InitialPoses {
        root: None,
        camera_from_world: vec![None; n],
        unreached: Vec::new(),
    };
    if tree.is_empty() {
        for (c, s) in samples.iter().enumerate() {
            out.unreached.push((c, unreached_reason(*s)));
        }
        return out;
    }
    // Root: the camera with most samples in the largest component.
    let comps: Vec<usize> = (0..n).map(|c| find(&mut parent, c)).collect();
    let size = |r: usize| comps.iter().filter(|x| **x == r).count();
    let root = (0..n)
        .filter(|c| tree.iter().any(|e| e.a == *c || e.b == *c))
        .max_by(|x, y| {
            size(comps[*x])
                .cmp(&size(comps[*y]))
                .then(samples[*x].cmp(&samples[*y]))
                .then(y.cmp(x))
        })
        .unwrap_or(0);
    out.root = Some(root);
    out.camera_from_world[root] = Some((DMat3::IDENTITY, DVec3::ZERO));
    let mut frontier = vec![root];
    while let Some(c) = frontier.pop() {
        let Some((rc, tc)) = out.camera_from_world[c] else {
            continue;
        };
        for e in &tree {
            let (other, r, t) = if e.a == c {
                // b_from_world = b_from_a ∘ a_from_world
                (e.b, e.rotation, e.translation)
            } else if e.b == c {
                let rt = e.rotation.transpose();
                (e.a, rt, -(rt * e.translation))
            } else {
                continue;
            };
            if out.camera_from_world[other].is_none() {
                out.camera_from_world[other] = Some((r * rc, r * tc + t));
                frontier.push(other);
            }
        }
    }
    for (c, s) in samples.iter().enumerate() {
        if out.camera_from_world[c].is_none() {
            let reason = if *s == 0 {
                unreached_reason(0)
            } else {
                format!(
                    "not connected: shares fewer than {MIN_PAIR_FRAMES} usable wand frames with \
                     every camera connected to the rest of the rig ({s} samples)"
                )
            };
            out.unreached.push((c, reason));
        }
    }
    out
}

/// Union-find root with path halving.
fn find(p: &mut [usize], mut x: usize) -> usize {
    while p[x] != x {
        p[x] = p[p[x]];
        x = p[x];
    }
    x
}

fn unreached_reason(samples: usize) -> String {
    if samples == 0 {
        "no wand samples: the wand was never identified in this camera".into()
    } else {
        format!("no relative pose to any other camera ({samples} wand samples)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn essential_matrix_recovers_relative_pose() {
        let r = DMat3::from_rotation_y(0.4) * DMat3::from_rotation_x(0.1);
        let t = DVec3::new(-1.0, 0.1, 0.3);
        let mut pairs = Vec::new();
        for i in 0..50 {
            let f = i as f64;
            let p = DVec3::new(
                (f * 0.7).sin(),
                (f * 1.3).cos() * 0.5,
                4.0 + (f * 0.37).sin(),
            );
            let q = r * p + t;
            pairs.push((p.truncate() / p.z, q.truncate() / q.z));
        }
        let e = essential_linear(&pairs).unwrap();
        let (re, te) = decompose(&e, &pairs).unwrap();
        let re = convert::dmat3(&re);
        let te = convert::dvec3(&te);
        assert!(
            (re - r).abs_diff_eq(DMat3::ZERO, 1e-9)
                || (re - r).to_cols_array().iter().all(|x| x.abs() < 1e-9)
        );
        assert!(
            (te - t.normalize()).length() < 1e-9,
            "{te} vs {}",
            t.normalize()
        );
    }
}
