//! Progress of long stages: a sink the stages report to while they run.
//!
//! A stage that can run past a second takes a `&dyn Progress` (its `_with_progress`
//! variant) and reports to it: [`Progress::start`] once with the stage's name, the unit of
//! its work and the total, [`Progress::advance`] as work is done (from any thread, rayon
//! workers included), [`Progress::finish`] once at the end. The unit is frames unless the
//! stage says otherwise in `start` (gap filling counts gaps, filtering markers, labelling
//! trajectories). A stage that calls another reporting stage (a skeleton solve inside gap
//! filling) lets the inner one start and finish its own stage: stages never nest.
//!
//! Reporting never changes a result: a stage computes the same output, bit for bit, with
//! any sink and any thread count. The library never prints; the command line's sink
//! (`cli::progress::CliProgress`) draws bars or writes lines. [`NoProgress`] does nothing
//! and is what the functions without `_with_progress` use.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};

/// A sink for the progress of a stage. `Sync`, so workers of a parallel stage report to it
/// directly; every method takes `&self` and must be cheap enough to call once per frame.
pub trait Progress: Sync {
    /// A stage begins: `total` units of work, named `unit` (plural, e.g. `"frames"`).
    fn start(&self, stage: &str, unit: &str, total: u64);
    /// `n` more units of the current stage are done (from any thread).
    fn advance(&self, n: u64);
    /// The current stage is done (its count has reached its total unless it stopped early,
    /// e.g. labelling that converged before its last pass).
    fn finish(&self);
}

/// A sink that ignores everything.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoProgress;

impl Progress for NoProgress {
    #[inline]
    fn start(&self, _stage: &str, _unit: &str, _total: u64) {}
    #[inline]
    fn advance(&self, _n: u64) {}
    #[inline]
    fn finish(&self) {}
}

/// One stage as a [`CountingProgress`] saw it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StageCount {
    /// Name given to [`Progress::start`].
    pub stage: String,
    /// Unit given to [`Progress::start`].
    pub unit: String,
    /// Total given to [`Progress::start`].
    pub total: u64,
    /// Sum of the advances while the stage was current.
    pub done: u64,
    /// Whether [`Progress::finish`] was called for it.
    pub finished: bool,
}

/// A sink that records every stage and counts its advances (for tests and benchmarks).
#[derive(Debug, Default)]
pub struct CountingProgress {
    done: AtomicU64,
    stages: Mutex<Vec<StageCount>>,
}

impl CountingProgress {
    /// An empty record.
    pub fn new() -> Self {
        Self::default()
    }

    /// The stages started so far, in order; the current one counts what was advanced so
    /// far.
    pub fn stages(&self) -> Vec<StageCount> {
        let mut stages = self
            .stages
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone();
        if let Some(last) = stages.last_mut().filter(|s| !s.finished) {
            last.done = self.done.load(Ordering::Relaxed);
        }
        stages
    }
}

impl Progress for CountingProgress {
    fn start(&self, stage: &str, unit: &str, total: u64) {
        let mut stages = self.stages.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(last) = stages.last_mut().filter(|s| !s.finished) {
            last.done = self.done.load(Ordering::Relaxed);
        }
        self.done.store(0, Ordering::Relaxed);
        stages.push(StageCount {
            stage: stage.to_owned(),
            unit: unit.to_owned(),
            total,
            done: 0,
            finished: false,
        });
    }

    fn advance(&self, n: u64) {
        self.done.fetch_add(n, Ordering::Relaxed);
    }

    fn finish(&self) {
        let mut stages = self.stages.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(last) = stages.last_mut().filter(|s| !s.finished) {
            last.done = self.done.load(Ordering::Relaxed);
            last.finished = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn counting_progress_sums_advances_from_workers_per_stage() {
        let p = CountingProgress::new();
        p.start("a", "frames", 1000);
        (0..1000).into_par_iter().for_each(|_| p.advance(1));
        p.finish();
        p.start("b", "gaps", 3);
        p.advance(2);
        let s = p.stages();
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].done, s[0].total, s[0].finished), (1000, 1000, true));
        assert_eq!((s[1].stage.as_str(), s[1].unit.as_str()), ("b", "gaps"));
        assert_eq!((s[1].done, s[1].finished), (2, false));
        NoProgress.start("x", "frames", 1);
        NoProgress.advance(1);
        NoProgress.finish();
    }
}
