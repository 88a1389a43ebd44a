//! Labelling from scratch: takes whose points carry no label at all, seeded from the
//! labelling model alone ([`capture_solver::track::autolabel`]) and then labelled as usual.
// Helpers outside #[test] fns build fixtures; a failure there is a broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use capture_solver::synthetic;
use capture_solver::track::autolabel::{apply_seeds, find_seeds, AutoSeed, AutoSeedConfig};
use capture_solver::track::cloud::PointCloudTake;
use capture_solver::track::label::{LabelConfig, LabelModel};
use capture_solver::track::metrics::score;
use rayon::prelude::*;

/// Seeds for `cloud` from `model` with the default options, and how many of their labels
/// are wrong by `truth`.
fn default_seeds(
    cloud: &PointCloudTake,
    model: &LabelModel,
    truth: &[Option<u32>],
) -> (AutoSeed, usize) {
    let seed = find_seeds(
        cloud,
        model,
        &LabelConfig::default(),
        &AutoSeedConfig::default(),
    )
    .expect("valid")
    .expect("seeds found");
    let wrong = wrong_seed_labels(&seed, truth);
    (seed, wrong)
}

/// How many of the seed's labels `truth` contradicts.
fn wrong_seed_labels(seed: &AutoSeed, truth: &[Option<u32>]) -> usize {
    seed.labels
        .iter()
        .filter(|(i, l)| truth[*i] != Some(*l))
        .count()
}

#[test]
fn labels_the_default_scene_from_scratch() {
    let (mut cloud, truth, _) = common::perturbed_default_scene();
    cloud.labels.iter_mut().for_each(|l| *l = None);
    // The model: a separate labelled take of the same subject (other seed).
    let model = common::trained_model(3.0);
    let (seed, wrong) = default_seeds(&cloud, &model, &truth);
    println!(
        "seed frame {}: {} labels, {wrong} wrong, {} hypotheses, runner-up {}, mean z² {:.3}",
        seed.frame,
        seed.labels.len(),
        seed.hypotheses,
        seed.runner_up,
        seed.mean_z2
    );
    assert_eq!(wrong, 0);
    apply_seeds(&mut cloud, &seed);
    let (out, _) = common::link_and_label(&cloud, &model);
    let s = score(&cloud, &truth, &out.point_labels);
    println!("score {s:?}");
    common::assert_labelled_well(&s);
}

#[test]
fn labels_real_takes_from_scratch() {
    // Per file: the model is trained on the first second (as in the seeded test in
    // tests/track.rs), but no point keeps a label: seeds are found from the model.
    // Files are independent: labelled in parallel, rows kept in file order. A row: name,
    // markers, seeds, seeds right, accuracy after 1 s, (correct, samples).
    type FileRow = (String, usize, usize, usize, Option<f64>, (usize, usize));
    let files = common::c3d_files();
    let rows: Vec<FileRow> = files
        .par_iter()
        .filter_map(|path| {
            let take = common::real_take(path)?;
            let second = take.rate_hz.round() as usize;
            let model = LabelModel::train(&[&common::leading(&take, second)]).expect("trains");
            let mut cloud = PointCloudTake::from_marker_take(&take, 0);
            let truth = PointCloudTake::from_marker_take(&take, take.frames).labels;
            let config = AutoSeedConfig {
                search_frames: second,
                ..AutoSeedConfig::default()
            };
            let name = common::shared_name(path);
            let seed = find_seeds(&cloud, &model, &LabelConfig::default(), &config).expect("valid");
            let Some(seed) = seed else {
                return Some((name, take.markers(), 0, 0, None, (0, 0)));
            };
            let right = seed.labels.len() - wrong_seed_labels(&seed, &truth);
            apply_seeds(&mut cloud, &seed);
            let (out, _) = common::link_and_label(&cloud, &model);
            let s = common::score_from(&cloud, &truth, &out.point_labels, second);
            Some((
                name,
                take.markers(),
                seed.labels.len(),
                right,
                s.accuracy,
                (s.correct, s.samples),
            ))
        })
        .collect();
    let seeds_right: usize = rows.iter().map(|r| r.3).sum();
    let seeds_all: usize = rows.iter().map(|r| r.2).sum();
    let pooled = rows
        .iter()
        .fold((0usize, 0usize), |(c, n), r| (c + r.5 .0, n + r.5 .1));
    println!("| file | markers | seeds | seeds right | accuracy after 1 s |");
    println!("|---|---|---|---|---|");
    for (name, markers, seeds, right, acc, _) in &rows {
        println!(
            "| {name} | {markers} | {seeds} | {right} | {} |",
            acc.map_or("-".to_owned(), |a| format!("{a:.4}"))
        );
    }
    let mut per_file: Vec<f64> = rows.iter().map(|r| r.4.unwrap_or(0.0)).collect();
    per_file.sort_by(f64::total_cmp);
    let median = per_file[per_file.len() / 2];
    let seed_precision = seeds_right as f64 / seeds_all.max(1) as f64;
    println!(
        "seed labels right {seeds_right} of {seeds_all} ({seed_precision:.4}); pooled accuracy {:.5} over {} samples; median per file {median:.4}; {} files",
        pooled.0 as f64 / pooled.1.max(1) as f64,
        pooled.1,
        rows.len()
    );
    assert!(rows.len() >= 10, "only {} usable takes", rows.len());
    // Seeds come from distances and handedness alone; 97.6 % were right when this guard
    // was set (the misses: golf swings and a dance caught in near-symmetric poses, and two
    // takes whose marker sets repeat the same layout). It guards against regressions.
    assert!(seed_precision >= 0.95, "seed precision {seed_precision}");
}

/// Two walkers in one take, 1.6 m apart and 40 frames out of step, their marker sets named
/// `A:…` and `B:…`, with 0.5 mm noise.
fn two_subjects(seed: u64, secs: f64) -> capture_solver::track::take::MarkerTake {
    use capture_solver::track::take::{MarkerTake, Provenance};
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let rate = 120.0;
    let lag = 40;
    let motion = synthetic::body::procedural_walk(secs + f64::from(lag) / rate, rate);
    let markers = synthetic::markers::plug_in_gait(&motion).expect("places");
    let frames = (secs * rate).round() as usize;
    let names: Vec<String> = ["A", "B"]
        .iter()
        .flat_map(|s| markers.iter().map(move |m| format!("{s}:{}", m.name)))
        .collect();
    let mut t = MarkerTake::new(names, frames, rate);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let noise = rand_distr::Normal::new(0.0, 0.5e-3).expect("normal");
    let offset = glam::DVec3::new(1.6, 0.4, 0.0);
    for f in 0..frames {
        for (s, (frame, shift)) in [(f, glam::DVec3::ZERO), (f + lag as usize, offset)]
            .into_iter()
            .enumerate()
        {
            let w = motion.world_from_joints(frame);
            for (k, m) in markers.iter().enumerate() {
                let e = glam::DVec3::new(
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                );
                let p = w[m.joint].transform_point3(m.joint_from_marker_m) + shift + e;
                t.set(s * markers.len() + k, f, p, Provenance::MEASURED_UNKNOWN);
            }
        }
    }
    t
}

#[test]
fn labels_two_subjects_from_scratch() {
    let model = LabelModel::train(&[&two_subjects(7, 2.0)]).expect("trains");
    let take = two_subjects(8, 3.0);
    let truth = PointCloudTake::from_marker_take(&take, take.frames).labels;
    let mut cloud = PointCloudTake::from_marker_take(&take, 0);
    let (seed, wrong) = default_seeds(&cloud, &model, &truth);
    println!(
        "two subjects: frame {} names {} of {} markers, {wrong} wrong",
        seed.frame,
        seed.labels.len(),
        take.markers()
    );
    assert_eq!(wrong, 0);
    for subject in ["A:", "B:"] {
        let named = seed
            .labels
            .iter()
            .filter(|(_, l)| model.names[*l as usize].starts_with(subject))
            .count();
        assert!(named * 10 >= take.markers() / 2 * 9, "{subject} {named}");
    }
    apply_seeds(&mut cloud, &seed);
    let (out, _) = common::link_and_label(&cloud, &model);
    let s = score(&cloud, &truth, &out.point_labels);
    println!("two subjects: {s:?}");
    let accuracy = s.accuracy.expect("samples");
    assert!(accuracy >= 0.999, "accuracy {accuracy}");
    assert_eq!(s.unresolved_swaps, 0);
}

/// Two walkers, a model of only the first: no point of the second is named (their markers
/// stand 1.6 m from every marker of the model's subject), and the first is labelled well.
#[test]
fn a_model_of_one_subject_names_nothing_of_the_other() {
    let both = two_subjects(7, 2.0);
    let half = both.markers() / 2;
    let mut a = capture_solver::track::take::MarkerTake::new(Vec::new(), both.frames, both.rate_hz);
    for m in 0..half {
        a.push_marker_from(&both, m);
    }
    let model = LabelModel::train(&[&a]).expect("trains");
    let take = two_subjects(8, 3.0);
    let truth = PointCloudTake::from_marker_take(&take, take.frames).labels;
    let mut cloud = PointCloudTake::from_marker_take(&take, 0);
    let seed = find_seeds(
        &cloud,
        &model,
        &LabelConfig::default(),
        &AutoSeedConfig::default(),
    )
    .expect("valid")
    .expect("seeds found");
    apply_seeds(&mut cloud, &seed);
    let (out, _) = common::link_and_label(&cloud, &model);
    let (mut right, mut other, mut a_points) = (0, 0, 0);
    for (i, l) in out.point_labels.iter().enumerate() {
        let t = truth[i].map(|t| t as usize);
        if t.is_some_and(|t| t < half) {
            a_points += 1;
        }
        if let Some(l) = l {
            match t {
                Some(t) if t == *l as usize => right += 1,
                _ => other += 1,
            }
        }
    }
    println!(
        "model of one subject: {right} of {a_points} of its points named right, {other} other points named"
    );
    assert_eq!(other, 0, "points of the other subject named");
    assert!(right * 1000 >= a_points * 999, "{right} of {a_points}");
    // The same through `label --from-scratch` (re-seeding wherever points are left
    // unnamed, which the other subject's always are): its columns shuffled into `*i`.
    let mut input = capture_solver::track::take::MarkerTake::new(
        (0..take.markers()).map(|i| format!("*{i}")).collect(),
        take.frames,
        take.rate_hz,
    );
    for f in 0..take.frames {
        let mut cols: Vec<usize> = (0..take.markers()).collect();
        cols.rotate_left((f * 7) % take.markers());
        for (slot, &m) in cols.iter().enumerate() {
            if let Some(p) = take.position(m, f) {
                input.set(
                    slot,
                    f,
                    p,
                    capture_solver::track::take::Provenance::MEASURED_UNKNOWN,
                );
            }
        }
    }
    let args = capture_solver::cli::stages::LabelArgs {
        from_scratch: true,
        ..Default::default()
    };
    let out = capture_solver::cli::track::relabel(
        &input,
        &model,
        &args,
        &capture_solver::track::link::LinkConfig::default(),
        &std::cell::RefCell::default(),
    )
    .expect("labels");
    let (mut right, mut wrong) = (0, 0);
    for f in 0..take.frames {
        for m in 0..out.markers() {
            let name = &out.names[m];
            if name.starts_with('*') {
                continue;
            }
            let Some(p) = out.position(m, f) else {
                continue;
            };
            let truth = (0..take.markers()).find(|&k| take.position(k, f) == Some(p));
            if truth.is_some_and(|k| take.names[k] == *name) {
                right += 1;
            } else {
                wrong += 1;
            }
        }
    }
    println!("through label --from-scratch: {right} named right, {wrong} wrong");
    assert_eq!(wrong, 0, "points of the other subject named");
    assert!(right * 1000 >= a_points * 999, "{right} of {a_points}");
}
