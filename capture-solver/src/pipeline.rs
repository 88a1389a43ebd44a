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
pub fn join(runs: Vec<MarkerTake>) -> Result<Option<MarkerTake>, TrackError> {
    let mut runs = runs.into_iter();
    let Some(mut out) = runs.next() else {
        return Ok(None);
    };
    for run in runs {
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
        out = out.appended(&run);
    }
    Ok(Some(out))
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

    #[test]
    fn a_run_that_does_not_follow_is_an_error() {
        let mut b = take(5);
        b.first_frame = 9;
        assert!(join(vec![take(5), b]).is_err());
    }
}
