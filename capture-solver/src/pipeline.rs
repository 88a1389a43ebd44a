//! Stages as processors: frames in, frames out.
//!
//! A take is a stream of frames. Every stage after reconstruction is a [`Processor`]: it is
//! handed runs of consecutive frames (a [`MarkerTake`] whose `first_frame` says where the
//! run starts), hands on the frames it is done with, and gives up the rest at
//! [`Processor::finish`]. A [`Chain`] feeds each stage's output to the next, so `process`
//! (and a live feed) run the same stages whatever the length of the take.
//!
//! What a stage holds is its window. A whole-take stage ([`WholeTake`], today's labelling,
//! gap filling and filtering) is the special case of a window as long as the take:
//! O(markers × frames). A stage with a bounded window hands frames on as soon as they leave
//! it, and memory is O(markers × window).
//!
//! Runs of frames may name different markers (anonymous slots `*k` come and go); joining
//! runs takes the union of their names in order of first appearance.

use crate::track::take::MarkerTake;
use crate::track::unnamed::is_unnamed;
use crate::track::TrackError;

/// A stage of the take pipeline.
pub trait Processor {
    /// What a stage's failure is (the library's error, or the application's).
    type Error: From<TrackError>;
    /// The stage's name (progress lines, reports).
    fn name(&self) -> &'static str;
    /// Takes the next run of frames (following the previous one); returns the frames it is
    /// done with, in order (possibly none).
    fn push(&mut self, frames: MarkerTake) -> Result<Vec<MarkerTake>, Self::Error>;
    /// No more frames: returns every frame it still holds, in order.
    fn finish(&mut self) -> Result<Vec<MarkerTake>, Self::Error>;
}

/// Joins runs of consecutive frames into one take (names: the union, in order of first
/// appearance). Errors when a run does not follow the previous one or the rates differ.
#[allow(clippy::needless_pass_by_value)] // takes the runs: they are freed once joined
pub fn join(runs: Vec<MarkerTake>) -> Result<Option<MarkerTake>, TrackError> {
    check_consecutive(&runs)?;
    Ok(MarkerTake::concat(&runs))
}

/// Errors when a run of frames does not follow the one before it (or its rate differs).
fn check_consecutive(runs: &[MarkerTake]) -> Result<(), TrackError> {
    for pair in runs.windows(2) {
        let (out, run) = (&pair[0], &pair[1]);
        let expected = out.first_frame as usize + out.frames;
        if run.first_frame as usize != expected || run.rate_hz != out.rate_hz {
            return Err(TrackError::Mismatch {
                what: format!(
                    "a run of frames starting at frame {} ({} Hz) does not follow frames {}..{} ({} Hz)",
                    run.first_frame,
                    run.rate_hz,
                    out.first_frame,
                    expected,
                    out.rate_hz
                ),
            });
        }
    }
    Ok(())
}

/// A whole-take stage: holds every frame until [`Processor::finish`], then runs `stage` on
/// the take. Its window is the take.
pub struct WholeTake<F, E> {
    name: &'static str,
    stage: F,
    held: Vec<MarkerTake>,
    error: std::marker::PhantomData<E>,
}

impl<E: From<TrackError>, F: FnMut(MarkerTake) -> Result<MarkerTake, E>> WholeTake<F, E> {
    /// A stage called `name` running `stage` on the whole take.
    pub fn new(name: &'static str, stage: F) -> Self {
        Self {
            name,
            stage,
            held: Vec::new(),
            error: std::marker::PhantomData,
        }
    }
}

impl<E: From<TrackError>, F: FnMut(MarkerTake) -> Result<MarkerTake, E>> Processor
    for WholeTake<F, E>
{
    type Error = E;

    fn name(&self) -> &'static str {
        self.name
    }

    fn push(&mut self, frames: MarkerTake) -> Result<Vec<MarkerTake>, E> {
        self.held.push(frames);
        Ok(Vec::new())
    }

    fn finish(&mut self) -> Result<Vec<MarkerTake>, E> {
        match join(std::mem::take(&mut self.held))? {
            Some(take) => Ok(vec![(self.stage)(take)?]),
            None => Ok(Vec::new()),
        }
    }
}

/// What a [`Windowed`] stage is handed each step.
#[derive(Debug, Clone)]
pub struct Window {
    /// Input frames around the core: up to `behind` frames before it, the core, and up to
    /// `ahead` frames after it (fewer at the ends of the take).
    pub input: MarkerTake,
    /// The stage's own output for the input's frames before the core (the frames it handed
    /// on in earlier steps; no frames in the first step), without the unnamed markers that
    /// have no sample in them.
    pub behind_output: MarkerTake,
    /// The frames of `input` the stage returns: `core.start` is the number of frames before.
    pub core: std::ops::Range<usize>,
    /// The first step of the take.
    pub first: bool,
}

impl Window {
    /// The stage's output before the core followed by the input from the core on: a stage
    /// that seeds each step from what it decided before (labels) runs on this.
    pub fn continued(&self) -> MarkerTake {
        let rest = self
            .input
            .frames_range(self.core.start, self.input.frames - self.core.start);
        if self.behind_output.frames == 0 {
            return rest;
        }
        MarkerTake::concat(&[self.behind_output.clone(), rest])
            .unwrap_or_else(|| MarkerTake::new(Vec::new(), 0, self.input.rate_hz))
    }
}

/// How long a [`Windowed`] stage's steps are, in frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowFrames {
    /// Frames handed on per step; `None`: the whole take in one step at the end.
    pub core: Option<usize>,
    /// Look-behind: input frames (and output frames) before the core a step sees.
    pub behind: usize,
    /// Look-ahead: input frames after the core a step sees.
    pub ahead: usize,
}

impl WindowFrames {
    /// A window of `secs` seconds (0: the whole take) with `behind_secs` and `ahead_secs` of
    /// context, at `rate_hz`.
    pub fn from_secs(secs: f64, behind_secs: f64, ahead_secs: f64, rate_hz: f64) -> Self {
        let frames = |s: f64| (s.max(0.0) * rate_hz).round() as usize;
        Self {
            core: (secs > 0.0).then(|| frames(secs).max(1)),
            behind: frames(behind_secs),
            ahead: frames(ahead_secs),
        }
    }
}

/// A stage with a bounded window: it holds at most `behind + core + ahead` input frames and
/// `behind` output frames, runs `stage` on each [`Window`] as soon as its look-ahead has
/// arrived, and hands the core's frames on. With `core: None` it is a whole-take stage.
/// The steps do not depend on how the input is cut into runs.
pub struct Windowed<F, E> {
    name: &'static str,
    stage: F,
    /// The window in frames; set from the first run's rate when `None`.
    frames: Option<WindowFrames>,
    /// Seconds of core, behind and ahead (used when `frames` is `None`).
    secs: (f64, f64, f64),
    /// Input runs from frame `held_from` on.
    held: Vec<MarkerTake>,
    /// Output of the last `behind` frames before `next`.
    out_tail: Option<MarkerTake>,
    /// Absolute index (from the take's first frame) of the next core's first frame.
    next: usize,
    /// Absolute index of the first held frame.
    held_from: usize,
    /// Frames held.
    held_frames: usize,
    /// Steps run.
    steps: usize,
    /// Whether unnamed markers that ended are forgotten ([`Self::forgetting_ended`]).
    forget_ended: bool,
    error: std::marker::PhantomData<E>,
}

impl<E: From<TrackError>, F: FnMut(Window) -> Result<MarkerTake, E>> Windowed<F, E> {
    /// A stage called `name` running `stage` on windows of `secs` seconds (0: the whole
    /// take) with `behind_secs` / `ahead_secs` of context (frames from the take's rate).
    pub fn new(name: &'static str, secs: f64, behind_secs: f64, ahead_secs: f64, stage: F) -> Self {
        Self {
            name,
            stage,
            frames: None,
            secs: (secs, behind_secs, ahead_secs),
            held: Vec::new(),
            out_tail: None,
            next: 0,
            held_from: 0,
            held_frames: 0,
            steps: 0,
            forget_ended: false,
            error: std::marker::PhantomData,
        }
    }

    /// Forgets an unnamed input trajectory (`*N`) once it has ended: a marker with no
    /// sample in the input frames a step keeps for the next (look-behind and look-ahead) is
    /// removed from them. For a stage whose input names each unnamed trajectory once (the
    /// labelling's output: every window numbers its own), so that its window holds the
    /// markers of its frames, not every trajectory the take has had; a name that comes back
    /// in a later run joins again, after the others. (Not for per-frame slots `*k`, which
    /// come back every frame.) The stage's own output look-behind always forgets them.
    #[must_use]
    pub fn forgetting_ended(mut self) -> Self {
        self.forget_ended = true;
        self
    }

    /// A stage with its window given in frames.
    pub fn with_frames(name: &'static str, frames: WindowFrames, stage: F) -> Self {
        let mut s = Self::new(name, 0.0, 0.0, 0.0, stage);
        s.frames = Some(frames);
        s
    }

    /// Runs one step whose core is `next..next + len`, hands on its output.
    fn step(&mut self, w: WindowFrames, len: usize, last: bool) -> Result<MarkerTake, E> {
        let Some(all) = join(std::mem::take(&mut self.held))? else {
            return Err(TrackError::Mismatch {
                what: format!("stage {} has no frames to step on", self.name),
            }
            .into());
        };
        let start = self.next.saturating_sub(w.behind).max(self.held_from);
        let end = if last {
            self.held_from + all.frames
        } else {
            (self.next + len + w.ahead).min(self.held_from + all.frames)
        };
        let core_start = self.next - start;
        // What the next step can see: `behind` input frames before its core, and on.
        let keep_from = (self.next + len)
            .saturating_sub(w.behind)
            .max(self.held_from);
        let mut kept = all.frames_range(keep_from - self.held_from, all.frames);
        if self.forget_ended {
            forget_ended(&mut kept);
        }
        let rate = all.rate_hz;
        let input = if start == self.held_from && end == self.held_from + all.frames {
            all
        } else {
            all.frames_range(start - self.held_from, end - start)
        };
        let behind_output = match &self.out_tail {
            Some(t) => t.frames_range(t.frames.saturating_sub(core_start), core_start),
            None => MarkerTake::new(Vec::new(), 0, rate),
        };
        let window = Window {
            input,
            behind_output,
            core: core_start..core_start + len,
            first: self.steps == 0,
        };
        let expected_first = window.input.first_frame + core_start as u32;
        let mut out = (self.stage)(window)?;
        if out.frames != len || out.first_frame != expected_first {
            return Err(TrackError::Mismatch {
                what: format!(
                    "stage {} handed on {} frames from frame {} for a core of {len} frames from frame {expected_first}",
                    self.name, out.frames, out.first_frame
                ),
            }
            .into());
        }
        out.rate_hz = rate;
        self.steps += 1;
        self.next += len;
        self.held_frames = kept.frames;
        self.held_from = keep_from;
        if kept.frames > 0 {
            self.held.push(kept);
        }
        let tail = match self.out_tail.take() {
            Some(t) if w.behind > out.frames => {
                MarkerTake::concat(&[t, out.clone()]).unwrap_or_else(|| out.clone())
            }
            _ => out.clone(),
        };
        let tail_len = tail.frames.min(w.behind);
        // The stage's own output names each unnamed trajectory once (see
        // `forgetting_ended`), so one that ended is forgotten here whatever the input.
        let mut tail = tail.frames_range(tail.frames - tail_len, tail_len);
        forget_ended(&mut tail);
        self.out_tail = Some(tail);
        Ok(out)
    }
}

impl<E: From<TrackError>, F: FnMut(Window) -> Result<MarkerTake, E>> Processor for Windowed<F, E> {
    type Error = E;

    fn name(&self) -> &'static str {
        self.name
    }

    fn push(&mut self, frames: MarkerTake) -> Result<Vec<MarkerTake>, E> {
        if frames.frames == 0 {
            return Ok(Vec::new());
        }
        let (secs, behind, ahead) = self.secs;
        let w = *self
            .frames
            .get_or_insert_with(|| WindowFrames::from_secs(secs, behind, ahead, frames.rate_hz));
        self.held_frames += frames.frames;
        self.held.push(frames);
        let mut out = Vec::new();
        let Some(core) = w.core else {
            return Ok(out);
        };
        while self.held_from + self.held_frames >= self.next + core + w.ahead {
            out.push(self.step(w, core, false)?);
        }
        Ok(out)
    }

    fn finish(&mut self) -> Result<Vec<MarkerTake>, E> {
        let Some(w) = self.frames else {
            return Ok(Vec::new());
        };
        let end = self.held_from + self.held_frames;
        if end <= self.next {
            return Ok(Vec::new());
        }
        let len = end - self.next;
        Ok(vec![self.step(w, len, true)?])
    }
}

/// Removes the unnamed (`*N`) markers that have no sample in `take`.
fn forget_ended(take: &mut MarkerTake) -> usize {
    take.retain_markers(|name, samples| !is_unnamed(name) || samples.iter().any(Option::is_some))
}

/// Stages run one after the other: each one's output is the next one's input.
pub struct Chain<'a, E> {
    stages: Vec<Box<dyn Processor<Error = E> + 'a>>,
}

impl<E> Default for Chain<'_, E> {
    fn default() -> Self {
        Self { stages: Vec::new() }
    }
}

impl<'a, E: From<TrackError>> Chain<'a, E> {
    /// An empty chain (hands frames on unchanged).
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a stage.
    #[must_use]
    pub fn then(mut self, stage: impl Processor<Error = E> + 'a) -> Self {
        self.stages.push(Box::new(stage));
        self
    }

    /// Names of the stages, in order.
    pub fn names(&self) -> Vec<&'static str> {
        self.stages.iter().map(|s| s.name()).collect()
    }

    fn feed(&mut self, from: usize, runs: Vec<MarkerTake>) -> Result<Vec<MarkerTake>, E> {
        let mut runs = runs;
        for stage in self.stages.iter_mut().skip(from) {
            let mut next = Vec::new();
            for run in runs {
                next.extend(stage.push(run)?);
            }
            runs = next;
        }
        Ok(runs)
    }
}

impl<E: From<TrackError>> Processor for Chain<'_, E> {
    type Error = E;

    fn name(&self) -> &'static str {
        "chain"
    }

    fn push(&mut self, frames: MarkerTake) -> Result<Vec<MarkerTake>, E> {
        self.feed(0, vec![frames])
    }

    fn finish(&mut self) -> Result<Vec<MarkerTake>, E> {
        // Flush stage by stage: what stage i still held goes through the stages after it
        // (which may hold it in turn, until their own flush); what the last stage hands on
        // is the chain's output.
        let mut out = Vec::new();
        for i in 0..self.stages.len() {
            let held = self.stages[i].finish()?;
            out.extend(self.feed(i + 1, held)?);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use glam::DVec3;

    use super::*;
    use crate::track::take::Provenance;

    fn take(frames: usize) -> MarkerTake {
        let mut t = MarkerTake::new(vec!["A".into(), "B".into()], frames, 100.0);
        for f in 0..frames {
            t.set(0, f, DVec3::X * f as f64, Provenance::MEASURED_UNKNOWN);
            if f % 3 != 0 {
                t.set(1, f, DVec3::Y * f as f64, Provenance::MEASURED_UNKNOWN);
            }
        }
        t
    }

    #[test]
    fn any_chunking_gives_the_same_output() {
        let whole = take(50);
        let run = |chunk: usize| {
            let mut chain: Chain<'_, TrackError> = Chain::new()
                .then(WholeTake::new("double", |mut t: MarkerTake| {
                    for f in 0..t.frames {
                        if let Some(p) = t.position(0, f) {
                            t.set(0, f, p * 2.0, Provenance::MEASURED_UNKNOWN);
                        }
                    }
                    Ok(t)
                }))
                .then(WholeTake::new("same", Ok));
            let mut out = Vec::new();
            let mut f = 0;
            while f < whole.frames {
                let n = chunk.min(whole.frames - f);
                out.extend(chain.push(whole.frames_range(f, n)).expect("pushes"));
                f += n;
            }
            out.extend(chain.finish().expect("finishes"));
            join(out).expect("joins").expect("frames")
        };
        let one = run(1);
        assert_eq!(one, run(7));
        assert_eq!(one, run(50));
        assert_eq!(one.position(0, 10), Some(DVec3::X * 20.0));
        assert_eq!(one.present(), whole.present());
    }

    /// Marker 0's x at each frame: the mean of the input's x over frames f-2..=f+2 (as far
    /// as the take reaches) plus the previous output frame's x / 2 — context both ways and
    /// a dependence on the stage's own earlier output.
    fn smooth(w: &Window) -> MarkerTake {
        let t = &w.input;
        let mut out = t.frames_range(w.core.start, w.core.len());
        let mut prev = (w.behind_output.frames > 0)
            .then(|| w.behind_output.position(0, w.behind_output.frames - 1))
            .flatten()
            .map_or(0.0, |p| p.x);
        for (k, f) in w.core.clone().enumerate() {
            let lo = f.saturating_sub(2);
            let hi = (f + 2).min(t.frames - 1);
            let xs: Vec<f64> = (lo..=hi)
                .filter_map(|g| t.position(0, g))
                .map(|p| p.x)
                .collect();
            let x = xs.iter().sum::<f64>() / xs.len().max(1) as f64 + prev / 2.0;
            out.set(0, k, DVec3::X * x, Provenance::MEASURED_UNKNOWN);
            prev = x;
        }
        out
    }

    fn run_windowed(take: &MarkerTake, frames: WindowFrames, chunk: usize) -> MarkerTake {
        let mut chain: Chain<'_, TrackError> =
            Chain::new().then(Windowed::with_frames("smooth", frames, |w: Window| {
                Ok(smooth(&w))
            }));
        let mut out = Vec::new();
        let mut f = 0;
        while f < take.frames {
            let n = chunk.min(take.frames - f);
            out.extend(chain.push(take.frames_range(f, n)).expect("pushes"));
            f += n;
        }
        out.extend(chain.finish().expect("finishes"));
        join(out).expect("joins").expect("frames")
    }

    #[test]
    fn a_bounded_window_with_enough_context_gives_the_whole_take_result() {
        let whole = take(97);
        let reference = run_windowed(
            &whole,
            WindowFrames {
                core: None,
                behind: 0,
                ahead: 0,
            },
            97,
        );
        assert_eq!(reference.frames, 97);
        for core in [1, 5, 10, 96, 97, 200] {
            for chunk in [1, 3, 16, 97] {
                let w = WindowFrames {
                    core: Some(core),
                    behind: 2,
                    ahead: 2,
                };
                let got = run_windowed(&whole, w, chunk);
                assert_eq!(got, reference, "core {core}, chunk {chunk}");
            }
        }
        // Too little look-ahead changes the result near the window edges: the test can fail.
        let short = WindowFrames {
            core: Some(10),
            behind: 2,
            ahead: 0,
        };
        assert_ne!(run_windowed(&whole, short, 7), reference);
    }

    #[test]
    fn a_bounded_window_holds_only_its_frames() {
        let whole = take(1000);
        let mut seen = Vec::new();
        let w = WindowFrames {
            core: Some(50),
            behind: 10,
            ahead: 20,
        };
        let mut chain: Chain<'_, TrackError> =
            Chain::new().then(Windowed::with_frames("record", w, |win: Window| {
                seen.push((win.input.frames, win.behind_output.frames, win.core.clone()));
                Ok(win.input.frames_range(win.core.start, win.core.len()))
            }));
        let mut handed = 0;
        for f in (0..1000).step_by(25) {
            handed += chain.push(whole.frames_range(f, 25)).expect("pushes").len();
        }
        handed += chain.finish().expect("finishes").len();
        drop(chain);
        assert_eq!(handed, 20);
        assert!(
            seen.iter().all(|(n, b, _)| *n <= 80 && *b <= 10),
            "{seen:?}"
        );
        assert_eq!(seen[0], (70, 0, 0..50));
        assert_eq!(seen[1], (80, 10, 10..60));
    }

    /// Named marker `A` in every frame and a new unnamed trajectory `*k` every 10 frames
    /// (frames 10k..10k + 10), as the labelling hands them on.
    fn take_with_passing_trajectories(frames: usize) -> MarkerTake {
        let mut t = MarkerTake::new(vec!["A".into()], frames, 100.0);
        for f in 0..frames {
            t.set(0, f, DVec3::X * f as f64, Provenance::MEASURED_UNKNOWN);
        }
        for k in 0..frames / 10 {
            let m = t.push_marker(format!("*{k}"));
            for f in 10 * k..10 * k + 10 {
                t.set(m, f, DVec3::Y * f as f64, Provenance::MEASURED_UNKNOWN);
            }
        }
        t
    }

    #[test]
    fn an_ended_unnamed_trajectory_leaves_the_window_and_the_output_is_unchanged() {
        let whole = take_with_passing_trajectories(400);
        let run = |forget: bool| {
            let mut widest = 0;
            let w = WindowFrames {
                core: Some(20),
                behind: 5,
                ahead: 5,
            };
            let out = {
                let stage = Windowed::with_frames("same", w, |win: Window| {
                    widest = widest
                        .max(win.input.markers())
                        .max(win.behind_output.markers());
                    Ok(win.input.frames_range(win.core.start, win.core.len()))
                });
                let stage = if forget {
                    stage.forgetting_ended()
                } else {
                    stage
                };
                let mut chain: Chain<'_, TrackError> = Chain::new().then(stage);
                // What the labelling hands on: runs holding the markers of their frames.
                let mut out = Vec::new();
                for f in (0..400).step_by(16) {
                    let mut run = whole.frames_range(f, 16);
                    run.retain_markers(|n, s| !is_unnamed(n) || s.iter().any(Option::is_some));
                    out.extend(chain.push(run).expect("pushes"));
                }
                out.extend(chain.finish().expect("finishes"));
                join(out).expect("joins").expect("frames")
            };
            (out, widest)
        };
        let (kept, wide) = run(false);
        let (forgot, narrow) = run(true);
        assert_eq!(kept, whole);
        assert_eq!(forgot, whole, "same samples, same names in the same order");
        assert_eq!(
            wide, 41,
            "without forgetting the window holds every trajectory so far"
        );
        // The window (30 frames) and the run that completed it (16) see at most 6 of them.
        assert!(narrow <= 1 + 6, "{narrow} markers");
    }

    #[test]
    fn a_run_that_does_not_follow_is_an_error() {
        let mut b = take(5);
        b.first_frame = 9;
        assert!(join(vec![take(5), b]).is_err());
    }
}
