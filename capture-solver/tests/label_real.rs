//! Labelling real takes whose labels were stripped: every labelled C3D of
//! `../shared/data/c3d-samples`, each frame's points shuffled into anonymous `*i` columns,
//! labelled from scratch exactly as `capture-solver label --from-scratch` does
//! ([`capture_solver::cli::track::relabel`]) with a model trained on a *different* take of
//! the same subject where the collection has one (same marker set, other data), else on
//! the take's own first second.
//!
//! `cargo test --release -p capture-solver --test label_real -- --nocapture` prints the
//! per-take table and the pooled figures; `LABEL_REAL_ONLY=<substring>` labels only the
//! takes whose path contains it (with per-marker counts) and `LABEL_REAL_MODEL=<substring>`
//! takes the model from that take instead (a wrong subject).
// Helpers outside #[test] fns build fixtures; a failure there is a broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use rayon::prelude::*;
use std::cell::RefCell;
use std::collections::HashMap;

use capture_solver::cli::stages::LabelArgs;
use capture_solver::cli::track::relabel_with_fits;
use capture_solver::track::label::LabelModel;
use capture_solver::track::link::LinkConfig;
use capture_solver::track::take::MarkerTake;
use rand::seq::SliceRandom;
use rand::SeedableRng;

/// A take's identity for de-duplication: the same recording stored in several formats
/// (Intel/DEC/MIPS, integer/float) has the same names, frame count and, to a millimetre,
/// the same first-frame positions.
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

/// The take with every frame's present points shuffled into columns `*0`, `*1`, …: no
/// label and no column order survive. Returns it and, per output sample `(frame, column)`,
/// the true marker.
fn stripped(t: &MarkerTake, seed: u64) -> (MarkerTake, HashMap<(usize, usize), usize>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let names = (0..t.markers()).map(|k| format!("*{k}")).collect();
    let mut out = MarkerTake::new(names, t.frames, t.rate_hz);
    out.first_frame = t.first_frame;
    let mut truth = HashMap::new();
    for f in 0..t.frames {
        let mut present: Vec<usize> = (0..t.markers())
            .filter(|&m| t.position(m, f).is_some())
            .collect();
        present.shuffle(&mut rng);
        for (slot, &m) in present.iter().enumerate() {
            let p = t.position(m, f).expect("present");
            out.set(slot, f, p, t.provenance(m, f));
            truth.insert((f, slot), m);
        }
    }
    (out, truth)
}

/// The true markers at each exact position of frame `f` (several when a file stores
/// coincident points, such as a modelled joint centre and a segment origin).
fn truth_at(take: &MarkerTake, f: usize) -> HashMap<[u64; 3], Vec<usize>> {
    let mut at: HashMap<[u64; 3], Vec<usize>> = HashMap::new();
    for m in 0..take.markers() {
        if let Some(p) = take.position(m, f) {
            at.entry(p.to_array().map(f64::to_bits))
                .or_default()
                .push(m);
        }
    }
    at
}

/// Right, wrong and unnamed samples of `labelled` against the true markers of `take`
/// (matched by exact position within each frame; a name is right when a true marker of
/// that name stands at that position).
fn score(take: &MarkerTake, labelled: &MarkerTake) -> (usize, usize, usize) {
    let (mut right, mut wrong, mut named) = (0, 0, 0);
    for f in 0..take.frames {
        let at = truth_at(take, f);
        for m in 0..labelled.markers() {
            let name = &labelled.names[m];
            if name.starts_with('*') {
                continue;
            }
            let Some(p) = labelled.position(m, f) else {
                continue;
            };
            let Some(truth) = at.get(&p.to_array().map(f64::to_bits)) else {
                continue;
            };
            named += 1;
            if truth.iter().any(|&t| take.names[t] == *name) {
                right += 1;
            } else {
                wrong += 1;
            }
        }
    }
    let samples = take.present();
    (right, wrong, samples - named)
}

/// Per true marker: samples right, wrong (and the names given), unnamed (debug output
/// with `LABEL_REAL_ONLY`).
fn per_marker(take: &MarkerTake, labelled: &MarkerTake) {
    let mut stats: Vec<(usize, usize, usize, HashMap<String, usize>)> =
        vec![(0, 0, 0, HashMap::new()); take.markers()];
    for f in 0..take.frames {
        let at = truth_at(take, f);
        for m in 0..labelled.markers() {
            let Some(p) = labelled.position(m, f) else {
                continue;
            };
            let Some(ts) = at.get(&p.to_array().map(f64::to_bits)) else {
                continue;
            };
            let name = &labelled.names[m];
            let t = ts
                .iter()
                .copied()
                .find(|&t| take.names[t] == *name)
                .unwrap_or(ts[0]);
            if name.starts_with('*') {
                stats[t].2 += 1;
            } else if *name == take.names[t] {
                stats[t].0 += 1;
            } else {
                stats[t].1 += 1;
                *stats[t].3.entry(name.clone()).or_default() += 1;
            }
        }
    }
    println!("rate {} Hz", take.rate_hz);
    for (m, s) in stats.iter().enumerate() {
        if s.1 + s.2 > 0 {
            println!(
                "  {}: right {} wrong {} {:?} unnamed {}",
                take.names[m], s.0, s.1, s.3, s.2
            );
        }
    }
}

/// The linking settings: the defaults, or with `LABEL_REAL_LINK=adaptive` the adaptive
/// gates (gates of 4 and ambiguity margins of 2 prediction scales, twins within 0.5 mm),
/// to compare.
fn link_config() -> LinkConfig {
    if std::env::var("LABEL_REAL_LINK").is_ok_and(|v| v == "adaptive") {
        LinkConfig {
            gate_sigmas: 4.0,
            ambiguity_sigmas: 2.0,
            coincident_m: 0.0005,
            ..LinkConfig::default()
        }
    } else {
        LinkConfig::default()
    }
}

struct Row {
    name: String,
    model_from: String,
    markers: usize,
    frames: usize,
    samples: usize,
    right: usize,
    wrong: usize,
    unnamed: usize,
    error: Option<String>,
}

#[test]
fn labels_stripped_real_takes() {
    // Distinct takes, grouped by marker set (a marker set names one subject in this
    // collection: one lab, one session).
    let mut takes: Vec<(String, MarkerTake)> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for path in common::c3d_files() {
        let Some(take) = common::real_take(&path) else {
            continue;
        };
        if seen.insert(fingerprint(&take)) {
            takes.push((common::shared_name(&path), take));
        }
    }
    let only = std::env::var("LABEL_REAL_ONLY").ok();
    // Takes are labelled independently (each with its own seed), in parallel; the rows keep
    // the takes' order.
    let rows: Vec<Row> = takes
        .par_iter()
        .enumerate()
        .filter(|(_, (name, _))| only.as_ref().is_none_or(|o| name.contains(o.as_str())))
        .map(|(i, (name, take))| {
            let mut set = take.names.clone();
            set.sort();
            let other = takes.iter().enumerate().find(|(j, (_, t))| {
                let mut s = t.names.clone();
                s.sort();
                *j != i && s == set
            });
            // `LABEL_REAL_MODEL=<substring>`: the model of that take instead (a wrong subject,
            // to see what the labeller does with it).
            let forced = std::env::var("LABEL_REAL_MODEL").ok().and_then(|m| {
                takes
                    .iter()
                    .enumerate()
                    .find(|(_, (n, _))| n.contains(m.as_str()))
            });
            let other = forced.or(other);
            let (model, model_from) = if let Some((_, (other_name, t))) = other {
                (LabelModel::train(&[t]), other_name.clone())
            } else {
                let second = take.rate_hz.round() as usize;
                (
                    LabelModel::train(&[&common::leading(take, second)]),
                    "own first second".to_owned(),
                )
            };
            let (input, _) = stripped(take, i as u64);
            let mut row = Row {
                name: name.clone(),
                model_from,
                markers: take.markers(),
                frames: take.frames,
                samples: take.present(),
                right: 0,
                wrong: 0,
                unnamed: take.present(),
                error: None,
            };
            let args = LabelArgs {
                seed_secs: 0.0,
                from_scratch: true,
                drop_unlabelled: false,
                one_partner_off_min_clean: one_partner_off(),
                ..LabelArgs::default()
            };
            let result = model.map_err(anyhow::Error::from).and_then(|m| {
                relabel_with_fits(&input, &m, &args, &link_config(), &RefCell::new(Vec::new()))
            });
            match result {
                Ok((out, _)) => {
                    let (r, w, u) = score(take, &out);
                    if only.is_some() {
                        per_marker(take, &out);
                    }
                    (row.right, row.wrong, row.unnamed) = (r, w, u);
                    assert_eq!(out.present(), take.present(), "{name}: samples lost");
                }
                Err(e) => row.error = Some(format!("{e:#}")),
            }
            row
        })
        .collect();
    println!("| take | model from | markers | frames | right | wrong | unnamed |");
    println!("|---|---|---|---|---|---|---|");
    let pct = |n: usize, d: usize| 100.0 * n as f64 / d.max(1) as f64;
    for r in &rows {
        println!(
            "| {} | {} | {} | {} | {:.2} % | {:.2} % | {:.2} % |{}",
            r.name,
            r.model_from,
            r.markers,
            r.frames,
            pct(r.right, r.samples),
            pct(r.wrong, r.samples),
            pct(r.unnamed, r.samples),
            r.error
                .as_ref()
                .map_or(String::new(), |e| format!(" refused: {e}"))
        );
    }
    let samples: usize = rows.iter().map(|r| r.samples).sum();
    let right: usize = rows.iter().map(|r| r.right).sum();
    let wrong: usize = rows.iter().map(|r| r.wrong).sum();
    let mut per: Vec<f64> = rows.iter().map(|r| pct(r.right, r.samples)).collect();
    per.sort_by(f64::total_cmp);
    let at_target = per.iter().filter(|p| **p >= 99.5).count();
    println!(
        "{} takes; pooled {:.2} % right, {:.3} % wrong over {samples} samples; median {:.2} %; {at_target} takes ≥ 99.5 %; worst {:.2} %",
        rows.len(),
        pct(right, samples),
        pct(wrong, samples),
        per[per.len() / 2],
        per[0]
    );
    if only.is_some() {
        return;
    }
    assert!(rows.len() >= 40, "only {} takes", rows.len());
    // Regression guards at the figures measured when they were set (pooled 92.1 % right,
    // 2.50 % wrong); the targets (99.5 % right, 0.1 % wrong) are not reached.
    let (right, wrong) = (right as f64 / samples as f64, wrong as f64 / samples as f64);
    assert!(right >= 0.915, "pooled right {right}");
    assert!(wrong <= 0.026, "pooled wrong {wrong}");
}

/// Every take with at least ten markers, labelled with the model of another take: the next
/// take in the collection (in path order, wrapping) with a different marker set that shares
/// at least half of its names (mostly the same marker protocol on another person, so that a
/// wrong name is possible rather than no name at all). The target is that each is
/// refused (the fit check, `--max-fit-z`) or names wrongly at most 0.1 % of its samples;
/// that is not reached, and the test guards the figures measured when it was written
/// (8 of 26 refused; 13.5 % of the samples of the others named wrongly).
#[test]
fn wrong_subject_models_are_refused() {
    let mut takes: Vec<(String, MarkerTake)> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for path in common::c3d_files() {
        let Some(take) = common::real_take(&path) else {
            continue;
        };
        if take.markers() >= 10 && seen.insert(fingerprint(&take)) {
            takes.push((common::shared_name(&path), take));
        }
    }
    let sorted = |t: &MarkerTake| {
        let mut s = t.names.clone();
        s.sort();
        s
    };
    let (mut cases, mut refused, mut wrong_total, mut samples_total) = (0, 0, 0, 0);
    let mut accepted_bad = Vec::new();
    for (i, (name, take)) in takes.iter().enumerate() {
        let set = sorted(take);
        let other = (1..takes.len())
            .map(|k| &takes[(i + k) % takes.len()])
            .find(|(_, t)| {
                let s = sorted(t);
                let shared = s.iter().filter(|n| set.binary_search(n).is_ok()).count();
                s != set && 2 * shared >= set.len().min(s.len())
            });
        let Some((other_name, other)) = other else {
            continue;
        };
        cases += 1;
        let model = LabelModel::train(&[other]).expect("trains");
        let (input, _) = stripped(take, i as u64);
        let args = LabelArgs {
            from_scratch: true,
            one_partner_off_min_clean: one_partner_off(),
            ..LabelArgs::default()
        };
        match relabel_with_fits(&input, &model, &args, &link_config(), &RefCell::default()) {
            Err(e) => {
                refused += 1;
                println!("| {name} | {other_name} | refused: {e:#} |");
            }
            Ok((out, _)) => {
                let (r, w, _) = score(take, &out);
                let samples = take.present();
                wrong_total += w;
                samples_total += samples;
                println!(
                    "| {name} | {other_name} | labelled: {:.2} % right, {:.2} % wrong |",
                    100.0 * r as f64 / samples as f64,
                    100.0 * w as f64 / samples as f64
                );
                if w * 1000 > samples {
                    accepted_bad.push(name.clone());
                }
            }
        }
    }
    println!(
        "{cases} wrong-subject cases: {refused} refused; {} labelled with more than 0.1 % wrong \
         ({wrong_total} wrong of {samples_total} samples in the labelled ones)",
        accepted_bad.len()
    );
    println!("labelled with more than 0.1 % wrong: {accepted_bad:?}");
    assert!(cases >= 20, "only {cases} cases");
    assert!(refused >= 8, "only {refused} of {cases} refused");
    assert!(
        wrong_total * 100 <= 14 * samples_total,
        "{wrong_total} of {samples_total} samples named wrongly"
    );
}

/// `LABEL_ONE_PARTNER_OFF=<n>`: label with `one_partner_off_min_clean = n` (default 0), to
/// compare.
fn one_partner_off() -> usize {
    std::env::var("LABEL_ONE_PARTNER_OFF")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}
