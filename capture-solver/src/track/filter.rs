//! Zero-lag Butterworth low-pass filtering and an acceleration spike detector.
//!
//! [`butterworth`] runs a second-order Butterworth low-pass forward and backward (zero
//! phase) over each run of present samples (measured or filled) of each marker, never
//! across a gap. The digital filter comes from the analogue prototype by the bilinear
//! transform with the cut-off prewarped, `K = tan(π f_c / f_s)`, whose one-pass gain is
//! exactly `|H|² = 1 / (1 + (tan(π f / f_s) / K)⁴)`. Two passes square it, so the pair is
//! −3 dB at `f_c` when `K = tan(π f_c / f_s) / C` with `C = (√2 − 1)^{1/4} ≈ 0.802` (the
//! two-pass correction of Winter, *Biomechanics and Motor Control of Human Movement*,
//! §3.4, applied to the prewarped frequency, which makes it exact at any sample rate). Each run is padded at both ends by odd reflection (up to
//! `pad_frames`) to keep the ends from ringing; runs shorter than `min_run_frames` are left
//! as they are. Provenance is unchanged.
//!
//! [`detect_spikes`] flags samples whose acceleration `|x(f+1) − 2x(f) + x(f−1)| · f_s²`
//! exceeds a threshold and is a local maximum along the run.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::take::{MarkerTake, Provenance};
use super::{positive, TrackError};
use crate::progress::{NoProgress, Progress};

/// Options of the low-pass filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    /// −3 dB cut-off of the zero-lag pair, Hz.
    pub cutoff_hz: f64,
    /// Runs shorter than this are not filtered, frames.
    pub min_run_frames: usize,
    /// Reflection padding at each end of a run, frames.
    pub pad_frames: usize,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            cutoff_hz: 6.0,
            min_run_frames: 4,
            pad_frames: 30,
        }
    }
}

/// Counts of a filter run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FilterReport {
    /// Runs filtered.
    pub runs_filtered: usize,
    /// Runs too short to filter.
    pub runs_skipped: usize,
    /// Samples filtered.
    pub samples_filtered: usize,
}

/// Second-order section `y = b0 x + b1 x₋₁ + b2 x₋₂ − a1 y₋₁ − a2 y₋₂`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    /// Feed-forward coefficients.
    pub b: [f64; 3],
    /// Feedback coefficients `a1, a2` (`a0 = 1`).
    pub a: [f64; 2],
}

impl Biquad {
    /// The second-order Butterworth low-pass of one pass with −3 dB at `cutoff_hz`,
    /// prewarped bilinear transform.
    pub fn lowpass(cutoff_hz: f64, rate_hz: f64) -> Result<Self, TrackError> {
        Self::lowpass_scaled(cutoff_hz, rate_hz, 1.0)
    }

    /// One pass of the zero-lag pair whose two passes are −3 dB at `cutoff_hz`.
    pub fn zero_lag_lowpass(cutoff_hz: f64, rate_hz: f64) -> Result<Self, TrackError> {
        Self::lowpass_scaled(cutoff_hz, rate_hz, TWO_PASS_CORRECTION)
    }

    fn lowpass_scaled(cutoff_hz: f64, rate_hz: f64, c: f64) -> Result<Self, TrackError> {
        positive("cutoff_hz", cutoff_hz)?;
        positive("rate_hz", rate_hz)?;
        if cutoff_hz >= rate_hz / 2.0 {
            return Err(TrackError::Config {
                field: "cutoff_hz",
                what: format!(
                    "{cutoff_hz} Hz is not below the Nyquist frequency {} Hz",
                    rate_hz / 2.0
                ),
            });
        }
        let k = (std::f64::consts::PI * cutoff_hz / rate_hz).tan() / c;
        let s2 = std::f64::consts::SQRT_2;
        let norm = 1.0 + s2 * k + k * k;
        let b0 = k * k / norm;
        Ok(Self {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) / norm, (1.0 - s2 * k + k * k) / norm],
        })
    }

    /// Filters `x` in place, starting from rest at `x[0]` (steady state).
    fn run(&self, x: &mut [DVec3]) {
        let Some(&x0) = x.first() else { return };
        let (mut x1, mut x2, mut y1, mut y2) = (x0, x0, x0, x0);
        for v in x.iter_mut() {
            let xn = *v;
            let y =
                self.b[0] * xn + self.b[1] * x1 + self.b[2] * x2 - self.a[0] * y1 - self.a[1] * y2;
            x2 = x1;
            x1 = xn;
            y2 = y1;
            y1 = y;
            *v = y;
        }
    }
}

/// `(√2 − 1)^{1/4}`: the two-pass correction of a second-order filter's prewarped cut-off.
pub const TWO_PASS_CORRECTION: f64 = 0.802_243_262_923_150_2;

/// Zero-lag filters one run of samples (forward, then backward, odd-reflection padded).
pub fn filtfilt(
    run: &[DVec3],
    cutoff_hz: f64,
    rate_hz: f64,
    pad_frames: usize,
) -> Result<Vec<DVec3>, TrackError> {
    let q = Biquad::zero_lag_lowpass(cutoff_hz, rate_hz)?;
    let n = run.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    let pad = pad_frames.min(n - 1);
    let (first, last) = (run[0], run[n - 1]);
    let mut x: Vec<DVec3> = Vec::with_capacity(n + 2 * pad);
    x.extend((1..=pad).rev().map(|i| 2.0 * first - run[i]));
    x.extend_from_slice(run);
    x.extend((1..=pad).map(|i| 2.0 * last - run[n - 1 - i]));
    q.run(&mut x);
    x.reverse();
    q.run(&mut x);
    x.reverse();
    Ok(x[pad..pad + n].to_vec())
}

/// Maximal runs `[start, end)` of present samples of a trajectory.
pub fn runs(t: &[Option<DVec3>]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut f = 0;
    while f < t.len() {
        if t[f].is_none() {
            f += 1;
            continue;
        }
        let s = f;
        while f < t.len() && t[f].is_some() {
            f += 1;
        }
        out.push((s, f));
    }
    out
}

/// Low-pass filters every marker of `take` in place (see the module docs).
pub fn butterworth(
    take: &mut MarkerTake,
    config: &FilterConfig,
) -> Result<FilterReport, TrackError> {
    butterworth_with_progress(take, config, &NoProgress)
}

/// [`butterworth`], reporting to `progress` as stage `"filter"` in markers (one advance
/// per marker).
pub fn butterworth_with_progress(
    take: &mut MarkerTake,
    config: &FilterConfig,
    progress: &dyn Progress,
) -> Result<FilterReport, TrackError> {
    positive("cutoff_hz", config.cutoff_hz)?;
    // Fails early, naming the field, when the cut-off is beyond Nyquist.
    Biquad::zero_lag_lowpass(config.cutoff_hz, take.rate_hz)?;
    progress.start("filter", "markers", take.markers() as u64);
    let report = filter_markers(take, config, progress);
    progress.finish();
    report
}

/// The loop of [`butterworth`], after its checks.
fn filter_markers(
    take: &mut MarkerTake,
    config: &FilterConfig,
    progress: &dyn Progress,
) -> Result<FilterReport, TrackError> {
    let mut report = FilterReport::default();
    for m in 0..take.markers() {
        progress.advance(1);
        let t: Vec<Option<DVec3>> = take.trajectory(m).to_vec();
        let prov: Vec<Provenance> = take.trajectory_provenance(m).to_vec();
        for (s, e) in runs(&t) {
            if e - s < config.min_run_frames.max(1) {
                report.runs_skipped += 1;
                continue;
            }
            let run: Vec<DVec3> = t[s..e].iter().flatten().copied().collect();
            let y = filtfilt(&run, config.cutoff_hz, take.rate_hz, config.pad_frames)?;
            for (k, p) in y.into_iter().enumerate() {
                take.set(m, s + k, p, prov[s + k]);
            }
            report.runs_filtered += 1;
            report.samples_filtered += e - s;
        }
    }
    Ok(report)
}

/// A flagged sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spike {
    /// Marker index.
    pub marker: usize,
    /// Frame.
    pub frame: usize,
    /// Its acceleration, m/s².
    pub accel_m_s2: f64,
}

/// Samples whose acceleration exceeds `max_accel_m_s2` and is a local maximum along its
/// run (frame order, then marker order).
pub fn detect_spikes(take: &MarkerTake, max_accel_m_s2: f64) -> Result<Vec<Spike>, TrackError> {
    positive("max_accel_m_s2", max_accel_m_s2)?;
    positive("rate_hz", take.rate_hz)?;
    let fs2 = take.rate_hz * take.rate_hz;
    let mut out = Vec::new();
    for m in 0..take.markers() {
        let t = take.trajectory(m);
        for (s, e) in runs(t) {
            let acc: Vec<f64> = (s..e)
                .map(
                    |f| match (f.checked_sub(1).filter(|&p| p >= s), f + 1 < e) {
                        (Some(p), true) => match (t[p], t[f], t[f + 1]) {
                            (Some(a), Some(b), Some(c)) => (c - 2.0 * b + a).length() * fs2,
                            _ => 0.0,
                        },
                        _ => 0.0,
                    },
                )
                .collect();
            for (k, &a) in acc.iter().enumerate() {
                let left = k.checked_sub(1).map_or(0.0, |j| acc[j]);
                let right = acc.get(k + 1).copied().unwrap_or(0.0);
                if a > max_accel_m_s2 && a >= left && a > right {
                    out.push(Spike {
                        marker: m,
                        frame: s + k,
                        accel_m_s2: a,
                    });
                }
            }
        }
    }
    out.sort_by(|a, b| a.frame.cmp(&b.frame).then(a.marker.cmp(&b.marker)));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gain_at(freq_hz: f64, cutoff_hz: f64, rate_hz: f64) -> f64 {
        let n = (rate_hz * 4.0) as usize;
        let x: Vec<DVec3> = (0..n)
            .map(|i| DVec3::X * (std::f64::consts::TAU * freq_hz * i as f64 / rate_hz).sin())
            .collect();
        let y = filtfilt(&x, cutoff_hz, rate_hz, 0).expect("valid");
        // Amplitude over the middle half, away from the ends.
        let mid = &y[n / 4..3 * n / 4];
        let input = &x[n / 4..3 * n / 4];
        let rms = |v: &[DVec3]| (v.iter().map(|p| p.x * p.x).sum::<f64>() / v.len() as f64).sqrt();
        rms(mid) / rms(input)
    }

    #[test]
    fn cutoff_is_minus_3_db_at_any_rate() {
        for rate in [60.0, 100.0, 120.0, 500.0, 1000.0] {
            let g = gain_at(6.0, 6.0, rate);
            assert!(
                (g - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.003,
                "rate {rate}: {g}"
            );
            assert!(gain_at(1.0, 6.0, rate) > 0.99, "rate {rate}: pass band");
            assert!(gain_at(25.0, 6.0, rate) < 0.07, "rate {rate}: stop band");
        }
    }

    #[test]
    fn filtering_never_crosses_a_gap_and_keeps_provenance() {
        let mut t = MarkerTake::new(vec!["A".into()], 40, 100.0);
        for f in 0..40 {
            if !(18..22).contains(&f) {
                let x = if f < 18 { 0.0 } else { 1.0 };
                t.set(0, f, DVec3::splat(x), Provenance::MEASURED_UNKNOWN);
            }
        }
        let r = butterworth(&mut t, &FilterConfig::default()).expect("filters");
        assert_eq!(r.runs_filtered, 2);
        // Constant runs stay constant: the step across the gap did not leak in.
        for f in 0..40 {
            match t.position(0, f) {
                Some(p) => assert!((p.x - if f < 18 { 0.0 } else { 1.0 }).abs() < 1e-12),
                None => assert!((18..22).contains(&f)),
            }
        }
    }

    #[test]
    fn progress_counts_every_marker_and_changes_nothing() {
        let mut t = MarkerTake::new(vec!["A".into(), "B".into(), "C".into()], 60, 100.0);
        for m in 0..3 {
            for f in 0..60 {
                if !(20 + m..25 + 2 * m).contains(&f) {
                    let x = DVec3::new((f as f64 * 0.3).sin(), m as f64, (f * f) as f64 * 1e-3);
                    t.set(m, f, x, Provenance::MEASURED_UNKNOWN);
                }
            }
        }
        let mut plain = t.clone();
        let plain_r = butterworth(&mut plain, &FilterConfig::default()).expect("filters");
        let p = crate::progress::CountingProgress::new();
        let r = butterworth_with_progress(&mut t, &FilterConfig::default(), &p).expect("filters");
        assert_eq!((r, &t), (plain_r, &plain));
        let s = p.stages();
        assert_eq!(s.len(), 1);
        assert_eq!(
            (s[0].stage.as_str(), s[0].unit.as_str()),
            ("filter", "markers")
        );
        assert_eq!((s[0].done, s[0].total, s[0].finished), (3, 3, true));
    }

    #[test]
    fn cutoff_beyond_nyquist_names_the_field() {
        let mut t = MarkerTake::new(vec!["A".into()], 4, 10.0);
        let e = butterworth(&mut t, &FilterConfig::default()).expect_err("too high");
        assert!(e.to_string().contains("cutoff_hz"), "{e}");
    }

    #[test]
    fn a_spike_is_found_where_it_is() {
        let mut t = MarkerTake::new(vec!["A".into()], 50, 100.0);
        for f in 0..50 {
            let mut p = DVec3::new(f as f64 * 0.01, 0.0, 1.0);
            if f == 30 {
                p.z += 0.02;
            }
            t.set(0, f, p, Provenance::MEASURED_UNKNOWN);
        }
        let s = detect_spikes(&t, 100.0).expect("valid");
        assert_eq!(s.len(), 1);
        assert_eq!((s[0].marker, s[0].frame), (0, 30));
    }
}
