//! Temporary outputs: every file that is not yet a finished output lives under a hidden,
//! clearly temporary name beside its target, `.NAME.TAG-PID` (`.solved.bvh.tmp-4242`,
//! `.cleaned.c3d.frames-4242`), and is removed whatever way the run ends short of
//! `kill -9`:
//! - on an error or a panic, by the guard's `Drop` ([`TempFile`]);
//! - on SIGINT or SIGTERM, by the handler [`install_signal_cleanup`] installs, which
//!   removes every registered temporary and exits with 128 + the signal (130, 143).
//!
//! A run killed with SIGKILL (or aborted by the allocator) cannot clean up; what it left
//! keeps its temporary name, so it never looks like a finished output, and the next run
//! that writes into the same folder removes the temporaries of processes that no longer
//! exist ([`sweep_stale`], done once per folder by [`TempFile::create`]) and says so on
//! stderr.
//!
//! Creation and renaming hold the registry's lock, and the signal handler removes files and
//! exits while holding it: a temporary is either in the registry when the handler runs or
//! is created after the process has ended, never left behind in between.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, PoisonError};

/// Tags of the temporary names this crate makes (`.NAME.TAG-PID`).
pub const TEMP_TAGS: [&str; 3] = ["tmp", "frames", "spool"];

#[derive(Default)]
struct Registry {
    /// Temporaries that exist now (created, not yet renamed or removed).
    live: Vec<PathBuf>,
    /// Folders already swept for stale temporaries in this run.
    swept: Vec<PathBuf>,
}

static REGISTRY: Mutex<Registry> = Mutex::new(Registry {
    live: Vec::new(),
    swept: Vec::new(),
});

fn registry() -> MutexGuard<'static, Registry> {
    // A panic while holding the lock leaves the lists as they were; they are still right.
    REGISTRY.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The temporary name of `target` with `tag` for this process: `.NAME.TAG-PID` beside it.
pub fn temp_name(target: &Path, tag: &str) -> PathBuf {
    let file_name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    target.with_file_name(format!(".{file_name}.{tag}-{}", std::process::id()))
}

/// The process id of a temporary name made by [`temp_name`] (any process), or `None` when
/// `name` is not one.
pub fn temp_owner(name: &str) -> Option<u32> {
    let rest = name.strip_prefix('.')?;
    let (stem, pid) = rest.rsplit_once('-')?;
    if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let (target, tag) = stem.rsplit_once('.')?;
    if target.is_empty() || !TEMP_TAGS.contains(&tag) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` exists; `None` where that cannot be told (no `/proc`).
fn process_alive(pid: u32) -> Option<bool> {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return None;
    }
    Some(proc.join(pid.to_string()).exists())
}

/// Removes from `dir` the temporaries ([`temp_owner`] names) of processes that no longer
/// exist; returns what it removed. Where liveness cannot be told, nothing is removed.
pub fn sweep_stale(dir: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return removed;
    };
    let own = std::process::id();
    let mut names: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| e.path())
        .collect();
    names.sort();
    for path in names {
        let Some(pid) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(temp_owner)
        else {
            continue;
        };
        if pid != own && process_alive(pid) == Some(false) && std::fs::remove_file(&path).is_ok() {
            removed.push(path);
        }
    }
    removed
}

/// A temporary file beside its target, removed when dropped unless [`TempFile::commit`]
/// renamed it into place.
#[derive(Debug)]
pub struct TempFile {
    path: PathBuf,
    done: bool,
}

impl TempFile {
    /// Creates `.NAME.TAG-PID` beside `target` (truncating one of this process) and
    /// registers it for removal on a signal. The first temporary in a folder sweeps it of
    /// stale temporaries of dead processes first (reported on stderr).
    pub fn create(target: &Path, tag: &str) -> std::io::Result<(Self, std::fs::File)> {
        let path = temp_name(target, tag);
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        let mut reg = registry();
        if !reg.swept.contains(&dir) {
            reg.swept.push(dir.clone());
            for stale in sweep_stale(&dir) {
                eprintln!(
                    "note: removed {}, a temporary left by a run that was killed",
                    stale.display()
                );
            }
        }
        let file = std::fs::File::create(&path)?;
        reg.live.push(path.clone());
        Ok((Self { path, done: false }, file))
    }

    /// The temporary's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Renames the temporary over `target`; on failure the temporary is removed.
    pub fn commit(mut self, target: &Path) -> std::io::Result<()> {
        let mut reg = registry();
        let result = std::fs::rename(&self.path, target);
        if result.is_err() {
            let _ = std::fs::remove_file(&self.path);
        }
        reg.live.retain(|p| p != &self.path);
        self.done = true;
        result
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        let mut reg = registry();
        let _ = std::fs::remove_file(&self.path);
        reg.live.retain(|p| p != &self.path);
    }
}

/// A file being written under its temporary name ([`TempFile`]) through a buffer, renamed
/// into place by [`Pending::commit`]; dropped before that, it leaves nothing.
pub struct Pending {
    /// The final name.
    pub target: PathBuf,
    /// The temporary (removed when dropped uncommitted).
    pub temp: TempFile,
    /// The buffered writer of the temporary.
    pub w: std::io::BufWriter<std::fs::File>,
}

impl Pending {
    /// Creates the temporary `.NAME.TAG-PID` of `target` ([`TempFile::create`]).
    pub fn create(target: &Path, tag: &str) -> std::io::Result<Self> {
        let (temp, file) = TempFile::create(target, tag)?;
        Ok(Self {
            target: target.to_owned(),
            temp,
            w: std::io::BufWriter::new(file),
        })
    }

    /// Flushes the buffer and syncs the file; the temporary is kept (and still removed when
    /// the returned guard is dropped).
    pub fn close(self) -> std::io::Result<(PathBuf, TempFile)> {
        let Self { target, temp, w } = self;
        let file = w
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)?;
        file.sync_all()?;
        Ok((target, temp))
    }

    /// Flushes, syncs and renames the file into place; returns its path.
    pub fn commit(self) -> std::io::Result<PathBuf> {
        let (target, temp) = self.close()?;
        temp.commit(&target)?;
        Ok(target)
    }
}

impl std::io::Write for Pending {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.w.write(buf)
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.w.write_all(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.w.flush()
    }
}

/// Removes every registered temporary now; returns how many were removed.
fn remove_live(reg: &mut Registry) -> usize {
    let n = reg
        .live
        .iter()
        .filter(|p| std::fs::remove_file(p).is_ok())
        .count();
    reg.live.clear();
    n
}

/// Installs the SIGINT/SIGTERM handler: a thread that, on either signal, removes every
/// registered temporary and exits with 128 + the signal number (130 for SIGINT, 143 for
/// SIGTERM). Installing twice is harmless (the second call does nothing).
pub fn install_signal_cleanup() -> std::io::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    static INSTALLED: std::sync::Once = std::sync::Once::new();
    let mut result = Ok(());
    INSTALLED.call_once(|| {
        result = (|| {
            let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
            std::thread::Builder::new()
                .name("signal-cleanup".into())
                .spawn(move || {
                    if let Some(signal) = signals.forever().next() {
                        let mut reg = registry();
                        let n = remove_live(&mut reg);
                        let name = if signal == SIGINT {
                            "interrupted (SIGINT)"
                        } else {
                            "terminated (SIGTERM)"
                        };
                        eprintln!("{name}: stopped; {n} temporary file(s) removed, no output of the unfinished step written");
                        // Exits holding the lock: no temporary can be made after the sweep.
                        std::process::exit(128 + signal);
                    }
                })?;
            Ok(())
        })();
    });
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temporary_names_are_recognised_and_others_are_not() {
        assert_eq!(temp_owner(".solved.bvh.tmp-4242"), Some(4242));
        assert_eq!(temp_owner(".cleaned.c3d.frames-17"), Some(17));
        for name in [
            "solved.bvh",
            ".solved.bvh",
            "solved.bvh.tmp-4242",
            ".solved.bvh.tmp-",
            ".solved.bvh.tmp-42x",
            ".solved.bvh.old-42",
            "..tmp-42",
        ] {
            assert_eq!(temp_owner(name), None, "{name}");
        }
        let own = temp_name(Path::new("/x/y/points.csv"), "tmp");
        assert_eq!(
            own.file_name()
                .and_then(|n| n.to_str())
                .and_then(temp_owner),
            Some(std::process::id())
        );
    }

    #[test]
    fn a_dropped_temporary_is_removed_and_a_committed_one_is_renamed() {
        let dir = std::env::temp_dir().join(format!("cs-temp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let target = dir.join("a.txt");
        let (t, _f) = TempFile::create(&target, "tmp").unwrap();
        let p = t.path().to_owned();
        assert!(p.exists());
        drop(t);
        assert!(!p.exists());
        let (t, mut f) = TempFile::create(&target, "tmp").unwrap();
        std::io::Write::write_all(&mut f, b"x").unwrap();
        drop(f);
        t.commit(&target).unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"x");
        assert!(!registry().live.contains(&p));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stale_temporaries_of_dead_processes_are_swept_and_live_ones_kept() {
        let dir = std::env::temp_dir().join(format!("cs-sweep-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Linux's pid_max is at most 2^22 = 4194304: no process has this id.
        let dead = dir.join(".points.csv.tmp-4194999");
        let ours = dir.join(format!(".points.csv.tmp-{}", std::process::id()));
        let output = dir.join("points.csv");
        for p in [&dead, &ours, &output] {
            std::fs::write(p, b"x").unwrap();
        }
        let removed = sweep_stale(&dir);
        if Path::new("/proc/self").exists() {
            assert_eq!(removed, vec![dead.clone()]);
            assert!(!dead.exists());
        }
        assert!(ours.exists() && output.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
