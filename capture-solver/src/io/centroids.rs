//! The centroid take file (`.cst`, schema `capture-solver/centroids/v1`) and CSV import.
//!
//! ## Layout
//! ```text
//! bytes 0..8     magic  b"CSTAKE01"
//! bytes 8..12    u32 little-endian N, the header's length
//! bytes 12..12+N UTF-8 JSON header: {"schema", "rate_hz", "cameras": [names],
//!                "labels": [marker names], "frame_count": n | null}
//! then           32-byte records until end of file, sorted by (frame, camera):
//!                frame u32 · camera u16 · flags u16 · x_px f64 · y_px f64 ·
//!                radius_px f32 · label u32          (all little-endian)
//!                flags bit 0: radius present; bit 1: label present.
//! ```
//! Fixed-size records make the file streamable both ways (a take of hours is read a
//! frame at a time) and readable with numpy alone:
//! ```python
//! import json, numpy as np
//! raw = open("centroids.cst", "rb").read()
//! n = int.from_bytes(raw[8:12], "little"); header = json.loads(raw[12:12 + n])
//! rec = np.frombuffer(raw, offset=12 + n, dtype=[("frame", "<u4"), ("camera", "<u2"),
//!     ("flags", "<u2"), ("x_px", "<f8"), ("y_px", "<f8"), ("radius_px", "<f4"), ("label", "<u4")])
//! ```
//! A frame with no centroids has no records; readers yield it as an empty frame.

use std::io::{BufRead, Read, Write};

use crate::take::{Centroid, CentroidFrame, TakeInfo};

use super::IoError;

/// File magic of a centroid take.
pub const MAGIC: &[u8; 8] = b"CSTAKE01";
/// Schema tag in the header.
pub const SCHEMA: &str = "capture-solver/centroids/v1";
/// Size of one record, bytes.
pub const RECORD_BYTES: usize = 32;
const HAS_RADIUS: u16 = 1;
const HAS_LABEL: u16 = 2;
/// Headers larger than this are refused as corrupt rather than allocated.
const MAX_HEADER_BYTES: u32 = 64 << 20;
/// Longest take read, seconds (a day): a frame number or `frame_count` beyond it at the
/// take's rate is refused as corrupt rather than read as a huge take of empty frames.
pub const MAX_TAKE_SECS: f64 = 24.0 * 3600.0;
/// Longest run of frames without a centroid between two records, or after the last one up
/// to `frame_count`, seconds (an hour): a longer one is taken for a corrupt frame number.
/// It is also what a whole take may hold of empty frames without paying for them in
/// records: see [`MAX_EMPTY_FRAMES_PER_RECORD`].
pub const MAX_EMPTY_SECS: f64 = 3600.0;
/// Empty frames a take may hold, beyond its first [`MAX_EMPTY_SECS`] of them, per record
/// (centroid) it has read so far. Empty frames cost no bytes of the file, so this ties what
/// a reader streams to the file's length: a take that sees nothing for hours between
/// sessions still reads (an hour of frames free, then a thousand frames per centroid seen,
/// far more than any capture with a marker in view), while a few records an hour apart
/// each, a few hundred bytes that would stream a day of empty frames, are refused at the
/// record where the empty frames outgrow the records. The same ratio as
/// [`MAX_CSV_FRAMES_PER_ROW`].
pub const MAX_EMPTY_FRAMES_PER_RECORD: u64 = MAX_CSV_FRAMES_PER_ROW;
/// Highest frame rate a take header may give, Hz: ten times the fastest windowed rate of
/// optical capture cameras (about 10 kHz). The bounds above are in seconds at the take's
/// rate; an absurd rate would make them billions of frames.
pub const MAX_RATE_HZ: f64 = 100_000.0;
/// Most frames a CSV import ([`parse_csv`]) makes per row of the file: a take with fewer
/// than one centroid in this many frames is taken for corrupt frame numbers.
pub const MAX_CSV_FRAMES_PER_ROW: u64 = 1000;
/// Largest label id of a take whose header names no labels.
pub const MAX_UNNAMED_LABEL: u32 = u16::MAX as u32;

/// `secs` at `rate_hz` in frames (at least one).
fn frames_in(secs: f64, rate_hz: f64) -> u64 {
    (secs * rate_hz).ceil().max(1.0) as u64
}

/// Streams frames into a centroid file.
pub struct CentroidWriter<W: Write> {
    out: W,
    cameras: usize,
    next_frame: u32,
}

impl<W: Write> CentroidWriter<W> {
    /// Writes the magic and header.
    pub fn new(mut out: W, info: &TakeInfo) -> std::io::Result<Self> {
        let header = serde_json::to_vec(info).map_err(std::io::Error::other)?;
        out.write_all(MAGIC)?;
        out.write_all(&(header.len() as u32).to_le_bytes())?;
        out.write_all(&header)?;
        Ok(Self {
            out,
            cameras: info.cameras.len(),
            next_frame: 0,
        })
    }

    /// Appends one frame; frames must come in increasing order.
    pub fn write_frame(&mut self, frame: &CentroidFrame) -> std::io::Result<()> {
        if frame.frame < self.next_frame {
            return Err(std::io::Error::other(format!(
                "frame {} written after frame {}",
                frame.frame,
                self.next_frame.saturating_sub(1)
            )));
        }
        for camera in 0..frame.camera_count().min(self.cameras) {
            for c in frame.camera(camera) {
                self.out
                    .write_all(&encode_record(frame.frame, camera as u16, c))?;
            }
        }
        self.next_frame = frame.frame + 1;
        Ok(())
    }

    /// Flushes and returns the inner writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// One centroid as a record of the layout above.
pub fn encode_record(frame: u32, camera: u16, c: &Centroid) -> [u8; RECORD_BYTES] {
    let mut rec = [0_u8; RECORD_BYTES];
    let mut flags = 0;
    if c.radius_px.is_some() {
        flags |= HAS_RADIUS;
    }
    if c.label.is_some() {
        flags |= HAS_LABEL;
    }
    rec[0..4].copy_from_slice(&frame.to_le_bytes());
    rec[4..6].copy_from_slice(&camera.to_le_bytes());
    rec[6..8].copy_from_slice(&flags.to_le_bytes());
    rec[8..16].copy_from_slice(&c.x_px.to_le_bytes());
    rec[16..24].copy_from_slice(&c.y_px.to_le_bytes());
    rec[24..28].copy_from_slice(&c.radius_px.unwrap_or(0.0).to_le_bytes());
    rec[28..32].copy_from_slice(&c.label.unwrap_or(0).to_le_bytes());
    rec
}

/// Reads one record: its frame, camera id and centroid, checked against the take's header
/// (camera and label ids in range, finite coordinates, known flags, valid radius); the
/// message says what is wrong.
pub fn decode_record(
    rec: &[u8; RECORD_BYTES],
    info: &TakeInfo,
) -> Result<(u32, u16, Centroid), String> {
    let u32_at = |i: usize| u32::from_le_bytes([rec[i], rec[i + 1], rec[i + 2], rec[i + 3]]);
    let f64_at = |i: usize| {
        let mut b = [0_u8; 8];
        b.copy_from_slice(&rec[i..i + 8]);
        f64::from_le_bytes(b)
    };
    let frame = u32_at(0);
    let camera = u16::from_le_bytes([rec[4], rec[5]]);
    let flags = u16::from_le_bytes([rec[6], rec[7]]);
    let (x_px, y_px) = (f64_at(8), f64_at(16));
    let radius = f32::from_le_bytes([rec[24], rec[25], rec[26], rec[27]]);
    let label = u32_at(28);
    if usize::from(camera) >= info.cameras.len() {
        return Err(format!(
            "frame {frame}: camera id {camera} but the header lists {} cameras",
            info.cameras.len()
        ));
    }
    if !(x_px.is_finite() && y_px.is_finite()) {
        return Err(format!(
            "frame {frame}, camera {}: centroid ({x_px}, {y_px}) is not finite",
            info.cameras[usize::from(camera)]
        ));
    }
    if flags & !(HAS_RADIUS | HAS_LABEL) != 0 {
        return Err(format!("frame {frame}: unknown flags {flags:#x}"));
    }
    let radius_px = (flags & HAS_RADIUS != 0).then_some(radius);
    if radius_px.is_some_and(|r| !(r.is_finite() && r >= 0.0)) {
        return Err(format!("frame {frame}: blob radius {radius} is invalid"));
    }
    let label = (flags & HAS_LABEL != 0).then_some(label);
    if let Some(l) = label {
        if !info.labels.is_empty() && l as usize >= info.labels.len() {
            return Err(format!(
                "frame {frame}: label id {l} but the header lists {} labels",
                info.labels.len()
            ));
        }
        if info.labels.is_empty() && l > MAX_UNNAMED_LABEL {
            return Err(format!(
                "frame {frame}: label id {l}, more than {MAX_UNNAMED_LABEL} (the header names no labels)"
            ));
        }
    }
    Ok((
        frame,
        camera,
        Centroid {
            x_px,
            y_px,
            radius_px,
            label,
        },
    ))
}

/// Streams frames out of a centroid file, validating as it goes.
pub struct CentroidReader<R: Read> {
    input: R,
    info: TakeInfo,
    what: String,
    offset: usize,
    pending: Option<(u16, Centroid, u32)>,
    next_frame: u32,
    eof: bool,
    /// Frame of the last record read.
    last_record: Option<u32>,
    /// Records read.
    records: u64,
    /// Frames without a record up to the last record read (or to `frame_count` at the end).
    empty_frames: u64,
}

impl<R: Read> CentroidReader<R> {
    /// Reads and checks the header. `what` names the source (a path) in errors.
    pub fn new(mut input: R, what: &str) -> Result<Self, IoError> {
        let bad = |offset: usize, msg: String| IoError::Format {
            what: what.to_owned(),
            offset,
            msg,
        };
        let mut pre = [0_u8; 12];
        input
            .read_exact(&mut pre)
            .map_err(|_| bad(0, "too short for a centroid take (no header)".into()))?;
        if &pre[..8] != MAGIC {
            return Err(bad(0, "not a centroid take (magic is not CSTAKE01)".into()));
        }
        let n = u32::from_le_bytes([pre[8], pre[9], pre[10], pre[11]]);
        if n > MAX_HEADER_BYTES {
            return Err(bad(8, format!("header length {n} is implausible")));
        }
        // Read through `take` into a growing buffer: memory follows the bytes the input
        // really has, not the length the file claims (a 20-byte file claiming a 64 MB
        // header allocates a few bytes, not 64 MB).
        let mut header = Vec::new();
        let got = input
            .by_ref()
            .take(u64::from(n))
            .read_to_end(&mut header)
            .map_err(|e| bad(12, format!("header read failed: {e}")))?;
        if got < n as usize {
            return Err(bad(
                12,
                format!("header truncated (needs {n} bytes, the input has {got})"),
            ));
        }
        let info: TakeInfo = serde_json::from_slice(&header).map_err(|e| {
            bad(
                12,
                format!("header JSON line {}, column {}: {e}", e.line(), e.column()),
            )
        })?;
        if info.schema != SCHEMA {
            return Err(bad(
                12,
                format!("schema {:?}, expected {SCHEMA:?}", info.schema),
            ));
        }
        if !(info.rate_hz.is_finite() && info.rate_hz > 0.0) {
            return Err(bad(12, format!("header field rate_hz is {}", info.rate_hz)));
        }
        if info.rate_hz > MAX_RATE_HZ {
            return Err(bad(
                12,
                format!(
                    "header field rate_hz {} is implausible (more than {MAX_RATE_HZ} Hz, ten \
                     times the fastest optical capture cameras)",
                    info.rate_hz
                ),
            ));
        }
        if info.cameras.is_empty() || info.cameras.len() > usize::from(u16::MAX) {
            return Err(bad(
                12,
                format!("header field cameras lists {} cameras", info.cameras.len()),
            ));
        }
        if let Some(count) = info.frame_count {
            let most = frames_in(MAX_TAKE_SECS, info.rate_hz);
            if u64::from(count) > most {
                return Err(bad(
                    12,
                    format!(
                        "header field frame_count {count} is more than a day at {} Hz ({most} frames)",
                        info.rate_hz
                    ),
                ));
            }
        }
        Ok(Self {
            input,
            info,
            what: what.to_owned(),
            offset: 12 + n as usize,
            pending: None,
            next_frame: 0,
            eof: false,
            last_record: None,
            records: 0,
            empty_frames: 0,
        })
    }

    /// The header.
    pub fn info(&self) -> &TakeInfo {
        &self.info
    }

    fn read_record(&mut self) -> Result<Option<(u32, u16, Centroid)>, IoError> {
        let mut rec = [0_u8; RECORD_BYTES];
        let mut got = 0;
        while got < RECORD_BYTES {
            match self.input.read(&mut rec[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.err(format!("read failed: {e}"))),
            }
        }
        if got == 0 {
            if let Some(count) = self.info.frame_count {
                let after = self.last_record.map_or(0, |l| u64::from(l) + 1);
                let empty = u64::from(count).saturating_sub(after);
                if empty > frames_in(MAX_EMPTY_SECS, self.info.rate_hz) {
                    return Err(self.err(format!(
                        "the header says frame_count {count} but the records end at frame {after}: \
                         {empty} frames without a centroid (more than an hour at {} Hz)",
                        self.info.rate_hz
                    )));
                }
                self.empty_frames += empty;
                if let Some(msg) = self.too_empty() {
                    return Err(self.err(format!(
                        "the header says frame_count {count} but the records end at frame \
                         {after}: {msg}"
                    )));
                }
            }
            return Ok(None);
        }
        if got < RECORD_BYTES {
            return Err(self.err(format!("truncated record ({got} of {RECORD_BYTES} bytes)")));
        }
        let (frame, camera, centroid) =
            decode_record(&rec, &self.info).map_err(|msg| self.err(msg))?;
        let from = self.last_record.map_or(0, |l| u64::from(l) + 1);
        let empty = u64::from(frame).saturating_sub(from);
        if empty > frames_in(MAX_EMPTY_SECS, self.info.rate_hz) {
            return Err(self.err(format!(
                "frame {frame} after {}: {empty} frames without a centroid (more than an hour at \
                 {} Hz): a corrupt frame number?",
                self.last_record
                    .map_or_else(|| "the start".to_owned(), |l| format!("frame {l}")),
                self.info.rate_hz
            )));
        }
        if let Some(n) = self.info.frame_count {
            if frame >= n {
                return Err(self.err(format!("frame {frame} but the header says frame_count {n}")));
            }
        }
        let most = frames_in(MAX_TAKE_SECS, self.info.rate_hz);
        if u64::from(frame) >= most {
            return Err(self.err(format!(
                "frame {frame} is more than a day at {} Hz ({most} frames)",
                self.info.rate_hz
            )));
        }
        // (Records out of order are reported by `next_frame`; they add no empty frames.)
        self.empty_frames += empty;
        self.records += 1;
        if let Some(msg) = self.too_empty() {
            return Err(self.err(format!("frame {frame}: {msg}")));
        }
        self.offset += RECORD_BYTES;
        self.last_record = Some(frame);
        Ok(Some((frame, camera, centroid)))
    }

    /// Why the take holds more empty frames than its records pay for
    /// ([`MAX_EMPTY_FRAMES_PER_RECORD`]), if it does.
    fn too_empty(&self) -> Option<String> {
        let free = frames_in(MAX_EMPTY_SECS, self.info.rate_hz);
        let allowed = free.saturating_add(MAX_EMPTY_FRAMES_PER_RECORD.saturating_mul(self.records));
        (self.empty_frames > allowed).then(|| {
            format!(
                "{} frames without a centroid against {} records: more than an hour at {} Hz \
                 plus {MAX_EMPTY_FRAMES_PER_RECORD} frames per record, taken for corrupt frame \
                 numbers",
                self.empty_frames, self.records, self.info.rate_hz
            )
        })
    }

    fn err(&self, msg: String) -> IoError {
        IoError::Format {
            what: self.what.clone(),
            offset: self.offset,
            msg,
        }
    }

    /// The next frame, or `None` after the last. Frames without records are returned empty.
    pub fn next_frame(&mut self) -> Result<Option<CentroidFrame>, IoError> {
        let cameras = self.info.cameras.len();
        if self.pending.is_none() && !self.eof {
            match self.read_record()? {
                Some((f, c, cen)) => self.pending = Some((c, cen, f)),
                None => self.eof = true,
            }
        }
        let frame = self.next_frame;
        let more = match self.pending {
            Some((_, _, f)) => f >= frame,
            None => self.info.frame_count.is_some_and(|n| frame < n),
        };
        if !more {
            return Ok(None);
        }
        let mut per_camera: Vec<Vec<Centroid>> = vec![Vec::new(); cameras];
        let mut last_camera = 0_u16;
        while let Some((c, cen, f)) = self.pending {
            if f < frame || (f == frame && c < last_camera) {
                return Err(self.err(format!(
                    "records out of order at frame {f}, camera {c}: files are sorted by frame, then camera"
                )));
            }
            if f != frame {
                break;
            }
            last_camera = c;
            per_camera[usize::from(c)].push(cen);
            self.pending = self.read_record()?.map(|(f, c, cen)| (c, cen, f));
            self.eof = self.pending.is_none();
        }
        self.next_frame += 1;
        Ok(Some(CentroidFrame::from_cameras(frame, per_camera)))
    }
}

/// Reads a whole take into memory (small takes, tests).
///
/// Empty frames cost memory (a list per camera) but no bytes of the file, so a take whose
/// frames × cameras exceed [`MAX_READ_ALL_CELLS_PER_BYTE`] per byte read (beyond the first
/// [`READ_ALL_FREE_CELLS`]) is refused at the frame where it does, naming its byte: a few
/// records an hour apart, or a `frame_count` at an implausible rate, would otherwise be
/// gigabytes of empty frames.
pub fn read_all<R: Read>(input: R, what: &str) -> Result<(TakeInfo, Vec<CentroidFrame>), IoError> {
    let mut reader = CentroidReader::new(input, what)?;
    let per_frame = reader.info.cameras.len() as u64 + 1;
    let mut frames = Vec::new();
    let mut records = 0_u64;
    while let Some(f) = reader.next_frame()? {
        records += f.centroids.len() as u64;
        frames.push(f);
        let cells = frames.len() as u64 * per_frame;
        let bytes = reader.offset as u64;
        if cells > READ_ALL_FREE_CELLS + MAX_READ_ALL_CELLS_PER_BYTE * bytes {
            return Err(reader.err(format!(
                "frame {}: {} frames of {} cameras from {records} records, mostly empty: \
                 taken for corrupt frame numbers (or frame_count) rather than read into memory",
                frames.len() - 1,
                frames.len(),
                per_frame - 1
            )));
        }
    }
    Ok((reader.info.clone(), frames))
}

/// Frames × cameras [`read_all`] holds before [`MAX_READ_ALL_CELLS_PER_BYTE`] applies
/// (about 10 minutes of empty frames of 12 cameras at 120 Hz).
pub const READ_ALL_FREE_CELLS: u64 = 1 << 20;
/// Most frames × cameras [`read_all`] holds per byte of the file read.
pub const MAX_READ_ALL_CELLS_PER_BYTE: u64 = 64;

/// Parses a hand-made CSV take: header `frame,camera,x_px,y_px` optionally followed by
/// `radius_px` and `label` columns (empty cells allowed). `camera` is a camera name from
/// `cameras`; `label` is a marker name, given ids in order of first appearance.
pub fn parse_csv<R: BufRead>(
    input: R,
    what: &str,
    cameras: &[String],
    rate_hz: f64,
) -> Result<(TakeInfo, Vec<CentroidFrame>), IoError> {
    let line_err = |line: usize, msg: String| IoError::Line {
        what: what.to_owned(),
        line,
        msg,
    };
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(line_err(
            1,
            format!("frame rate {rate_hz} Hz is not positive"),
        ));
    }
    let mut lines = input.lines();
    let header = match lines.next() {
        Some(Ok(h)) => h,
        Some(Err(e)) => return Err(line_err(1, format!("read failed: {e}"))),
        None => return Err(line_err(1, "empty file (expected a header line)".into())),
    };
    let columns: Vec<&str> = header.trim().split(',').map(str::trim).collect();
    let col = |name: &str| columns.iter().position(|c| *c == name);
    let (Some(cf), Some(cc), Some(cx), Some(cy)) =
        (col("frame"), col("camera"), col("x_px"), col("y_px"))
    else {
        return Err(line_err(
            1,
            format!("header {header:?} must name the columns frame,camera,x_px,y_px"),
        ));
    };
    let (cr, cl) = (col("radius_px"), col("label"));
    let mut labels: Vec<String> = Vec::new();
    let mut rows: Vec<(u32, usize, Centroid)> = Vec::new();
    let mut line_of: Vec<usize> = Vec::new();
    let most = frames_in(MAX_TAKE_SECS, rate_hz);
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        let line = line.map_err(|e| line_err(n, format!("read failed: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != columns.len() {
            return Err(line_err(
                n,
                format!("{} cells, the header has {}", cells.len(), columns.len()),
            ));
        }
        let frame: u32 = cells[cf]
            .parse()
            .map_err(|_| line_err(n, format!("frame {:?} is not a whole number", cells[cf])))?;
        if u64::from(frame) >= most {
            return Err(line_err(
                n,
                format!("frame {frame} is more than a day at {rate_hz} Hz ({most} frames)"),
            ));
        }
        let camera = cameras
            .iter()
            .position(|c| c == cells[cc])
            .ok_or_else(|| line_err(n, format!("camera {:?} is not in the rig", cells[cc])))?;
        let num = |k: usize, name: &str| -> Result<f64, IoError> {
            let v: f64 = cells[k]
                .parse()
                .map_err(|_| line_err(n, format!("{name} {:?} is not a number", cells[k])))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(line_err(n, format!("{name} is {v}")))
            }
        };
        let x_px = num(cx, "x_px")?;
        let y_px = num(cy, "y_px")?;
        let radius_px = match cr {
            Some(k) if !cells[k].is_empty() => {
                let r = num(k, "radius_px")?;
                if !(r >= 0.0 && r <= f64::from(f32::MAX)) {
                    return Err(line_err(
                        n,
                        format!("radius_px {r} is not a blob radius (a radius is ≥ 0 pixels)"),
                    ));
                }
                Some(r as f32)
            }
            _ => None,
        };
        let label = match cl {
            Some(k) if !cells[k].is_empty() => {
                let name = cells[k];
                let id = labels.iter().position(|l| l == name).unwrap_or_else(|| {
                    labels.push(name.to_owned());
                    labels.len() - 1
                });
                Some(id as u32)
            }
            _ => None,
        };
        rows.push((
            frame,
            camera,
            Centroid {
                x_px,
                y_px,
                radius_px,
                label,
            },
        ));
        line_of.push(n);
    }
    // A frame number far beyond the others (an hour of empty frames) is taken for a typo.
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by_key(|&i| rows[i].0);
    let max_empty = frames_in(MAX_EMPTY_SECS, rate_hz);
    let mut before = 0_u64;
    for &i in &order {
        let f = u64::from(rows[i].0);
        if f.saturating_sub(before) > max_empty {
            return Err(line_err(
                line_of[i],
                format!(
                    "frame {f}: {} frames after the frame before it without a centroid (more than an hour at {rate_hz} Hz): a typo?",
                    f - before
                ),
            ));
        }
        before = f + 1;
    }
    // The take is dense in frames (each with a list per camera): rows far apart would make
    // a few hundred bytes of CSV millions of empty frames.
    if let Some(&last) = order.last() {
        let frames = u64::from(rows[last].0) + 1;
        if frames > MAX_CSV_FRAMES_PER_ROW * rows.len() as u64 {
            return Err(line_err(
                line_of[last],
                format!(
                    "frame {}: {} rows make {frames} frames, fewer than one centroid in \
                     {MAX_CSV_FRAMES_PER_ROW} frames: taken for corrupt frame numbers",
                    rows[last].0,
                    rows.len()
                ),
            ));
        }
    }
    // Stable sort keeps each camera's centroids in file order.
    rows.sort_by_key(|(f, c, _)| (*f, *c));
    let frame_count = rows.last().map_or(0, |(f, _, _)| f + 1);
    let mut frames: Vec<Vec<Vec<Centroid>>> =
        vec![vec![Vec::new(); cameras.len()]; frame_count as usize];
    for (f, c, cen) in rows {
        frames[f as usize][c].push(cen);
    }
    let info = TakeInfo {
        schema: SCHEMA.to_owned(),
        rate_hz,
        cameras: cameras.to_vec(),
        labels,
        frame_count: Some(frame_count),
    };
    let frames = frames
        .into_iter()
        .enumerate()
        .map(|(f, per)| CentroidFrame::from_cameras(f as u32, per))
        .collect();
    Ok((info, frames))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info() -> TakeInfo {
        TakeInfo {
            schema: SCHEMA.into(),
            rate_hz: 120.0,
            cameras: vec!["a".into(), "b".into()],
            labels: vec!["M0".into(), "M1".into()],
            frame_count: Some(4),
        }
    }

    fn frames() -> Vec<CentroidFrame> {
        let c = |x: f64, label: Option<u32>| Centroid {
            x_px: x,
            y_px: x * 2.0,
            radius_px: label.map(|_| 2.5),
            label,
        };
        vec![
            CentroidFrame::from_cameras(0, vec![vec![c(1.0, Some(0)), c(2.0, None)], vec![]]),
            CentroidFrame::from_cameras(1, vec![vec![], vec![]]),
            CentroidFrame::from_cameras(2, vec![vec![c(3.0, Some(1))], vec![c(4.0, None)]]),
            CentroidFrame::from_cameras(3, vec![vec![], vec![]]),
        ]
    }

    fn encode() -> Vec<u8> {
        let mut w = CentroidWriter::new(Vec::new(), &info()).expect("header");
        for f in frames() {
            w.write_frame(&f).expect("frame");
        }
        w.finish().expect("flush")
    }

    #[test]
    fn round_trip_keeps_empty_frames_and_options() {
        let (back_info, back) = read_all(encode().as_slice(), "t").expect("reads");
        assert_eq!(back_info, info());
        assert_eq!(back, frames());
    }

    #[test]
    fn truncation_and_corruption_name_the_byte_offset() {
        let bytes = encode();
        for cut in 0..bytes.len() {
            // Cuts on a record boundary are valid shorter takes; anything else must error.
            if let Err(e) = read_all(&bytes[..cut], "t") {
                assert!(e.to_string().contains("byte"), "{e}");
            }
        }
        let header_end = bytes.len() - 4 * RECORD_BYTES;
        let mut nan = bytes.clone();
        nan[header_end + 8..header_end + 16].copy_from_slice(&f64::NAN.to_le_bytes());
        let e = read_all(nan.as_slice(), "t").expect_err("nan").to_string();
        assert!(e.contains("not finite") && e.contains("camera a"), "{e}");
        let mut cam = bytes.clone();
        cam[header_end + 4] = 9;
        assert!(read_all(cam.as_slice(), "t").is_err());
        let mut order = bytes;
        order[header_end] = 3; // first record claims frame 3, the next frame 0
        assert!(read_all(order.as_slice(), "t").is_err());
    }

    /// A take header with one record per `(frame, label)`, in a file of its own.
    fn take_with(info: &TakeInfo, records: &[(u32, Option<u32>)]) -> Vec<u8> {
        let header = serde_json::to_vec(info).expect("json");
        let mut b = MAGIC.to_vec();
        b.extend((header.len() as u32).to_le_bytes());
        b.extend(header);
        for &(frame, label) in records {
            b.extend(frame.to_le_bytes());
            b.extend(0_u16.to_le_bytes());
            b.extend(if label.is_some() { HAS_LABEL } else { 0 }.to_le_bytes());
            b.extend(1.0_f64.to_le_bytes());
            b.extend(2.0_f64.to_le_bytes());
            b.extend(0.0_f32.to_le_bytes());
            b.extend(label.unwrap_or(0).to_le_bytes());
        }
        b
    }

    #[test]
    fn sizes_beyond_what_a_take_can_hold_are_refused_before_reading_on() {
        use std::fmt::Write as _;
        let huge = TakeInfo {
            frame_count: Some(4_000_000_000),
            ..info()
        };
        let e = read_all(take_with(&huge, &[(0, None)]).as_slice(), "t.cst")
            .expect_err("frame_count")
            .to_string();
        assert!(
            e.contains("t.cst") && e.contains("frame_count 4000000000"),
            "{e}"
        );
        // An hour and more of empty frames after the last record, up to frame_count.
        let long_tail = TakeInfo {
            frame_count: Some(1_000_000),
            ..info()
        };
        let e = read_all(take_with(&long_tail, &[(0, None)]).as_slice(), "t.cst")
            .expect_err("tail")
            .to_string();
        assert!(e.contains("frame_count 1000000"), "{e}");
        // A record whose frame number jumps by more than an hour.
        let open = TakeInfo {
            frame_count: None,
            ..info()
        };
        let e = read_all(
            take_with(&open, &[(0, None), (4_000_000_000, None)]).as_slice(),
            "t.cst",
        )
        .expect_err("sparse")
        .to_string();
        assert!(e.contains("frame 4000000000 after frame 0"), "{e}");
        // Records each less than an hour apart, 10 hours of frames from 6 records.
        let records: Vec<(u32, Option<u32>)> = (0..6).map(|i| (i * 400_000, None)).collect();
        let e = read_all(take_with(&open, &records).as_slice(), "t.cst")
            .expect_err("mostly empty")
            .to_string();
        assert!(
            e.contains("t.cst") && e.contains("from 1 records, mostly empty"),
            "{e}"
        );
        // A label id far beyond any marker set, in a take that names no labels.
        let unnamed = TakeInfo {
            labels: Vec::new(),
            frame_count: None,
            ..info()
        };
        let e = read_all(
            take_with(&unnamed, &[(0, Some(u32::MAX))]).as_slice(),
            "t.cst",
        )
        .expect_err("label")
        .to_string();
        assert!(e.contains("label id 4294967295"), "{e}");
        assert!(read_all(take_with(&unnamed, &[(0, Some(7))]).as_slice(), "t.cst").is_ok());
        // CSV: a frame beyond a day, and one an hour of empty frames after the others.
        let cams = vec!["a".to_owned(), "b".to_owned()];
        let mut sparse = String::from("frame,camera,x_px,y_px\n");
        for i in 0..24 {
            let _ = writeln!(sparse, "{},a,1,2", i * 432_000);
        }
        let e = parse_csv(sparse.as_bytes(), "t.csv", &cams, 120.0)
            .expect_err("rows an hour apart")
            .to_string();
        assert!(
            e.contains("t.csv: line 25") && e.contains("24 rows make 9936001 frames"),
            "{e}"
        );
        for (text, want) in [
            (
                "frame,camera,x_px,y_px\n0,a,1,2\n4000000000,a,1,2\n",
                "line 3",
            ),
            (
                "frame,camera,x_px,y_px\n0,a,1,2\n10000000,a,1,2\n1,a,1,2\n",
                "line 3",
            ),
        ] {
            let e = parse_csv(text.as_bytes(), "t.csv", &cams, 120.0)
                .expect_err("sparse csv")
                .to_string();
            assert!(e.contains("t.csv") && e.contains(want), "{e}");
        }
    }

    /// Frames streamed by [`CentroidReader`] (no take held in memory), or the error.
    fn stream(bytes: &[u8]) -> Result<u64, IoError> {
        let mut r = CentroidReader::new(bytes, "t.cst")?;
        let mut n = 0;
        while r.next_frame()?.is_some() {
            n += 1;
        }
        Ok(n)
    }

    #[test]
    fn streaming_bounds_empty_frames_by_the_records_read() {
        // 10 Hz: an hour is 36 000 frames, a day 864 000.
        let open = TakeInfo {
            rate_hz: 10.0,
            frame_count: None,
            ..info()
        };
        // A legitimate take: two stretches of nearly an hour with nothing seen, between
        // and after 100 frames with a centroid each; and a take that ends in nearly an hour
        // of empty frames up to frame_count.
        let mut records: Vec<(u32, Option<u32>)> = (0..100).map(|f| (f, None)).collect();
        records.extend((35_100..35_200).map(|f| (f, None)));
        records.extend((70_200..70_300).map(|f| (f, None)));
        assert_eq!(stream(&take_with(&open, &records)).expect("reads"), 70_300);
        let tail = TakeInfo {
            frame_count: Some(70_300 + 35_000),
            ..open.clone()
        };
        assert_eq!(stream(&take_with(&tail, &records)).expect("reads"), 105_300);
        // A record every 59 minutes: each gap is under the hour, but 30 records would
        // stream a day of empty frames (formerly all of them, 30 hours of frames from
        // 960 bytes); refused at the third record, naming its byte.
        let sparse: Vec<(u32, Option<u32>)> = (0..30).map(|i| (i * 35_400, None)).collect();
        let e = stream(&take_with(&open, &sparse))
            .expect_err("sparse")
            .to_string();
        assert!(
            e.contains("t.cst")
                && e.contains("byte")
                && e.contains("frame 70800: 70798 frames without a centroid against 3 records"),
            "{e}"
        );
        // The same ratio holds for the empty tail up to frame_count.
        let long_tail = TakeInfo {
            frame_count: Some(35_000 * 2),
            ..open.clone()
        };
        let e = stream(&take_with(&long_tail, &[(0, None), (35_000, None)]))
            .expect_err("tail")
            .to_string();
        assert!(
            e.contains("frame_count 70000 but the records end at frame 35001"),
            "{e}"
        );
        // A frame number beyond a day at the rate, each gap under an hour and paid for.
        let slow = TakeInfo {
            rate_hz: 0.001, // a day is 87 frames, an hour 4
            ..open.clone()
        };
        let steps: Vec<(u32, Option<u32>)> = (0..30).map(|i| (i * 4, None)).collect();
        let e = stream(&take_with(&slow, &steps))
            .expect_err("a day")
            .to_string();
        assert!(e.contains("frame 88 is more than a day"), "{e}");
        // A rate that would make the hour and the day billions of frames.
        let fast = TakeInfo {
            rate_hz: 1e9,
            ..open
        };
        let e = stream(&take_with(&fast, &[(0, None), (4_000_000_000, None)]))
            .expect_err("rate")
            .to_string();
        assert!(e.contains("rate_hz 1000000000 is implausible"), "{e}");
    }

    /// A reader that records the largest buffer it was asked to fill.
    struct Widest<'a> {
        bytes: &'a [u8],
        widest: std::rc::Rc<std::cell::Cell<usize>>,
    }

    impl Read for Widest<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            self.widest.set(self.widest.get().max(buf.len()));
            self.bytes.read(buf)
        }
    }

    #[test]
    fn a_claimed_header_length_is_not_allocated_before_the_bytes_are_there() {
        // 27 bytes claiming a header of 64 MB − 1 (under the limit).
        let mut bytes = MAGIC.to_vec();
        bytes.extend((MAX_HEADER_BYTES - 1).to_le_bytes());
        bytes.extend(b"{\"schema\": \"x\"}");
        let widest = std::rc::Rc::new(std::cell::Cell::new(0));
        let input = Widest {
            bytes: &bytes,
            widest: widest.clone(),
        };
        let e = CentroidReader::new(input, "t.cst")
            .err()
            .expect("truncated")
            .to_string();
        assert!(
            e.contains("t.cst")
                && e.contains("header truncated (needs 67108863 bytes, the input has 15)"),
            "{e}"
        );
        // The buffer handed to the input follows what it returned (formerly the whole
        // claimed 64 MB, allocated and zeroed up front).
        assert!(widest.get() <= 1 << 16, "asked for {} bytes", widest.get());
    }

    #[test]
    fn csv_import_with_optional_columns() {
        let text = "frame,camera,x_px,y_px,radius_px,label\n0,b,1.5,2.5,,LASI\n0,a,3,4,2,\n2,a,5,6,,RASI\n";
        let cams = vec!["a".to_owned(), "b".to_owned()];
        let (info, frames) = parse_csv(text.as_bytes(), "t.csv", &cams, 100.0).expect("parses");
        assert_eq!(info.labels, vec!["LASI", "RASI"]);
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[0].camera(1)[0].label, Some(0));
        assert_eq!(frames[0].camera(0)[0].radius_px, Some(2.0));
        assert!(frames[1].centroids.is_empty());
        let e = parse_csv(
            "frame,camera,x_px,y_px\n0,a,1\n".as_bytes(),
            "t.csv",
            &cams,
            1.0,
        )
        .expect_err("ragged")
        .to_string();
        assert!(e.contains("line 2"), "{e}");
        let e = parse_csv(
            "frame,camera,x_px,y_px\n0,z,1,2\n".as_bytes(),
            "t.csv",
            &cams,
            1.0,
        )
        .expect_err("camera")
        .to_string();
        assert!(e.contains("camera \"z\""), "{e}");
        assert!(parse_csv(
            "frame,camera,x_px,y_px\n0,a,nan,2\n".as_bytes(),
            "t.csv",
            &cams,
            1.0
        )
        .is_err());
    }
}
