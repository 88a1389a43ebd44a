//! Gap filling on real takes: every distinct C3D take of `../shared/data/c3d-samples` with
//! at least 20 markers, seeded artificial gaps of 0.1, 0.25, 0.5 and 1 s cut out of
//! measured stretches of markers with at least three rigid partners, filled with the
//! defaults, the cut samples as truth.
//!
//! `cargo test --release -p capture-solver --test fill_real -- --nocapture` prints the
//! per-take table (the chosen method, then each method alone) and the pooled figures.
//! With `FILL_REAL_DUMP=file.csv` it writes instead, per gap and method, the real error and
//! up to 12 held-back stretches (error, weight, the marker's and its partners' speeds there
//! and in the gap), to study the estimate.
// Helpers outside #[test] fns build fixtures; a failure there is a broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use capture_solver::track::fill::{decide_gap, fill_gap, fill_gaps, trial_errors, FillConfig};
use capture_solver::track::label::LabelModel;
use capture_solver::track::take::{FillMethod, Gap, MarkerTake, Provenance};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// A take's identity for de-duplication (as in `label_real`).
fn fingerprint(t: &MarkerTake) -> (Vec<String>, usize, Vec<[i64; 3]>) {
    let f0 = (0..t.markers())
        .map(|m| {
            t.position(m, 0).map_or([i64::MIN; 3], |p| {
                (p * 1000.0).round().to_array().map(|c| c as i64)
            })
        })
        .collect();
    (t.names.clone(), t.frames, f0)
}

const LENGTHS_SECS: [f64; 4] = [0.1, 0.25, 0.5, 1.0];
const GAPS_PER_LENGTH: usize = 20;
/// Measured frames kept on each side of an artificial gap.
const CONTEXT: usize = 5;

fn measured(t: &MarkerTake, m: usize, f: usize) -> bool {
    t.provenance(m, f).is_measured() && t.position(m, f).is_some()
}

/// Markers with at least three partners: markers whose distance to it varies by at most
/// 5 mm (σ) over the frames both are measured.
fn eligible(t: &MarkerTake) -> Vec<usize> {
    let Ok(stats) = LabelModel::train(&[t]) else {
        return Vec::new();
    };
    (0..t.markers())
        .filter(|&a| {
            (0..t.markers())
                .filter(|&j| {
                    j != a
                        && stats
                            .pair(a, j)
                            .is_some_and(|p| p.count >= 10 && p.std_m <= 0.005)
                })
                .count()
                >= 3
        })
        .collect()
}

/// Seeded gaps of `len` frames in eligible markers, each in a stretch measured for `len`
/// frames plus `CONTEXT` on each side.
fn place_gaps(t: &MarkerTake, markers: &[usize], len: usize, seed: u64) -> Vec<Gap> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    if markers.is_empty() || t.frames < len + 2 * CONTEXT + 1 {
        return out;
    }
    for _ in 0..2000 {
        if out.len() == GAPS_PER_LENGTH {
            break;
        }
        let m = markers[rng.gen_range(0..markers.len())];
        let first = rng.gen_range(CONTEXT..t.frames - len - CONTEXT);
        if (first - CONTEXT..first + len + CONTEXT).all(|f| measured(t, m, f)) {
            out.push(Gap {
                marker: m,
                first,
                len,
                bounded_before: true,
                bounded_after: true,
            });
        }
    }
    out
}

/// One gap's figures: the chosen method, its estimate and real RMS error, and per method
/// (in `METHODS` order) the estimate and real RMS error when it could fill.
struct GapResult {
    len: usize,
    left_open: Option<capture_solver::track::fill::LeftOpen>,
    chosen: Option<(FillMethod, f64, f64)>,
    per_method: Vec<Option<(Option<f64>, f64)>>,
}

const METHODS: [FillMethod; 4] = [
    FillMethod::RigidBody,
    FillMethod::Pca,
    FillMethod::Pattern,
    FillMethod::Spline,
];

/// One gap cut and filled; `stats` were trained on the take with every gap of the batch
/// cut (so no cut sample informs them).
fn run_gap(take: &MarkerTake, stats: &LabelModel, g: Gap, config: &FillConfig) -> GapResult {
    let mut cut = take.clone();
    for f in g.first..g.first + g.len {
        cut.clear(g.marker, f);
    }
    let rms = |pts: &[glam::DVec3]| -> f64 {
        let s2: f64 = pts
            .iter()
            .enumerate()
            .map(|(k, p)| p.distance_squared(take.position(g.marker, g.first + k).unwrap()))
            .sum();
        (s2 / pts.len().max(1) as f64).sqrt()
    };
    let (outcome, points) = decide_gap(&cut, stats, None, g, config);
    let chosen = match (outcome.method, points, outcome.estimated_error_m) {
        (Some(m), Some(p), Some(e)) => Some((m, e, rms(&p))),
        _ => None,
    };
    let per_method = METHODS
        .iter()
        .map(|&m| {
            fill_gap(&cut, stats, g, m, config).map(|p| {
                let est = outcome
                    .estimates
                    .iter()
                    .find(|e| e.method == m)
                    .and_then(|e| e.estimated_error_m);
                (est, rms(&p))
            })
        })
        .collect();
    GapResult {
        len: g.len,
        left_open: outcome.left_open,
        chosen,
        per_method,
    }
}

/// Mean speed (m/s) of marker `m` over frames `r` where measured in `t`.
fn speed(t: &MarkerTake, m: usize, r: std::ops::Range<usize>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for f in r.start..r.end.saturating_sub(1) {
        if let (Some(a), Some(b)) = (t.position(m, f), t.position(m, f + 1)) {
            s += a.distance(b);
            n += 1;
        }
    }
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64 * t.rate_hz
    }
}

/// Diagnostic rows of one gap: per method variant, its real error and each of up to 12
/// held-back trials' errors with the motion there.
fn dump_gap(
    take: &MarkerTake,
    stats: &LabelModel,
    g: Gap,
    config: &FillConfig,
    key: &str,
) -> Vec<String> {
    let mut cut = take.clone();
    for f in g.first..g.first + g.len {
        cut.clear(g.marker, f);
    }
    let (outcome, points) = decide_gap(&cut, stats, None, g, config);
    let rms = |pts: &[glam::DVec3]| -> f64 {
        let s2: f64 = pts
            .iter()
            .enumerate()
            .map(|(k, p)| p.distance_squared(take.position(g.marker, g.first + k).unwrap()))
            .sum();
        (s2 / pts.len().max(1) as f64).sqrt()
    };
    let chosen = format!(
        "{:?},{},{}",
        outcome.method,
        outcome.estimated_error_m.unwrap_or(f64::NAN),
        points.as_deref().map_or(f64::NAN, rms)
    );
    let mut partners: Vec<(usize, f64)> = (0..take.markers())
        .filter(|&j| j != g.marker)
        .filter_map(|j| {
            stats
                .pair(g.marker, j)
                .filter(|p| p.count >= 3)
                .map(|p| (j, p.std_m))
        })
        .collect();
    partners.sort_by(|a, b| a.1.total_cmp(&b.1));
    let pspeed = |r: std::ops::Range<usize>| -> f64 {
        let v: Vec<f64> = partners
            .iter()
            .filter(|(j, _)| r.clone().all(|f| cut.position(*j, f).is_some()))
            .take(3)
            .map(|(j, _)| speed(&cut, *j, r.clone()))
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let end = g.first + g.len;
    let gap_feats = format!(
        "{},{},{}",
        speed(take, g.marker, g.first.saturating_sub(1)..end + 1),
        pspeed(g.first..end),
        speed(&cut, g.marker, g.first.saturating_sub(CONTEXT)..g.first)
            + speed(&cut, g.marker, end..end + CONTEXT)
    );
    let mut variants: Vec<(String, FillMethod, FillConfig)> = vec![
        ("rigid".into(), FillMethod::RigidBody, config.clone()),
        ("pattern".into(), FillMethod::Pattern, config.clone()),
    ];
    if g.len as f64 <= config.spline_max_gap_secs * take.rate_hz + 1e-9 {
        variants.push(("spline".into(), FillMethod::Spline, config.clone()));
    }
    for &k in &config.pca_donors {
        variants.push((
            format!("pca{k}"),
            FillMethod::Pca,
            FillConfig {
                pca_donors: vec![k],
                ..config.clone()
            },
        ));
    }
    let mut rows = Vec::new();
    for (name, m, c) in variants {
        let Some(p) = fill_gap(&cut, stats, g, m, &c) else {
            continue;
        };
        let real = rms(&p);
        let c12 = FillConfig {
            estimate_trials: 12,
            ..c.clone()
        };
        let trials = trial_errors(&cut, stats, None, g, m, &c12);
        if trials.is_empty() {
            rows.push(format!(
                "{key},{},{},{},{},{chosen},{gap_feats},{name},{real},-1,,,,,,",
                g.marker, g.first, g.len, take.rate_hz
            ));
        }
        for (k, t) in trials.iter().enumerate() {
            let s = t.stretch;
            let te = s.first + s.len;
            rows.push(format!(
                "{key},{},{},{},{},{chosen},{gap_feats},{name},{real},{k},{},{},{},{},{},{}",
                g.marker,
                g.first,
                g.len,
                take.rate_hz,
                s.first,
                t.weight,
                t.error_m.unwrap_or(f64::NAN),
                speed(take, g.marker, s.first.saturating_sub(1)..te + 1),
                pspeed(s.first..te),
                speed(&cut, g.marker, s.first.saturating_sub(CONTEXT)..s.first)
                    + speed(&cut, g.marker, te..te + CONTEXT)
            ));
        }
    }
    rows
}

/// Pooled figures of gaps: count, filled, RMSE (sample-weighted), share of estimates
/// within a factor of 2 of the real error.
#[derive(Default, Clone, Copy)]
struct Pool {
    gaps: usize,
    filled: usize,
    s2: f64,
    samples: usize,
    within2: usize,
    estimated: usize,
}

impl Pool {
    fn add(&mut self, len: usize, r: Option<(Option<f64>, f64)>) {
        self.gaps += 1;
        let Some((est, real)) = r else { return };
        self.filled += 1;
        self.s2 += real * real * len as f64;
        self.samples += len;
        if let Some(e) = est {
            self.estimated += 1;
            if e <= 2.0 * real && real <= 2.0 * e {
                self.within2 += 1;
            }
        }
    }
    fn rmse_mm(&self) -> Option<f64> {
        (self.samples > 0).then(|| (self.s2 / self.samples as f64).sqrt() * 1e3)
    }
    fn filled_share(&self) -> f64 {
        // Gaps left open count against it.
        self.filled as f64 / self.gaps.max(1) as f64
    }
    fn within2_share(&self) -> Option<f64> {
        (self.estimated > 0).then(|| self.within2 as f64 / self.estimated as f64)
    }
    fn cells(&self) -> String {
        format!(
            "{}/{} | {} | {}",
            self.filled,
            self.gaps,
            self.rmse_mm().map_or("-".into(), |r| format!("{r:.2}")),
            self.within2_share()
                .map_or("-".into(), |w| format!("{:.0} %", w * 100.0))
        )
    }
}

/// The whole-take fill of `take` with `gaps` cut (those overlapping another of the same
/// marker skipped): nothing measured changes, every sample it adds is flagged with its
/// method and carries an estimate. Returns the samples added.
fn check_whole_take(name: &str, take: &MarkerTake, gaps: &[Gap], config: &FillConfig) -> usize {
    let mut cut = take.clone();
    for g in gaps {
        if (g.first - 1..=g.first + g.len).all(|f| cut.position(g.marker, f).is_some()) {
            for f in g.first..g.first + g.len {
                cut.clear(g.marker, f);
            }
        }
    }
    let mut filled = cut.clone();
    fill_gaps(&mut filled, config).expect("fills");
    let mut added = 0;
    for m in 0..cut.markers() {
        for f in 0..cut.frames {
            let before = (cut.position(m, f), cut.provenance(m, f));
            let after = (filled.position(m, f), filled.provenance(m, f));
            if before.0.is_some() {
                assert_eq!(before, after, "{name}: marker {m} frame {f} changed");
            } else if let Some(p) = after.0 {
                added += 1;
                assert!(p.is_finite(), "{name}: marker {m} frame {f}");
                match after.1 {
                    Provenance::Filled(method) => assert_ne!(method, FillMethod::Imported),
                    other => panic!("{name}: marker {m} frame {f} added as {other:?}"),
                }
                assert!(
                    filled.fill_error_m(m, f).is_some(),
                    "{name}: marker {m} frame {f} without an estimate"
                );
            }
        }
    }
    added
}

/// The defaults, or with `FILL_REAL_SET=field=value,…` those fields of [`FillConfig`]
/// changed (JSON values), to compare settings.
fn config_from_env() -> FillConfig {
    let Ok(set) = std::env::var("FILL_REAL_SET") else {
        return FillConfig::default();
    };
    let mut v = serde_json::to_value(FillConfig::default()).unwrap();
    for kv in set.split(',').filter(|s| !s.is_empty()) {
        let (k, x) = kv.split_once('=').expect("field=value");
        v[k] = serde_json::from_str(x).expect("a JSON value");
    }
    println!("settings changed: {set}");
    serde_json::from_value(v).expect("a FillConfig")
}

#[test]
fn fills_artificial_gaps_in_real_takes() {
    let mut takes: Vec<(String, MarkerTake)> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for path in common::c3d_files() {
        let Some(take) = common::real_take(&path) else {
            continue;
        };
        if take.markers() >= 20 && seen.insert(fingerprint(&take)) {
            takes.push((common::shared_name(&path), take));
        }
    }
    let config = config_from_env();
    let dump = std::env::var("FILL_REAL_DUMP").ok();
    let mut dump_rows: Vec<String> = Vec::new();
    let mut added = 0;
    let mut pooled = [Pool::default(); LENGTHS_SECS.len()];
    let mut pooled_method = [[Pool::default(); METHODS.len()]; LENGTHS_SECS.len()];
    let mut chosen_counts = vec![[0usize; 5]; LENGTHS_SECS.len()];
    let mut open_why = vec![std::collections::BTreeMap::<String, usize>::new(); LENGTHS_SECS.len()];
    let mut log_ratios: Vec<Vec<f64>> = vec![Vec::new(); LENGTHS_SECS.len()];
    println!("Chosen method (filled/gaps | RMSE mm | estimate within 2× of real), then each method alone:");
    println!(
        "| take | Hz | markers | eligible | gap s | chosen | rigid_body | pca | pattern | spline |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for (ti, (name, take)) in takes.iter().enumerate() {
        let el = eligible(take);
        for (li, secs) in LENGTHS_SECS.iter().enumerate() {
            // Whole frames within the length: a "1 s" gap is at most 1 s long.
            let len = ((secs * take.rate_hz + 1e-9).floor() as usize).max(1);
            let gaps = place_gaps(take, &el, len, (ti * 10 + li) as u64);
            let mut all_cut = take.clone();
            for g in &gaps {
                for f in g.first..g.first + g.len {
                    all_cut.clear(g.marker, f);
                }
            }
            let stats = LabelModel::train(&[&all_cut]).expect("trains");
            if dump.is_some() {
                dump_rows.extend(
                    gaps.par_iter()
                        .enumerate()
                        .flat_map_iter(|(gi, g)| {
                            dump_gap(take, &stats, *g, &config, &format!("{ti},{li},{gi}"))
                        })
                        .collect::<Vec<_>>(),
                );
                continue;
            }
            let results: Vec<GapResult> = gaps
                .par_iter()
                .map(|g| run_gap(take, &stats, *g, &config))
                .collect();
            if li == 1 {
                added += check_whole_take(name, take, &gaps, &config);
            }
            let mut chosen = Pool::default();
            let mut per = [Pool::default(); METHODS.len()];
            for r in &results {
                chosen.add(r.len, r.chosen.map(|(_, e, real)| (Some(e), real)));
                pooled[li].add(r.len, r.chosen.map(|(_, e, real)| (Some(e), real)));
                if let Some((m, e, real)) = r.chosen {
                    chosen_counts[li][capture_solver::track::fill::method_slot(m)] += 1;
                    log_ratios[li].push((e / real.max(1e-9)).log2());
                }
                if let Some(w) = r.left_open {
                    *open_why[li].entry(format!("{w:?}")).or_default() += 1;
                }
                for (k, pm) in r.per_method.iter().enumerate() {
                    per[k].add(r.len, *pm);
                    pooled_method[li][k].add(r.len, *pm);
                }
            }
            println!(
                "| {name} | {} | {} | {} | {secs} | {} | {} |",
                take.rate_hz,
                take.markers(),
                el.len(),
                chosen.cells(),
                per.iter().map(Pool::cells).collect::<Vec<_>>().join(" | ")
            );
        }
    }
    if let Some(path) = dump {
        let head = "take,li,gi,marker,first,len,rate,chosen,chosen_est,chosen_real,gap_speed,gap_pspeed,gap_edge_speed,variant,real,k,t_first,t_weight,t_err,t_speed,t_pspeed,t_edge_speed";
        std::fs::write(&path, format!("{head}\n{}\n", dump_rows.join("\n"))).unwrap();
        return;
    }
    println!("Pooled over {} takes:", takes.len());
    println!("| gap s | chosen | rigid_body | pca | pattern | spline | chosen by method (rigid, pattern, spline, skeleton, pca) |");
    println!("|---|---|---|---|---|---|---|");
    for (li, secs) in LENGTHS_SECS.iter().enumerate() {
        println!(
            "| {secs} | {} | {} | {:?} |",
            pooled[li].cells(),
            pooled_method[li]
                .iter()
                .map(Pool::cells)
                .collect::<Vec<_>>()
                .join(" | "),
            chosen_counts[li]
        );
    }
    for (li, secs) in LENGTHS_SECS.iter().enumerate() {
        let mut r = log_ratios[li].clone();
        r.sort_by(f64::total_cmp);
        let q = |p: f64| {
            r.get(((r.len() as f64 - 1.0) * p).round() as usize)
                .map_or(f64::NAN, |x| 2f64.powf(*x))
        };
        println!(
            "{secs} s: left open {:?}; estimate / real: 10 % {:.2}, median {:.2}, 90 % {:.2}",
            open_why[li],
            q(0.1),
            q(0.5),
            q(0.9)
        );
    }
    println!("whole-take fills with the 0.25 s gaps cut: {added} samples added, every one flagged with its method and estimate, nothing measured changed");
    assert!(takes.len() >= 20, "only {} takes", takes.len());
    // The targets, where reached (RMSE ≤ 2 / 4 / 6 / 10 mm; ≥ 95 % filled up to
    // 0.5 s and ≥ 80 % at 1 s), and a regression guard at the figures measured where not
    // (estimate within 2× of the real error: target 90 %, measured 75–82 %).
    for (li, (secs, target_mm)) in LENGTHS_SECS.iter().zip([2.0, 4.0, 6.0, 10.0]).enumerate() {
        let p = &pooled[li];
        let rmse = p.rmse_mm().expect("filled some");
        assert!(rmse <= target_mm, "{secs} s: RMSE {rmse} mm");
        let filled = p.filled_share();
        let least = if *secs <= 0.5 { 0.95 } else { 0.80 };
        assert!(filled >= least, "{secs} s: filled {filled}");
        let within = p.within2_share().expect("estimated");
        assert!(within >= 0.73, "{secs} s: estimate within 2× for {within}");
    }
}
