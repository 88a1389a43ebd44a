//! `report.html`: one self-contained page a person reads after a run — summary,
//! calibration, reconstruction, labelling and gaps, solve and a 3D view — rendered from the
//! data of an output folder. Nothing here reads a file: the CLI (`cli::report`) reads the
//! folder into [`ReportInputs`] (streaming the large CSVs through [`PointsSummary`] and
//! friends) and [`render`] turns it into a string.
//!
//! ## Why SVG written here, not a plotting library
//! - **Offline**: the page must open from a file URL with the network off, so a library
//!   would have to be inlined; the smallest capable ones (uPlot ≈ 50 kB, Plotly ≈ 3.5 MB)
//!   would then dominate the page and its review.
//! - **Small**: line plots, bars, heat maps and a timeline need a few hundred lines of SVG
//!   writing; the data decides the page size, not a library.
//! - **No vendored licence**: nothing third-party is shipped inside our output.
//! - **Deterministic**: the same folder gives the same bytes (no client-side layout, no
//!   random ids), so tests can read the page as text and screenshots compare loosely.
//!
//! The only script is the 3D view's (a canvas 2D projection driven by a frame slider).
//!
//! ## Size
//! Every series is decimated before it is written: line plots keep the minimum and the
//! maximum of each of at most [`MAX_PLOT_BUCKETS`] buckets (so spikes survive), the
//! timeline has at most [`TIMELINE_CELLS`] cells, heat maps at most [`HEATMAP_COLUMNS`]
//! columns and the 3D view at most [`VIEW_FRAMES`] frames. A 10-minute take at 120 Hz stays
//! well under 5 MB; the page says where it decimated.
//!
//! ## Conventions
//! Inputs are SI (metres, seconds) except where the source file is in display units
//! already (`rms_mm`, `_deg` columns, `residuals_px`, `sigma_mm`); axis labels carry units.
//! Colours are the Okabe–Ito palette (safe for the common colour-vision deficiencies).

/// `write!` into a `String`, which cannot fail.
macro_rules! w {
    ($out:expr, $($arg:tt)*) => {{
        let _ = write!($out, $($arg)*);
    }};
}

mod data;
mod sections;
mod svg;

use std::fmt::Write as _;

use calibration::CameraRig;
use serde_json::Value;

use crate::skeleton::Skeleton;
use crate::track::take::MarkerTake;
use sections::{calibration, labelling, num, reconstruction, solve, summary, view3d};
use svg::esc;

pub use data::{
    chosen_angle_columns, view_frames, Decimated, Decimator, IkFrame, IkFrames, IkFramesBuilder,
    JointAngles, JointAnglesBuilder, PointsSummary, SolvedJoints, XEnds, CAPPED_LISTED,
};

/// Most buckets of a decimated line series (each keeps its minimum and maximum).
pub const MAX_PLOT_BUCKETS: usize = 600;
/// Most cells (rows × columns) of the labelling timeline.
pub const TIMELINE_CELLS: usize = 24_000;
/// Most time columns of a heat map.
pub const HEATMAP_COLUMNS: usize = 200;
/// Most frames in the 3D view.
pub const VIEW_FRAMES: usize = 240;
/// More unnamed `*N` trajectories than this are drawn as one summary row.
pub const MAX_UNNAMED_ROWS: usize = 4;
/// Width of a residual histogram bin, pixels.
pub const RESIDUAL_BIN_PX: f64 = 0.02;
/// Residual histogram bins (the last one collects everything above).
pub const RESIDUAL_BINS: usize = 250;
/// Width of a σ histogram bin, millimetres.
pub const SIGMA_BIN_MM: f64 = 0.02;
/// σ histogram bins (the last one collects everything above).
pub const SIGMA_BINS: usize = 250;
/// The largest frame number the accumulators take (a day at 1 kHz); rows above are
/// counted as rejected rather than allocating.
pub const MAX_FRAME: usize = 86_400_000;

/// Everything the page is rendered from; every part is optional (absent → "not run").
#[derive(Debug, Clone, Default)]
pub struct ReportInputs {
    /// Page title (the output folder's name).
    pub title: String,
    /// Files found in the folder (listed in the summary).
    pub files: Vec<String>,
    /// `report.json`, parsed.
    pub report: Option<Value>,
    /// The rig, and the file it came from.
    pub rig: Option<(CameraRig, String)>,
    /// `points.csv`, summarised.
    pub points: Option<PointsSummary>,
    /// `cleaned.c3d`.
    pub take: Option<MarkerTake>,
    /// `ik_frames.csv`.
    pub ik: Option<IkFrames>,
    /// Chosen columns of `joint_angles.csv`.
    pub angles: Option<JointAngles>,
    /// `solved_joints.csv`.
    pub joints: Option<SolvedJoints>,
    /// `skeleton.json` (bones for the 3D view).
    pub skeleton: Option<Skeleton>,
    /// `settings.toml`: the stage settings the run used, as text.
    pub settings: Option<String>,
}

/// The page's decimation notes, collected while rendering.
#[derive(Default)]
struct Notes {
    decimated: Vec<String>,
}

/// Renders the page.
pub fn render(inputs: &ReportInputs) -> String {
    let mut notes = Notes::default();
    let mut body = String::new();
    let rate_hz = num(inputs.report.as_ref(), &["input", "rate_hz"])
        .or(inputs.take.as_ref().map(|t| t.rate_hz))
        .filter(|r| *r > 0.0);
    summary(&mut body, inputs, rate_hz);
    calibration(&mut body, inputs);
    reconstruction(&mut body, inputs, rate_hz, &mut notes);
    labelling(&mut body, inputs, rate_hz, &mut notes);
    solve(&mut body, inputs, rate_hz, &mut notes);
    view3d(&mut body, inputs, &mut notes);

    let mut out = String::with_capacity(body.len() + 8192);
    w!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>capture-solver report: {}</title><style>{CSS}</style></head><body><main>",
        esc(&inputs.title)
    );
    w!(
        out,
        "<h1>capture-solver report: {}</h1><nav>",
        esc(&inputs.title)
    );
    for (id, name) in SECTIONS {
        w!(out, r##"<a href="#{id}">{name}</a>"##);
    }
    out.push_str("</nav>");
    if notes.decimated.is_empty() {
        out.push_str(
            r#"<p class="note" id="decimation">Every sample is plotted (no decimation).</p>"#,
        );
    } else {
        out.push_str(
            r#"<p class="note" id="decimation"><b>Decimated</b> to keep the page small: "#,
        );
        out.push_str(&esc(&notes.decimated.join("; ")));
        out.push_str(".</p>");
    }
    out.push_str(&body);
    out.push_str("</main></body></html>\n");
    out
}

/// Section ids and titles, in page order.
pub const SECTIONS: [(&str, &str); 6] = [
    ("summary", "Summary"),
    ("calibration", "Calibration"),
    ("reconstruction", "Reconstruction"),
    ("labelling", "Labelling and gaps"),
    ("solve", "Solve"),
    ("view3d", "3D view"),
];

/// The 3D view's script (canvas 2D, no library).
const VIEW_JS: &str = include_str!("view.js");
/// The page's style sheet.
const CSS: &str = include_str!("style.css");

#[cfg(test)]
mod tests {
    use super::svg::decimate;
    use super::*;
    use crate::track::take::{FillMethod, Provenance};
    use glam::DVec3;

    fn small_take(frames: usize, markers: usize, unnamed: usize) -> MarkerTake {
        let mut names: Vec<String> = (0..markers).map(|m| format!("M{m:02}")).collect();
        names.extend((1..=unnamed).map(|k| format!("*{k}")));
        let n = names.len();
        let mut t = MarkerTake::new(names, frames, 120.0);
        for m in 0..n {
            for f in 0..frames {
                let phase = f as f64 / 120.0 + m as f64;
                let p = DVec3::new(
                    1.0 + 0.5 * phase.sin(),
                    0.2 * m as f64,
                    1.0 + 0.1 * phase.cos(),
                );
                // A gap every 997 frames of 30 frames, one filled run, unnamed appear late.
                let prov = if m >= markers && f < frames / 2 {
                    Provenance::Missing
                } else if (f + 37 * m) % 997 < 30 {
                    if m % 2 == 0 {
                        Provenance::Filled(FillMethod::Spline)
                    } else {
                        Provenance::Missing
                    }
                } else {
                    Provenance::Measured {
                        cameras: 4,
                        camera_mask: 0b1111,
                        residual_px: Some(0.2),
                        residual_m: Some(0.0005),
                    }
                };
                t.set(m, f, p, prov);
            }
        }
        t
    }

    fn small_inputs(frames: usize, markers: usize, unnamed: usize) -> ReportInputs {
        let take = small_take(frames, markers, unnamed);
        let mut points = PointsSummary::new();
        for f in 0..frames {
            for k in 0..5 {
                let r = 0.05 * k as f64;
                points.add(
                    f,
                    if k == 0 { "M00" } else { "" },
                    Some(0.4 + r),
                    &["c0", "c1"],
                    &[Some(r), Some(2.0 * r)],
                );
            }
        }
        let rows: Vec<IkFrame> = (0..frames)
            .map(|f| IkFrame {
                frame: f as u32,
                rms_mm: Some(0.3 + (f as f64 * 0.01).sin().abs()),
                max_mm: Some(1.0 + (f as f64 * 0.01).cos().abs()),
                worst_marker: Some(format!("M{:02}", f % 3)),
                iterations: Some(4),
                termination: if f % 500 == 7 {
                    "max_iterations".into()
                } else {
                    "cost_tolerance".into()
                },
            })
            .collect();
        let ik = IkFrames::from_rows(&rows);
        let names = ["LeftKnee_rx_deg", "LeftKnee_ry_deg", "LeftKnee_rz_deg"];
        let mut angles = JointAngles::builder(frames, names.map(str::to_owned).to_vec());
        for f in 0..frames {
            let t = f as f64 / 120.0;
            angles.push(
                t,
                (0..names.len()).map(|i| Some(10.0 * (t + i as f64).sin())),
            );
        }
        let angles = angles.finish();
        let mut joints = SolvedJoints::default();
        for f in 0..frames {
            joints.push(f as u32, "Hips", DVec3::new(1.0, 0.0, 1.0));
            joints.push(f as u32, "LeftKnee", DVec3::new(1.0, 0.1, 0.5));
        }
        let report = serde_json::json!({
            "schema": "capture-solver/report/v1",
            "input": {"frames": frames, "cameras": 2, "markers": markers, "rate_hz": 120.0},
            "calibration": {"reprojection_rms_px": 0.2, "per_camera": [
                {"name": "c0", "image_error_px": 0.2, "world_error_mm": 0.1},
                {"name": "c1", "image_error_px": 0.9, "world_error_mm": 0.3}]},
            "reconstruction": {"rmse_mm": 0.5, "crlb_mm": 0.45, "mean_residual_px": 0.2},
            "labelling": {"accuracy": 1.0, "swaps": 0, "swaps_fixed": [{"marker": "M<1>", "frame": 12}]},
            "gap_fill": {"filled_samples": 10, "rmse_mm": null},
            "ik": {"marker_rms_mm": 0.4, "marker_max_mm": 1.2},
            "timing": {"total_seconds": 1.0},
            "warnings": ["a <warning> & more"]
        });
        ReportInputs {
            title: "synthetic".into(),
            files: vec!["report.json".into()],
            report: Some(report),
            rig: None,
            points: Some(points),
            take: Some(take),
            ik: Some(ik),
            angles: Some(angles),
            joints: Some(joints),
            skeleton: None,
            settings: Some("[filter]\ncutoff_hz = 6.0\n".into()),
        }
    }

    #[test]
    fn repaired_swaps_are_listed_with_their_time() {
        let html = render(&small_inputs(100, 4, 0));
        assert!(
            html.contains("Swaps fixed by the labeller (1)"),
            "no swap table"
        );
        assert!(
            html.contains("<td>M&lt;1&gt;</td><td>12</td>"),
            "swap row not escaped or missing"
        );
        let mut none = small_inputs(100, 4, 0);
        if let Some(r) = none.report.as_mut() {
            r["labelling"]["swaps_fixed"] = serde_json::json!([]);
        }
        assert!(render(&none).contains("Swaps fixed by the labeller: none."));
    }

    #[test]
    fn renders_every_section_with_plots() {
        let html = render(&small_inputs(1200, 6, 2));
        for (id, _) in SECTIONS {
            assert!(
                html.contains(&format!("<section id=\"{id}\">")),
                "section {id}"
            );
        }
        assert!(html.starts_with("<!DOCTYPE html>"));
        assert!(html.contains("data-plot=\"timeline\""));
        assert!(html.contains("Marker error per frame"));
        assert!(html.contains("LeftKnee joint angles"));
        assert!(html.contains("view3d-canvas"));
        assert!(
            html.contains("a &lt;warning&gt; &amp; more"),
            "warnings escaped"
        );
        assert!(html.contains("stopped at the iteration cap: 7, 507"));
        assert!(
            html.contains("<b>Decimated</b>"),
            "1200 frames: timeline cells of 2"
        );
        let html = render(&small_inputs(200, 6, 2));
        assert!(
            html.contains("Every sample is plotted"),
            "200 frames need no decimation"
        );
        // No network reference of any kind.
        for bad in ["http://", "https://", "src=\"//", "<link"] {
            let hits: Vec<_> = html
                .match_indices(bad)
                .filter(|(i, _)| !html[*i..].starts_with("http://www.w3.org"))
                .collect();
            assert!(hits.is_empty(), "page refers to {bad}");
        }
        assert_eq!(html.matches("<svg").count(), html.matches("</svg>").count());
    }

    #[test]
    fn absent_inputs_say_not_run() {
        let html = render(&ReportInputs {
            title: "empty".into(),
            ..ReportInputs::default()
        });
        for (id, _) in SECTIONS {
            assert!(
                html.contains(&format!("<section id=\"{id}\">")),
                "section {id}"
            );
        }
        assert!(html.matches("Not run:").count() >= 5, "{html}");
        assert!(!html.contains("<svg"), "no plot without data");
    }

    #[test]
    fn many_unnamed_trajectories_collapse_into_one_row() {
        let html = render(&small_inputs(600, 3, 30));
        assert!(html.contains("*N (30)"));
        assert!(!html.contains(">*7<"), "unnamed rows are collapsed");
        let html = render(&small_inputs(600, 3, 2));
        assert!(html.contains(">*2<"), "a few unnamed keep their rows");
    }

    #[test]
    fn a_ten_minute_take_stays_under_5_mb_and_says_it_is_decimated() {
        // 10 minutes at 120 Hz, 40 markers.
        let html = render(&small_inputs(72_000, 40, 10));
        assert!(html.len() < 5_000_000, "{} bytes", html.len());
        assert!(html.contains("<b>Decimated</b>"));
        assert!(html.contains("timeline: 72000 frames"));
        assert!(html.contains("3D view: every 300th frame"));
        println!("10-minute synthetic page: {} bytes", html.len());
    }

    #[test]
    fn decimation_keeps_spikes_and_caps_points() {
        let xs: Vec<f64> = (0..100_000).map(f64::from).collect();
        let mut ys: Vec<Option<f64>> = vec![Some(1.0); 100_000];
        ys[54_321] = Some(99.0);
        ys[10] = None;
        let Decimated { lines, decimated } = decimate(&xs, &ys, 500);
        assert!(decimated);
        let pts: usize = lines.iter().map(Vec::len).sum();
        assert!(pts <= 1000, "{pts}");
        assert!(lines.iter().flatten().any(|p| p.1 == 99.0), "spike kept");
        let Decimated { lines, decimated } = decimate(&xs[..100], &ys[..100], 500);
        assert!(!decimated);
        assert_eq!(lines.len(), 2, "a gap breaks the line when not decimated");
    }

    /// The whole-series reduction the page made before series were reduced as read: each
    /// bucket of `ceil(n / buckets)` rows gives its minimum and maximum in row order.
    fn decimate_whole(xs: &[f64], ys: &[Option<f64>], buckets: usize) -> Decimated {
        let n = xs.len().min(ys.len());
        let per = if n <= 2 * buckets {
            1
        } else {
            n.div_ceil(buckets)
        };
        let (mut lines, mut current) = (Vec::new(), Vec::new());
        for start in (0..n).step_by(per) {
            let end = (start + per).min(n);
            let finite: Vec<(usize, f64)> = (start..end)
                .filter_map(|i| ys[i].filter(|v| v.is_finite()).map(|v| (i, v)))
                .collect();
            let lo = finite
                .iter()
                .copied()
                .reduce(|a, b| if b.1 < a.1 { b } else { a });
            let hi = finite
                .iter()
                .copied()
                .reduce(|a, b| if b.1 > a.1 { b } else { a });
            match (lo, hi) {
                (Some(a), Some(b)) if a.0 == b.0 => current.push((xs[a.0], a.1)),
                (Some(a), Some(b)) => {
                    let (p, q) = if a.0 < b.0 { (a, b) } else { (b, a) };
                    current.push((xs[p.0], p.1));
                    current.push((xs[q.0], q.1));
                }
                _ if !current.is_empty() => lines.push(std::mem::take(&mut current)),
                _ => {}
            }
        }
        if !current.is_empty() {
            lines.push(current);
        }
        Decimated {
            lines,
            decimated: per > 1,
        }
    }

    #[test]
    fn reducing_rows_as_they_come_gives_the_whole_series_reduction() {
        let mut state = 12_345_u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 33) as f64 / f64::from(1u32 << 31)
        };
        for n in [0, 1, 7, 1000, 1001, 1200, 1201, 4321, 100_000] {
            let xs: Vec<f64> = (0..n).map(|i| i as f64 * 0.5).collect();
            let ys: Vec<Option<f64>> = (0..n)
                .map(|_| {
                    let u = next();
                    // Gaps, NaN, ties (rounded values) and spikes.
                    match u {
                        u if u < 0.05 => None,
                        u if u < 0.06 => Some(f64::NAN),
                        u if u < 0.07 => Some(1e3 * u),
                        u => Some((u * 8.0).round()),
                    }
                })
                .collect();
            assert_eq!(
                decimate(&xs, &ys, 600),
                decimate_whole(&xs, &ys, 600),
                "{n} rows"
            );
        }
        // Long runs of no value break the line.
        let xs: Vec<f64> = (0..5000).map(f64::from).collect();
        let ys: Vec<Option<f64>> = (0..5000)
            .map(|i| (i / 700 % 2 == 0).then_some(1.0))
            .collect();
        let d = decimate(&xs, &ys, 600);
        assert_eq!(d, decimate_whole(&xs, &ys, 600));
        assert!(d.lines.len() > 2);
    }

    #[test]
    fn chooses_knees_and_hips_but_not_the_root() {
        let header = [
            "time_s",
            "frame",
            "Hips_tx_m",
            "Hips_rx_deg",
            "Hips_ry_deg",
            "LeftHip_rx_deg",
            "LeftKnee_rx_deg",
            "LeftKnee_ry_deg",
            "RightKnee_rx_deg",
            "Chest_rx_deg",
            "RightHip_rx_deg",
            "LeftElbow_rx_deg",
        ];
        let cols = chosen_angle_columns(&header);
        let names: Vec<&str> = cols.iter().map(|i| header[*i]).collect();
        assert_eq!(
            names,
            [
                "LeftHip_rx_deg",
                "LeftKnee_rx_deg",
                "LeftKnee_ry_deg",
                "RightKnee_rx_deg",
                "RightHip_rx_deg"
            ]
        );
    }

    #[test]
    fn solved_joints_widen_when_a_joint_appears_late() {
        let mut j = SolvedJoints::default();
        j.push(0, "A", DVec3::X);
        j.push(1, "A", DVec3::Y);
        j.push(1, "B", DVec3::Z);
        assert_eq!(j.names, ["A", "B"]);
        assert_eq!(
            j.positions_m,
            [Some(DVec3::X), None, Some(DVec3::Y), Some(DVec3::Z)]
        );
    }

    #[test]
    fn the_same_inputs_give_the_same_bytes() {
        let a = render(&small_inputs(900, 4, 1));
        let b = render(&small_inputs(900, 4, 1));
        assert_eq!(a, b);
    }
}
