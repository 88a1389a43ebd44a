//! SVG plot primitives: axes with "nice" ticks, line plots with min/max decimation,
//! histograms, bar lists and heat maps. Coordinates are rounded to 0.1 SVG units.

use std::fmt::Write as _;

#[cfg(test)]
use super::data::{Decimated, Decimator};

// Okabe–Ito.
pub(super) const BLACK: &str = "#000000";
pub(super) const ORANGE: &str = "#E69F00";
pub(super) const SKY_BLUE: &str = "#56B4E9";
pub(super) const GREEN: &str = "#009E73";
pub(super) const YELLOW: &str = "#F0E442";
pub(super) const BLUE: &str = "#0072B2";
pub(super) const VERMILLION: &str = "#D55E00";
pub(super) const PURPLE: &str = "#CC79A7";
pub(super) const GREY: &str = "#999999";
/// Series colours in order.
pub(super) const SERIES: [&str; 7] = [BLUE, ORANGE, GREEN, VERMILLION, PURPLE, SKY_BLUE, BLACK];

/// Plot width in SVG units; the page scales it to its column (1200 px at most).
pub(super) const PLOT_W: f64 = 1180.0;

/// Escapes text for HTML content and attribute values.
pub(super) fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// Round to one decimal for SVG coordinates.
pub(super) fn r1(v: f64) -> f64 {
    (v * 10.0).round() / 10.0
}

/// "Nice" tick values covering `[lo, hi]`, about `n` of them.
pub(super) fn nice_ticks(lo: f64, hi: f64, n: usize) -> (Vec<f64>, usize) {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return (vec![lo], 2);
    }
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let step = mag
        * if norm < 1.5 {
            1.0
        } else if norm < 3.0 {
            2.0
        } else if norm < 7.0 {
            5.0
        } else {
            10.0
        };
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    let mut t = (lo / step).ceil() * step;
    let mut ticks = Vec::new();
    while t <= hi + step * 1e-9 && ticks.len() < 50 {
        ticks.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    (ticks, decimals)
}

/// Range of values padded a little; a flat or empty range becomes a unit one.
pub(super) fn padded_range(values: impl Iterator<Item = f64>, from_zero: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if from_zero {
        lo = lo.min(0.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = (hi - lo) * 0.05;
    (if from_zero && lo >= 0.0 { lo } else { lo - pad }, hi + pad)
}

/// A 2D plot frame: axes with ticks and labels, and the data-to-pixel mapping.
pub(super) struct Plot {
    h: f64,
    x: (f64, f64),
    y: (f64, f64),
    left: f64,
    top: f64,
    bottom: f64,
    right: f64,
}

impl Plot {
    pub(super) fn new(h: f64, x: (f64, f64), y: (f64, f64)) -> Self {
        Self {
            h,
            x,
            y,
            left: 78.0,
            top: 34.0,
            bottom: 50.0,
            right: 20.0,
        }
    }

    pub(super) fn px(&self, x: f64) -> f64 {
        let t = (x - self.x.0) / (self.x.1 - self.x.0);
        r1(self.left + t * (PLOT_W - self.left - self.right))
    }

    pub(super) fn py(&self, y: f64) -> f64 {
        let t = (y - self.y.0) / (self.y.1 - self.y.0);
        r1(self.h - self.bottom - t * (self.h - self.top - self.bottom))
    }

    /// Opens the `<svg>` and draws the axes; close with `</svg>`.
    pub(super) fn open(&self, out: &mut String, title: &str, x_label: &str, y_label: &str) {
        let (w, h) = (PLOT_W, self.h);
        w!(
            out,
            r#"<svg class="plot" data-plot="{}" viewBox="0 0 {w} {h}" role="img" aria-label="{}"><title>{}</title>"#,
            esc(title),
            esc(title),
            esc(title)
        );
        w!(
            out,
            r#"<text x="{}" y="20" class="pt">{}</text>"#,
            self.left,
            esc(title)
        );
        let (x0, x1) = (self.left, PLOT_W - self.right);
        let (y0, y1) = (self.top, h - self.bottom);
        let (xt, xd) = nice_ticks(self.x.0, self.x.1, 10);
        for t in xt {
            let x = self.px(t);
            w!(
                out,
                r#"<line x1="{x}" y1="{y0}" x2="{x}" y2="{y1}" class="g"/><text x="{x}" y="{}" class="tx">{t:.xd$}</text>"#,
                y1 + 16.0
            );
        }
        let (yt, yd) = nice_ticks(self.y.0, self.y.1, 5);
        for t in yt {
            let y = self.py(t);
            w!(
                out,
                r#"<line x1="{x0}" y1="{y}" x2="{x1}" y2="{y}" class="g"/><text x="{}" y="{}" class="ty">{t:.yd$}</text>"#,
                x0 - 6.0,
                y + 4.0
            );
        }
        w!(
            out,
            r#"<rect x="{x0}" y="{y0}" width="{}" height="{}" class="ax"/>"#,
            x1 - x0,
            y1 - y0
        );
        w!(
            out,
            r#"<text x="{}" y="{}" class="xl">{}</text><text transform="translate(16 {}) rotate(-90)" class="yl">{}</text>"#,
            f64::midpoint(x0, x1),
            h - 8.0,
            esc(x_label),
            f64::midpoint(y0, y1),
            esc(y_label)
        );
    }

    /// A legend row at the top right.
    pub(super) fn legend(&self, out: &mut String, items: &[(&str, &str)]) {
        let mut x = PLOT_W - self.right;
        for (name, colour) in items.iter().rev() {
            x -= 14.0 + 6.8 * name.chars().count() as f64 + 16.0;
            w!(
                out,
                r#"<rect x="{}" y="10" width="12" height="12" fill="{colour}"/><text x="{}" y="20" class="lg">{}</text>"#,
                r1(x),
                r1(x + 16.0),
                esc(name)
            );
        }
    }
}

/// Decimates a series into polylines (broken at `None`) of at most 2 × `buckets` points,
/// keeping each bucket's minimum and maximum in time order (see [`Decimator`]).
#[cfg(test)]
pub(super) fn decimate(xs: &[f64], ys: &[Option<f64>], buckets: usize) -> Decimated {
    let mut d = Decimator::new(xs.len().min(ys.len()), buckets);
    for (x, y) in xs.iter().zip(ys) {
        d.push(*x, *y);
    }
    d.finish()
}

/// A series of a line plot, already reduced.
pub(super) struct Series<'a> {
    pub(super) name: String,
    pub(super) colour: &'a str,
    pub(super) lines: &'a [Vec<(f64, f64)>],
}

/// A line plot of series over x from `x_ends` (first and last x; `None`: no rows).
pub(super) fn line_plot(
    out: &mut String,
    title: &str,
    x_label: &str,
    y_label: &str,
    x_ends: Option<(f64, f64)>,
    series: &[Series],
    from_zero: bool,
) {
    let x = x_ends.unwrap_or((0.0, 1.0));
    let x = if x.1 > x.0 { x } else { (x.0, x.0 + 1.0) };
    let y = padded_range(
        series
            .iter()
            .flat_map(|s| s.lines.iter().flatten().map(|p| p.1)),
        from_zero,
    );
    let plot = Plot::new(280.0, x, y);
    plot.open(out, title, x_label, y_label);
    for s in series {
        for l in s.lines {
            if l.len() == 1 {
                w!(
                    out,
                    r#"<circle cx="{}" cy="{}" r="2" fill="{}"/>"#,
                    plot.px(l[0].0),
                    plot.py(l[0].1),
                    s.colour
                );
                continue;
            }
            w!(
                out,
                r#"<polyline fill="none" stroke="{}" stroke-width="1.5" points=""#,
                s.colour
            );
            for (i, p) in l.iter().enumerate() {
                let sep = if i == 0 { "" } else { " " };
                w!(out, "{sep}{},{}", plot.px(p.0), plot.py(p.1));
            }
            out.push_str("\"/>");
        }
    }
    let items: Vec<(&str, &str)> = series.iter().map(|s| (s.name.as_str(), s.colour)).collect();
    if items.len() > 1 {
        plot.legend(out, &items);
    }
    out.push_str("</svg>");
}

/// Vertical bars over numeric bins `[edges[i], edges[i+1])`.
pub(super) fn histogram(
    out: &mut String,
    title: &str,
    x_label: &str,
    y_label: &str,
    edges: &[f64],
    counts: &[u64],
    colour: &str,
) {
    let x = (
        edges.first().copied().unwrap_or(0.0),
        edges.last().copied().unwrap_or(1.0),
    );
    let x = if x.1 > x.0 { x } else { (x.0, x.0 + 1.0) };
    let y = padded_range(counts.iter().map(|c| *c as f64), true);
    let plot = Plot::new(260.0, x, y);
    plot.open(out, title, x_label, y_label);
    for (i, c) in counts.iter().enumerate() {
        let (Some(a), Some(b)) = (edges.get(i), edges.get(i + 1)) else {
            break;
        };
        if *c == 0 {
            continue;
        }
        let (x0, x1) = (plot.px(*a), plot.px(*b));
        let (y0, y1) = (plot.py(*c as f64), plot.py(0.0));
        w!(
            out,
            r#"<rect x="{x0}" y="{y0}" width="{}" height="{}" fill="{colour}"/>"#,
            r1((x1 - x0 - 0.5).max(0.5)),
            r1(y1 - y0)
        );
    }
    out.push_str("</svg>");
}

/// Horizontal bars, one per named category.
pub(super) fn bar_list(out: &mut String, title: &str, x_label: &str, bars: &[(String, f64, &str)]) {
    let h = 60.0 + 22.0 * bars.len() as f64 + 30.0;
    let x = padded_range(bars.iter().map(|b| b.1), true);
    let mut plot = Plot::new(h, x, (0.0, bars.len().max(1) as f64));
    plot.left = 170.0;
    // Category axis: no numeric y ticks; draw the frame by hand.
    let (x0, x1) = (plot.left, PLOT_W - plot.right);
    let (y0, y1) = (plot.top, h - plot.bottom);
    w!(
        out,
        r#"<svg class="plot" data-plot="{}" viewBox="0 0 {PLOT_W} {h}" role="img" aria-label="{}"><title>{}</title><text x="{x0}" y="20" class="pt">{}</text>"#,
        esc(title),
        esc(title),
        esc(title),
        esc(title)
    );
    let (xt, xd) = nice_ticks(x.0, x.1, 10);
    for t in xt {
        let px = plot.px(t);
        w!(
            out,
            r#"<line x1="{px}" y1="{y0}" x2="{px}" y2="{y1}" class="g"/><text x="{px}" y="{}" class="tx">{t:.xd$}</text>"#,
            y1 + 16.0
        );
    }
    for (i, (name, v, colour)) in bars.iter().enumerate() {
        let y = y0 + 8.0 + 22.0 * i as f64;
        w!(
            out,
            r#"<text x="{}" y="{}" class="ty">{}</text><rect x="{x0}" y="{y}" width="{}" height="16" fill="{colour}"/>"#,
            x0 - 6.0,
            y + 12.0,
            esc(name),
            r1((plot.px(*v) - x0).max(0.0))
        );
    }
    w!(
        out,
        r#"<rect x="{x0}" y="{y0}" width="{}" height="{}" class="ax"/><text x="{}" y="{}" class="xl">{}</text></svg>"#,
        x1 - x0,
        y1 - y0,
        f64::midpoint(x0, x1),
        h - 8.0,
        esc(x_label)
    );
}

/// A heat map: one row per name, columns over time; cell shade = value / max.
pub(super) fn heatmap(
    out: &mut String,
    id: &str,
    title: &str,
    x_label: &str,
    scale_label: &str,
    x_range: (f64, f64),
    rows: &[(String, Vec<f64>)],
) {
    let row_h = 16.0;
    let h = 34.0 + row_h * rows.len() as f64 + 56.0;
    let mut plot = Plot::new(h, x_range, (0.0, 1.0));
    plot.left = 90.0;
    plot.right = 130.0;
    let (x0, x1) = (plot.left, PLOT_W - plot.right);
    let (y0, y1) = (plot.top, h - plot.bottom);
    let max = rows
        .iter()
        .flat_map(|r| r.1.iter())
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    w!(
        out,
        r#"<svg class="plot" data-plot="{}" viewBox="0 0 {PLOT_W} {h}" role="img" aria-label="{}"><title>{}</title><text x="{x0}" y="20" class="pt">{}</text>"#,
        esc(title),
        esc(title),
        esc(title),
        esc(title)
    );
    for (r, (name, values)) in rows.iter().enumerate() {
        let y = y0 + row_h * r as f64;
        w!(
            out,
            r#"<text x="{}" y="{}" class="ty">{}</text>"#,
            x0 - 6.0,
            y + 12.0,
            esc(name)
        );
        let n = values.len().max(1) as f64;
        for (i, v) in values.iter().enumerate() {
            if !(v.is_finite() && *v > 0.0) || max <= 0.0 {
                continue;
            }
            let a = x0 + (x1 - x0) * i as f64 / n;
            let b = x0 + (x1 - x0) * (i + 1) as f64 / n;
            w!(
                out,
                r#"<rect x="{}" y="{y}" width="{}" height="{}" fill="{BLUE}" fill-opacity="{:.2}"/>"#,
                r1(a),
                r1(b - a + 0.3),
                row_h - 1.0,
                (v / max).clamp(0.05, 1.0)
            );
        }
    }
    let (xt, xd) = nice_ticks(x_range.0, x_range.1, 10);
    for t in xt {
        let px = plot.px(t);
        w!(
            out,
            r#"<line x1="{px}" y1="{y1}" x2="{px}" y2="{}" class="ax"/><text x="{px}" y="{}" class="tx">{t:.xd$}</text>"#,
            y1 + 4.0,
            y1 + 16.0
        );
    }
    // Colour scale.
    let sx = x1 + 20.0;
    w!(
        out,
        r#"<defs><linearGradient id="hm-{id}" x1="0" y1="1" x2="0" y2="0"><stop offset="0" stop-color="{BLUE}" stop-opacity="0.05"/><stop offset="1" stop-color="{BLUE}" stop-opacity="1"/></linearGradient></defs><rect x="{sx}" y="{y0}" width="14" height="{}" fill="url(#hm-{id})" class="ax"/><text x="{}" y="{}" class="lg">{}</text><text x="{}" y="{}" class="lg">0</text><text x="{sx}" y="{}" class="lg">{}</text>"#,
        (y1 - y0).max(10.0),
        sx + 18.0,
        y0 + 10.0,
        format_scale(max),
        sx + 18.0,
        y1,
        y1 + 30.0,
        esc(scale_label)
    );
    w!(
        out,
        r#"<rect x="{x0}" y="{y0}" width="{}" height="{}" class="ax"/><text x="{}" y="{}" class="xl">{}</text></svg>"#,
        x1 - x0,
        y1 - y0,
        f64::midpoint(x0, x1),
        h - 8.0,
        esc(x_label)
    );
}

pub(super) fn format_scale(v: f64) -> String {
    if v >= 100.0 {
        format!("{v:.0}")
    } else if v >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

/// Averages `values[frame]` into at most `columns` equal runs of frames.
pub(super) fn bucket_mean(values: &[u32], frames: usize, columns: usize) -> Vec<f64> {
    let per = frames.div_ceil(columns.max(1)).max(1);
    (0..frames.div_ceil(per))
        .map(|b| {
            let (a, z) = (b * per, ((b + 1) * per).min(frames));
            let sum: u64 = (a..z)
                .map(|f| u64::from(values.get(f).copied().unwrap_or(0)))
                .sum();
            sum as f64 / (z - a).max(1) as f64
        })
        .collect()
}
