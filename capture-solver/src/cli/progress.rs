//! Progress on stderr for the library's stages ([`crate::progress::Progress`]).
//!
//! On a terminal each stage gets an indicatif bar (`{msg} [{bar:30}] {pos}/{len}
//! ({percent} %) ETA {eta}`), cleared when the stage finishes. When stderr is not a
//! terminal (a pipe, a log file, CI) plain lines are written instead, at most one every
//! [`DEFAULT_INTERVAL`] (or `CAPTURE_SOLVER_PROGRESS_SECS` seconds, `0` for every
//! advance), plus one at the end of each stage:
//!
//! ```text
//! label: 5400/12000 frames (45 %), 3 s left
//! label: done, 12000 frames in 4.1 s
//! ```

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

use crate::progress::Progress;

/// Least time between two plain progress lines of a stage.
pub const DEFAULT_INTERVAL: Duration = Duration::from_secs(2);

/// Environment variable overriding [`DEFAULT_INTERVAL`], in seconds (`0`: a line per
/// advance).
pub const INTERVAL_ENV: &str = "CAPTURE_SOLVER_PROGRESS_SECS";

/// The interval between plain lines: [`INTERVAL_ENV`] when it holds a number of seconds
/// ≥ 0, else [`DEFAULT_INTERVAL`].
pub fn interval_from_env() -> Duration {
    std::env::var(INTERVAL_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .and_then(|s| Duration::try_from_secs_f64(s).ok())
        .unwrap_or(DEFAULT_INTERVAL)
}

/// A duration to come, whole seconds rounded up: `3 s`, `2 min 5 s`, `1 h 4 min`.
pub fn format_eta(d: Duration) -> String {
    let s = d.as_secs() + u64::from(d.subsec_nanos() > 0);
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {} s", s / 60, s % 60),
        _ => format!("{} h {} min", s / 3600, s % 3600 / 60),
    }
}

/// A duration past: `4.1 s` under a minute, else as [`format_eta`].
pub fn format_elapsed(d: Duration) -> String {
    if d < Duration::from_secs(60) {
        format!("{:.1} s", d.as_secs_f64())
    } else {
        format_eta(d)
    }
}

/// Percentage done, rounded down, at most 100 (100 when there is nothing to do).
pub fn percent(done: u64, total: u64) -> u64 {
    if total == 0 {
        100
    } else {
        (u128::from(done.min(total)) * 100 / u128::from(total)) as u64
    }
}

/// A plain progress line: `label: 5400/12000 frames (45 %), 3 s left`. The time left is
/// extrapolated from the rate so far and left out while nothing is done.
pub fn progress_line(stage: &str, unit: &str, done: u64, total: u64, elapsed: Duration) -> String {
    let line = format!(
        "{stage}: {done}/{total} {unit} ({} %)",
        percent(done, total)
    );
    if done > 0 && total > done {
        let left = elapsed.mul_f64((total - done) as f64 / done as f64);
        format!("{line}, {} left", format_eta(left))
    } else {
        line
    }
}

/// The plain line at the end of a stage: `label: done, 12000 frames in 4.1 s`.
pub fn done_line(stage: &str, unit: &str, done: u64, elapsed: Duration) -> String {
    format!(
        "{stage}: done, {done} {unit} in {}",
        format_elapsed(elapsed)
    )
}

/// The stage being reported.
struct Current {
    stage: String,
    unit: String,
    total: u64,
    started: Instant,
    bar: Option<ProgressBar>,
    active: bool,
}

enum Output {
    /// indicatif bars on the terminal.
    Bars,
    /// Plain lines.
    Lines {
        interval_ns: u64,
        out: Mutex<Box<dyn Write + Send>>,
    },
}

/// The command line's progress sink: bars on a terminal, plain lines otherwise (see the
/// module docs). One sink serves stage after stage; pass `&CliProgress` wherever a
/// `&dyn Progress` is asked for.
pub struct CliProgress {
    output: Output,
    epoch: Instant,
    done: AtomicU64,
    /// Nanoseconds since `epoch` before which no plain line is written.
    next_line_ns: AtomicU64,
    current: Mutex<Current>,
}

impl Default for CliProgress {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for CliProgress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CliProgress")
            .field("bars", &matches!(self.output, Output::Bars))
            .field("done", &self.done.load(Ordering::Relaxed))
            .finish_non_exhaustive()
    }
}

/// Whether progress and the stages' summaries are silenced (see [`set_quiet`]).
static QUIET: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Silences progress and the stages' per-run summaries for the rest of the process: a live
/// feed runs the stages on every frame.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// Whether [`set_quiet`] silenced the output.
pub fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

impl CliProgress {
    /// Bars when stderr is a terminal, else plain lines on stderr every
    /// [`interval_from_env`]; nothing when [`quiet`].
    pub fn new() -> Self {
        if quiet() {
            Self::lines(Box::new(std::io::sink()), Duration::MAX)
        } else if std::io::stderr().is_terminal() {
            Self::with_output(Output::Bars)
        } else {
            Self::lines(Box::new(std::io::stderr()), interval_from_env())
        }
    }

    /// Plain lines to `out`, at most one per `interval` per stage plus one at each
    /// stage's end.
    pub fn lines(out: Box<dyn Write + Send>, interval: Duration) -> Self {
        Self::with_output(Output::Lines {
            interval_ns: u64::try_from(interval.as_nanos()).unwrap_or(u64::MAX),
            out: Mutex::new(out),
        })
    }

    fn with_output(output: Output) -> Self {
        Self {
            output,
            epoch: Instant::now(),
            done: AtomicU64::new(0),
            next_line_ns: AtomicU64::new(0),
            current: Mutex::new(Current {
                stage: String::new(),
                unit: String::new(),
                total: 0,
                started: Instant::now(),
                bar: None,
                active: false,
            }),
        }
    }

    fn current(&self) -> std::sync::MutexGuard<'_, Current> {
        self.current.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn now_ns(&self) -> u64 {
        u64::try_from(self.epoch.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    fn write_line(out: &Mutex<Box<dyn Write + Send>>, line: &str) {
        let mut out = out.lock().unwrap_or_else(PoisonError::into_inner);
        // Progress is best effort: a closed stderr must not stop the work.
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
    }
}

impl Progress for CliProgress {
    fn start(&self, stage: &str, unit: &str, total: u64) {
        let mut cur = self.current();
        if let Some(old) = cur.bar.take() {
            old.finish_and_clear();
        }
        self.done.store(0, Ordering::Relaxed);
        stage.clone_into(&mut cur.stage);
        unit.clone_into(&mut cur.unit);
        cur.total = total;
        cur.started = Instant::now();
        cur.active = true;
        match &self.output {
            Output::Bars => {
                let bar = ProgressBar::new(total);
                bar.set_style(
                    ProgressStyle::with_template(
                        "{msg} [{bar:30}] {pos}/{len} ({percent} %) ETA {eta}",
                    )
                    .map_or_else(
                        |_| ProgressStyle::default_bar(),
                        |s| s.progress_chars("=> "),
                    ),
                );
                bar.set_message(format!("{stage} ({unit})"));
                cur.bar = Some(bar);
            }
            Output::Lines { interval_ns, .. } => {
                self.next_line_ns.store(
                    self.now_ns().saturating_add(*interval_ns),
                    Ordering::Relaxed,
                );
            }
        }
    }

    fn advance(&self, n: u64) {
        match &self.output {
            Output::Bars => {
                if let Some(bar) = &self.current().bar {
                    bar.inc(n);
                }
            }
            Output::Lines { interval_ns, out } => {
                let done = self.done.fetch_add(n, Ordering::Relaxed).saturating_add(n);
                let now = self.now_ns();
                let next = self.next_line_ns.load(Ordering::Relaxed);
                // One worker wins the right to write the line; the others carry on.
                if now < next
                    || self
                        .next_line_ns
                        .compare_exchange(
                            next,
                            now.saturating_add(*interval_ns),
                            Ordering::Relaxed,
                            Ordering::Relaxed,
                        )
                        .is_err()
                {
                    return;
                }
                let line = {
                    let cur = self.current();
                    if !cur.active || done >= cur.total {
                        return;
                    }
                    progress_line(
                        &cur.stage,
                        &cur.unit,
                        done,
                        cur.total,
                        cur.started.elapsed(),
                    )
                };
                Self::write_line(out, &line);
            }
        }
    }

    fn finish(&self) {
        let mut cur = self.current();
        if !cur.active {
            return;
        }
        cur.active = false;
        if let Some(bar) = cur.bar.take() {
            bar.finish_and_clear();
        }
        if let Output::Lines { out, .. } = &self.output {
            let line = done_line(
                &cur.stage,
                &cur.unit,
                self.done.load(Ordering::Relaxed),
                cur.started.elapsed(),
            );
            drop(cur);
            Self::write_line(out, &line);
        }
    }
}

impl Drop for CliProgress {
    fn drop(&mut self) {
        // A stage cut short by an error leaves no bar behind.
        if let Some(bar) = self.current().bar.take() {
            bar.finish_and_clear();
        }
    }
}

/// A spinner on stderr for work without a count: on a terminal `{spinner} {what}
/// {elapsed}`; otherwise one plain line `{what} …` now and a hidden bar (finish it as
/// usual).
pub fn spinner(what: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        let _ = writeln!(std::io::stderr(), "{what} …");
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    bar.set_message(what.to_owned());
    bar.enable_steady_tick(Duration::from_millis(100));
    bar
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn progress_line_has_count_percentage_and_time_left() {
        assert_eq!(
            progress_line("label", "frames", 5400, 12000, Duration::from_secs_f64(2.4)),
            "label: 5400/12000 frames (45 %), 3 s left"
        );
        // Nothing done yet: no estimate.
        assert_eq!(
            progress_line("ik", "frames", 0, 10, Duration::from_secs(1)),
            "ik: 0/10 frames (0 %)"
        );
        assert_eq!(
            progress_line("fill", "gaps", 1, 4, Duration::from_secs(50)),
            "fill: 1/4 gaps (25 %), 2 min 30 s left"
        );
        assert_eq!(
            progress_line("ik", "frames", 1, 1000, Duration::from_secs(10)),
            "ik: 1/1000 frames (0 %), 2 h 46 min left"
        );
        assert_eq!(
            done_line("label", "frames", 12000, Duration::from_millis(4100)),
            "label: done, 12000 frames in 4.1 s"
        );
        assert_eq!(
            done_line("ik", "frames", 9, Duration::from_secs(61)),
            "ik: done, 9 frames in 1 min 1 s"
        );
        assert_eq!(percent(3, 0), 100);
        assert_eq!(percent(7, 5), 100);
        assert_eq!(percent(u64::MAX - 1, u64::MAX), 99);
        assert_eq!(format_eta(Duration::from_millis(100)), "1 s");
    }

    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn plain_lines_are_written_per_interval_and_at_the_end() {
        let buf = Shared::default();
        let p = CliProgress::lines(Box::new(buf.clone()), Duration::ZERO);
        p.start("link", "frames", 3);
        p.advance(1);
        p.advance(1);
        p.advance(1);
        p.finish();
        p.finish();
        let slow = CliProgress::lines(Box::new(buf.clone()), Duration::from_secs(3600));
        slow.start("ik", "frames", 2);
        slow.advance(2);
        slow.finish();
        let text = String::from_utf8(buf.0.lock().map(|b| b.clone()).unwrap_or_default())
            .unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4, "{text}");
        assert!(lines[0].starts_with("link: 1/3 frames (33 %), "), "{text}");
        assert!(lines[1].starts_with("link: 2/3 frames (66 %), "), "{text}");
        assert!(lines[2].starts_with("link: done, 3 frames in "), "{text}");
        assert!(lines[3].starts_with("ik: done, 2 frames in "), "{text}");
    }
}
