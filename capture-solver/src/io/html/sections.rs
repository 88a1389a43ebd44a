//! The page's six sections, each from whatever inputs exist.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use calibration::CameraRig;
use glam::DVec3;
use serde_json::Value;

use super::data::{view_frames, Decimated, Decimator, XEnds, CAPPED_LISTED};
use super::svg::{
    bar_list, bucket_mean, esc, heatmap, histogram, line_plot, nice_ticks, padded_range, r1, Plot,
    Series, BLACK, BLUE, GREEN, GREY, ORANGE, PLOT_W, PURPLE, SERIES, SKY_BLUE, VERMILLION, YELLOW,
};
use super::{
    Notes, ReportInputs, HEATMAP_COLUMNS, MAX_PLOT_BUCKETS, MAX_UNNAMED_ROWS, RESIDUAL_BINS,
    RESIDUAL_BIN_PX, SECTIONS, SIGMA_BIN_MM, TIMELINE_CELLS, VIEW_JS,
};
use crate::track::take::{FillMethod, MarkerTake, Provenance};
use crate::track::unnamed::is_unnamed;

/// A number at a path of `report.json`.
pub(super) fn num(v: Option<&Value>, path: &[&str]) -> Option<f64> {
    let mut v = v?;
    for k in path {
        v = v.get(k)?;
    }
    v.as_f64().filter(|x| x.is_finite())
}

pub(super) fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".to_owned(), |v| format!("{v:.digits$}"))
}

/// A sample's class on the timeline, in the order a bin shows the worst of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Class {
    Measured,
    Filled(FillMethod),
    Missing,
}

pub(super) fn class_of(p: Provenance) -> Class {
    match p {
        Provenance::Missing => Class::Missing,
        Provenance::Measured { .. } => Class::Measured,
        Provenance::Filled(m) => Class::Filled(m),
    }
}

pub(super) fn class_colour(c: Class) -> &'static str {
    match c {
        Class::Measured => SKY_BLUE,
        Class::Missing => VERMILLION,
        Class::Filled(FillMethod::Spline) => ORANGE,
        Class::Filled(FillMethod::Pattern) => YELLOW,
        Class::Filled(FillMethod::RigidBody) => GREEN,
        Class::Filled(FillMethod::Skeleton) => PURPLE,
        Class::Filled(FillMethod::Pca) => BLACK,
        Class::Filled(FillMethod::Imported) => BLUE,
    }
}

pub(super) fn class_name(c: Class) -> String {
    match c {
        Class::Measured => "measured".to_owned(),
        Class::Missing => "missing".to_owned(),
        // cleaned.c3d keeps that a sample was filled (C3D residual 0), not how.
        Class::Filled(FillMethod::Imported) => "filled (method not in the file)".to_owned(),
        Class::Filled(m) => format!("filled: {}", m.name()),
    }
}

pub(super) fn open_section(out: &mut String, id: &str) {
    let name = SECTIONS.iter().find(|s| s.0 == id).map_or(id, |s| s.1);
    w!(out, r#"<section id="{id}"><h2>{name}</h2>"#);
}

pub(super) fn not_run(out: &mut String, what: &str) {
    w!(out, r#"<p class="notrun">Not run: {}.</p>"#, esc(what));
}

/// A verdict with its thresholds: good below `good`, check below `check`, else poor.
pub(super) fn verdict(
    v: Option<f64>,
    good: f64,
    check: f64,
    lower_is_better: bool,
) -> &'static str {
    let Some(v) = v else { return "" };
    let (g, c) = if lower_is_better {
        (v <= good, v <= check)
    } else {
        (v >= good, v >= check)
    };
    if g {
        r#"<span class="v good">good</span>"#
    } else if c {
        r#"<span class="v check">check</span>"#
    } else {
        r#"<span class="v poor">poor</span>"#
    }
}

pub(super) fn summary(out: &mut String, inputs: &ReportInputs, rate_hz: Option<f64>) {
    open_section(out, "summary");
    let r = inputs.report.as_ref();
    let frames = num(r, &["input", "frames"]).or(inputs.take.as_ref().map(|t| t.frames as f64));
    out.push_str("<div class=\"cols\"><table><tr><th colspan=\"2\">Take</th></tr>");
    let rows: [(&str, String); 6] = [
        ("folder", esc(&inputs.title)),
        ("frames", fmt_opt(frames, 0)),
        ("rate", format!("{} Hz", fmt_opt(rate_hz, 1))),
        (
            "duration",
            format!("{} s", fmt_opt(frames.zip(rate_hz).map(|(f, r)| f / r), 2)),
        ),
        (
            "cameras",
            fmt_opt(
                num(r, &["input", "cameras"])
                    .or(inputs.rig.as_ref().map(|(rig, _)| rig.cameras.len() as f64)),
                0,
            ),
        ),
        ("markers", fmt_opt(num(r, &["input", "markers"]), 0)),
    ];
    for (k, v) in rows {
        w!(out, "<tr><td>{k}</td><td>{v}</td></tr>");
    }
    let rig_from = inputs
        .rig
        .as_ref()
        .map_or_else(|| "–".to_owned(), |(_, f)| esc(f));
    w!(out, "<tr><td>rig</td><td>{rig_from}</td></tr>");
    w!(
        out,
        "<tr><td>total time</td><td>{} s</td></tr>",
        fmt_opt(num(r, &["timing", "total_seconds"]), 2)
    );
    out.push_str("</table><table><tr><th>Stage</th><th>Headline</th><th>Verdict</th></tr>");
    let calib = num(r, &["calibration", "reprojection_rms_px"]);
    let rmse = num(r, &["reconstruction", "rmse_mm"]);
    let crlb = num(r, &["reconstruction", "crlb_mm"]);
    let ratio = rmse.zip(crlb).filter(|(_, c)| *c > 0.0).map(|(a, b)| a / b);
    let residual = num(r, &["reconstruction", "mean_residual_px"]);
    let recall = num(r, &["reconstruction", "recall"]);
    let accuracy = num(r, &["labelling", "accuracy"]);
    let swaps = num(r, &["labelling", "swaps"]);
    let filled = num(r, &["gap_fill", "filled_samples"]);
    let ik_rms = num(r, &["ik", "marker_rms_mm"]);
    let ik_max = num(r, &["ik", "marker_max_mm"]);
    let angle = num(r, &["ik", "joint_angle_rmse_deg"]);
    let stage = |out: &mut String, name: &str, ran: bool, headline: String, v: &str| {
        if ran {
            w!(
                out,
                "<tr><td>{name}</td><td>{headline}</td><td>{v}</td></tr>"
            );
        } else {
            w!(
                out,
                "<tr><td>{name}</td><td class=\"notrun\">not run</td><td></td></tr>"
            );
        }
    };
    stage(
        out,
        "calibration",
        calib.is_some(),
        format!(
            "reprojection RMS {} px; rotation error {} µrad; centre error {} mm",
            fmt_opt(calib, 3),
            fmt_opt(num(r, &["calibration", "rotation_error_urad"]), 1),
            fmt_opt(num(r, &["calibration", "center_error_mm"]), 3)
        ),
        verdict(calib, 0.5, 1.0, true),
    );
    stage(
        out,
        "reconstruction",
        residual.is_some() || rmse.is_some(),
        format!(
            "mean residual {} px; RMS {} mm vs CRLB {} mm (ratio {}); recall {} %",
            fmt_opt(residual, 3),
            fmt_opt(rmse, 3),
            fmt_opt(crlb, 3),
            fmt_opt(ratio, 3),
            fmt_opt(recall.map(|x| x * 100.0), 2)
        ),
        if ratio.is_some() {
            verdict(ratio, 1.2, 2.0, true)
        } else {
            verdict(residual, 0.5, 1.0, true)
        },
    );
    stage(
        out,
        "labelling",
        accuracy.is_some() || inputs.take.is_some(),
        format!(
            "accuracy {} %; swaps {}",
            fmt_opt(accuracy.map(|x| x * 100.0), 3),
            fmt_opt(swaps, 0)
        ),
        verdict(accuracy, 0.99, 0.95, false),
    );
    stage(
        out,
        "gap fill",
        filled.is_some(),
        format!(
            "{} samples filled; fill RMS {} mm",
            fmt_opt(filled, 0),
            fmt_opt(num(r, &["gap_fill", "rmse_mm"]), 3)
        ),
        "",
    );
    stage(
        out,
        "IK solve",
        ik_rms.is_some(),
        format!(
            "marker RMS {} mm (max {} mm); joint angles {} ° RMSE",
            fmt_opt(ik_rms, 2),
            fmt_opt(ik_max, 2),
            fmt_opt(angle, 2)
        ),
        verdict(ik_rms, 5.0, 10.0, true),
    );
    out.push_str("</table></div>");
    out.push_str(
        "<p class=\"note\">Verdicts: calibration good ≤ 0.5 px, check ≤ 1 px; reconstruction RMS/CRLB good ≤ 1.2, check ≤ 2 (mean residual ≤ 0.5 / 1 px without ground truth); labelling accuracy good ≥ 99 %, check ≥ 95 %; IK marker RMS good ≤ 5 mm, check ≤ 10 mm. </p>",
    );
    match &inputs.settings {
        Some(text) => {
            let _ = write!(
                out,
                "<details><summary>Stage settings (settings.toml)</summary><pre>{}</pre></details>",
                esc(text)
            );
        }
        None => out.push_str(
            "<p class=\"note\">Stage settings: no settings.toml in the folder (the run did not record them).</p>",
        ),
    }
    if let Some(ws) = r.and_then(|r| r.get("warnings")).and_then(Value::as_array) {
        if !ws.is_empty() {
            out.push_str("<h3>Warnings</h3><ul class=\"warn\">");
            for wv in ws {
                w!(out, "<li>{}</li>", esc(wv.as_str().unwrap_or_default()));
            }
            out.push_str("</ul>");
        }
    }
    w!(
        out,
        "<p class=\"note\">Files read: {}.</p></section>",
        esc(&inputs.files.join(", "))
    );
}

pub(super) fn calibration(out: &mut String, inputs: &ReportInputs) {
    open_section(out, "calibration");
    let r = inputs.report.as_ref();
    let per_camera: Vec<&Value> = r
        .and_then(|r| r.get("calibration"))
        .and_then(|c| c.get("per_camera"))
        .and_then(Value::as_array)
        .map(|a| a.iter().collect())
        .unwrap_or_default();
    if inputs.rig.is_none() && per_camera.is_empty() {
        not_run(
            out,
            "no rig.json / rig_calibrated.json and no calibration in report.json",
        );
        out.push_str("</section>");
        return;
    }
    let mut names: Vec<String> = inputs
        .rig
        .as_ref()
        .map(|(rig, _)| rig.cameras.iter().map(|c| c.name.clone()).collect())
        .unwrap_or_default();
    for c in &per_camera {
        if let Some(n) = c.get("name").and_then(Value::as_str) {
            if !names.iter().any(|x| x == n) {
                names.push(n.to_owned());
            }
        }
    }
    let image_err = |n: &str| {
        per_camera
            .iter()
            .find(|c| c.get("name").and_then(Value::as_str) == Some(n))
            .and_then(|c| c.get("image_error_px"))
            .and_then(Value::as_f64)
    };
    let world_err = |n: &str| {
        per_camera
            .iter()
            .find(|c| c.get("name").and_then(Value::as_str) == Some(n))
            .and_then(|c| c.get("world_error_mm"))
            .and_then(Value::as_f64)
    };
    let mut errs: Vec<f64> = names.iter().filter_map(|n| image_err(n)).collect();
    errs.sort_by(f64::total_cmp);
    let median = errs.get(errs.len() / 2).copied();
    let total_points = inputs.points.as_ref().map_or(0, |p| p.rows);
    let coverage = |n: &str| -> Option<f64> {
        let p = inputs.points.as_ref()?;
        let c = p.cameras.iter().position(|x| x == n)?;
        let seen: u64 = p.camera_points.get(c)?.iter().map(|v| u64::from(*v)).sum();
        Some(100.0 * seen as f64 / total_points.max(1) as f64)
    };
    out.push_str("<table class=\"wide\"><tr><th>camera</th><th>image error (px)</th><th>world error (mm)</th><th>points seen (%)</th><th>image (px)</th><th>focal (px)</th><th>position x, y, z (m)</th><th>verdict</th></tr>");
    for n in &names {
        let cam = inputs
            .rig
            .as_ref()
            .and_then(|(rig, _)| rig.cameras.iter().find(|c| &c.name == n));
        let ie = image_err(n);
        let v = match (ie, median) {
            (Some(e), Some(m)) if e > 2.0 * m && e > 0.3 => {
                r#"<span class="v check">check: 2× median</span>"#
            }
            (Some(e), _) if e > 1.0 => r#"<span class="v poor">poor</span>"#,
            (Some(_), _) => r#"<span class="v good">good</span>"#,
            _ => "",
        };
        w!(
            out,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{v}</td></tr>",
            esc(n),
            fmt_opt(ie, 3),
            fmt_opt(world_err(n), 3),
            fmt_opt(coverage(n), 1),
            cam.map_or_else(|| "–".into(), |c| format!("{} × {}", c.image_size_px[0], c.image_size_px[1])),
            cam.map_or_else(|| "–".into(), |c| format!("{:.0}", c.intrinsics.fx)),
            cam.map_or_else(
                || "–".into(),
                |c| {
                    let t = c.world_from_camera.translation_m;
                    format!("{:.3}, {:.3}, {:.3}", t.x, t.y, t.z)
                }
            ),
        );
    }
    out.push_str("</table>");
    if !errs.is_empty() {
        let bars: Vec<(String, f64, &str)> = names
            .iter()
            .filter_map(|n| image_err(n).map(|e| (n.clone(), e, BLUE)))
            .collect();
        bar_list(out, "Per-camera image error", "image error (px)", &bars);
    }
    match &inputs.rig {
        Some((rig, from)) => top_view(out, rig, from, inputs.take.as_ref()),
        None => not_run(out, "top view: no rig file"),
    }
    out.push_str("</section>");
}

/// Plan view (X right, Y up) of the cameras, their view directions and the extent of the
/// markers (the capture volume actually used).
pub(super) fn top_view(out: &mut String, rig: &CameraRig, from: &str, take: Option<&MarkerTake>) {
    let centres: Vec<(String, DVec3, DVec3)> = rig
        .cameras
        .iter()
        .map(|c| {
            let world_from_camera = c.world_from_camera;
            let view_in_world = world_from_camera.rotation_xyzw * DVec3::Z;
            (
                c.name.clone(),
                world_from_camera.translation_m,
                view_in_world,
            )
        })
        .collect();
    let volume = take.and_then(|t| {
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for m in 0..t.markers() {
            for p in t.trajectory(m).iter().flatten() {
                lo = lo.min(*p);
                hi = hi.max(*p);
            }
        }
        lo.is_finite().then_some((lo, hi))
    });
    let xs = centres
        .iter()
        .map(|c| c.1.x)
        .chain(volume.iter().flat_map(|v| [v.0.x, v.1.x]));
    let ys = centres
        .iter()
        .map(|c| c.1.y)
        .chain(volume.iter().flat_map(|v| [v.0.y, v.1.y]));
    let (mut x, mut y) = (padded_range(xs, false), padded_range(ys, false));
    // Equal scale on both axes: widen the narrower range.
    let h = 560.0;
    let plot_w = PLOT_W - 78.0 - 20.0;
    let plot_h = h - 34.0 - 50.0;
    let sx = (x.1 - x.0) / plot_w;
    let sy = (y.1 - y.0) / plot_h;
    let s = sx.max(sy) * 1.1;
    let (cx, cy) = (f64::midpoint(x.0, x.1), f64::midpoint(y.0, y.1));
    x = (cx - s * plot_w / 2.0, cx + s * plot_w / 2.0);
    y = (cy - s * plot_h / 2.0, cy + s * plot_h / 2.0);
    let plot = Plot::new(h, x, y);
    plot.open(
        out,
        &format!("Rig, top view ({from})"),
        "world x (m)",
        "world y (m)",
    );
    if let Some((lo, hi)) = volume {
        w!(
            out,
            r#"<rect x="{}" y="{}" width="{}" height="{}" fill="{GREEN}" fill-opacity="0.15" stroke="{GREEN}" stroke-dasharray="6 4"/>"#,
            plot.px(lo.x),
            plot.py(hi.y),
            r1(plot.px(hi.x) - plot.px(lo.x)),
            r1(plot.py(lo.y) - plot.py(hi.y))
        );
    }
    let arrow = 0.08 * (x.1 - x.0);
    for (name, c, d) in &centres {
        let flat = glam::DVec2::new(d.x, d.y);
        let tip = flat
            .try_normalize()
            .map_or(glam::DVec2::ZERO, |u| u * arrow * flat.length().max(0.3));
        w!(
            out,
            r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{ORANGE}" stroke-width="2.5"/><circle cx="{}" cy="{}" r="6" fill="{BLUE}"/><text x="{}" y="{}" class="lg">{}</text>"#,
            plot.px(c.x),
            plot.py(c.y),
            plot.px(c.x + tip.x),
            plot.py(c.y + tip.y),
            plot.px(c.x),
            plot.py(c.y),
            plot.px(c.x) + 8.0,
            plot.py(c.y) - 8.0,
            esc(name)
        );
    }
    plot.legend(
        out,
        &[
            ("camera centre", BLUE),
            ("view direction (projected)", ORANGE),
            ("markers' extent", GREEN),
        ],
    );
    out.push_str("</svg>");
}

pub(super) fn reconstruction(
    out: &mut String,
    inputs: &ReportInputs,
    rate_hz: Option<f64>,
    notes: &mut Notes,
) {
    open_section(out, "reconstruction");
    let r = inputs.report.as_ref();
    let rmse = num(r, &["reconstruction", "rmse_mm"]);
    let crlb = num(r, &["reconstruction", "crlb_mm"]);
    let (time_label, to_x) = time_axis(rate_hz);
    match (rmse, crlb) {
        (Some(a), Some(b)) => bar_list(
            out,
            &format!(
                "RMS 3D error vs Cramér–Rao bound (ratio {:.3})",
                a / b.max(1e-12)
            ),
            "3D error (mm)",
            &[
                ("RMS error".to_owned(), a, ORANGE),
                ("CRLB".to_owned(), b, BLUE),
            ],
        ),
        _ => not_run(out, "RMS vs CRLB needs ground truth (none in report.json)"),
    }
    let Some(p) = inputs.points.as_ref() else {
        not_run(out, "no points.csv in the folder (per-point plots need it; `reconstruct --points-csv` writes it)");
        out.push_str("</section>");
        return;
    };
    let frames = p.points_per_frame.len();
    let mut points = Decimator::new(frames, MAX_PLOT_BUCKETS);
    let mut x_ends = XEnds::default();
    for (f, v) in p.points_per_frame.iter().enumerate() {
        let x = to_x(f as f64);
        x_ends.push(x);
        points.push(x, Some(f64::from(*v)));
    }
    let points = points.finish();
    line_plot(
        out,
        "Points per frame",
        &time_label,
        "points (count)",
        x_ends.0,
        &[Series {
            name: "points".into(),
            colour: BLUE,
            lines: &points.lines,
        }],
        true,
    );
    if points.decimated {
        notes.decimated.push(format!(
            "points per frame: {frames} frames as {MAX_PLOT_BUCKETS} min/max buckets"
        ));
    }
    // Contribution of each camera over time.
    let per = frames.div_ceil(HEATMAP_COLUMNS).max(1);
    let rows: Vec<(String, Vec<f64>)> = p
        .cameras
        .iter()
        .zip(&p.camera_points)
        .map(|(n, v)| (n.clone(), bucket_mean(v, frames, HEATMAP_COLUMNS)))
        .collect();
    heatmap(
        out,
        "contribution",
        "Points each camera contributed to, over time",
        &time_label,
        "points/frame",
        (to_x(0.0), to_x(frames as f64)),
        &rows,
    );
    if per > 1 {
        notes
            .decimated
            .push(format!("camera contributions: means over {per} frames"));
    }
    // Residuals: overall histogram and a per-camera heat map, cut at the 99.9th percentile.
    let mut total = vec![0u64; RESIDUAL_BINS];
    for h in &p.residual_hist {
        for (t, c) in total.iter_mut().zip(h) {
            *t += c;
        }
    }
    let last = cut_bin(&total);
    let edges: Vec<f64> = (0..=last + 1).map(|i| i as f64 * RESIDUAL_BIN_PX).collect();
    histogram(
        out,
        "Reprojection residual, all cameras",
        "residual (px)",
        "observations (count)",
        &edges,
        total.get(..=last).unwrap_or_default(),
        BLUE,
    );
    let rows: Vec<(String, Vec<f64>)> = p
        .cameras
        .iter()
        .zip(&p.residual_hist)
        .map(|(n, h)| {
            let sum: u64 = h.iter().sum();
            (
                n.clone(),
                h.iter()
                    .take(last + 1)
                    .map(|c| *c as f64 / sum.max(1) as f64)
                    .collect(),
            )
        })
        .collect();
    heatmap(
        out,
        "residual",
        "Reprojection residual per camera (share of the camera's observations)",
        "residual (px)",
        "share",
        (0.0, (last + 1) as f64 * RESIDUAL_BIN_PX),
        &rows,
    );
    if total.last().copied().unwrap_or(0) > 0 {
        w!(
            out,
            "<p class=\"note\">{} observations above {:.1} px are counted in the last bin.</p>",
            total.last().copied().unwrap_or(0),
            (RESIDUAL_BINS - 1) as f64 * RESIDUAL_BIN_PX
        );
    }
    // σ per point, and per marker when points are labelled.
    let last = cut_bin(&p.sigma_hist);
    let edges: Vec<f64> = (0..=last + 1).map(|i| i as f64 * SIGMA_BIN_MM).collect();
    histogram(
        out,
        "Predicted 3D uncertainty σ of each point",
        "σ (mm)",
        "points (count)",
        &edges,
        p.sigma_hist.get(..=last).unwrap_or_default(),
        GREEN,
    );
    if p.sigma_by_label.is_empty() {
        out.push_str("<p class=\"note\">σ per marker: the points are unlabelled (anonymous reconstruction), so σ is shown over all points.</p>");
    } else {
        let bars: Vec<(String, f64, &str)> = p
            .sigma_by_label
            .iter()
            .map(|(n, (s, c))| (n.clone(), s / (*c).max(1) as f64, GREEN))
            .collect();
        bar_list(out, "Mean σ per marker", "σ (mm)", &bars);
    }
    out.push_str("</section>");
}

/// The last histogram bin worth showing: the one holding the 99.9th percentile (at least 10).
pub(super) fn cut_bin(h: &[u64]) -> usize {
    let total: u64 = h.iter().sum();
    let mut acc = 0u64;
    for (i, c) in h.iter().enumerate() {
        acc += c;
        if acc as f64 >= 0.999 * total as f64 {
            return i.max(10).min(h.len().saturating_sub(1));
        }
    }
    h.len().saturating_sub(1)
}

/// The x-axis label and frame → x mapping: seconds when the rate is known.
pub(super) fn time_axis(rate_hz: Option<f64>) -> (String, Box<dyn Fn(f64) -> f64>) {
    match rate_hz {
        Some(r) => ("time (s)".to_owned(), Box::new(move |f| f / r)),
        None => ("frame (count)".to_owned(), Box::new(|f| f)),
    }
}

pub(super) fn labelling(
    out: &mut String,
    inputs: &ReportInputs,
    rate_hz: Option<f64>,
    notes: &mut Notes,
) {
    open_section(out, "labelling");
    let Some(t) = inputs.take.as_ref() else {
        not_run(out, "no cleaned.c3d in the folder");
        out.push_str("</section>");
        return;
    };
    let (time_label, to_x) = time_axis(rate_hz);
    let named: Vec<usize> = (0..t.markers())
        .filter(|m| !is_unnamed(&t.names[*m]))
        .collect();
    let unnamed: Vec<usize> = (0..t.markers())
        .filter(|m| is_unnamed(&t.names[*m]))
        .collect();
    let collapse = unnamed.len() > MAX_UNNAMED_ROWS;
    let rows = named.len() + if collapse { 1 } else { unnamed.len() };
    let columns = (TIMELINE_CELLS / rows.max(1))
        .clamp(50, 1000)
        .min(t.frames.max(1));
    let per = t.frames.div_ceil(columns).max(1);
    let bins = t.frames.div_ceil(per);
    if per > 1 {
        notes.decimated.push(format!(
            "timeline: {} frames as {bins} cells of {per} frames, each showing the least-measured state in it",
            t.frames
        ));
    }
    let row_h = 14.0;
    let (left, right, top) = (110.0, 20.0, 40.0);
    let h = top + row_h * rows as f64 + 56.0;
    let x0 = left;
    let x1 = PLOT_W - right;
    let cell_w = (x1 - x0) / bins.max(1) as f64;
    w!(
        out,
        r#"<svg class="plot" data-plot="timeline" viewBox="0 0 {PLOT_W} {h}" role="img" aria-label="Labelling timeline"><title>Labelling timeline</title><text x="{x0}" y="20" class="pt">Marker timeline by provenance</text>"#
    );
    let mut used: Vec<Class> = Vec::new();
    let mut row = 0usize;
    let mut draw_row =
        |out: &mut String, label: &str, m: usize, unnamed_row: bool, used: &mut Vec<Class>| {
            let y = top + row_h * row as f64;
            w!(
                out,
                r#"<text x="{}" y="{}" class="ty sm">{}</text>"#,
                x0 - 6.0,
                y + 11.0,
                esc(label)
            );
            let prov = t.trajectory_provenance(m);
            // Run-length encode the bins' classes into rectangles.
            let mut run: Option<(usize, Class)> = None;
            let flush = |out: &mut String, start: usize, end: usize, c: Class| {
                if unnamed_row && c == Class::Missing {
                    return;
                }
                let colour = if unnamed_row && c == Class::Measured {
                    GREY
                } else {
                    class_colour(c)
                };
                w!(
                    out,
                    r#"<rect x="{}" y="{y}" width="{}" height="{}" fill="{colour}"/>"#,
                    r1(x0 + start as f64 * cell_w),
                    r1((end - start) as f64 * cell_w + 0.2),
                    row_h - 2.0
                );
            };
            for b in 0..bins {
                let a = b * per;
                let z = ((b + 1) * per).min(prov.len());
                let classes = prov
                    .get(a..z)
                    .unwrap_or_default()
                    .iter()
                    .map(|p| class_of(*p));
                // A named marker's cell shows its worst state (a one-frame gap stays
                // visible); an unnamed trajectory's shows whether it exists there at all.
                let c = if unnamed_row {
                    classes.min()
                } else {
                    classes.max()
                }
                .unwrap_or(Class::Missing);
                if !(unnamed_row || used.contains(&c)) {
                    used.push(c);
                }
                match run {
                    Some((_, rc)) if rc == c => {}
                    Some((s, rc)) => {
                        flush(out, s, b, rc);
                        run = Some((b, c));
                    }
                    None => run = Some((b, c)),
                }
            }
            if let Some((s, rc)) = run {
                flush(out, s, bins, rc);
            }
            row += 1;
        };
    for &m in &named {
        draw_row(out, &t.names[m], m, false, &mut used);
    }
    if collapse {
        // One row: the share of unnamed trajectories present in each cell.
        let y = top + row_h * row as f64;
        w!(
            out,
            r#"<text x="{}" y="{}" class="ty sm">*N ({})</text>"#,
            x0 - 6.0,
            y + 11.0,
            unnamed.len()
        );
        let mut present = vec![0usize; bins];
        for &m in &unnamed {
            let prov = t.trajectory_provenance(m);
            for (b, slot) in present.iter_mut().enumerate() {
                let a = b * per;
                let z = ((b + 1) * per).min(prov.len());
                if prov
                    .get(a..z)
                    .unwrap_or_default()
                    .iter()
                    .any(|p| *p != Provenance::Missing)
                {
                    *slot += 1;
                }
            }
        }
        let max = present.iter().copied().max().unwrap_or(0).max(1);
        for (b, n) in present.iter().enumerate() {
            if *n > 0 {
                w!(
                    out,
                    r#"<rect x="{}" y="{y}" width="{}" height="{}" fill="{GREY}" fill-opacity="{:.2}"/>"#,
                    r1(x0 + b as f64 * cell_w),
                    r1(cell_w + 0.2),
                    row_h - 2.0,
                    (*n as f64 / max as f64).max(0.1)
                );
            }
        }
    } else {
        for &m in &unnamed {
            draw_row(out, &t.names[m], m, true, &mut used);
        }
    }
    let y1 = top + row_h * rows as f64;
    let (xt, xd) = nice_ticks(to_x(0.0), to_x(t.frames as f64), 10);
    let span = (to_x(t.frames as f64) - to_x(0.0)).max(1e-12);
    for tv in xt {
        let px = r1(x0 + (tv - to_x(0.0)) / span * (x1 - x0));
        w!(
            out,
            r#"<line x1="{px}" y1="{y1}" x2="{px}" y2="{}" class="ax"/><text x="{px}" y="{}" class="tx">{tv:.xd$}</text>"#,
            y1 + 4.0,
            y1 + 16.0
        );
    }
    w!(
        out,
        r#"<text x="{}" y="{}" class="xl">{}</text>"#,
        f64::midpoint(x0, x1),
        h - 8.0,
        esc(&time_label)
    );
    used.sort();
    let mut legend: Vec<(String, &str)> = used
        .iter()
        .map(|c| (class_name(*c), class_colour(*c)))
        .collect();
    if !unnamed.is_empty() {
        legend.push(("unnamed *N".to_owned(), GREY));
    }
    let mut lx = x1;
    for (name, colour) in legend.iter().rev() {
        lx -= 14.0 + 6.8 * name.chars().count() as f64 + 16.0;
        w!(
            out,
            r#"<rect x="{}" y="10" width="12" height="12" fill="{colour}"/><text x="{}" y="20" class="lg">{}</text>"#,
            r1(lx),
            r1(lx + 16.0),
            esc(name)
        );
    }
    out.push_str("</svg>");
    // Sample counts of the named markers by class; unnamed trajectories by presence.
    let mut by_class: BTreeMap<Class, usize> = BTreeMap::new();
    for &m in &named {
        for p in t.trajectory_provenance(m) {
            *by_class.entry(class_of(*p)).or_default() += 1;
        }
    }
    let unnamed_samples: usize = unnamed
        .iter()
        .map(|m| t.trajectory(*m).iter().flatten().count())
        .sum();
    out.push_str("<table><tr><th>named-marker samples</th><th>count</th><th>share (%)</th></tr>");
    let total = named.len() * t.frames;
    for (c, n) in &by_class {
        w!(
            out,
            "<tr><td>{}</td><td>{n}</td><td>{:.2}</td></tr>",
            esc(&class_name(*c)),
            100.0 * *n as f64 / total.max(1) as f64
        );
    }
    w!(
        out,
        "<tr><td>unnamed *N samples</td><td>{unnamed_samples}</td><td></td></tr></table>"
    );
    let swaps = num(inputs.report.as_ref(), &["labelling", "swaps"]);
    w!(
        out,
        "<p class=\"note\">{} named markers, {} unnamed trajectories (*N){}. Swaps found against ground truth: {}. Label confidence is not stored in the take, so it is not shown.</p>",
        named.len(),
        unnamed.len(),
        if collapse { ", drawn as one row shaded by how many are present" } else { "" },
        fmt_opt(swaps, 0)
    );
    swaps_fixed(out, inputs, rate_hz);
    out.push_str("</section>");
}

/// Most repaired swaps listed.
const SWAPS_SHOWN: usize = 200;

/// The swaps the labeller repaired (report.json `labelling.swaps_fixed`), as a table.
fn swaps_fixed(out: &mut String, inputs: &ReportInputs, rate_hz: Option<f64>) {
    let list = inputs
        .report
        .as_ref()
        .and_then(|r| r.get("labelling"))
        .and_then(|l| l.get("swaps_fixed"))
        .and_then(Value::as_array);
    let Some(list) = list else {
        out.push_str(
            "<p class=\"note\">Swaps fixed: not recorded (labelling did not run with a model).</p>",
        );
        return;
    };
    if list.is_empty() {
        out.push_str("<p class=\"note\">Swaps fixed by the labeller: none.</p>");
        return;
    }
    w!(
        out,
        "<h3>Swaps fixed by the labeller ({})</h3><table><tr><th>marker</th><th>frame</th><th>time (s)</th></tr>",
        list.len()
    );
    for item in list.iter().take(SWAPS_SHOWN) {
        let marker = item.get("marker").and_then(Value::as_str).unwrap_or("");
        let frame = item.get("frame").and_then(Value::as_u64);
        let time = frame
            .zip(rate_hz)
            .map_or_else(String::new, |(f, r)| format!("{:.3}", f as f64 / r));
        w!(
            out,
            "<tr><td>{}</td><td>{}</td><td>{time}</td></tr>",
            esc(marker),
            frame.map_or_else(String::new, |f| f.to_string())
        );
    }
    out.push_str("</table>");
    if list.len() > SWAPS_SHOWN {
        w!(
            out,
            "<p class=\"note\">… and {} more.</p>",
            list.len() - SWAPS_SHOWN
        );
    }
}

pub(super) fn solve(
    out: &mut String,
    inputs: &ReportInputs,
    rate_hz: Option<f64>,
    notes: &mut Notes,
) {
    open_section(out, "solve");
    let (time_label, to_x) = time_axis(rate_hz);
    match inputs.ik.as_ref().filter(|ik| ik.rows > 0) {
        None => not_run(
            out,
            "no ik_frames.csv in the folder (the skeleton solve did not run)",
        ),
        Some(ik) => {
            // The reduced series hold frame numbers as x.
            let in_time = |d: &Decimated| -> Vec<Vec<(f64, f64)>> {
                d.lines
                    .iter()
                    .map(|l| l.iter().map(|&(f, y)| (to_x(f), y)).collect())
                    .collect()
            };
            let (rms, max) = (in_time(&ik.rms_mm), in_time(&ik.max_mm));
            line_plot(
                out,
                "Marker error per frame",
                &time_label,
                "marker error (mm)",
                ik.frames.0.map(|(a, b)| (to_x(a), to_x(b))),
                &[
                    Series {
                        name: "RMS".into(),
                        colour: BLUE,
                        lines: &rms,
                    },
                    Series {
                        name: "max".into(),
                        colour: VERMILLION,
                        lines: &max,
                    },
                ],
                true,
            );
            if ik.rms_mm.decimated || ik.max_mm.decimated {
                notes.decimated.push(format!(
                    "marker error: {} frames as {MAX_PLOT_BUCKETS} min/max buckets",
                    ik.rows
                ));
            }
            let worst: Vec<(&str, usize)> = ik
                .worst_marker
                .iter()
                .map(|(m, c)| (m.as_str(), *c))
                .collect();
            let term = &ik.termination;
            let mut worst = worst;
            worst.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
            let bars: Vec<(String, f64, &str)> = worst
                .iter()
                .take(12)
                .map(|(n, c)| ((*n).to_owned(), *c as f64, ORANGE))
                .collect();
            bar_list(
                out,
                "Worst marker: frames where each marker had the largest error (top 12)",
                "frames (count)",
                &bars,
            );
            out.push_str("<table><tr><th>termination</th><th>frames</th></tr>");
            for (k, v) in term {
                w!(out, "<tr><td>{}</td><td>{v}</td></tr>", esc(k));
            }
            out.push_str("</table>");
            if ik.capped == 0 {
                out.push_str("<p class=\"note\">No frame stopped at the iteration cap.</p>");
            } else {
                let list: Vec<String> = ik.capped_first.iter().map(u32::to_string).collect();
                w!(
                    out,
                    "<p class=\"note\">{} frames stopped at the iteration cap: {}{}.</p>",
                    ik.capped,
                    list.join(", "),
                    if ik.capped > CAPPED_LISTED {
                        ", …"
                    } else {
                        ""
                    }
                );
            }
        }
    }
    match inputs.angles.as_ref().filter(|a| !a.columns.is_empty()) {
        None => not_run(out, "no joint_angles.csv in the folder"),
        Some(a) => {
            let mut joints: Vec<String> = Vec::new();
            for (c, _) in &a.columns {
                let j = c
                    .strip_suffix("_deg")
                    .and_then(|s| s.rsplit_once('_'))
                    .map_or(c.as_str(), |x| x.0);
                if !joints.iter().any(|x| x == j) {
                    joints.push(j.to_owned());
                }
            }
            let mut decimated = false;
            for j in &joints {
                let series: Vec<Series> = a
                    .columns
                    .iter()
                    .filter(|(c, _)| {
                        c.strip_suffix("_deg")
                            .and_then(|s| s.rsplit_once('_'))
                            .is_some_and(|x| x.0 == j)
                    })
                    .enumerate()
                    .map(|(i, (c, v))| {
                        decimated |= v.decimated;
                        Series {
                            name: c
                                .strip_suffix("_deg")
                                .and_then(|s| s.rsplit_once('_'))
                                .map_or(c.clone(), |x| x.1.to_owned()),
                            colour: SERIES[i % SERIES.len()],
                            lines: &v.lines,
                        }
                    })
                    .collect();
                line_plot(
                    out,
                    &format!("{j} joint angles"),
                    "time (s)",
                    "angle (°)",
                    a.time_s.0,
                    &series,
                    false,
                );
            }
            if decimated {
                notes.decimated.push(format!(
                    "joint angles: {} rows as {MAX_PLOT_BUCKETS} min/max buckets",
                    a.rows
                ));
            }
        }
    }
    out.push_str("</section>");
}

/// Millimetres as integers: compact and exact enough for a picture.
pub(super) fn mm(v: f64) -> i64 {
    (v * 1000.0).round() as i64
}

pub(super) fn view3d(out: &mut String, inputs: &ReportInputs, notes: &mut Notes) {
    open_section(out, "view3d");
    let joints = inputs.joints.as_ref().filter(|j| !j.frames.is_empty());
    let take = inputs.take.as_ref().filter(|t| t.frames > 0);
    if joints.is_none() && take.is_none() {
        not_run(out, "no solved_joints.csv and no cleaned.c3d in the folder");
        out.push_str("</section>");
        return;
    }
    // Frames shown: take frames (numbered from first_frame) or the solved frames.
    let frame_numbers: Vec<u32> = match (take, joints) {
        (Some(t), _) => (0..t.frames).map(|f| t.first_frame + f as u32).collect(),
        (None, Some(j)) => j.frames.clone(),
        (None, None) => Vec::new(),
    };
    let (shown, stride) = view_frames(&frame_numbers);
    if stride > 1 {
        notes
            .decimated
            .push(format!("3D view: every {stride}th frame"));
    }
    let mut data = String::new();
    w!(
        data,
        "{{\"frames\":{},",
        serde_json::to_string(&shown).unwrap_or_default()
    );
    w!(data, "\"rate\":{},", take.map_or(0.0, |t| t.rate_hz));
    // Markers: [x, y, z, class] per marker per shown frame; class 0 measured, 1 filled, 2 unnamed.
    let markers: Vec<usize> = take.map(|t| (0..t.markers()).collect()).unwrap_or_default();
    data.push_str("\"m\":[");
    if let Some(t) = take {
        for (k, &fnum) in shown.iter().enumerate() {
            let f = (fnum - t.first_frame) as usize;
            if k > 0 {
                data.push(',');
            }
            data.push('[');
            let mut first = true;
            for &m in &markers {
                let Some(p) = t.position(m, f) else { continue };
                let class = if is_unnamed(&t.names[m]) {
                    2
                } else {
                    u8::from(!t.provenance(m, f).is_measured())
                };
                if !first {
                    data.push(',');
                }
                first = false;
                w!(data, "{},{},{},{class}", mm(p.x), mm(p.y), mm(p.z));
            }
            data.push(']');
        }
    }
    data.push_str("],\"j\":[");
    let mut edges: Vec<(usize, usize)> = Vec::new();
    if let Some(j) = joints {
        let n = j.names.len();
        let index: BTreeMap<u32, usize> = j.held.iter().enumerate().map(|(i, f)| (*f, i)).collect();
        for (k, fnum) in shown.iter().enumerate() {
            if k > 0 {
                data.push(',');
            }
            data.push('[');
            if let Some(&fi) = index.get(fnum) {
                for ji in 0..n {
                    if ji > 0 {
                        data.push(',');
                    }
                    match j.positions_m.get(fi * n + ji).copied().flatten() {
                        Some(p) => w!(data, "{},{},{}", mm(p.x), mm(p.y), mm(p.z)),
                        None => data.push_str("null,null,null"),
                    }
                }
            }
            data.push(']');
        }
        if let Some(sk) = inputs.skeleton.as_ref() {
            for s in &sk.segments {
                let Some(parent) = s.parent.and_then(|p| sk.segments.get(p)) else {
                    continue;
                };
                let a = j.names.iter().position(|x| *x == parent.name);
                let b = j.names.iter().position(|x| *x == s.name);
                if let (Some(a), Some(b)) = (a, b) {
                    edges.push((a, b));
                }
            }
        }
    }
    data.push_str("],\"e\":[");
    for (i, (a, b)) in edges.iter().enumerate() {
        if i > 0 {
            data.push(',');
        }
        w!(data, "[{a},{b}]");
    }
    data.push_str("]}");
    // Inside <script>, "<" must never start "</script>"; the data has no strings but be safe.
    let data = data.replace('<', "\\u003c");
    w!(
        out,
        r#"<div class="view"><canvas id="view3d-canvas" width="1180" height="560" aria-label="3D view of markers and skeleton"></canvas><div class="controls"><label>frame <input id="view3d-frame" type="range" min="0" max="{}" value="0" step="1"></label> <label>azimuth <input id="view3d-az" type="range" min="-180" max="180" value="-60" step="1"></label> <span id="view3d-label"></span></div><p class="note">Orthographic view, Z up, looking down 20°; floor grid in 1 m squares. Skeleton joint centres (black) from solved_joints.csv{}; markers from cleaned.c3d: <span style="color:{BLUE}">■</span> measured, <span style="color:{ORANGE}">■</span> filled, <span style="color:{GREY}">■</span> unnamed.</p></div><script type="application/json" id="view3d-data">{data}</script><script>{VIEW_JS}</script>"#,
        shown.len().saturating_sub(1),
        match (joints.is_some(), !edges.is_empty()) {
            (false, _) => " (absent)",
            (true, false) => " (bones not drawn: no skeleton.json in the folder)",
            (true, true) => "",
        }
    );
    out.push_str("</section>");
}
