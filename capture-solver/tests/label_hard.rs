//! The synthetic hard suite of labelling: real CMU motion (`../shared/data/cmu-bvh`,
//! 131_01 "start walk stop") on two subjects who walk towards each other and pass with their
//! roots 0.3 m apart, at 50, 120 and 240 Hz, with 0.5 mm jitter, 10 % ghost points (half of
//! them still reflections lasting up to half a second), 30 % of the markers given one gap of
//! 0.05–0.5 s, every frame's points shuffled into anonymous `*i` columns, labelled from
//! scratch exactly as `capture-solver label --from-scratch` does
//! ([`capture_solver::cli::track::relabel`]) with a model of both subjects trained on
//! another take (131_02, the same body walking).
//!
//! `cargo test --release -p capture-solver --test label_hard -- --nocapture` prints, per rate,
//! the samples named right and wrong, the unnamed, and the identity switches (a true
//! marker's name changing between two of its named samples). The targets are
//! ≥ 99.9 % right, ≤ 0.05 % wrong and no identity switch; the test guards the figures
//! measured when it was written (see the assertions) and prints how far they are.
// Helpers outside #[test] fns build fixtures; a failure there is a broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::cell::RefCell;
use std::collections::HashMap;

use capture_solver::cli::stages::LabelArgs;
use capture_solver::cli::track::relabel;
use capture_solver::io::bvh::read_bvh;
use capture_solver::synthetic::body::Motion;
use capture_solver::synthetic::markers::plug_in_gait;
use capture_solver::track::label::LabelModel;
use capture_solver::track::link::LinkConfig;
use capture_solver::track::take::{MarkerTake, Provenance};
use glam::DVec3;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::Distribution;

fn cmu(name: &str) -> Motion {
    let path = std::path::Path::new(common::SHARED)
        .join("cmu-bvh")
        .join(name);
    let bvh = read_bvh(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    capture_solver::io::bvh::motion_from_bvh(&bvh, 0.056_444, 0, usize::MAX, true)
        .expect("converts")
}

/// Both subjects' true markers at `rate_hz` (linearly resampled from the BVH's frames):
/// subject `A` walks the motion, subject `B` walks it turned half a turn about a vertical
/// axis through a point 0.15 m beside the middle of A's path, so that the two pass each other
/// with their roots 0.3 m apart, and 8 % larger (every marker scaled about the point on the
/// floor below the root: another person, whose distances differ). Names are `A:…` and
/// `B:…`; 0.5 mm jitter.
fn two_walkers(motion: &Motion, rate_hz: f64, seed: u64) -> MarkerTake {
    let markers = plug_in_gait(motion).expect("places");
    let n = motion.frame_count();
    // True marker positions at the BVH's frames.
    let at: Vec<Vec<DVec3>> = (0..n)
        .map(|f| {
            let w = motion.world_from_joints(f);
            markers
                .iter()
                .map(|m| w[m.joint].transform_point3(m.joint_from_marker_m))
                .collect()
        })
        .collect();
    let root = &motion.root_translation_m;
    let (first, last) = (root[0], root[n - 1]);
    let mid = 0.5 * (first + last);
    let along = (last - first).with_z(0.0).normalize_or(DVec3::X);
    let side = DVec3::Z.cross(along);
    let centre = (mid + 0.15 * side).with_z(0.0);
    let turn = |p: DVec3| DVec3::new(2.0 * centre.x - p.x, 2.0 * centre.y - p.y, p.z);
    let duration = (n - 1) as f64 / motion.rate_hz;
    let frames = (duration * rate_hz).floor() as usize + 1;
    let names: Vec<String> = ["A", "B"]
        .iter()
        .flat_map(|s| markers.iter().map(move |m| format!("{s}:{}", m.name)))
        .collect();
    let mut t = MarkerTake::new(names, frames, rate_hz);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let jitter = rand_distr::Normal::new(0.0, 0.5e-3).expect("normal");
    for f in 0..frames {
        let x = f as f64 / rate_hz * motion.rate_hz;
        let i = (x.floor() as usize).min(n - 1);
        let j = (i + 1).min(n - 1);
        let a = x - i as f64;
        let r = root[i].lerp(root[j], a).with_z(0.0);
        for (k, (&pi, &pj)) in at[i].iter().zip(&at[j]).enumerate() {
            let p = pi.lerp(pj, a);
            let big = r + 1.08 * (p - r);
            for (s, q) in [p, turn(big)].into_iter().enumerate() {
                let e = DVec3::new(
                    jitter.sample(&mut rng),
                    jitter.sample(&mut rng),
                    jitter.sample(&mut rng),
                );
                t.set(
                    s * markers.len() + k,
                    f,
                    q + e,
                    Provenance::MEASURED_UNKNOWN,
                );
            }
        }
    }
    t
}

/// The take as a system without labels would give it: 30 % of the markers lose one
/// stretch of 0.05–0.5 s (after the first second), ghosts are added until they are 10 % of
/// the points (half single-frame, half still runs of up to 0.5 s), and each frame's points
/// are shuffled into `*i` columns. Returns the input and the truth with the gaps cut.
fn perturbed(truth: &MarkerTake, seed: u64) -> (MarkerTake, MarkerTake) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut cut = truth.clone();
    let rate = truth.rate_hz;
    let m = truth.markers();
    let mut order: Vec<usize> = (0..m).collect();
    order.shuffle(&mut rng);
    for &k in order.iter().take((0.3 * m as f64).round() as usize) {
        let len = ((rng.gen_range(0.05..0.5) * rate).round() as usize).max(1);
        let start = rng.gen_range(rate.round() as usize..truth.frames.saturating_sub(len).max(2));
        for f in start..(start + len).min(truth.frames) {
            cut.clear(k, f);
        }
    }
    // Ghosts in the box around the true points, grown by 0.3 m.
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for k in 0..m {
        for p in cut.trajectory(k).iter().flatten() {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
    }
    lo -= DVec3::splat(0.3);
    hi += DVec3::splat(0.3);
    let real = cut.present();
    let want = real / 9; // ghosts / (real + ghosts) = 10 %
    let mut ghosts: Vec<Vec<DVec3>> = vec![Vec::new(); truth.frames];
    let mut added = 0;
    let max_run = (0.5 * rate).round() as usize;
    while added < want {
        let p = DVec3::new(
            rng.gen_range(lo.x..hi.x),
            rng.gen_range(lo.y..hi.y),
            rng.gen_range(lo.z..hi.z),
        );
        let f0 = rng.gen_range(0..truth.frames);
        let run = if rng.gen_bool(0.5) {
            1
        } else {
            rng.gen_range(2..=max_run)
        };
        for g in ghosts.iter_mut().skip(f0).take(run) {
            g.push(p);
            added += 1;
        }
    }
    let slots = (0..truth.frames)
        .map(|f| (0..m).filter(|&k| cut.position(k, f).is_some()).count() + ghosts[f].len())
        .max()
        .unwrap_or(0);
    let names: Vec<String> = (0..slots).map(|i| format!("*{i}")).collect();
    let mut input = MarkerTake::new(names, truth.frames, rate);
    for (f, g) in ghosts.iter().enumerate() {
        let mut pts: Vec<DVec3> = (0..m).filter_map(|k| cut.position(k, f)).collect();
        pts.extend(g);
        pts.shuffle(&mut rng);
        for (i, p) in pts.into_iter().enumerate() {
            input.set(i, f, p, Provenance::MEASURED_UNKNOWN);
        }
    }
    (input, cut)
}

/// Right, wrong and unnamed true samples, and identity switches: a true marker whose name
/// changes between two of its named samples.
fn score(truth: &MarkerTake, labelled: &MarkerTake) -> (usize, usize, usize, usize) {
    let (mut right, mut wrong, mut named, mut switches) = (0, 0, 0, 0);
    let mut last: Vec<Option<usize>> = vec![None; truth.markers()];
    for f in 0..truth.frames {
        let mut at: HashMap<[u64; 3], usize> = HashMap::new();
        for k in 0..truth.markers() {
            if let Some(p) = truth.position(k, f) {
                at.insert(p.to_array().map(f64::to_bits), k);
            }
        }
        for m in 0..labelled.markers() {
            let name = &labelled.names[m];
            if name.starts_with('*') {
                continue;
            }
            let Some(p) = labelled.position(m, f) else {
                continue;
            };
            let Some(&k) = at.get(&p.to_array().map(f64::to_bits)) else {
                continue;
            };
            named += 1;
            if truth.names[k] == *name {
                right += 1;
            } else {
                wrong += 1;
            }
            if last[k].is_some_and(|l| l != m) {
                switches += 1;
            }
            last[k] = Some(m);
        }
    }
    (right, wrong, truth.present() - named, switches)
}

/// Per true marker, the runs of frames where it is present but unnamed (debug output with
/// `LABEL_HARD_DEBUG`).
fn unnamed_runs(truth: &MarkerTake, labelled: &MarkerTake) {
    let mut named: std::collections::HashSet<(usize, [u64; 3])> = std::collections::HashSet::new();
    for m in 0..labelled.markers() {
        if labelled.names[m].starts_with('*') {
            continue;
        }
        for f in 0..labelled.frames {
            if let Some(p) = labelled.position(m, f) {
                named.insert((f, p.to_array().map(f64::to_bits)));
            }
        }
    }
    for k in 0..truth.markers() {
        let mut runs = Vec::new();
        let mut start = None;
        for f in 0..=truth.frames {
            let un = truth
                .position(k, f)
                .is_some_and(|p| !named.contains(&(f, p.to_array().map(f64::to_bits))));
            match (un, start) {
                (true, None) => start = Some(f),
                (false, Some(a)) => {
                    runs.push((a, f));
                    start = None;
                }
                _ => {}
            }
        }
        if !runs.is_empty() {
            println!("  {}: {runs:?}", truth.names[k]);
            // The *N column holding the first unnamed sample: its extent and make-up.
            let (f0, _) = runs[0];
            let p0 = truth
                .position(k, f0)
                .map(|p| p.to_array().map(f64::to_bits));
            for m in 0..labelled.markers() {
                if labelled
                    .position(m, f0)
                    .map(|p| p.to_array().map(f64::to_bits))
                    == p0
                {
                    let present: Vec<usize> = (0..labelled.frames)
                        .filter(|&f| labelled.position(m, f).is_some())
                        .collect();
                    let own = present
                        .iter()
                        .filter(|&&f| {
                            truth.position(k, f).map(|p| p.to_array().map(f64::to_bits))
                                == labelled
                                    .position(m, f)
                                    .map(|p| p.to_array().map(f64::to_bits))
                        })
                        .count();
                    let gap_end = (0..f0).rev().find(|&f| truth.position(k, f).is_none());
                    println!("    in {} : frames {:?}..{:?} ({} samples, {own} of this marker); marker's last missing frame before: {gap_end:?}", labelled.names[m], present.first(), present.last(), present.len());
                }
            }
        }
    }
}

#[test]
fn labels_two_cmu_walkers_crossing_at_three_rates() {
    let walk = cmu("131_01.bvh");
    let other = cmu("131_02.bvh");
    let model_take = two_walkers(&other, 120.0, 11);
    let model = LabelModel::train(&[&model_take]).expect("trains");
    let mut pooled = (0, 0, 0, 0, 0);
    for (i, rate) in [50.0, 120.0, 240.0].into_iter().enumerate() {
        let truth = two_walkers(&walk, rate, 20 + i as u64);
        let (input, cut) = perturbed(&truth, 30 + i as u64);
        let args = LabelArgs {
            from_scratch: true,
            one_partner_off_min_clean: one_partner_off(),
            ..LabelArgs::default()
        };
        let out = relabel(
            &input,
            &model,
            &args,
            &LinkConfig::default(),
            &RefCell::default(),
        )
        .expect("labels");
        assert_eq!(out.present(), input.present(), "{rate} Hz: samples lost");
        let (r, w, u, s) = score(&cut, &out);
        if std::env::var_os("LABEL_HARD_DEBUG").is_some() {
            unnamed_runs(&cut, &out);
        }
        let n = cut.present();
        println!(
            "{rate} Hz, {} frames: {:.3} % right, {:.3} % wrong, {:.3} % unnamed, {s} identity switches",
            cut.frames,
            100.0 * r as f64 / n as f64,
            100.0 * w as f64 / n as f64,
            100.0 * u as f64 / n as f64
        );
        pooled = (
            pooled.0 + r,
            pooled.1 + w,
            pooled.2 + u,
            pooled.3 + s,
            pooled.4 + n,
        );
    }
    let (r, w, u, s, n) = pooled;
    let (right, wrong) = (r as f64 / n as f64, w as f64 / n as f64);
    println!(
        "pooled: {:.3} % right, {:.3} % wrong, {:.3} % unnamed, {s} identity switches (targets ≥ 99.9 %, ≤ 0.05 %, 0)",
        100.0 * right,
        100.0 * wrong,
        100.0 * u as f64 / n as f64
    );
    // Regression guards at the figures measured when they were set.
    assert!(right >= GUARD_RIGHT, "pooled right {right}");
    assert!(wrong <= GUARD_WRONG, "pooled wrong {wrong}");
    assert!(s <= GUARD_SWITCHES, "{s} identity switches");
}

/// Pooled fraction right measured when the guard was set (0.9648), less 0.5 pt.
const GUARD_RIGHT: f64 = 0.9598;
/// Pooled fraction wrong measured when the guard was set (0.0001), plus 0.2 pt.
const GUARD_WRONG: f64 = 0.0021;
/// Identity switches measured when the guard was set (14, all at 50 Hz), plus 10.
const GUARD_SWITCHES: usize = 24;

/// `LABEL_ONE_PARTNER_OFF=<n>`: label with `one_partner_off_min_clean = n` (default 0), to
/// compare.
fn one_partner_off() -> usize {
    std::env::var("LABEL_ONE_PARTNER_OFF")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}
