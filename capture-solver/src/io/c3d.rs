//! C3D motion-capture files: a strict reader and an exact writer.
//!
//! # Model
//!
//! [`C3dFile`] mirrors the format (as ezc3d's data model does): the [`Header`] fields that
//! are not derived from the data, every parameter group and parameter verbatim
//! ([`Parameters`], unknown groups included), the 3D point samples ([`PointData`], in the
//! file's units and axes, with residual and camera mask per sample) and the analog samples
//! ([`AnalogData`], as stored, before scale and offset).
//!
//! Entry points: [`read_c3d`] / [`parse_c3d`] read; [`write_c3d`] / [`to_bytes`] write;
//! [`C3dReader`] reads a file frame by frame (see *Streaming* below).
//! [`C3dFile::markers`] converts the points to [`C3dMarkers`] (metres, our Z-up world,
//! per-sample provenance) for tracking and labelling, and [`C3dFile::set_markers`] /
//! [`C3dFile::from_markers`] go back. [`C3dMarkers::to_trc`] and [`C3dMarkers::from_trc`]
//! convert to and from OpenSim TRC (Y up) through [`crate::io::axes`].
//!
//! # Conventions of the format that matter here
//!
//! * Processor formats: Intel (84: little-endian, IEEE floats), DEC (85: little-endian
//!   integers, VAX F floats) and MIPS (86: big-endian, IEEE floats) are read. We always
//!   write Intel with float point data.
//! * `POINT:SCALE` < 0 means float data; > 0 means 16-bit integers multiplied by the scale.
//! * The fourth word of a point sample packs the camera mask (bits 8–14) and the residual
//!   (bits 0–7, in units of `|POINT:SCALE|`); a negative word is a missing sample. Missing
//!   samples read as `position: None`, `residual: -1`, and keep the mask bits as stored
//!   (ezc3d reports them the same way).
//! * In float data the fourth value's integer part is that 16-bit word, so a value of
//!   32 768–65 535 (the int16 sign bit set) is a missing sample, like a negative value.
//!   Vicon files store missing samples as (0, 0, 0) with 65535.0 (0xFFFF, −1 as an
//!   int16): every such sample of the C3D.org collection is at the origin (sample_03
//!   `gait-pig-nz`, sample_07, sample_17, sample_23). ezc3d 1.7.2 reads them as present at
//!   the origin; we read them as missing and count them in
//!   [`PointData::sign_bit_missing`]. A value of 65 536 or more carries no word (residual
//!   0, mask 0, present; sample_30's Biogesta files), as in ezc3d.
//! * A residual of exactly 0 marks a sample that was not measured directly (interpolated
//!   or filled; C3D user guide, Vicon). [`C3dMarkers`] reads it as [`SampleKind::Filled`]
//!   and the writer stores filled samples as residual 0 and camera mask 0; a measured
//!   sample whose residual would round to 0 is stored with the smallest positive residual
//!   so it stays measured.
//! * Many writers store residual 0 for every sample (ezc3d; in the C3D.org collection ART,
//!   Xsens, BTS, NaturalPoint, Motion Analysis and pyCGM2 exports, Vicon Plug-in-Gait
//!   outputs: 31 of its files). When no present sample of a file has a positive residual,
//!   residual 0 cannot mean "filled": [`C3dFile::markers`] reads every present sample as
//!   [`SampleKind::Measured`] with residual 0 and camera mask 0 (measured, provenance
//!   unknown) and sets [`C3dMarkers::residuals_all_zero`]. Written back, those samples
//!   get the smallest positive residual and stay measured. (A file holding only filled
//!   samples therefore reads back as measured: residual 0 alone cannot tell them apart.)
//! * Some files list a column twice or more with the same samples in every frame
//!   (Plug-in-Gait's `LFOO`/`LTOP`, Motion Analysis's `R.TO`/`VRTO`).
//!   [`C3dFile::markers`] lists them in [`C3dMarkers::duplicates`] (presence and
//!   positions compared exactly) and [`C3dMarkers::merge_duplicates`] keeps the first
//!   column of each set, naming the ones it drops; the CLI's take loader merges them.
//!   Only named columns are merged ([`duplicate_columns`]): twin `*N` trajectories stay.
//!   The loader records that it merged (group `CAPTURE_SOLVER`,
//!   [`C3dFile::record_merged_duplicates`]), so the takes the stages write through the
//!   input's parameters are not merged again when read back: two labels the labeller put
//!   on coincident points are its claim, not a listing artefact.
//! * More than 65 535 frames: the header's frame fields saturate and
//!   `TRIAL:ACTUAL_START_FIELD` / `TRIAL:ACTUAL_END_FIELD` (two 16-bit words, low first)
//!   hold the full range; both are read and written. More than 255 labels:
//!   `POINT:LABELS`, `LABELS2`, `LABELS3`, … (255 each), likewise `DESCRIPTIONS`.
//!
//! # Strictness
//!
//! The reader never panics. Truncated files, bad keys, parameter records that run past the
//! end of the file or point backwards, unknown data types, block pointers outside the file,
//! and a data section shorter than the header promises are errors ([`IoError::Format`])
//! naming the byte offset. A present sample with a non-finite coordinate (NaN model
//! outputs in some Vicon files) is read as missing and its offset listed in
//! [`PointData::non_finite_offsets`].
//!
//! Where the header and the parameters disagree on the layout (`POINT:USED` vs header
//! word 2, `ANALOG:USED` vs word 3, `POINT:FRAMES` vs the frame range) the header is used,
//! as the data section's size confirms on every sample file; the one exception is a word 3
//! that is not a multiple of word 10, taken to be a channel count.
//!
//! # Streaming
//!
//! The frames of a C3D file are sequential on disk (point samples and analog values per
//! frame, then the rotation section), so a file of any length is read in constant memory:
//! [`C3dReader::open`] reads the header and the parameter section (the first 256 KiB of
//! the file, more only when the parameter records run past them), checks that the data
//! sections the header describes fit in the file, and [`C3dReader::metadata`] gives the
//! file without its samples; [`C3dReader::read_block`] then decodes the next run of frames
//! (about 1 MiB of the file) into [`C3dFrames`], whose arrays are the whole-file arrays'
//! slices for those frames. [`read_c3d`] and [`parse_c3d`] are the same reader drained
//! into a [`C3dFile`]: there is one frame decoder, so both ways give the same samples and
//! the same errors. [`summary_streamed`] (`c3d info`) gathers its per-sample figures with
//! a [`PointTally`] run by run, and [`copy_c3d`] (`c3d copy`) writes each run as it is
//! read, with the bytes [`write_c3d`] writes for the whole file. Memory: the parameters,
//! one run, and O(points) for the tally.
//!
//! # Writing
//!
//! The writer derives from [`PointData`] and [`AnalogData`] the parameters that describe
//! them (`POINT:USED`, `SCALE`, `RATE`, `FRAMES`, `DATA_START`, `LABELS*`, `DESCRIPTIONS*`,
//! `UNITS`, `ANALOG:USED`, `ANALOG:RATE`, `TRIAL:ACTUAL_*_FIELD` when present or needed);
//! every other parameter and group is written back verbatim. `parse_c3d(&to_bytes(f)?)`
//! gives `f` back for any file read from Intel float data; integer and DEC data come back
//! as the same values in float form.
//!
//! # Rotations (6-DOF rigid bodies)
//!
//! The `ROTATION` group and its data section (C-Motion's extension, written by Vicon Nexus
//! and Qualisys for 6-DOF bodies, read by ezc3d) are read into and written from
//! [`RotationData`]: `ROTATION:USED` bodies, `DATA_START` the block where the section
//! starts (after the point data), `RATE` and `RATIO` (rotation frames per point frame),
//! `LABELS`, `DESCRIPTIONS`. Per rotation frame and body, 16 floats (the 4×4
//! `world_from_body` matrix, column-major, translation in `POINT:UNITS`) and a reliability
//! float (≥ 0 valid; we store the pose's marker residual in `POINT:UNITS`); an untracked
//! body has a NaN matrix and reliability −1, as ezc3d writes and reads it. The section is
//! always float, whatever the point format.

use std::fmt::Write as _;
use std::path::Path;

use glam::DVec3;
use serde::Serialize;

use crate::io::axes::{vec_yup_from_zup, vec_zup_from_yup};
use crate::io::trc::Trc;
use crate::io::{write_atomic, IoError};
use crate::track::unnamed::is_unnamed;

/// Bytes per C3D block.
pub const BLOCK: usize = 512;
/// Labels per `POINT:LABELS*` parameter (a parameter dimension is one byte).
pub const LABELS_PER_PARAMETER: usize = 255;
/// The parameter group where takes we write record what the take loader did
/// ([`C3dFile::record_merged_duplicates`]).
pub const TAKE_GROUP: &str = "CAPTURE_SOLVER";

/// The processor (number) format of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Processor {
    /// Intel: little-endian integers, IEEE-754 floats (code 84).
    Intel,
    /// DEC: little-endian integers, VAX F floats (code 85).
    Dec,
    /// MIPS / SGI: big-endian integers and IEEE-754 floats (code 86).
    Mips,
}

impl Processor {
    /// The code stored in byte 4 of the parameter section (83 + type).
    pub fn code(self) -> u8 {
        match self {
            Self::Intel => 84,
            Self::Dec => 85,
            Self::Mips => 86,
        }
    }

    fn from_code(code: u8) -> Option<Self> {
        match code {
            84 => Some(Self::Intel),
            85 => Some(Self::Dec),
            86 => Some(Self::Mips),
            _ => None,
        }
    }
}

/// One event of the header's event table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HeaderEvent {
    /// Event time, seconds.
    pub time_secs: f32,
    /// Display flag.
    pub display: bool,
    /// Label (up to 4 characters).
    pub label: String,
}

/// Header fields that are not derived from the parameters and data.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Header {
    /// Processor format the file was read in.
    pub processor: Processor,
    /// Whether the file's point data were 16-bit integers (we write floats).
    pub integer_points: bool,
    /// Maximum interpolation gap, frames (header word 6).
    pub max_interpolation_gap: u16,
    /// Whether event labels are 4 characters (header word 150 = 12345).
    pub four_char_event_labels: bool,
    /// The header's event table (up to 18 events).
    pub events: Vec<HeaderEvent>,
}

/// A parameter's values, flattened with the first dimension varying fastest (as stored).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum ParamValue {
    /// Type −1: characters (bytes as stored).
    Char(Vec<u8>),
    /// Type 1: bytes.
    Byte(Vec<u8>),
    /// Type 2: 16-bit integers.
    Int16(Vec<i16>),
    /// Type 4: floats.
    Float(Vec<f32>),
}

impl ParamValue {
    /// The C3D type code (−1, 1, 2, 4).
    pub fn type_code(&self) -> i8 {
        match self {
            Self::Char(_) => -1,
            Self::Byte(_) => 1,
            Self::Int16(_) => 2,
            Self::Float(_) => 4,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Self::Char(v) | Self::Byte(v) => v.len(),
            Self::Int16(v) => v.len(),
            Self::Float(v) => v.len(),
        }
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` as a number (bytes unsigned, characters as their code).
    pub fn number(&self, i: usize) -> Option<f64> {
        match self {
            Self::Char(v) | Self::Byte(v) => v.get(i).map(|&b| f64::from(b)),
            Self::Int16(v) => v.get(i).map(|&x| f64::from(x)),
            Self::Float(v) => v.get(i).map(|&x| f64::from(x)),
        }
    }
}

/// One parameter.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Parameter {
    /// Name as stored.
    pub name: String,
    /// Description as stored.
    pub description: String,
    /// Locked flag (negative name length).
    pub locked: bool,
    /// Dimensions (empty for a scalar), each ≤ 255.
    pub dims: Vec<usize>,
    /// Values.
    pub value: ParamValue,
}

impl Parameter {
    /// A parameter with the given name, dimensions and value.
    pub fn new(name: &str, dims: Vec<usize>, value: ParamValue) -> Self {
        Self {
            name: name.to_owned(),
            description: String::new(),
            locked: false,
            dims,
            value,
        }
    }

    /// A scalar 16-bit integer.
    pub fn int16(name: &str, v: i16) -> Self {
        Self::new(name, Vec::new(), ParamValue::Int16(vec![v]))
    }

    /// A scalar float.
    pub fn float(name: &str, v: f32) -> Self {
        Self::new(name, Vec::new(), ParamValue::Float(vec![v]))
    }

    /// A character string.
    pub fn string(name: &str, s: &str) -> Self {
        let bytes = latin1_bytes(s);
        Self::new(name, vec![bytes.len()], ParamValue::Char(bytes))
    }

    /// A list of strings padded with spaces to a common length (dims `[len, count]`).
    pub fn strings(name: &str, items: &[String]) -> Self {
        let len = items
            .iter()
            .map(|s| latin1_bytes(s).len())
            .max()
            .unwrap_or(0);
        let mut bytes = Vec::with_capacity(len * items.len());
        for s in items {
            let mut b = latin1_bytes(s);
            b.resize(len, b' ');
            bytes.extend_from_slice(&b);
        }
        Self::new(name, vec![len, items.len()], ParamValue::Char(bytes))
    }

    /// A character parameter as strings: one per column of the first dimension, trailing
    /// blanks and NULs removed. A scalar or 1-D character parameter is one string.
    pub fn as_strings(&self) -> Vec<String> {
        let ParamValue::Char(bytes) = &self.value else {
            return Vec::new();
        };
        let width = match self.dims.first() {
            Some(&w) if self.dims.len() >= 2 => w,
            _ => return vec![trim_label(bytes)],
        };
        if width == 0 {
            // A zero-width string list holds no bytes whatever its count claims.
            return Vec::new();
        }
        bytes.chunks(width).map(trim_label).collect()
    }
}

/// One parameter group.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Group {
    /// Group id (1–127).
    pub id: u8,
    /// Name as stored; empty when parameters name a group id that has no group record.
    pub name: String,
    /// Description.
    pub description: String,
    /// Locked flag.
    pub locked: bool,
    /// Parameters in file order.
    pub params: Vec<Parameter>,
}

impl Group {
    /// The parameter called `name` (case-insensitive).
    pub fn param(&self, name: &str) -> Option<&Parameter> {
        self.params
            .iter()
            .find(|p| p.name.eq_ignore_ascii_case(name))
    }

    /// Replaces or appends a parameter (matched by name, case-insensitive); an existing
    /// parameter keeps its description and lock flag.
    pub fn set(&mut self, p: Parameter) {
        if let Some(old) = self
            .params
            .iter_mut()
            .find(|q| q.name.eq_ignore_ascii_case(&p.name))
        {
            old.dims = p.dims;
            old.value = p.value;
        } else {
            self.params.push(p);
        }
    }

    /// Removes a parameter (case-insensitive) if present.
    pub fn remove(&mut self, name: &str) {
        self.params.retain(|p| !p.name.eq_ignore_ascii_case(name));
    }
}

/// Every parameter group, in file order.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Parameters {
    /// Groups.
    pub groups: Vec<Group>,
}

impl Parameters {
    /// The group called `name` (case-insensitive).
    pub fn group(&self, name: &str) -> Option<&Group> {
        self.groups
            .iter()
            .find(|g| g.name.eq_ignore_ascii_case(name))
    }

    /// The group called `name`, created (with a fresh id) if absent.
    pub fn group_mut(&mut self, name: &str) -> &mut Group {
        let pos = self
            .groups
            .iter()
            .position(|g| g.name.eq_ignore_ascii_case(name));
        let i = if let Some(i) = pos {
            i
        } else {
            let id = (1..=127u8)
                .find(|id| self.groups.iter().all(|g| g.id != *id))
                .unwrap_or(127);
            self.groups.push(Group {
                id,
                name: name.to_owned(),
                description: String::new(),
                locked: false,
                params: Vec::new(),
            });
            self.groups.len() - 1
        };
        &mut self.groups[i]
    }

    /// The parameter `group:name` (case-insensitive).
    pub fn get(&self, group: &str, name: &str) -> Option<&Parameter> {
        self.group(group).and_then(|g| g.param(name))
    }

    /// First number of `group:name`.
    pub fn number(&self, group: &str, name: &str) -> Option<f64> {
        self.get(group, name).and_then(|p| p.value.number(0))
    }

    /// First string of `group:name`.
    pub fn string(&self, group: &str, name: &str) -> Option<String> {
        self.get(group, name)
            .and_then(|p| p.as_strings().into_iter().next())
    }

    /// The strings of `group:base`, `base2`, `base3`, … concatenated (how files store
    /// more than 255 labels).
    pub fn strings_multi(&self, group: &str, base: &str) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(p) = self.get(group, base) {
            out.extend(p.as_strings());
        }
        for k in 2.. {
            match self.get(group, &format!("{base}{k}")) {
                Some(p) => out.extend(p.as_strings()),
                None => break,
            }
        }
        out
    }
}

/// The 3D point samples of a file, frame-major: sample `(frame f, point p)` is at index
/// `f * labels.len() + p` of `positions`, `residuals` and `camera_masks`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointData {
    /// Point labels (`POINT:LABELS*`, trailing blanks removed), one per point.
    pub labels: Vec<String>,
    /// Point descriptions (`POINT:DESCRIPTIONS*`), one per point (empty when absent).
    pub descriptions: Vec<String>,
    /// `POINT:UNITS` (`mm` when absent).
    pub units: String,
    /// Frame rate, Hz (header).
    pub rate_hz: f64,
    /// C3D frame number of the first frame (1-based as stored).
    pub first_frame: u32,
    /// Number of frames.
    pub frames: usize,
    /// `|POINT:SCALE|`: the unit of the stored residual byte (and of integer coordinates).
    pub scale: f64,
    /// Byte offsets of samples read as missing because a coordinate was not finite
    /// although the residual word said present (empty for files we write).
    pub non_finite_offsets: Vec<usize>,
    /// Float samples read as missing because the integer part of their fourth value,
    /// the 16-bit word, has the int16 sign bit set (32 768–65 535; see the module docs);
    /// 0 for integer data and for files we write.
    pub sign_bit_missing: usize,
    /// Byte offset just past the data section the header describes (0 for new data).
    pub data_end: usize,
    /// Positions in the file's units and axes; `None` for a missing sample.
    pub positions: Vec<Option<DVec3>>,
    /// Residuals in the file's units: ≥ 0 for a present sample (0 = interpolated or
    /// filled, unless no sample has a positive one: see the module docs), −1 for a missing
    /// sample.
    pub residuals: Vec<f64>,
    /// Camera mask bits 0–6 (bit `c` set when camera `c` contributed), as stored, also for
    /// missing samples.
    pub camera_masks: Vec<u8>,
}

impl PointData {
    /// Empty point data with `labels` and every sample missing.
    pub fn new(labels: Vec<String>, frames: usize, rate_hz: f64) -> Self {
        let n = labels.len() * frames;
        Self {
            descriptions: vec![String::new(); labels.len()],
            labels,
            units: "mm".to_owned(),
            rate_hz,
            first_frame: 1,
            frames,
            scale: 0.1,
            non_finite_offsets: Vec::new(),
            sign_bit_missing: 0,
            data_end: 0,
            positions: vec![None; n],
            residuals: vec![-1.0; n],
            camera_masks: vec![0; n],
        }
    }

    /// Index of `(frame, point)`, if in range.
    pub fn index(&self, frame: usize, point: usize) -> Option<usize> {
        (frame < self.frames && point < self.labels.len())
            .then(|| frame * self.labels.len() + point)
    }

    /// Index of the point labelled `label` (exact match).
    pub fn point(&self, label: &str) -> Option<usize> {
        self.labels.iter().position(|l| l == label)
    }
}

/// The analog samples of a file, as stored (before `ANALOG:OFFSET`, `SCALE`, `GEN_SCALE`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnalogData {
    /// Channels.
    pub channels: usize,
    /// Samples per channel per point frame.
    pub samples_per_frame: usize,
    /// Values: frame-major, then sample, then channel.
    pub values: Vec<f32>,
}

/// A C3D file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct C3dFile {
    /// Header fields not derived from parameters or data.
    pub header: Header,
    /// Every parameter group, verbatim.
    pub parameters: Parameters,
    /// 3D points.
    pub points: PointData,
    /// Analog channels.
    pub analog: AnalogData,
    /// 6-DOF rigid bodies (the `ROTATION` section; empty when the file has none).
    pub rotations: RotationData,
}

/// The `ROTATION` section: per rotation frame and body, a 4×4 `world_from_body` matrix
/// (column-major, translation in `POINT:UNITS`, file axes) and a reliability.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RotationData {
    /// `ROTATION:LABELS`, one per body.
    pub labels: Vec<String>,
    /// `ROTATION:DESCRIPTIONS` (same length as `labels`).
    pub descriptions: Vec<String>,
    /// Rotation frames per point frame (`ROTATION:RATIO`; 1 when the file has none).
    pub ratio: usize,
    /// Rotation frames (`ratio` × the point frames).
    pub frames: usize,
    /// Frame-major, then body: the matrix column-major, `None` where the body was not
    /// tracked (NaN matrix or negative reliability in the file).
    pub matrices: Vec<Option<[f64; 16]>>,
    /// Reliability per frame and body (≥ 0 where tracked, −1 where not).
    pub reliabilities: Vec<f64>,
}

impl RotationData {
    /// `bodies` bodies over `frames` point frames (ratio 1), none tracked.
    pub fn new(labels: Vec<String>, frames: usize) -> Self {
        let n = labels.len() * frames;
        Self {
            descriptions: vec![String::new(); labels.len()],
            labels,
            ratio: 1,
            frames,
            matrices: vec![None; n],
            reliabilities: vec![-1.0; n],
        }
    }

    /// Whether the file carries no rotation data.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// Sets body `body` at rotation frame `frame` from its rotation (rows of the 3×3
    /// matrix), translation and reliability (all in file units and axes).
    pub fn set(
        &mut self,
        frame: usize,
        body: usize,
        rows: [[f64; 3]; 3],
        translation: [f64; 3],
        reliability: f64,
    ) {
        let i = frame * self.labels.len() + body;
        let mut m = [0.0; 16];
        for (c, col) in m.chunks_exact_mut(4).take(3).enumerate() {
            for (r, row) in rows.iter().enumerate() {
                col[r] = row[c];
            }
        }
        m[12..15].copy_from_slice(&translation);
        m[15] = 1.0;
        if let (Some(slot), Some(rel)) = (self.matrices.get_mut(i), self.reliabilities.get_mut(i)) {
            *slot = Some(m);
            *rel = reliability.max(0.0);
        }
    }

    /// Bytes of the section (17 floats per frame and body).
    fn byte_len(&self) -> usize {
        self.matrices.len() * 17 * 4
    }
}

/// Which file axis points up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum UpAxis {
    /// Z up (Vicon, Qualisys, most C3D): file axes are our world axes.
    Z,
    /// Y up (OpenSim, Motion Analysis setups): mapped through [`crate::io::axes`].
    Y,
}

impl UpAxis {
    /// The up axis `POINT:Y_SCREEN` implies (`+Z` → Z, `+Y` → Y), if it says.
    pub fn from_parameters(p: &Parameters) -> Option<Self> {
        let s = p.string("POINT", "Y_SCREEN")?;
        match s.trim().to_ascii_uppercase().as_str() {
            "+Z" | "Z" => Some(Self::Z),
            "+Y" | "Y" => Some(Self::Y),
            _ => None,
        }
    }

    fn world_from_file(self, v: DVec3) -> DVec3 {
        match self {
            Self::Z => v,
            Self::Y => vec_zup_from_yup(v),
        }
    }

    fn file_from_world(self, v: DVec3) -> DVec3 {
        match self {
            Self::Z => v,
            Self::Y => vec_yup_from_zup(v),
        }
    }
}

/// What a sample of [`C3dMarkers`] is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum SampleKind {
    /// No sample.
    Missing,
    /// Measured by cameras.
    Measured {
        /// Residual, metres (C3D's residual converted from the file's units).
        residual_m: f64,
        /// Camera mask bits 0–6.
        camera_mask: u8,
    },
    /// Not measured directly: interpolated or gap-filled (C3D residual 0).
    Filled,
}

/// Marker trajectories in our convention: metres, world Z up, frame-major (sample
/// `(frame f, marker m)` at index `f * labels.len() + m`).
///
/// Invariant: `positions_m[i].is_some()` exactly when `kinds[i]` is not
/// [`SampleKind::Missing`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct C3dMarkers {
    /// Marker labels.
    pub labels: Vec<String>,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Frame number of the first frame (C3D numbering, 1-based).
    pub first_frame: u32,
    /// Number of frames.
    pub frames: usize,
    /// Positions, metres, world (Z up).
    pub positions_m: Vec<Option<DVec3>>,
    /// Provenance of each sample.
    pub kinds: Vec<SampleKind>,
    /// Whether the file stored no residuals: it has present samples and every one of them
    /// has residual 0, so [`C3dFile::markers`] read them as [`SampleKind::Measured`] with
    /// residual 0 and camera mask 0 (provenance unknown) instead of
    /// [`SampleKind::Filled`]. `false` for markers not read from a C3D file.
    pub residuals_all_zero: bool,
    /// Exact duplicate columns as `(kept, dropped)` indices into `labels`: the dropped
    /// column's presence and positions equal the kept one's in every frame, and the kept
    /// column is the first such column. Both are still in `labels` until
    /// [`C3dMarkers::merge_duplicates`] removes the dropped ones. Empty when the file
    /// records that its duplicates were merged already ([`C3dFile::duplicates_merged`]).
    pub duplicates: Vec<(usize, usize)>,
}

impl C3dMarkers {
    /// Markers with every sample missing.
    pub fn new(labels: Vec<String>, frames: usize, rate_hz: f64) -> Self {
        let n = labels.len() * frames;
        Self {
            labels,
            rate_hz,
            first_frame: 1,
            frames,
            positions_m: vec![None; n],
            kinds: vec![SampleKind::Missing; n],
            residuals_all_zero: false,
            duplicates: Vec::new(),
        }
    }

    /// Removes the dropped column of every pair in [`C3dMarkers::duplicates`] (the kept
    /// column holds the same samples) and returns the pairs as `(kept, dropped)` labels.
    pub fn merge_duplicates(&mut self) -> Vec<(String, String)> {
        if self.duplicates.is_empty() {
            return Vec::new();
        }
        let names = duplicate_names(&self.labels, &self.duplicates);
        let n = self.labels.len();
        let mut keep = vec![true; n];
        for &(_, dropped) in &self.duplicates {
            if let Some(k) = keep.get_mut(dropped) {
                *k = false;
            }
        }
        let kept = |i: usize| keep[i % n];
        let total = self.positions_m.len().min(self.kinds.len());
        self.positions_m = (0..total)
            .filter(|&i| kept(i))
            .map(|i| self.positions_m[i])
            .collect();
        self.kinds = (0..total)
            .filter(|&i| kept(i))
            .map(|i| self.kinds[i])
            .collect();
        self.labels = std::mem::take(&mut self.labels)
            .into_iter()
            .zip(&keep)
            .filter_map(|(l, &k)| k.then_some(l))
            .collect();
        self.duplicates.clear();
        names
    }

    /// Index of `(frame, marker)`, if in range.
    pub fn index(&self, frame: usize, marker: usize) -> Option<usize> {
        (frame < self.frames && marker < self.labels.len())
            .then(|| frame * self.labels.len() + marker)
    }

    /// Position of `(frame, marker)`; `None` when missing or out of range.
    pub fn position(&self, frame: usize, marker: usize) -> Option<DVec3> {
        self.index(frame, marker)
            .and_then(|i| self.positions_m.get(i).copied().flatten())
    }

    /// Sets a sample (ignored out of range); [`SampleKind::Missing`] clears the position.
    pub fn set(&mut self, frame: usize, marker: usize, p: DVec3, kind: SampleKind) {
        if let Some(i) = self.index(frame, marker) {
            self.positions_m[i] = (kind != SampleKind::Missing).then_some(p);
            self.kinds[i] = kind;
        }
    }

    /// As TRC (Y up, the file's convention, through [`crate::io::axes::vec_yup_from_zup`]),
    /// frame numbers from `first_frame`, times from frame 0.
    pub fn to_trc(&self) -> Trc {
        Trc {
            rate_hz: self.rate_hz,
            units_m_per_unit: 0.001,
            marker_names: self.labels.clone(),
            frame_numbers: (0..self.frames)
                .map(|f| self.first_frame.saturating_add(f as u32))
                .collect(),
            times_secs: (0..self.frames).map(|f| f as f64 / self.rate_hz).collect(),
            positions: self
                .positions_m
                .iter()
                .map(|p| p.map(vec_yup_from_zup))
                .collect(),
        }
    }

    /// From TRC (Y up, through [`crate::io::axes::vec_zup_from_yup`]). TRC has no
    /// residuals or cameras: every present sample is [`SampleKind::Measured`] with
    /// `residual_m` 0 and camera mask 0 (written to C3D as the smallest positive residual,
    /// so it stays measured).
    pub fn from_trc(trc: &Trc) -> Self {
        let mut m = Self::new(trc.marker_names.clone(), trc.num_frames(), trc.rate_hz);
        m.first_frame = trc.frame_numbers.first().copied().unwrap_or(1);
        for (i, p) in trc.positions.iter().enumerate() {
            if let (Some(p), Some(slot)) = (p, m.positions_m.get_mut(i)) {
                *slot = Some(vec_zup_from_yup(*p));
                m.kinds[i] = SampleKind::Measured {
                    residual_m: 0.0,
                    camera_mask: 0,
                };
            }
        }
        m
    }
}

/// Metres per unit of a `POINT:UNITS` value.
pub fn metres_per_unit(units: &str) -> Option<f64> {
    match units.trim().to_ascii_lowercase().as_str() {
        "mm" | "" => Some(0.001),
        "cm" => Some(0.01),
        "dm" => Some(0.1),
        // "mete": sample_15's POINT:UNITS, "meters" cut to its 4-character dimension
        "m" | "mete" | "meter" | "meters" | "metre" | "metres" => Some(1.0),
        "in" | "inch" | "inches" => Some(0.0254),
        _ => None,
    }
}

/// Whether `points` has present samples and every one has residual 0: a file that stores
/// no residuals (ezc3d and many writers), whose samples are measured, not filled.
pub fn residuals_all_zero(points: &PointData) -> bool {
    let mut present = points
        .positions
        .iter()
        .zip(&points.residuals)
        .filter(|(p, _)| p.is_some())
        .peekable();
    present.peek().is_some() && present.all(|(_, &r)| r == 0.0)
}

/// Exact duplicate columns of `points` as `(kept, dropped)` point indices, in the order of
/// the dropped column: a named column with at least one present sample whose presence and
/// positions (compared exactly, in the file's units) equal an earlier named column's in
/// every frame, paired with the first such column.
///
/// Unnamed columns (an empty label, or an anonymous trajectory `*N`) are never duplicates:
/// a tracker keeps each of two coincident points in its own trajectory, which can make two
/// `*N` columns identical, and merging them would drop samples no name accounts for.
pub fn duplicate_columns(points: &PointData) -> Vec<(usize, usize)> {
    use std::collections::HashMap;
    use std::hash::{DefaultHasher, Hash, Hasher};

    let n = points.labels.len();
    if n < 2 || points.positions.len() != n * points.frames {
        return Vec::new();
    }
    // One hash per column over its samples, then exact comparison within a bucket:
    // O(points × frames), not O(points² × frames).
    let mut hashers = vec![DefaultHasher::new(); n];
    let mut any_present = vec![false; n];
    for (i, p) in points.positions.iter().enumerate() {
        let c = i % n;
        match p {
            Some(v) => {
                any_present[c] = true;
                // +0.0 for −0.0: the comparison below is `==`, which equates them.
                v.to_array()
                    .map(|x| (x + 0.0).to_bits())
                    .hash(&mut hashers[c]);
            }
            None => u8::MAX.hash(&mut hashers[c]),
        }
    }
    let same = |a: usize, b: usize| {
        (0..points.frames).all(|f| points.positions[f * n + a] == points.positions[f * n + b])
    };
    let mut buckets: HashMap<u64, Vec<usize>> = HashMap::new();
    let mut out = Vec::new();
    for (c, h) in hashers.iter().enumerate() {
        let label = points.labels[c].as_str();
        if !any_present[c] || label.is_empty() || is_unnamed(label) {
            continue;
        }
        let bucket = buckets.entry(h.finish()).or_default();
        // Only first columns of their kind are kept in a bucket.
        match bucket.iter().find(|&&k| same(k, c)) {
            Some(&k) => out.push((k, c)),
            None => bucket.push(c),
        }
    }
    out
}

/// `(kept, dropped)` index pairs as labels.
fn duplicate_names(labels: &[String], pairs: &[(usize, usize)]) -> Vec<(String, String)> {
    let name = |i: usize| labels.get(i).cloned().unwrap_or_default();
    pairs.iter().map(|&(k, d)| (name(k), name(d))).collect()
}

/// Merged duplicate columns as `dropped = kept, …` (for `c3d info` and the take loader).
pub fn describe_duplicates(pairs: &[(String, String)]) -> String {
    pairs
        .iter()
        .map(|(kept, dropped)| format!("{dropped} = {kept}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A section or group of an input file that a written file does not carry, and why (for
/// the warning the command prints and report.json's `warnings`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NotCarried {
    /// What is dropped, with its size and where it lives in the file:
    /// `21 rotations × 340 frames (ROTATION)`.
    pub what: String,
    /// Why it is not carried.
    pub why: String,
}

impl NotCarried {
    /// The warning line: `warning: IN: WHAT not carried into OUT: WHY`.
    pub fn warning(&self, input: &Path, output: &Path) -> String {
        format!(
            "warning: {}: {} not carried into {}: {}",
            input.display(),
            self.what,
            output.display(),
            self.why
        )
    }
}

/// `16 analog channels × 450 frames (ANALOG, 2 samples per frame; the signals of
/// FORCE_PLATFORM's 2 force plates)`.
fn analog_what(parameters: &Parameters, a: &AnalogData, frames: usize) -> String {
    let mut s = format!(
        "{} analog channels × {frames} frames (ANALOG, {} sample{} per frame",
        a.channels,
        a.samples_per_frame,
        if a.samples_per_frame == 1 { "" } else { "s" }
    );
    let plates = force_plates(parameters);
    if plates > 0 {
        let _ = write!(
            s,
            "; the signals of FORCE_PLATFORM's {plates} force plate{}",
            if plates == 1 { "" } else { "s" }
        );
    }
    s.push(')');
    s
}

/// `21 rotations × 340 frames (ROTATION)`.
fn rotation_what(rot: &RotationData) -> String {
    format!(
        "{} rotations × {} frames (ROTATION)",
        rot.labels.len(),
        rot.frames
    )
}

/// `FORCE_PLATFORM:USED` (0 when absent or negative).
fn force_plates(parameters: &Parameters) -> usize {
    parameters
        .number("FORCE_PLATFORM", "USED")
        .map_or(0, |u| u.max(0.0) as usize)
}

/// Events of a file: the header's and `EVENT:USED` (0 when absent).
fn event_counts(file: &C3dFile) -> (usize, usize) {
    let group = file
        .parameters
        .number("EVENT", "USED")
        .map_or(0, |u| u.max(0.0) as usize);
    (file.header.events.len(), group)
}

/// Everything of `file` beside its points that a points-only format (TRC, points.csv)
/// cannot hold: analog samples, rotations, events, force plates, and the parameter groups
/// other than `POINT`, `ANALOG`, `TRIAL`, `ROTATION`, `EVENT`, `FORCE_PLATFORM` and
/// [`TAKE_GROUP`]; `why` is given to each.
pub fn beyond_points(file: &C3dFile, why: &str) -> Vec<NotCarried> {
    let mut out = Vec::new();
    let item = |what: String| NotCarried {
        what,
        why: why.to_owned(),
    };
    let a = &file.analog;
    if a.channels > 0 && !a.values.is_empty() {
        out.push(item(analog_what(&file.parameters, a, file.points.frames)));
    }
    if !file.rotations.is_empty() {
        out.push(item(rotation_what(&file.rotations)));
    }
    let (header, group) = event_counts(file);
    if header > 0 || group > 0 {
        out.push(item(format!(
            "{header} header event{} and {group} EVENT group event{}",
            if header == 1 { "" } else { "s" },
            if group == 1 { "" } else { "s" }
        )));
    }
    let plates = force_plates(&file.parameters);
    if plates > 0 {
        out.push(item(format!(
            "{plates} force plate{} (FORCE_PLATFORM)",
            if plates == 1 { "" } else { "s" }
        )));
    }
    let known = [
        "POINT",
        "ANALOG",
        "TRIAL",
        "ROTATION",
        "EVENT",
        "FORCE_PLATFORM",
        TAKE_GROUP,
    ];
    let others: Vec<String> = file
        .parameters
        .groups
        .iter()
        .filter(|g| !g.name.is_empty() && !known.contains(&g.name.as_str()))
        .map(|g| excerpt(&g.name))
        .collect();
    if !others.is_empty() {
        let shown = others
            .iter()
            .take(8)
            .cloned()
            .collect::<Vec<_>>()
            .join(", ");
        let more = others.len().saturating_sub(8);
        out.push(item(format!(
            "{} parameter group{} ({shown}{})",
            others.len(),
            if others.len() == 1 { "" } else { "s" },
            if more > 0 {
                format!(" and {more} more")
            } else {
                String::new()
            }
        )));
    }
    out
}

/// Drops `file`'s rotation section when it would start past the last block
/// `ROTATION:DATA_START` can name ([`MAX_ROTATION_BLOCK`]; [`to_bytes`] refuses such a
/// file), returning what was dropped.
pub fn drop_rotations_that_do_not_fit(file: &mut C3dFile) -> Result<Option<NotCarried>, IoError> {
    if rotations_fit(file)? {
        return Ok(None);
    }
    let what = rotation_what(&file.rotations);
    file.rotations = RotationData::default();
    Ok(Some(NotCarried {
        what,
        why: format!(
            "the section would start past block {MAX_ROTATION_BLOCK}, the last one \
             ROTATION:DATA_START (a 16-bit word) can name"
        ),
    }))
}

impl C3dFile {
    /// A new file holding `points` and no analog data, with the standard groups.
    pub fn new(points: PointData) -> Self {
        let mut parameters = Parameters::default();
        parameters.group_mut("POINT");
        parameters.group_mut("ANALOG");
        parameters.group_mut("TRIAL");
        Self {
            header: Header {
                processor: Processor::Intel,
                integer_points: false,
                max_interpolation_gap: 0,
                four_char_event_labels: true,
                events: Vec::new(),
            },
            parameters,
            points,
            analog: AnalogData {
                channels: 0,
                samples_per_frame: 0,
                values: Vec::new(),
            },
            rotations: RotationData::default(),
        }
    }

    /// The points as [`C3dMarkers`]: positions converted by `POINT:UNITS` to metres and by
    /// `up` to our Z-up world; residual 0 read as [`SampleKind::Filled`], unless no present
    /// sample has a positive residual (then every present sample is
    /// [`SampleKind::Measured`] with residual 0 and camera mask 0, and
    /// [`C3dMarkers::residuals_all_zero`] says so). Exact duplicate columns are listed in
    /// [`C3dMarkers::duplicates`], not merged.
    pub fn markers(&self, up: UpAxis) -> Result<C3dMarkers, IoError> {
        let k = metres_per_unit(&self.points.units).ok_or_else(|| IoError::Format {
            what: "C3D".to_owned(),
            offset: 0,
            msg: format!(
                "POINT:UNITS {:?} is not a known length unit",
                self.points.units
            ),
        })?;
        let pts = &self.points;
        let mut m = C3dMarkers::new(pts.labels.clone(), pts.frames, pts.rate_hz);
        m.first_frame = pts.first_frame;
        m.residuals_all_zero = residuals_all_zero(pts);
        if !self.duplicates_merged() {
            m.duplicates = duplicate_columns(pts);
        }
        for i in 0..pts.positions.len().min(m.positions_m.len()) {
            let Some(p) = pts.positions[i] else { continue };
            let r = pts.residuals.get(i).copied().unwrap_or(0.0);
            m.positions_m[i] = Some(up.world_from_file(p * k));
            m.kinds[i] = if r == 0.0 && !m.residuals_all_zero {
                SampleKind::Filled
            } else if r == 0.0 {
                SampleKind::Measured {
                    residual_m: 0.0,
                    camera_mask: 0,
                }
            } else {
                SampleKind::Measured {
                    residual_m: r * k,
                    camera_mask: pts.camera_masks.get(i).copied().unwrap_or(0),
                }
            };
        }
        Ok(m)
    }

    /// Replaces the points with `markers` (converted to the file's `POINT:UNITS` and `up`
    /// axes), keeping every parameter, the header events and, frame-aligned, the analog
    /// samples and the `ROTATION` section: kept as they are when the frame count and rate
    /// are unchanged, sliced when `markers` covers a sub-range of the file's frame numbers
    /// at its rate. Where they cannot be mapped (another rate, frames outside the file's
    /// range) they are dropped, and each dropped section is returned as a [`NotCarried`]
    /// for the caller to report.
    pub fn set_markers(
        &mut self,
        markers: &C3dMarkers,
        up: UpAxis,
    ) -> Result<Vec<NotCarried>, IoError> {
        let k = metres_per_unit(&self.points.units).ok_or_else(|| IoError::Format {
            what: "C3D".to_owned(),
            offset: 0,
            msg: format!(
                "POINT:UNITS {:?} is not a known length unit",
                self.points.units
            ),
        })?;
        let n = markers.labels.len() * markers.frames;
        if markers.positions_m.len() != n || markers.kinds.len() != n {
            return Err(IoError::Format {
                what: "C3D markers".to_owned(),
                offset: 0,
                msg: format!(
                    "{} positions and {} kinds for {} frames × {} markers",
                    markers.positions_m.len(),
                    markers.kinds.len(),
                    markers.frames,
                    markers.labels.len()
                ),
            });
        }
        let mut pts = PointData::new(markers.labels.clone(), markers.frames, markers.rate_hz);
        pts.units.clone_from(&self.points.units);
        pts.scale = self.points.scale;
        pts.first_frame = markers.first_frame;
        let old = &self.points;
        for (i, label) in markers.labels.iter().enumerate() {
            if let Some(j) = old.point(label) {
                if let Some(d) = old.descriptions.get(j) {
                    pts.descriptions[i].clone_from(d);
                }
            }
        }
        let min_residual = pts.scale.max(f64::MIN_POSITIVE);
        for i in 0..n {
            let (Some(p), kind) = (markers.positions_m[i], markers.kinds[i]) else {
                continue;
            };
            let (residual, mask) = match kind {
                SampleKind::Missing => continue,
                SampleKind::Filled => (0.0, 0),
                SampleKind::Measured {
                    residual_m,
                    camera_mask,
                } => ((residual_m / k).max(min_residual), camera_mask & 0x7f),
            };
            pts.positions[i] = Some(up.file_from_world(p) / k);
            pts.residuals[i] = residual;
            pts.camera_masks[i] = mask;
        }
        let dropped = self.align_sections(&pts);
        self.points = pts;
        Ok(dropped)
    }

    /// Slices (or, where they cannot be mapped, drops and lists) the analog samples and
    /// the rotation section so that they line up with `new`'s frames.
    fn align_sections(&mut self, new: &PointData) -> Vec<NotCarried> {
        let old = &self.points;
        let same_rate = (old.rate_hz - new.rate_hz).abs() <= 1e-9 * old.rate_hz.abs().max(1.0);
        let offset = i64::from(new.first_frame) - i64::from(old.first_frame);
        // The new frames as a range of the old ones (`None`: not mappable).
        let range = if !same_rate {
            None
        } else if new.frames == old.frames {
            // The same frames, whatever their numbering.
            Some(0..old.frames)
        } else {
            usize::try_from(offset)
                .ok()
                .filter(|&o| o.checked_add(new.frames).is_some_and(|e| e <= old.frames))
                .map(|o| o..o + new.frames)
        };
        let why = || {
            let span = |p: &PointData| {
                let first = u64::from(p.first_frame);
                let last = (first + p.frames as u64).saturating_sub(1);
                format!("{} frames ({first}–{last}) at {} Hz", p.frames, p.rate_hz)
            };
            format!(
                "the output's {} are not frames of the input's {}",
                span(new),
                span(old)
            )
        };
        let mut dropped = Vec::new();
        let a = &mut self.analog;
        let per_frame = a.channels * a.samples_per_frame;
        if per_frame == 0 || a.values.is_empty() {
            // No samples to align (channels declared over no frames, or none).
            if new.frames > 0 {
                a.values.clear();
                a.channels = 0;
                a.samples_per_frame = 0;
            }
        } else if let Some(r) = range.clone() {
            if r != (0..old.frames) {
                a.values = a
                    .values
                    .get(r.start * per_frame..r.end * per_frame)
                    .map(<[f32]>::to_vec)
                    .unwrap_or_default();
            }
        } else {
            dropped.push(NotCarried {
                what: analog_what(&self.parameters, a, old.frames),
                why: why(),
            });
            a.values.clear();
            a.channels = 0;
            a.samples_per_frame = 0;
        }
        let rot = &mut self.rotations;
        if !rot.is_empty() {
            match range {
                Some(r) if r == (0..old.frames) => {}
                Some(r) => {
                    let per = rot.ratio * rot.labels.len();
                    let span = r.start * per..r.end * per;
                    rot.matrices = rot
                        .matrices
                        .get(span.clone())
                        .map(<[_]>::to_vec)
                        .unwrap_or_default();
                    rot.reliabilities = rot
                        .reliabilities
                        .get(span)
                        .map(<[_]>::to_vec)
                        .unwrap_or_default();
                    rot.frames = r.len() * rot.ratio;
                }
                None => {
                    dropped.push(NotCarried {
                        what: rotation_what(rot),
                        why: why(),
                    });
                    *rot = RotationData::default();
                }
            }
        }
        dropped
    }

    /// Whether the file records that a take loader merged its duplicate columns
    /// (`CAPTURE_SOLVER:DUPLICATES_MERGED`, see [`C3dFile::record_merged_duplicates`]).
    pub fn duplicates_merged(&self) -> bool {
        self.parameters
            .get(TAKE_GROUP, "DUPLICATES_MERGED")
            .is_some()
    }

    /// Records in the parameters that the duplicate columns of this file's points were
    /// merged (`merged`: `(kept, dropped)` labels, possibly none), so that a take written
    /// through these parameters is not merged again: identical named columns in it are
    /// then the stages' own (two labels on coincident points), not a listing artefact.
    /// `CAPTURE_SOLVER:DUPLICATES_MERGED` holds the count and, when there are any,
    /// `CAPTURE_SOLVER:MERGED_COLUMNS` the first 255 as `dropped = kept` (each cut to
    /// 255 bytes, a parameter dimension's limit).
    pub fn record_merged_duplicates(&mut self, merged: &[(String, String)]) {
        let group = self.parameters.group_mut(TAKE_GROUP);
        let count = i16::try_from(merged.len()).unwrap_or(i16::MAX);
        group.set(Parameter::int16("DUPLICATES_MERGED", count));
        if merged.is_empty() {
            group.remove("MERGED_COLUMNS");
        } else {
            let items: Vec<String> = merged
                .iter()
                .take(LABELS_PER_PARAMETER)
                .map(|(kept, dropped)| format!("{dropped} = {kept}").chars().take(255).collect())
                .collect();
            group.set(Parameter::strings("MERGED_COLUMNS", &items));
        }
    }

    /// A new millimetre file holding `markers` (see [`C3dFile::set_markers`]).
    pub fn from_markers(markers: &C3dMarkers, up: UpAxis) -> Result<Self, IoError> {
        let mut f = Self::new(PointData::new(Vec::new(), 0, markers.rate_hz));
        f.parameters.group_mut("POINT").set(Parameter::string(
            "X_SCREEN",
            if up == UpAxis::Z { "+X" } else { "+Z" },
        ));
        f.parameters.group_mut("POINT").set(Parameter::string(
            "Y_SCREEN",
            if up == UpAxis::Z { "+Z" } else { "+Y" },
        ));
        // A new file has no sections beside its points: nothing to drop.
        let _ = f.set_markers(markers, up)?;
        Ok(f)
    }
}

// ---------------------------------------------------------------------------------------
// Reading

/// Bounds-checked reads in a processor format; every failure names the byte offset.
///
/// `data` is the whole file or its first bytes (the head, see [`C3dReader`]); `len` is the
/// file's length. A read past `data` but inside the file sets `short` (and fails), so that
/// the caller reads more of the file and parses again; errors name `len`, as a read of the
/// whole file would.
struct Reader<'a> {
    data: &'a [u8],
    len: usize,
    what: &'a str,
    processor: Processor,
    short: std::cell::Cell<bool>,
}

impl Reader<'_> {
    fn err(&self, offset: usize, msg: impl Into<String>) -> IoError {
        IoError::Format {
            what: self.what.to_owned(),
            offset,
            msg: msg.into(),
        }
    }

    fn past_end(&self, offset: usize, n: usize, field: &str) -> IoError {
        self.err(
            offset,
            format!(
                "{field}: needs {n} bytes, the file ends at byte {}",
                self.len
            ),
        )
    }

    fn bytes(&self, offset: usize, n: usize, field: &str) -> Result<&[u8], IoError> {
        let end = offset.checked_add(n);
        if let Some(b) = end.and_then(|end| self.data.get(offset..end)) {
            return Ok(b);
        }
        if end.is_some_and(|end| end <= self.len) {
            self.short.set(true);
        }
        Err(self.past_end(offset, n, field))
    }

    /// Checks that `n` bytes from `offset` lie inside the file, without reading them.
    fn within(&self, offset: usize, n: usize, field: &str) -> Result<(), IoError> {
        match offset.checked_add(n) {
            Some(end) if end <= self.len => Ok(()),
            _ => Err(self.past_end(offset, n, field)),
        }
    }

    fn u8(&self, offset: usize, field: &str) -> Result<u8, IoError> {
        Ok(self.bytes(offset, 1, field)?[0])
    }

    fn two(&self, offset: usize, field: &str) -> Result<[u8; 2], IoError> {
        let b = self.bytes(offset, 2, field)?;
        Ok([b[0], b[1]])
    }

    fn u16(&self, offset: usize, field: &str) -> Result<u16, IoError> {
        let b = self.two(offset, field)?;
        Ok(match self.processor {
            Processor::Intel | Processor::Dec => u16::from_le_bytes(b),
            Processor::Mips => u16::from_be_bytes(b),
        })
    }

    fn i16(&self, offset: usize, field: &str) -> Result<i16, IoError> {
        Ok(self.u16(offset, field)? as i16)
    }

    fn f32(&self, offset: usize, field: &str) -> Result<f32, IoError> {
        let b = self.bytes(offset, 4, field)?;
        Ok(decode_f32(self.processor, [b[0], b[1], b[2], b[3]]))
    }
}

fn decode_i16(processor: Processor, b: [u8; 2]) -> i16 {
    match processor {
        Processor::Intel | Processor::Dec => i16::from_le_bytes(b),
        Processor::Mips => i16::from_be_bytes(b),
    }
}

fn decode_f32(processor: Processor, b: [u8; 4]) -> f32 {
    match processor {
        Processor::Intel => f32::from_le_bytes(b),
        Processor::Mips => f32::from_be_bytes(b),
        Processor::Dec => {
            // VAX F: the 16-bit words are swapped relative to IEEE little-endian, the
            // exponent bias is 128 instead of 127 and the hidden bit sits at 0.1 instead
            // of 1.0, so the same bits read as IEEE are 4 times too large.
            let v = f32::from_le_bytes([b[2], b[3], b[0], b[1]]);
            v / 4.0
        }
    }
}

/// Latin-1 decoding: every byte is one char, so names round-trip exactly.
/// Longest excerpt of a file's text that an error message quotes, characters.
const EXCERPT_CHARS: usize = 60;

/// A name or string from a file as an error message quotes it: escaped as Rust's `{:?}` does
/// (NUL and control characters shown as `\u{0}`, `\n`…), cut to [`EXCERPT_CHARS`] characters.
pub fn excerpt(s: &str) -> String {
    let escaped = format!("{s:?}");
    if escaped.chars().count() <= EXCERPT_CHARS {
        return escaped;
    }
    let cut: String = escaped.chars().take(EXCERPT_CHARS - 1).collect();
    format!("{cut}…")
}

fn latin1(bytes: &[u8]) -> String {
    bytes.iter().map(|&b| char::from(b)).collect()
}

/// Latin-1 encoding; characters outside Latin-1 become `?`.
fn latin1_bytes(s: &str) -> Vec<u8> {
    s.chars()
        .map(|c| u8::try_from(u32::from(c)).unwrap_or(b'?'))
        .collect()
}

fn trim_label(bytes: &[u8]) -> String {
    let s = latin1(bytes);
    s.trim_end_matches([' ', '\0']).to_owned()
}

/// Reads a C3D file (see the module docs): a [`C3dReader`] drained into a [`C3dFile`].
pub fn read_c3d(path: &Path) -> Result<C3dFile, IoError> {
    C3dReader::open(path)?.into_file()
}

/// Parses the bytes of a C3D file. `what` names the file in errors.
pub fn parse_c3d(data: &[u8], what: &str) -> Result<C3dFile, IoError> {
    C3dReader::new(std::io::Cursor::new(data), data.len() as u64, what)?.into_file()
}

/// Bytes of a file's beginning read first for the header and parameters (a parameter
/// section is at most 255 blocks); more is read when the parameters run past them.
const HEAD_BYTES: usize = 256 * 1024;

/// File bytes a [`C3dReader::read_block`] reads at most (one frame when a frame is larger).
const CHUNK_BYTES: usize = 1 << 20;

/// Bytes of one rotation record (16 matrix floats and a reliability).
const ROTATION_RECORD: usize = 68;

/// Where the frames of a file lie and how they are stored (from the header and
/// parameters; every size already checked against the file's length).
#[derive(Debug, Clone)]
struct Layout {
    n_points: usize,
    /// Analog values per frame (channels × samples per frame).
    analog_per_frame: usize,
    float_points: bool,
    analog_unsigned: bool,
    scale_abs: f64,
    data_start: usize,
    /// Point and analog bytes per frame.
    frame_bytes: usize,
    frames: usize,
    /// Byte where the rotation section starts.
    rotation_start: usize,
    /// Rotation records per point frame (ratio × bodies; 0 without a section).
    rotation_records: usize,
}

/// A run of consecutive frames decoded by [`C3dReader`], in the layout of [`PointData`],
/// [`AnalogData`] and [`RotationData`] (frame-major): appending the runs of a whole file
/// gives those arrays.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct C3dFrames {
    /// Frames held.
    pub frames: usize,
    /// Positions, frame-major then point (see [`PointData::positions`]).
    pub positions: Vec<Option<DVec3>>,
    /// Residuals (see [`PointData::residuals`]).
    pub residuals: Vec<f64>,
    /// Camera masks (see [`PointData::camera_masks`]).
    pub camera_masks: Vec<u8>,
    /// Analog values: frame-major, then sample, then channel (see [`AnalogData::values`]).
    pub analog: Vec<f32>,
    /// Rotation matrices, `ratio × bodies` per frame (see [`RotationData::matrices`]);
    /// empty when the reader skips the section.
    pub rotation_matrices: Vec<Option<[f64; 16]>>,
    /// Rotation reliabilities (see [`RotationData::reliabilities`]).
    pub rotation_reliabilities: Vec<f64>,
    /// Byte offsets of samples read as missing for a non-finite coordinate
    /// (see [`PointData::non_finite_offsets`]).
    pub non_finite_offsets: Vec<usize>,
    /// Float samples read as missing for a word with the int16 sign bit set
    /// (see [`PointData::sign_bit_missing`]).
    pub sign_bit_missing: usize,
}

impl C3dFrames {
    /// Empties the run, keeping its allocations.
    pub fn clear(&mut self) {
        self.frames = 0;
        self.positions.clear();
        self.residuals.clear();
        self.camera_masks.clear();
        self.analog.clear();
        self.rotation_matrices.clear();
        self.rotation_reliabilities.clear();
        self.non_finite_offsets.clear();
        self.sign_bit_missing = 0;
    }
}

/// A C3D file read frame by frame: [`C3dReader::open`] reads the header and the parameter
/// section (and checks that the data sections the header describes fit in the file), then
/// [`C3dReader::read_block`] / [`C3dReader::read_frames`] decode frames in file order, in
/// runs of about [`CHUNK_BYTES`] of the file, into [`C3dFrames`]. Memory is the head plus
/// one run, whatever the file's length. The frame decoder is the only one: [`read_c3d`] is
/// this reader drained, so both give the same samples and the same errors.
///
/// The rotation section lies after the point data; each run reads its frames' rotation
/// records from there too (a second position in the same source), unless
/// [`C3dReader::skip_rotations`] was called.
pub struct C3dReader<R> {
    source: R,
    /// The path, for operating-system errors (none for bytes in memory).
    path: Option<std::path::PathBuf>,
    what: String,
    meta: C3dFile,
    layout: Layout,
    next: usize,
    rotations: bool,
    buf: Vec<u8>,
}

impl C3dReader<std::fs::File> {
    /// Opens `path` and reads its header and parameters.
    pub fn open(path: &Path) -> Result<Self, IoError> {
        let file = std::fs::File::open(path).map_err(|e| IoError::os(path, e))?;
        let len = file.metadata().map_err(|e| IoError::os(path, e))?.len();
        let mut reader = Self::start(
            file,
            len,
            &path.display().to_string(),
            Some(path),
            HEAD_BYTES,
        )?;
        reader.path = Some(path.to_owned());
        Ok(reader)
    }
}

impl<R: std::io::Read + std::io::Seek> C3dReader<R> {
    /// Reads the header and parameters from `source`, a C3D file of `len` bytes; `what`
    /// names it in errors.
    pub fn new(source: R, len: u64, what: &str) -> Result<Self, IoError> {
        Self::start(source, len, what, None, HEAD_BYTES)
    }

    /// [`Self::new`] reading first `head` bytes of the file's beginning.
    #[cfg(test)]
    fn start_with(source: R, len: u64, what: &str, head: usize) -> Result<Self, IoError> {
        Self::start(source, len, what, None, head)
    }

    fn start(
        mut source: R,
        len: u64,
        what: &str,
        path: Option<&Path>,
        head_bytes: usize,
    ) -> Result<Self, IoError> {
        let len = usize::try_from(len).map_err(|_| IoError::Format {
            what: what.to_owned(),
            offset: 0,
            msg: format!("{len} bytes do not fit this machine's address space"),
        })?;
        let mut want = len.min(head_bytes);
        let mut head = Vec::new();
        let (meta, layout) = loop {
            head.resize(want, 0);
            read_at(&mut source, 0, &mut head, path, what)?;
            let mut r = Reader {
                data: &head,
                len,
                what,
                processor: Processor::Intel,
                short: std::cell::Cell::new(false),
            };
            match parse_head(&mut r) {
                Ok(parsed) => break parsed,
                Err(_) if r.short.get() && want < len => {
                    want = len.min(want.saturating_mul(4));
                }
                Err(e) => return Err(e),
            }
        };
        Ok(Self {
            source,
            path: None,
            what: what.to_owned(),
            meta,
            layout,
            next: 0,
            rotations: true,
            buf: Vec::new(),
        })
    }

    /// The file without its samples: header, parameters, and every field of the points,
    /// analog and rotation data except the per-sample arrays (positions, residuals, camera
    /// masks, analog values, rotation matrices and reliabilities, non-finite offsets and
    /// the sign-bit count), which are empty.
    pub fn metadata(&self) -> &C3dFile {
        &self.meta
    }

    /// Frames in the file.
    pub fn frames(&self) -> usize {
        self.layout.frames
    }

    /// Frames read so far (the index of the next frame).
    pub fn position(&self) -> usize {
        self.next
    }

    /// Reads no rotation records from now on (runs then hold none).
    pub fn skip_rotations(&mut self) {
        self.rotations = false;
    }

    fn rotation_bytes_per_frame(&self) -> usize {
        if self.rotations {
            self.layout.rotation_records * ROTATION_RECORD
        } else {
            0
        }
    }

    /// Frames per run of [`Self::read_block`]: about [`CHUNK_BYTES`] of the file, at least
    /// one.
    pub fn block_frames(&self) -> usize {
        let per_frame = self.layout.frame_bytes + self.rotation_bytes_per_frame();
        (CHUNK_BYTES / per_frame.max(1)).max(1)
    }

    /// Clears `out` and reads the next run of [`Self::block_frames`] frames (fewer at the
    /// end) into it; returns the frames read, 0 at the end of the file.
    pub fn read_block(&mut self, out: &mut C3dFrames) -> Result<usize, IoError> {
        out.clear();
        let n = self.block_frames();
        self.read_frames(n, out)
    }

    /// Appends up to `max` further frames to `out` (reading the file in runs of
    /// [`Self::block_frames`]); returns the frames appended, 0 at the end of the file.
    pub fn read_frames(&mut self, max: usize, out: &mut C3dFrames) -> Result<usize, IoError> {
        let n = max.min(self.layout.frames - self.next);
        let rot_bytes = self.rotation_bytes_per_frame();
        let lay = self.layout.clone();
        if lay.frame_bytes == 0 && rot_bytes == 0 {
            // Nothing is stored per frame (and the TRIAL fields may claim many frames).
            self.next += n;
            out.frames += n;
            return Ok(n);
        }
        let chunk = self.block_frames();
        let processor = self.meta.header.processor;
        let mut buf = std::mem::take(&mut self.buf);
        let mut done = 0;
        while done < n {
            let k = chunk.min(n - done);
            let f0 = self.next;
            if lay.frame_bytes > 0 {
                let start = lay.data_start + f0 * lay.frame_bytes;
                buf.resize(k * lay.frame_bytes, 0);
                read_at(
                    &mut self.source,
                    start,
                    &mut buf,
                    self.path.as_deref(),
                    &self.what,
                )?;
                for (j, frame) in buf.chunks_exact(lay.frame_bytes).enumerate() {
                    decode_frame(&lay, processor, frame, start + j * lay.frame_bytes, out);
                }
            }
            if rot_bytes > 0 {
                buf.resize(k * rot_bytes, 0);
                read_at(
                    &mut self.source,
                    lay.rotation_start + f0 * rot_bytes,
                    &mut buf,
                    self.path.as_deref(),
                    &self.what,
                )?;
                for rec in buf.chunks_exact(ROTATION_RECORD) {
                    decode_rotation(processor, rec, out);
                }
            }
            self.next += k;
            out.frames += k;
            done += k;
        }
        self.buf = buf;
        Ok(n)
    }

    /// Reads every frame (from the first, whatever was read before) into the whole-file
    /// structure; after [`Self::skip_rotations`] the file has no rotation data.
    pub fn into_file(mut self) -> Result<C3dFile, IoError> {
        self.next = 0;
        let lay = &self.layout;
        let rest = lay.frames;
        let n = if lay.frame_bytes == 0 {
            0
        } else {
            lay.n_points * rest
        };
        let records = if self.rotations {
            lay.rotation_records * rest
        } else {
            0
        };
        // Every size was checked against the file's length when the head was read.
        let mut run = C3dFrames {
            positions: Vec::with_capacity(n),
            residuals: Vec::with_capacity(n),
            camera_masks: Vec::with_capacity(n),
            analog: Vec::with_capacity(if lay.frame_bytes == 0 {
                0
            } else {
                lay.analog_per_frame * rest
            }),
            rotation_matrices: Vec::with_capacity(records),
            rotation_reliabilities: Vec::with_capacity(records),
            ..C3dFrames::default()
        };
        self.read_frames(rest, &mut run)?;
        let mut file = self.meta;
        file.points.positions = run.positions;
        file.points.residuals = run.residuals;
        file.points.camera_masks = run.camera_masks;
        file.points.non_finite_offsets = run.non_finite_offsets;
        file.points.sign_bit_missing = run.sign_bit_missing;
        file.analog.values = run.analog;
        if self.rotations {
            file.rotations.matrices = run.rotation_matrices;
            file.rotations.reliabilities = run.rotation_reliabilities;
        } else {
            file.rotations = RotationData::default();
        }
        Ok(file)
    }
}

/// Fills `buf` from byte `offset` of `source`.
fn read_at(
    source: &mut (impl std::io::Read + std::io::Seek),
    offset: usize,
    buf: &mut [u8],
    path: Option<&Path>,
    what: &str,
) -> Result<(), IoError> {
    let result = source
        .seek(std::io::SeekFrom::Start(offset as u64))
        .and_then(|_| source.read_exact(buf));
    result.map_err(|e| match path {
        Some(path) => IoError::os(path, e),
        None => IoError::Format {
            what: what.to_owned(),
            offset,
            msg: format!("reading {} bytes: {e}", buf.len()),
        },
    })
}

/// Decodes one frame's point samples and analog values (`frame`: its bytes, which start
/// at byte `base` of the file).
fn decode_frame(lay: &Layout, p: Processor, frame: &[u8], base: usize, out: &mut C3dFrames) {
    let word = if lay.float_points { 4 } else { 2 };
    let scale_abs = lay.scale_abs;
    for pt in 0..lay.n_points {
        let off = pt * 4 * word;
        let (xyz, w_word, missing) = if lay.float_points {
            let v = |k: usize| {
                let o = off + 4 * k;
                decode_f32(p, [frame[o], frame[o + 1], frame[o + 2], frame[o + 3]])
            };
            let w = v(3);
            // The fourth float's integer part is the 16-bit word. A negative value is a
            // missing sample whatever its integer part, and so is a word with the
            // int16 sign bit set (≥ 32768: Vicon writes 65535.0, i.e. −1 as an int16,
            // at the origin for a missing sample). A value outside 16 bits carries no
            // mask or residual (ezc3d reads it as mask 0, residual 0, and so do we).
            let word = if w.abs() < 65536.0 { w as i32 } else { 0 };
            let sign_bit = word >= 32768;
            if sign_bit {
                out.sign_bit_missing += 1;
            }
            ([v(0), v(1), v(2)].map(f64::from), word, w < 0.0 || sign_bit)
        } else {
            let v = |k: usize| {
                let o = off + 2 * k;
                decode_i16(p, [frame[o], frame[o + 1]])
            };
            let s = scale_abs;
            (
                [
                    f64::from(v(0)) * s,
                    f64::from(v(1)) * s,
                    f64::from(v(2)) * s,
                ],
                i32::from(v(3)),
                v(3) < 0,
            )
        };
        out.camera_masks.push(((w_word >> 8) & 0x7f) as u8);
        if missing {
            out.positions.push(None);
            out.residuals.push(-1.0);
        } else if xyz.iter().all(|c| c.is_finite()) {
            out.positions.push(Some(DVec3::from_array(xyz)));
            out.residuals.push(f64::from(w_word & 0xff) * scale_abs);
        } else {
            // NaN or infinite coordinates with a valid residual (model outputs in some
            // Vicon files): a missing sample, counted.
            out.positions.push(None);
            out.residuals.push(-1.0);
            out.non_finite_offsets.push(base + off);
        }
    }
    let a0 = lay.n_points * 4 * word;
    for k in 0..lay.analog_per_frame {
        let o = a0 + k * word;
        let v = if lay.float_points {
            decode_f32(p, [frame[o], frame[o + 1], frame[o + 2], frame[o + 3]])
        } else if lay.analog_unsigned {
            f32::from(decode_i16(p, [frame[o], frame[o + 1]]) as u16)
        } else {
            f32::from(decode_i16(p, [frame[o], frame[o + 1]]))
        };
        out.analog.push(v);
    }
}

/// Decodes one rotation record (see the module docs).
fn decode_rotation(p: Processor, rec: &[u8], out: &mut C3dFrames) {
    let v = |k: usize| {
        let o = 4 * k;
        f64::from(decode_f32(p, [rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]))
    };
    let reliability = v(16);
    let mut m = [0.0; 16];
    for (k, x) in m.iter_mut().enumerate() {
        *x = v(k);
    }
    if reliability >= 0.0 && m.iter().all(|x| x.is_finite()) {
        out.rotation_matrices.push(Some(m));
        out.rotation_reliabilities.push(reliability);
    } else {
        out.rotation_matrices.push(None);
        out.rotation_reliabilities.push(-1.0);
    }
}

/// The header and parameters: the file without its samples (see
/// [`C3dReader::metadata`]) and where its frames lie, every size checked against the
/// file's length.
fn parse_head(r: &mut Reader<'_>) -> Result<(C3dFile, Layout), IoError> {
    let param_block = r.u8(0, "header: parameter block number")? as usize;
    let key = r.u8(1, "header: key")?;
    if key != 0x50 {
        return Err(r.err(1, format!("header key is {key:#04x}, a C3D file has 0x50")));
    }
    if param_block == 0 {
        return Err(r.err(0, "parameter block number is 0 (blocks count from 1)"));
    }
    let param_start = (param_block - 1) * BLOCK;
    let code = r.u8(param_start + 3, "parameter section: processor type")?;
    r.processor = Processor::from_code(code).ok_or_else(|| {
        r.err(
            param_start + 3,
            format!(
                "byte {} is {code}, not a C3D processor type (84 Intel, 85 DEC, 86 MIPS): it is byte 4 \
                 of the parameter section at block {param_block}, where the header's first byte points: \
                 that pointer is bad (or the file is not C3D)",
                param_start + 3
            ),
        )
    })?;
    if r.len < BLOCK {
        return Err(r.err(
            r.len,
            format!("the header needs {BLOCK} bytes, the file has {}", r.len),
        ));
    }

    // Header words (word n at byte 2(n−1)).
    let n_points = r.u16(2, "header: point count")? as usize;
    let n_analog_total = r.u16(4, "header: analog samples per frame")? as usize;
    let first_frame = r.u16(6, "header: first frame")? as u32;
    let last_frame = r.u16(8, "header: last frame")? as u32;
    let max_gap = r.u16(10, "header: max interpolation gap")?;
    let header_scale = r.f32(12, "header: scale")?;
    let data_block = r.u16(16, "header: data start block")? as usize;
    let analog_per_frame = r.u16(18, "header: analog samples per channel")? as usize;
    let rate = r.f32(20, "header: frame rate")?;
    let four_char = r.u16(298, "header: event label format")? == 12345;
    let n_events = r.u16(300, "header: event count")? as usize;
    let mut events = Vec::new();
    for e in 0..n_events.min(18) {
        let time = r.f32(304 + 4 * e, "header: event time")?;
        let display = r.u8(376 + e, "header: event display flag")? != 0;
        let label = trim_label(r.bytes(396 + 4 * e, 4, "header: event label")?);
        events.push(HeaderEvent {
            time_secs: time,
            display,
            label,
        });
    }

    let parameters = parse_parameters(r, param_start)?;

    // Point layout.
    let scale = parameters
        .number("POINT", "SCALE")
        .map_or(f64::from(header_scale), |s| s);
    let float_points = if scale == 0.0 {
        header_scale < 0.0
    } else {
        scale < 0.0
    };
    let scale_abs = if scale == 0.0 {
        f64::from(header_scale.abs())
    } else {
        scale.abs()
    };
    let mut frames = if last_frame >= first_frame {
        (last_frame - first_frame + 1) as usize
    } else {
        0
    };
    let mut first = first_frame;
    if let (Some(start), Some(end)) = (
        long_field(&parameters, "ACTUAL_START_FIELD"),
        long_field(&parameters, "ACTUAL_END_FIELD"),
    ) {
        // The TRIAL fields are authoritative when the header saturates (> 65 535 frames).
        if end >= start && (end - start + 1) as usize > frames && last_frame == 65535 {
            frames = (end - start + 1) as usize;
            first = start;
        }
    }
    // Header word 3 is channels × samples per frame; a few writers (MotionMonitor) store
    // the channel count there instead, which is not a multiple of word 10: then
    // ANALOG:USED gives the channels.
    let channels = match n_analog_total.checked_div(analog_per_frame) {
        Some(c) if c * analog_per_frame == n_analog_total => c,
        Some(_) => parameters
            .number("ANALOG", "USED")
            .map_or(0, |u| u.max(0.0) as usize),
        None => 0,
    };
    if data_block == 0 && (frames > 0 && (n_points > 0 || n_analog_total > 0)) {
        return Err(r.err(16, "data start block is 0 (blocks count from 1)"));
    }
    let data_start = data_block.saturating_sub(1) * BLOCK;
    let word = if float_points { 4 } else { 2 };
    let analog_unsigned = parameters
        .string("ANALOG", "FORMAT")
        .is_some_and(|s| s.trim().eq_ignore_ascii_case("UNSIGNED"));
    let frame_bytes = (n_points * 4 + channels * analog_per_frame) * word;
    // A frame of no data takes no bytes, so the file's length cannot bound the count:
    // more frames than the 16-bit header holds are refused rather than taken on trust.
    if frame_bytes == 0 && frames > 65535 {
        return Err(r.err(
            16,
            format!(
                "{frames} frames (TRIAL:ACTUAL_START_FIELD..ACTUAL_END_FIELD) of no data \
                 (0 points, 0 analog channels): the file cannot hold that many, refused as corrupt"
            ),
        ));
    }
    let needed = frame_bytes
        .checked_mul(frames)
        .and_then(|b| b.checked_add(data_start))
        .ok_or_else(|| r.err(16, "data section size overflows"))?;
    if needed > r.len {
        return Err(r.err(
            r.len,
            format!(
                "data section truncated: {frames} frames of {frame_bytes} bytes from byte \
                 {data_start} need {needed} bytes, the file has {}",
                r.len
            ),
        ));
    }

    let mut labels = parameters.strings_multi("POINT", "LABELS");
    labels.resize(n_points, String::new());
    let mut descriptions = parameters.strings_multi("POINT", "DESCRIPTIONS");
    descriptions.resize(n_points, String::new());
    let units = parameters
        .string("POINT", "UNITS")
        .unwrap_or_else(|| "mm".to_owned());

    let (rotations, rotation_start) = rotation_layout(r, &parameters, frames, f64::from(rate))?;
    let rotation_records = if rotations.frames == 0 {
        0
    } else {
        rotations.ratio * rotations.labels.len()
    };

    let file = C3dFile {
        header: Header {
            processor: r.processor,
            integer_points: !float_points,
            max_interpolation_gap: max_gap,
            four_char_event_labels: four_char,
            events,
        },
        parameters,
        points: PointData {
            labels,
            descriptions,
            units,
            rate_hz: f64::from(rate),
            first_frame: first,
            frames,
            scale: scale_abs,
            non_finite_offsets: Vec::new(),
            sign_bit_missing: 0,
            data_end: needed,
            positions: Vec::new(),
            residuals: Vec::new(),
            camera_masks: Vec::new(),
        },
        analog: AnalogData {
            channels,
            samples_per_frame: analog_per_frame,
            values: Vec::new(),
        },
        rotations,
    };
    let layout = Layout {
        n_points,
        analog_per_frame: channels * analog_per_frame,
        float_points,
        analog_unsigned,
        scale_abs,
        data_start,
        frame_bytes,
        frames,
        rotation_start,
        rotation_records,
    };
    Ok((file, layout))
}

/// A block pointer stored as a 16-bit word (read unsigned: files past block 32 767 store
/// the pattern).
fn block_word(p: &Parameters, group: &str, name: &str) -> Option<usize> {
    let v = p.number(group, name)?;
    if v < 0.0 {
        Some(usize::from(v as i16 as u16))
    } else {
        Some(v as usize)
    }
}

/// The `ROTATION` section's description when `ROTATION:USED` is positive (see the module
/// docs), with empty sample arrays, and the byte where the section starts; the section's
/// size is checked against the file's length.
fn rotation_layout(
    r: &Reader<'_>,
    parameters: &Parameters,
    frames: usize,
    point_rate: f64,
) -> Result<(RotationData, usize), IoError> {
    let used = parameters
        .number("ROTATION", "USED")
        .map_or(0, |u| u.max(0.0) as usize);
    if used == 0 {
        return Ok((RotationData::default(), 0));
    }
    let field = |name: &str| {
        r.err(
            0,
            format!("ROTATION:USED is {used} but ROTATION:{name} is missing or invalid"),
        )
    };
    let start_block = block_word(parameters, "ROTATION", "DATA_START")
        .filter(|&b| b > 0)
        .ok_or_else(|| field("DATA_START"))?;
    let ratio = match parameters.number("ROTATION", "RATIO") {
        Some(v) if v >= 1.0 => v as usize,
        Some(_) => return Err(field("RATIO")),
        None => {
            let rate = parameters
                .number("ROTATION", "RATE")
                .ok_or_else(|| field("RATIO (or RATE)"))?;
            let k = (rate / point_rate).round();
            if !(k >= 1.0 && k.is_finite()) {
                return Err(field("RATE"));
            }
            k as usize
        }
    };
    let mut labels = parameters.strings_multi("ROTATION", "LABELS");
    labels.resize(used, String::new());
    let mut descriptions = parameters.strings_multi("ROTATION", "DESCRIPTIONS");
    descriptions.resize(used, String::new());
    let start = (start_block - 1) * BLOCK;
    let rot_frames = frames.checked_mul(ratio).ok_or_else(|| field("RATIO"))?;
    let n = rot_frames.checked_mul(used).ok_or_else(|| field("USED"))?;
    r.within(
        start,
        n.saturating_mul(ROTATION_RECORD),
        &format!(
            "ROTATION section ({rot_frames} frames × {used} bodies × 17 floats from block \
             {start_block}, ROTATION:DATA_START)"
        ),
    )?;
    Ok((
        RotationData {
            labels,
            descriptions,
            ratio,
            frames: rot_frames,
            matrices: Vec::new(),
            reliabilities: Vec::new(),
        },
        start,
    ))
}

/// `TRIAL:<name>` as a 32-bit frame number (two unsigned 16-bit words, low first).
fn long_field(p: &Parameters, name: &str) -> Option<u32> {
    let param = p.get("TRIAL", name)?;
    let ParamValue::Int16(v) = &param.value else {
        return None;
    };
    let lo = u32::from(*v.first()? as u16);
    let hi = v.get(1).map_or(0, |&h| u32::from(h as u16));
    Some(lo | (hi << 16))
}

fn parse_parameters(r: &Reader<'_>, start: usize) -> Result<Parameters, IoError> {
    let mut groups: Vec<Group> = Vec::new();
    let mut pending: Vec<(u8, Parameter)> = Vec::new();
    let blocks = r.u8(start + 2, "parameter section: block count")? as usize;
    let section_end = start + blocks.max(1) * BLOCK;
    let mut pos = start + 4;
    loop {
        if pos >= r.len {
            // A section that ends exactly at the end of the file without a terminator.
            break;
        }
        let len_raw = r.u8(pos, "parameter record: name length")? as i8;
        let id = r.u8(pos + 1, "parameter record: group id")? as i8;
        if len_raw == 0 || id == 0 {
            break;
        }
        let locked = len_raw < 0;
        let name_len = len_raw.unsigned_abs() as usize;
        let name = latin1(r.bytes(pos + 2, name_len, "parameter record: name")?);
        let next_at = pos + 2 + name_len;
        let next = r.i16(next_at, "parameter record: offset to next record")?;
        let mut q = next_at + 2;
        if id < 0 {
            let dlen = r.u8(q, "group record: description length")? as usize;
            let description = latin1(r.bytes(q + 1, dlen, "group record: description")?);
            let gid = id.unsigned_abs();
            if let Some(g) = groups.iter_mut().find(|g| g.id == gid) {
                // Parameters seen before their group record.
                if g.name.is_empty() {
                    g.name = name;
                    g.description = description;
                    g.locked = locked;
                }
            } else {
                groups.push(Group {
                    id: gid,
                    name,
                    description,
                    locked,
                    params: Vec::new(),
                });
            }
        } else {
            let type_code = r.u8(q, "parameter record: data type")? as i8;
            let ndims = r.u8(q + 1, "parameter record: dimension count")? as usize;
            let dims: Vec<usize> = r
                .bytes(q + 2, ndims, "parameter record: dimensions")?
                .iter()
                .map(|&d| d as usize)
                .collect();
            q += 2 + ndims;
            let count = dims
                .iter()
                .try_fold(1usize, |a, &d| a.checked_mul(d))
                .ok_or_else(|| {
                    r.err(
                        q - ndims,
                        format!("parameter {}: dimensions {dims:?} overflow", excerpt(&name)),
                    )
                })?;
            let size = match type_code {
                -1 | 1 => 1,
                2 => 2,
                4 => 4,
                t => {
                    return Err(r.err(
                        next_at + 2,
                        format!(
                            "parameter {}: data type {t} is not -1, 1, 2 or 4",
                            excerpt(&name)
                        ),
                    ))
                }
            };
            let n_bytes = count.checked_mul(size).ok_or_else(|| {
                r.err(
                    q,
                    format!("parameter {}: {count} values overflow", excerpt(&name)),
                )
            })?;
            let raw = r.bytes(q, n_bytes, &format!("parameter {}: data", excerpt(&name)))?;
            let value = match type_code {
                -1 => ParamValue::Char(raw.to_vec()),
                1 => ParamValue::Byte(raw.to_vec()),
                2 => ParamValue::Int16(
                    raw.chunks_exact(2)
                        .map(|c| decode_i16(r.processor, [c[0], c[1]]))
                        .collect(),
                ),
                _ => ParamValue::Float(
                    raw.chunks_exact(4)
                        .map(|c| decode_f32(r.processor, [c[0], c[1], c[2], c[3]]))
                        .collect(),
                ),
            };
            q += n_bytes;
            let dlen = r.u8(
                q,
                &format!("parameter {}: description length", excerpt(&name)),
            )? as usize;
            let description = latin1(r.bytes(
                q + 1,
                dlen,
                &format!("parameter {}: description", excerpt(&name)),
            )?);
            pending.push((
                id as u8,
                Parameter {
                    name,
                    description,
                    locked,
                    dims,
                    value,
                },
            ));
        }
        if next == 0 {
            break;
        }
        let mut next = next;
        if next_at + next.max(0) as usize > section_end {
            // Some MIPS writers stored a few offsets little-endian (sample_02/sgi_*.c3d);
            // accept the byte-swapped offset when only it stays inside the section.
            let swapped = next.swap_bytes();
            if swapped > 0 && next_at + swapped as usize <= section_end {
                next = swapped;
            }
        }
        if next < 0 {
            return Err(r.err(
                next_at,
                format!("offset to the next parameter record is {next} (points backwards)"),
            ));
        }
        pos = next_at + next as usize;
    }
    for (gid, p) in pending {
        if let Some(g) = groups.iter_mut().find(|g| g.id == gid) {
            g.params.push(p);
        } else {
            groups.push(Group {
                id: gid,
                name: String::new(),
                description: String::new(),
                locked: false,
                params: vec![p],
            });
        }
    }
    Ok(Parameters { groups })
}

// ---------------------------------------------------------------------------------------
// Writing

/// Checks the shapes of `file` and returns the error message of the first mismatch.
fn check_shapes(file: &C3dFile) -> Result<(), String> {
    check_layout(file, true)?;
    check_positions(&file.points.positions, file.points.labels.len(), 0)
}

/// The checks of [`check_shapes`] before the positions; `arrays`: whether the sample
/// arrays' lengths are checked too (not for a [`C3dReader::metadata`]).
fn check_layout(file: &C3dFile, arrays: bool) -> Result<(), String> {
    let p = &file.points;
    let rot = &file.rotations;
    if !rot.is_empty() {
        let n = rot.labels.len() * rot.frames;
        if rot.ratio == 0
            || rot.frames != p.frames * rot.ratio
            || (arrays && (rot.matrices.len() != n || rot.reliabilities.len() != n))
            || rot.descriptions.len() != rot.labels.len()
            || rot.labels.len() > 32767
            || rot.ratio > 32767
        {
            return Err(format!(
                "rotations: {} matrices, {} reliabilities for {} frames (ratio {}) × {} bodies, \
                 {} descriptions; the points have {} frames",
                rot.matrices.len(),
                rot.reliabilities.len(),
                rot.frames,
                rot.ratio,
                rot.labels.len(),
                rot.descriptions.len(),
                p.frames
            ));
        }
    }
    let n = p.labels.len() * p.frames;
    if arrays && (p.positions.len() != n || p.residuals.len() != n || p.camera_masks.len() != n) {
        return Err(format!(
            "points: {} positions, {} residuals, {} masks for {} frames × {} points",
            p.positions.len(),
            p.residuals.len(),
            p.camera_masks.len(),
            p.frames,
            p.labels.len()
        ));
    }
    if p.labels.len() > 32767 {
        return Err(format!("{} points (at most 32767)", p.labels.len()));
    }
    let a = &file.analog;
    let an = a.channels * a.samples_per_frame;
    if an > 65535 || a.samples_per_frame > 65535 {
        return Err(format!(
            "{} analog channels × {} samples per frame do not fit the header",
            a.channels, a.samples_per_frame
        ));
    }
    if arrays && a.values.len() != an * p.frames {
        return Err(format!(
            "analog: {} values for {} frames × {} channels × {} samples",
            a.values.len(),
            p.frames,
            a.channels,
            a.samples_per_frame
        ));
    }
    if !(p.rate_hz.is_finite() && p.rate_hz >= 0.0) {
        return Err(format!("frame rate {} Hz", p.rate_hz));
    }
    Ok(())
}

/// Checks that every position (frame-major, `points` per frame, the first frame being
/// frame `first_frame` of the file) fits a float.
fn check_positions(
    positions: &[Option<DVec3>],
    points: usize,
    first_frame: usize,
) -> Result<(), String> {
    for (i, pos) in positions.iter().enumerate() {
        if let Some(v) = pos {
            if !v.is_finite() || v.abs().max_element() > f64::from(f32::MAX) {
                let m = points.max(1);
                return Err(format!(
                    "frame {}, point {}: position {v} is not a finite float",
                    first_frame + i / m,
                    i % m
                ));
            }
        }
    }
    Ok(())
}

/// Parameters for writing: `file.parameters` with the data-describing ones replaced.
/// Bytes of the point and analog data section (unpadded).
fn data_section_bytes(file: &C3dFile) -> usize {
    let n_points = file.points.labels.len();
    let per_frame = file.analog.channels * file.analog.samples_per_frame;
    if n_points + per_frame == 0 {
        0
    } else {
        file.points.frames * (n_points * 16 + per_frame * 4)
    }
}

/// The block where the rotation section starts when the point data start at `data_block`.
fn rotation_block(file: &C3dFile, data_block: usize) -> usize {
    data_block + data_section_bytes(file).div_ceil(BLOCK)
}

/// Highest block `ROTATION:DATA_START` can name (a 16-bit word, read unsigned).
pub const MAX_ROTATION_BLOCK: usize = 65535;

/// Whether `file`'s rotation section (if any) starts at a block `ROTATION:DATA_START` can
/// name ([`MAX_ROTATION_BLOCK`]); [`to_bytes`] refuses a file where it does not.
pub fn rotations_fit(file: &C3dFile) -> Result<bool, IoError> {
    if file.rotations.is_empty() {
        return Ok(true);
    }
    let head = head_bytes(file)?;
    Ok(rotation_block(file, head.len() / BLOCK + 1) <= MAX_ROTATION_BLOCK)
}

fn synced_parameters(file: &C3dFile, data_block: u16) -> Parameters {
    let mut params = file.parameters.clone();
    let rot = &file.rotations;
    if !rot.is_empty() {
        let block = rotation_block(file, usize::from(data_block)).min(MAX_ROTATION_BLOCK);
        let g = params.group_mut("ROTATION");
        g.set(Parameter::int16("USED", rot.labels.len() as i16));
        g.set(Parameter::int16("DATA_START", block as u16 as i16));
        g.set(Parameter::float(
            "RATE",
            (file.points.rate_hz * rot.ratio as f64) as f32,
        ));
        g.set(Parameter::int16("RATIO", rot.ratio as i16));
        g.set(Parameter::strings("LABELS", &rot.labels));
        g.set(Parameter::strings("DESCRIPTIONS", &rot.descriptions));
    } else if params.group("ROTATION").is_some() {
        // No section is written: a stale pointer would name bytes that are not there.
        params
            .group_mut("ROTATION")
            .set(Parameter::int16("USED", 0));
    }
    let p = &file.points;
    let point = params.group_mut("POINT");
    point.set(Parameter::int16("USED", p.labels.len() as i16));
    point.set(Parameter::float("SCALE", -(p.scale as f32).abs()));
    point.set(Parameter::float("RATE", p.rate_hz as f32));
    point.set(Parameter::int16("DATA_START", data_block as i16));
    point.set(Parameter::int16(
        "FRAMES",
        p.frames.min(65535) as u16 as i16,
    ));
    point.set(Parameter::string("UNITS", &p.units));
    for base in ["LABELS", "DESCRIPTIONS"] {
        let items = if base == "LABELS" {
            &p.labels
        } else {
            &p.descriptions
        };
        for k in 2.. {
            let name = format!("{base}{k}");
            if point.param(&name).is_none() {
                break;
            }
            point.remove(&name);
        }
        let chunks: Vec<&[String]> = if items.is_empty() {
            vec![&[][..]]
        } else {
            items.chunks(LABELS_PER_PARAMETER).collect()
        };
        for (k, chunk) in chunks.iter().enumerate() {
            let name = if k == 0 {
                base.to_owned()
            } else {
                format!("{base}{}", k + 1)
            };
            point.set(Parameter::strings(&name, chunk));
        }
    }
    let a = &file.analog;
    let analog = params.group_mut("ANALOG");
    analog.set(Parameter::int16("USED", a.channels as i16));
    analog.set(Parameter::float(
        "RATE",
        (p.rate_hz * a.samples_per_frame as f64) as f32,
    ));
    let last = u64::from(p.first_frame) + p.frames.saturating_sub(1) as u64;
    let needs_long = last > 65535;
    let trial_present = params.get("TRIAL", "ACTUAL_END_FIELD").is_some();
    if needs_long || trial_present {
        let words = |v: u64| {
            let v = v.min(u64::from(u32::MAX)) as u32;
            ParamValue::Int16(vec![(v & 0xffff) as u16 as i16, (v >> 16) as u16 as i16])
        };
        let trial = params.group_mut("TRIAL");
        trial.set(Parameter::new(
            "ACTUAL_START_FIELD",
            vec![2],
            words(u64::from(p.first_frame)),
        ));
        trial.set(Parameter::new("ACTUAL_END_FIELD", vec![2], words(last)));
    }
    params
}

fn record_bytes(s: &str) -> Result<Vec<u8>, String> {
    let b = latin1_bytes(s);
    if b.len() > 255 {
        return Err(format!("{s:?} is longer than 255 bytes"));
    }
    Ok(b)
}

/// Serialises the parameter records (without the 4-byte section header).
fn parameter_records(params: &Parameters) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let mut records: Vec<Vec<u8>> = Vec::new();
    for g in &params.groups {
        if g.id == 0 || g.id > 127 {
            return Err(format!("group {:?}: id {} is not 1–127", g.name, g.id));
        }
        if !g.name.is_empty() {
            let name = record_bytes(&g.name)?;
            if name.len() > 127 {
                return Err(format!("group name {:?} is longer than 127 bytes", g.name));
            }
            let desc = record_bytes(&g.description)?;
            let mut rec = Vec::new();
            let len = name.len() as i8;
            rec.push((if g.locked { -len } else { len }) as u8);
            rec.push((-(g.id as i8)) as u8);
            rec.extend_from_slice(&name);
            rec.extend_from_slice(&[0, 0]);
            rec.push(desc.len() as u8);
            rec.extend_from_slice(&desc);
            records.push(rec);
        }
        for p in &g.params {
            let name = record_bytes(&p.name)?;
            if name.is_empty() || name.len() > 127 {
                return Err(format!("parameter name {:?} must be 1–127 bytes", p.name));
            }
            let desc = record_bytes(&p.description)?;
            if p.dims.len() > 7 || p.dims.iter().any(|&d| d > 255) {
                return Err(format!(
                    "{}:{}: dimensions {:?} (at most 7, each ≤ 255)",
                    g.name, p.name, p.dims
                ));
            }
            let count: usize = p.dims.iter().product();
            if count != p.value.len() {
                return Err(format!(
                    "{}:{}: dimensions {:?} hold {count} values, {} given",
                    g.name,
                    p.name,
                    p.dims,
                    p.value.len()
                ));
            }
            let mut rec = Vec::new();
            let len = name.len() as i8;
            rec.push((if p.locked { -len } else { len }) as u8);
            rec.push(g.id);
            rec.extend_from_slice(&name);
            rec.extend_from_slice(&[0, 0]);
            rec.push(p.value.type_code() as u8);
            rec.push(p.dims.len() as u8);
            rec.extend(p.dims.iter().map(|&d| d as u8));
            match &p.value {
                ParamValue::Char(v) | ParamValue::Byte(v) => rec.extend_from_slice(v),
                ParamValue::Int16(v) => rec.extend(v.iter().flat_map(|x| x.to_le_bytes())),
                ParamValue::Float(v) => rec.extend(v.iter().flat_map(|x| x.to_le_bytes())),
            }
            rec.push(desc.len() as u8);
            rec.extend_from_slice(&desc);
            records.push(rec);
        }
    }
    let last = records.len().saturating_sub(1);
    for (i, mut rec) in records.into_iter().enumerate() {
        let name_len = (rec[0] as i8).unsigned_abs() as usize;
        let off_at = 2 + name_len;
        // Offset from the offset field to the next record; 0 ends the list.
        let next = if i == last { 0 } else { rec.len() - off_at };
        let next = i16::try_from(next).map_err(|_| {
            format!(
                "parameter record {:?} is {} bytes (at most 32 767)",
                latin1(&rec[2..off_at]),
                rec.len()
            )
        })?;
        rec[off_at..off_at + 2].copy_from_slice(&next.to_le_bytes());
        out.extend_from_slice(&rec);
    }
    Ok(out)
}

/// The header and parameter section of `file` (for `file.points.frames` frames, whatever
/// its sample arrays hold): what precedes the data section.
fn head_bytes(file: &C3dFile) -> Result<Vec<u8>, IoError> {
    let fail = |msg: String| IoError::Format {
        what: "C3D writer".to_owned(),
        offset: 0,
        msg,
    };
    // The data block depends on the parameter size, which depends (only through
    // POINT:DATA_START's value, not its size) on the data block: one pass suffices.
    let probe = parameter_records(&synced_parameters(file, 0)).map_err(fail)?;
    let param_blocks = (4 + probe.len() + 2).div_ceil(BLOCK);
    if param_blocks > 255 {
        return Err(fail(format!(
            "parameters need {param_blocks} blocks (at most 255)"
        )));
    }
    let data_block = 2 + param_blocks;
    let data_block_u16 = u16::try_from(data_block).map_err(|_| fail("data block".to_owned()))?;
    let records = parameter_records(&synced_parameters(file, data_block_u16)).map_err(fail)?;
    let p = &file.points;
    let a = &file.analog;

    let mut out = vec![0u8; BLOCK];
    let put16 = |out: &mut Vec<u8>, at: usize, v: u16| {
        out[at..at + 2].copy_from_slice(&v.to_le_bytes());
    };
    let putf = |out: &mut Vec<u8>, at: usize, v: f32| {
        out[at..at + 4].copy_from_slice(&v.to_le_bytes());
    };
    out[0] = 2;
    out[1] = 0x50;
    put16(&mut out, 2, p.labels.len() as u16);
    put16(&mut out, 4, (a.channels * a.samples_per_frame) as u16);
    let first = p.first_frame.min(65535);
    let last = (u64::from(p.first_frame) + p.frames as u64)
        .saturating_sub(1)
        .min(65535) as u16;
    put16(&mut out, 6, first as u16);
    put16(&mut out, 8, if p.frames == 0 { 0 } else { last });
    put16(&mut out, 10, file.header.max_interpolation_gap);
    putf(&mut out, 12, -(p.scale as f32).abs());
    put16(&mut out, 16, data_block_u16);
    put16(&mut out, 18, a.samples_per_frame as u16);
    putf(&mut out, 20, p.rate_hz as f32);
    if file.header.four_char_event_labels {
        put16(&mut out, 298, 12345);
    }
    let events = &file.header.events[..file.header.events.len().min(18)];
    put16(&mut out, 300, events.len() as u16);
    for (e, ev) in events.iter().enumerate() {
        putf(&mut out, 304 + 4 * e, ev.time_secs);
        out[376 + e] = u8::from(ev.display);
        let mut l = latin1_bytes(&ev.label);
        l.resize(4, b' ');
        out[396 + 4 * e..400 + 4 * e].copy_from_slice(&l[..4]);
    }

    // Parameter section.
    let mut section = vec![0x01, 0x50, param_blocks as u8, Processor::Intel.code()];
    section.extend_from_slice(&records);
    section.resize(param_blocks * BLOCK, 0);
    out.extend_from_slice(&section);

    Ok(out)
}

/// Serialises `file` as an Intel, float C3D file (see the module docs).
pub fn to_bytes(file: &C3dFile) -> Result<Vec<u8>, IoError> {
    check_shapes(file).map_err(|msg| IoError::Format {
        what: "C3D writer".to_owned(),
        offset: 0,
        msg,
    })?;
    let mut out = head_bytes(file)?;
    let p = &file.points;
    let a = &file.analog;

    // Data section.
    let scale = p.scale.abs();
    let n_points = p.labels.len();
    let per_frame = a.channels * a.samples_per_frame;
    out.reserve(p.frames * (n_points * 16 + per_frame * 4) + BLOCK);
    let frames_to_write = if n_points + per_frame == 0 {
        0
    } else {
        p.frames
    };
    encode_frames(
        &mut out,
        frames_to_write,
        (n_points, per_frame),
        (&p.positions, &p.residuals, &p.camera_masks),
        &a.values,
        scale,
    );
    let padded = out.len().div_ceil(BLOCK) * BLOCK;
    out.resize(padded, 0);
    let rot = &file.rotations;
    if !rot.is_empty() {
        let block = out.len() / BLOCK + 1;
        if block > MAX_ROTATION_BLOCK {
            return Err(IoError::Format {
                what: "C3D writer".to_owned(),
                offset: out.len(),
                msg: format!(
                    "ROTATION:DATA_START: the rotation section would start at block {block} \
                     (at most {MAX_ROTATION_BLOCK})"
                ),
            });
        }
        out.reserve(rot.byte_len() + BLOCK);
        encode_rotations(&mut out, &rot.matrices, &rot.reliabilities);
        let padded = out.len().div_ceil(BLOCK) * BLOCK;
        out.resize(padded, 0);
    }
    Ok(out)
}

/// Appends `frames` frames of float point samples (`points` per frame) and analog values
/// (`analog_per_frame` per frame), as the data section stores them.
fn encode_frames(
    out: &mut Vec<u8>,
    frames: usize,
    (points, analog_per_frame): (usize, usize),
    (positions, residuals, masks): (&[Option<DVec3>], &[f64], &[u8]),
    analog: &[f32],
    scale: f64,
) {
    for f in 0..frames {
        for pt in 0..points {
            let i = f * points + pt;
            encode_sample(out, positions[i], residuals[i], masks[i], scale);
        }
        for v in &analog[f * analog_per_frame..(f + 1) * analog_per_frame] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}

/// Appends rotation records (16 matrix floats and a reliability each; see the module docs).
fn encode_rotations(out: &mut Vec<u8>, matrices: &[Option<[f64; 16]>], reliabilities: &[f64]) {
    for (m, &rel) in matrices.iter().zip(reliabilities) {
        if let Some(m) = m {
            for x in m {
                out.extend_from_slice(&(*x as f32).to_le_bytes());
            }
            out.extend_from_slice(&(rel.max(0.0) as f32).to_le_bytes());
        } else {
            for _ in 0..16 {
                out.extend_from_slice(&f32::NAN.to_le_bytes());
            }
            out.extend_from_slice(&(-1.0f32).to_le_bytes());
        }
    }
}

/// Copies the file `reader` reads to `path` as [`write_c3d`] writes it once read whole
/// (the same bytes, and the same error for a file it refuses), frame run by frame run in
/// constant memory. A rotation section that would start past [`MAX_ROTATION_BLOCK`] is
/// dropped ([`drop_rotations_that_do_not_fit`]) and returned. Reads every frame that is
/// left, so `reader` should be fresh.
pub fn copy_c3d<R: std::io::Read + std::io::Seek>(
    mut reader: C3dReader<R>,
    path: &Path,
) -> Result<Vec<NotCarried>, IoError> {
    let mut file = reader.metadata().clone();
    let dropped: Vec<NotCarried> = drop_rotations_that_do_not_fit(&mut file)?
        .into_iter()
        .collect();
    if file.rotations.is_empty() {
        reader.skip_rotations();
    }
    write_c3d_streamed(&file, &mut reader, path)?;
    Ok(dropped)
}

/// The first position of the frames left in `reader` that [`check_positions`] refuses.
fn first_bad_position<R: std::io::Read + std::io::Seek>(
    reader: &mut C3dReader<R>,
) -> Result<Option<String>, IoError> {
    let points = reader.metadata().points.labels.len();
    let mut run = C3dFrames::default();
    loop {
        let first = reader.position();
        if reader.read_block(&mut run)? == 0 {
            return Ok(None);
        }
        if let Err(msg) = check_positions(&run.positions, points, first) {
            return Ok(Some(msg));
        }
    }
}

/// Writes `file` (a [`C3dReader::metadata`], possibly changed) with the frames `reader`
/// reads, as [`write_c3d`] writes the whole file. The point and analog frames are written
/// in order; the rotation section, which follows them, is written at its offset as the
/// same runs come (the output is a file, so the writer seeks between the two sections).
fn write_c3d_streamed<R: std::io::Read + std::io::Seek>(
    file: &C3dFile,
    reader: &mut C3dReader<R>,
    path: &Path,
) -> Result<(), IoError> {
    use std::io::{Seek as _, SeekFrom, Write as _};
    let fail = |offset: usize, msg: String| IoError::Format {
        what: "C3D writer".to_owned(),
        offset,
        msg,
    };
    check_layout(file, false).map_err(|m| fail(0, m))?;
    // `to_bytes` checks every position before it builds the head or places the rotation
    // section: a file refused for both is refused for its position here too.
    let head = match head_bytes(file) {
        Ok(head) => head,
        Err(e) => {
            return Err(first_bad_position(reader)?.map_or(e, |m| fail(0, m)));
        }
    };
    let p = &file.points;
    let n_points = p.labels.len();
    let per_frame = file.analog.channels * file.analog.samples_per_frame;
    let rotations = !file.rotations.is_empty();
    let points_end = head.len() + data_section_bytes(file);
    let rotation_start = points_end.div_ceil(BLOCK) * BLOCK;
    let block = rotation_start / BLOCK + 1;
    if rotations && block > MAX_ROTATION_BLOCK {
        let e = fail(
            rotation_start,
            format!(
                "ROTATION:DATA_START: the rotation section would start at block {block} \
                 (at most {MAX_ROTATION_BLOCK})"
            ),
        );
        return Err(first_bad_position(reader)?.map_or(e, |m| fail(0, m)));
    }
    let scale = p.scale.abs();
    let mut failure: Option<IoError> = None;
    let written = write_atomic(path, |w| {
        let stop = || std::io::Error::other("the input could not be copied");
        w.write_all(&head)?;
        let mut run = C3dFrames::default();
        let mut out = Vec::new();
        let mut points_at = head.len() as u64;
        let mut rotations_at = rotation_start as u64;
        loop {
            let first = reader.position();
            let frames = match reader.read_block(&mut run) {
                Ok(0) => break,
                Ok(k) => k,
                Err(e) => {
                    failure = Some(e);
                    return Err(stop());
                }
            };
            if let Err(msg) = check_positions(&run.positions, n_points, first) {
                failure = Some(fail(0, msg));
                return Err(stop());
            }
            out.clear();
            encode_frames(
                &mut out,
                frames,
                (n_points, per_frame),
                (&run.positions, &run.residuals, &run.camera_masks),
                &run.analog,
                scale,
            );
            if rotations {
                w.seek(SeekFrom::Start(points_at))?;
            }
            w.write_all(&out)?;
            points_at += out.len() as u64;
            if rotations {
                out.clear();
                encode_rotations(
                    &mut out,
                    &run.rotation_matrices,
                    &run.rotation_reliabilities,
                );
                w.seek(SeekFrom::Start(rotations_at))?;
                w.write_all(&out)?;
                rotations_at += out.len() as u64;
            }
        }
        if rotations {
            w.seek(SeekFrom::Start(points_at))?;
        }
        w.write_all(&vec![0; rotation_start - points_at as usize])?;
        if rotations {
            w.seek(SeekFrom::Start(rotations_at))?;
            let end = (rotations_at as usize).div_ceil(BLOCK) * BLOCK;
            w.write_all(&vec![0; end - rotations_at as usize])?;
        }
        Ok(())
    });
    match failure {
        Some(e) => Err(e),
        None => written,
    }
}

/// Appends one float point sample (x, y, z and the residual word) in file units.
fn encode_sample(out: &mut Vec<u8>, position: Option<DVec3>, residual: f64, mask: u8, scale: f64) {
    let mask = i32::from(mask & 0x7f);
    if let Some(v) = position {
        for c in v.to_array() {
            out.extend_from_slice(&(c as f32).to_le_bytes());
        }
        let res = residual.max(0.0);
        let byte = if scale > 0.0 {
            (res / scale).round().clamp(0.0, 255.0) as i32
        } else {
            0
        };
        let byte = if res > 0.0 { byte.max(1) } else { byte };
        out.extend_from_slice(&(((mask << 8) | byte) as f32).to_le_bytes());
    } else {
        // Negative (missing) with the stored mask in bits 8–14: −1 when all seven bits are
        // set, as most writers store a missing sample.
        let w = (mask << 8) + 255 - 32768;
        out.extend_from_slice(&[0; 12]);
        out.extend_from_slice(&(w as f32).to_le_bytes());
    }
}

/// A C3D file written from runs of frames as they come, in constant memory: the runs'
/// samples go to a spool file beside the output; [`C3dStreamWriter::finish`] writes the
/// header and parameters (which name every label and the frame count, known only at the
/// end), then the frames from the spool, to a temporary name renamed over the output.
/// Labels are the union of the runs' labels in order of first appearance; a label absent
/// from a run is missing in its frames. Written by our own writer, so the bytes are those
/// [`write_c3d`] writes for the same take.
pub struct C3dStreamWriter {
    path: std::path::PathBuf,
    spool_path: std::path::PathBuf,
    spool: std::io::BufWriter<std::fs::File>,
    /// Removes the spool when the writer is dropped, finished or not.
    _spool_guard: crate::io::temp::TempFile,
    up: UpAxis,
    rate_hz: f64,
    first_frame: u32,
    frames: usize,
    labels: Vec<String>,
    index: std::collections::HashMap<String, usize>,
    /// Per run: its frames and the file columns of its labels.
    runs: Vec<(usize, Vec<usize>)>,
    buf: Vec<u8>,
}

/// Residual unit (`POINT:SCALE`) and length unit of the files the stream writer makes.
const STREAM_SCALE: f64 = 0.1;

impl C3dStreamWriter {
    /// Starts a file at `path` (nothing is there until [`Self::finish`]).
    pub fn create(path: &Path, up: UpAxis) -> Result<Self, IoError> {
        let spool_path = crate::io::temp::temp_name(path, "frames");
        let (guard, file) = crate::io::temp::TempFile::create(path, "frames")
            .map_err(|e| IoError::os(&spool_path, e))?;
        Ok(Self {
            path: path.to_owned(),
            spool_path,
            spool: std::io::BufWriter::new(file),
            _spool_guard: guard,
            up,
            rate_hz: 0.0,
            first_frame: 1,
            frames: 0,
            labels: Vec::new(),
            index: std::collections::HashMap::new(),
            runs: Vec::new(),
            buf: Vec::new(),
        })
    }

    /// Appends the frames of `markers` (the run after the previous one; the first run sets
    /// the rate and first frame).
    pub fn push(&mut self, markers: &C3dMarkers) -> Result<(), IoError> {
        if self.runs.is_empty() {
            self.rate_hz = markers.rate_hz;
            self.first_frame = markers.first_frame;
        }
        let n = markers.labels.len();
        if markers.positions_m.len() != n * markers.frames
            || markers.kinds.len() != n * markers.frames
        {
            return Err(IoError::Format {
                what: self.path.display().to_string(),
                offset: 0,
                msg: format!(
                    "a run of {} frames × {n} markers holds {} samples",
                    markers.frames,
                    markers.positions_m.len()
                ),
            });
        }
        let columns: Vec<usize> = markers
            .labels
            .iter()
            .map(|l| {
                let next = self.labels.len();
                *self.index.entry(l.clone()).or_insert_with(|| {
                    self.labels.push(l.clone());
                    next
                })
            })
            .collect();
        let k = 1e-3; // millimetres
        self.buf.clear();
        for i in 0..n * markers.frames {
            let (position, residual, mask) = match (markers.positions_m[i], markers.kinds[i]) {
                (Some(p), SampleKind::Filled) => (Some(p), 0.0, 0),
                (
                    Some(p),
                    SampleKind::Measured {
                        residual_m,
                        camera_mask,
                    },
                ) => (Some(p), (residual_m / k).max(STREAM_SCALE), camera_mask),
                _ => (None, -1.0, 0),
            };
            let position = position.map(|p| self.up.file_from_world(p) / k);
            encode_sample(&mut self.buf, position, residual, mask, STREAM_SCALE);
        }
        std::io::Write::write_all(&mut self.spool, &self.buf)
            .map_err(|e| IoError::os(&self.spool_path, e))?;
        self.frames += markers.frames;
        self.runs.push((markers.frames, columns));
        Ok(())
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The labels so far.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// Writes the file (header, parameters, frames); the spool is removed (as it is when
    /// the writer is dropped unfinished, leaving nothing at the output's name).
    pub fn finish(mut self) -> Result<(), IoError> {
        self.write_out()
    }

    fn write_out(&mut self) -> Result<(), IoError> {
        use std::io::{Read as _, Write as _};
        self.spool
            .flush()
            .map_err(|e| IoError::os(&self.spool_path, e))?;
        let mut file = C3dFile::from_markers(
            &C3dMarkers::new(self.labels.clone(), 0, self.rate_hz),
            self.up,
        )?;
        file.points.frames = self.frames;
        file.points.first_frame = self.first_frame;
        file.points.scale = STREAM_SCALE;
        let head = head_bytes(&file)?;
        let mut spool = std::io::BufReader::new(
            std::fs::File::open(&self.spool_path).map_err(|e| IoError::os(&self.spool_path, e))?,
        );
        let width = self.labels.len();
        let mut missing = Vec::with_capacity(16);
        encode_sample(&mut missing, None, -1.0, 0, STREAM_SCALE);
        let runs = std::mem::take(&mut self.runs);
        let spool_path = self.spool_path.clone();
        let spool_error = move |e: std::io::Error| {
            std::io::Error::new(e.kind(), format!("{}: {e}", spool_path.display()))
        };
        write_atomic(&self.path, |w| {
            w.write_all(&head)?;
            let mut written = head.len();
            let mut frame = vec![0u8; width * 16];
            let mut run_frame = Vec::new();
            for (frames, columns) in &runs {
                run_frame.resize(columns.len() * 16, 0);
                for _ in 0..*frames {
                    spool.read_exact(&mut run_frame).map_err(&spool_error)?;
                    for c in 0..width {
                        frame[c * 16..c * 16 + 16].copy_from_slice(&missing);
                    }
                    for (k, &c) in columns.iter().enumerate() {
                        frame[c * 16..c * 16 + 16].copy_from_slice(&run_frame[k * 16..k * 16 + 16]);
                    }
                    if width > 0 {
                        w.write_all(&frame)?;
                        written += frame.len();
                    }
                }
            }
            let pad = written.div_ceil(BLOCK) * BLOCK - written;
            w.write_all(&vec![0u8; pad])
        })
    }
}

/// Writes `file` atomically (see [`to_bytes`]).
pub fn write_c3d(path: &Path, file: &C3dFile) -> Result<(), IoError> {
    let bytes = to_bytes(file)?;
    write_atomic(path, |w| std::io::Write::write_all(w, &bytes))
}

/// The per-sample figures of a file's points that [`summary`] prints, gathered frame by
/// frame in O(points) memory: sample counts, residual-0 counts and the duplicate columns
/// of [`duplicate_columns`] (found by refining classes of columns equal in every frame
/// so far, rather than by hashing whole columns).
#[derive(Debug, Clone)]
pub struct PointTally {
    points: usize,
    samples: usize,
    present: usize,
    /// Present samples with residual 0.
    zero_residual: usize,
    sign_bit_missing: usize,
    any_present: Vec<bool>,
    /// Named columns equal in every frame so far, ascending; singletons are dropped.
    classes: Vec<Vec<usize>>,
}

impl PointTally {
    /// An empty tally for points labelled `labels`.
    pub fn new(labels: &[String]) -> Self {
        let named: Vec<usize> = labels
            .iter()
            .enumerate()
            .filter(|(_, l)| !l.is_empty() && !is_unnamed(l))
            .map(|(i, _)| i)
            .collect();
        Self {
            points: labels.len(),
            samples: 0,
            present: 0,
            zero_residual: 0,
            sign_bit_missing: 0,
            any_present: vec![false; labels.len()],
            classes: if labels.len() >= 2 && named.len() >= 2 {
                vec![named]
            } else {
                Vec::new()
            },
        }
    }

    /// Adds the frames of `run` (consecutive, after those added before).
    pub fn push(&mut self, run: &C3dFrames) {
        self.add(&run.positions, &run.residuals, run.sign_bit_missing);
    }

    fn add(&mut self, positions: &[Option<DVec3>], residuals: &[f64], sign_bit_missing: usize) {
        self.sign_bit_missing += sign_bit_missing;
        self.samples += positions.len();
        for (i, (p, &r)) in positions.iter().zip(residuals).enumerate() {
            if p.is_some() {
                self.present += 1;
                if r == 0.0 {
                    self.zero_residual += 1;
                }
                if let Some(seen) = self.any_present.get_mut(i % self.points.max(1)) {
                    *seen = true;
                }
            }
        }
        if self.classes.is_empty() || self.points == 0 {
            return;
        }
        // +0.0 for −0.0: columns are compared with `==`, which equates them (positions
        // are never NaN: a non-finite sample reads as missing).
        let key = |p: &Option<DVec3>| p.map(|v| v.to_array().map(|x| (x + 0.0).to_bits()));
        for row in positions.chunks_exact(self.points) {
            let mut refined = Vec::with_capacity(self.classes.len());
            for class in self.classes.drain(..) {
                let first = key(&row[class[0]]);
                if class.iter().all(|&c| key(&row[c]) == first) {
                    refined.push(class);
                    continue;
                }
                let mut keyed: Vec<_> = class.iter().map(|&c| (key(&row[c]), c)).collect();
                // Stable: each part keeps its columns ascending.
                keyed.sort_by_key(|a| a.0);
                for part in keyed.chunk_by(|a, b| a.0 == b.0) {
                    if part.len() > 1 {
                        refined.push(part.iter().map(|&(_, c)| c).collect());
                    }
                }
            }
            self.classes = refined;
            if self.classes.is_empty() {
                break;
            }
        }
    }

    /// The duplicate columns so far, as [`duplicate_columns`] gives them: `(kept,
    /// dropped)`, in the order of the dropped column.
    pub fn duplicates(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for class in &self.classes {
            let mut present = class.iter().filter(|&&c| self.any_present[c]);
            if let Some(&kept) = present.next() {
                out.extend(present.map(|&c| (kept, c)));
            }
        }
        out.sort_by_key(|&(_, dropped)| dropped);
        out
    }
}

/// A one-line-per-field summary of a file (for `capture-solver c3d info`).
pub fn summary(file: &C3dFile) -> String {
    let p = &file.points;
    let mut tally = PointTally::new(&p.labels);
    tally.add(&p.positions, &p.residuals, p.sign_bit_missing);
    summary_text(file, &tally)
}

/// [`summary`] of the file `reader` reads, from its head and its frames streamed in runs
/// (memory: the head and one run); reads every frame that is left.
pub fn summary_streamed<R: std::io::Read + std::io::Seek>(
    reader: &mut C3dReader<R>,
) -> Result<String, IoError> {
    reader.skip_rotations();
    let mut tally = PointTally::new(&reader.metadata().points.labels);
    let mut run = C3dFrames::default();
    while reader.read_block(&mut run)? > 0 {
        tally.push(&run);
    }
    Ok(summary_text(reader.metadata(), &tally))
}

/// The summary of `file`'s head (its sample arrays are not read) and `tally`.
fn summary_text(file: &C3dFile, tally: &PointTally) -> String {
    let p = &file.points;
    let present = tally.present;
    let mut s = String::new();
    let _ = writeln!(s, "processor      {:?}", file.header.processor);
    let _ = writeln!(
        s,
        "point data     {}",
        if file.header.integer_points {
            "16-bit integer"
        } else {
            "float"
        }
    );
    let _ = writeln!(s, "points         {}", p.labels.len());
    let _ = writeln!(s, "frames         {} (first {})", p.frames, p.first_frame);
    let _ = writeln!(s, "rate           {} Hz", p.rate_hz);
    let _ = writeln!(s, "units          {}", p.units);
    let _ = writeln!(s, "present        {present} of {} samples", tally.samples);
    if tally.sign_bit_missing > 0 {
        let _ = writeln!(
            s,
            "missing word   {} float samples with a residual word ≥ 32768 (int16 sign bit \
             set): read as missing",
            tally.sign_bit_missing
        );
    }
    let filled = tally.zero_residual;
    let _ = if present == 0 {
        writeln!(s, "residuals      no present sample")
    } else if filled == present {
        writeln!(
            s,
            "residuals      none stored (every sample residual 0): read as measured, \
             provenance unknown"
        )
    } else {
        writeln!(
            s,
            "residuals      stored; {filled} samples with residual 0 read as filled"
        )
    };
    let dups = tally.duplicates();
    let _ = if file.duplicates_merged() {
        let merged = file
            .parameters
            .get(TAKE_GROUP, "MERGED_COLUMNS")
            .map(Parameter::as_strings)
            .unwrap_or_default();
        writeln!(
            s,
            "duplicates     merged when the take was loaded ({}{}); identical columns left \
             ({}) are the stages' own",
            file.parameters
                .number(TAKE_GROUP, "DUPLICATES_MERGED")
                .unwrap_or(0.0),
            if merged.is_empty() {
                String::new()
            } else {
                format!(": {}", merged.join(", "))
            },
            dups.len()
        )
    } else if dups.is_empty() {
        writeln!(s, "duplicates     none")
    } else {
        writeln!(
            s,
            "duplicates     {} columns identical to an earlier one in every frame, merged \
             when a take is loaded: {}",
            dups.len(),
            describe_duplicates(&duplicate_names(&p.labels, &dups))
        )
    };
    let _ = writeln!(
        s,
        "analog         {} channels × {} samples per frame",
        file.analog.channels, file.analog.samples_per_frame
    );
    let names: Vec<&str> = file
        .parameters
        .groups
        .iter()
        .map(|g| g.name.as_str())
        .collect();
    let _ = writeln!(s, "groups         {}", names.join(" "));
    s
}

/// The points of `file` as JSON (the layout `capture-solver c3d dump` writes and the
/// harness compares with ezc3d): `labels`, `rate_hz`, `first_frame`, `frames`, `units`,
/// frame-major `positions` (`[x, y, z]` in file units, `null` when missing), `residuals`
/// (−1 when missing) and `camera_masks` (bits 0–6), plus the processor, the point format,
/// the analog shape, every group with its parameter names, and the counts of samples read
/// as missing for a non-finite coordinate (`non_finite_samples`) or a float word with the
/// int16 sign bit set (`sign_bit_missing_samples`).
pub fn dump_json(file: &C3dFile) -> serde_json::Value {
    let p = &file.points;
    let positions: Vec<serde_json::Value> = p
        .positions
        .iter()
        .map(|x| match x {
            Some(v) => serde_json::json!([v.x, v.y, v.z]),
            None => serde_json::Value::Null,
        })
        .collect();
    let groups: serde_json::Map<String, serde_json::Value> = file
        .parameters
        .groups
        .iter()
        .map(|g| {
            let names: Vec<&str> = g.params.iter().map(|q| q.name.as_str()).collect();
            (g.name.clone(), serde_json::json!(names))
        })
        .collect();
    serde_json::json!({
        "processor": file.header.processor,
        "integer_points": file.header.integer_points,
        "labels": p.labels,
        "rate_hz": p.rate_hz,
        "first_frame": p.first_frame,
        "frames": p.frames,
        "units": p.units,
        "scale": p.scale,
        "non_finite_samples": p.non_finite_offsets.len(),
        "sign_bit_missing_samples": p.sign_bit_missing,
        "data_end": p.data_end,
        "positions": positions,
        "residuals": p.residuals,
        "camera_masks": p.camera_masks,
        "analog_channels": file.analog.channels,
        "analog_samples_per_frame": file.analog.samples_per_frame,
        "groups": groups,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::take::Provenance;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn shared_samples() -> std::path::PathBuf {
        crate::test_support::shared_data("c3d-samples")
    }

    /// A file with every feature: missing, filled and measured samples, analog data, an
    /// unknown group with every parameter type, header events.
    fn synthetic(frames: usize, points: usize, seed: u64) -> C3dFile {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let labels: Vec<String> = (0..points).map(|i| format!("M{i:03}")).collect();
        let mut pts = PointData::new(labels, frames, 120.0);
        pts.scale = 0.25;
        for i in 0..frames * points {
            match rng.gen_range(0..10) {
                0 => pts.camera_masks[i] = rng.gen_range(0..128),
                1 => {
                    pts.positions[i] = Some(DVec3::new(1.5, -2.25, 1000.0));
                    pts.residuals[i] = 0.0;
                }
                _ => {
                    let c = |rng: &mut ChaCha8Rng| f64::from(rng.gen_range(-3000.0f32..3000.0));
                    pts.positions[i] = Some(DVec3::new(c(&mut rng), c(&mut rng), c(&mut rng)));
                    pts.residuals[i] = f64::from(rng.gen_range(1u8..=255)) * 0.25;
                    pts.camera_masks[i] = rng.gen_range(0..128);
                }
            }
        }
        let mut f = C3dFile::new(pts);
        f.analog = AnalogData {
            channels: 3,
            samples_per_frame: 2,
            values: (0..frames * 6).map(|k| k as f32 * 0.5 - 7.0).collect(),
        };
        f.header.max_interpolation_gap = 7;
        f.header.events = vec![HeaderEvent {
            time_secs: 0.5,
            display: true,
            label: "HS".to_owned(),
        }];
        let vendor = f.parameters.group_mut("VENDOR_X");
        vendor.description = "an unknown group".to_owned();
        vendor.locked = true;
        vendor.set(Parameter::string("NAME", "rig 7"));
        vendor.set(Parameter::new(
            "BYTES",
            vec![3],
            ParamValue::Byte(vec![1, 2, 255]),
        ));
        vendor.set(Parameter::new(
            "MATRIX",
            vec![2, 2],
            ParamValue::Float(vec![1.0, -2.5, 3.25, 1e-7]),
        ));
        vendor.set(Parameter::new(
            "INTS",
            vec![4],
            ParamValue::Int16(vec![-32768, -1, 0, 32767]),
        ));
        let mut locked = Parameter::int16("LOCKED", 5);
        locked.locked = true;
        locked.description = "locked parameter".to_owned();
        vendor.params.push(locked);
        f
    }

    /// `f` as the reader returns it: the derived parameters synced, bookkeeping fields set.
    fn reread(f: &C3dFile) -> C3dFile {
        let bytes = to_bytes(f).unwrap();
        parse_c3d(&bytes, "test").unwrap()
    }

    fn assert_same_content(a: &C3dFile, b: &C3dFile) {
        assert_eq!(a.points.labels, b.points.labels);
        assert_eq!(a.points.descriptions, b.points.descriptions);
        assert_eq!(a.points.frames, b.points.frames);
        assert_eq!(a.points.first_frame, b.points.first_frame);
        assert_eq!(a.points.rate_hz, b.points.rate_hz);
        assert_eq!(a.points.scale, b.points.scale);
        assert_eq!(a.points.positions, b.points.positions);
        assert_eq!(a.points.residuals, b.points.residuals);
        assert_eq!(a.points.camera_masks, b.points.camera_masks);
        assert_eq!(a.analog, b.analog);
        assert_eq!(a.header.events, b.header.events);
        assert_eq!(
            a.header.max_interpolation_gap,
            b.header.max_interpolation_gap
        );
    }

    #[test]
    fn round_trip_keeps_every_sample_and_parameter() {
        let f = synthetic(50, 7, 1);
        let back = reread(&f);
        assert_same_content(&f, &back);
        let vendor = back.parameters.group("VENDOR_X").unwrap();
        assert_eq!(vendor, f.parameters.group("VENDOR_X").unwrap());
        // A second pass is byte-identical: the written parameters are a fixed point.
        assert_eq!(to_bytes(&back).unwrap(), to_bytes(&reread(&back)).unwrap());
        assert_eq!(reread(&back).parameters, back.parameters);
    }

    /// `f` with two bodies whose poses are f32-exact, the second untracked every 3rd frame.
    fn with_rotations(mut f: C3dFile, seed: u64) -> C3dFile {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let frames = f.points.frames;
        let mut rot = RotationData::new(vec!["wand".into(), "sword".into()], frames);
        rot.descriptions[1] = "a prop".into();
        let q = |rng: &mut ChaCha8Rng| f64::from(rng.gen_range(-1000i32..1000)) / 1024.0;
        for frame in 0..frames {
            for body in 0..2 {
                if body == 1 && frame % 3 == 0 {
                    continue;
                }
                let rows = [0; 3].map(|_| [0; 3].map(|_| q(&mut rng)));
                let t = [0; 3].map(|_| q(&mut rng) * 1000.0);
                rot.set(
                    frame,
                    body,
                    rows,
                    t,
                    f64::from(rng.gen_range(0..100u8)) / 8.0,
                );
            }
        }
        f.rotations = rot;
        f
    }

    #[test]
    fn rotations_round_trip_after_the_point_data_as_ezc3d_lays_them_out() {
        let f = with_rotations(synthetic(40, 5, 3), 4);
        let bytes = to_bytes(&f).unwrap();
        let back = parse_c3d(&bytes, "test").unwrap();
        assert_same_content(&f, &back);
        assert_eq!(back.rotations, f.rotations);
        assert_eq!(back.rotations.matrices.iter().flatten().count(), 40 + 26);
        // The section starts at ROTATION:DATA_START, after the point data, and holds
        // the matrix column-major then the reliability; an untracked body is NaN, −1.
        let block = back.parameters.number("ROTATION", "DATA_START").unwrap() as usize;
        let data_block = back.parameters.number("POINT", "DATA_START").unwrap() as usize;
        // 40 frames of 5 points and 3 analog channels × 2 samples.
        assert_eq!(data_section_bytes(&f), 40 * (5 * 16 + 6 * 4));
        assert_eq!(
            block,
            data_block + (40 * (5 * 16 + 6 * 4usize)).div_ceil(BLOCK)
        );
        assert_eq!(back.parameters.number("ROTATION", "USED"), Some(2.0));
        assert_eq!(back.parameters.number("ROTATION", "RATIO"), Some(1.0));
        assert_eq!(back.parameters.number("ROTATION", "RATE"), Some(120.0));
        let at = (block - 1) * BLOCK;
        let float =
            |k: usize| f32::from_le_bytes(bytes[at + 4 * k..at + 4 * k + 4].try_into().unwrap());
        let m = f.rotations.matrices[0].unwrap();
        for (k, &x) in m.iter().enumerate() {
            assert_eq!(f64::from(float(k)), x, "float {k}");
        }
        assert_eq!(
            [float(3), float(7), float(11), float(15)],
            [0.0, 0.0, 0.0, 1.0]
        );
        assert_eq!(f64::from(float(16)), f.rotations.reliabilities[0]);
        // Frame 0, body 1: untracked.
        assert!((17..33).all(|k| float(k).is_nan()));
        assert_eq!(float(33), -1.0);
        assert_eq!(
            bytes.len(),
            (block - 1) * BLOCK + (40 * 2 * 68usize).div_ceil(BLOCK) * BLOCK
        );
        // A second pass is byte-identical.
        assert_eq!(to_bytes(&back).unwrap(), bytes);
        assert!(rotations_fit(&f).unwrap());
    }

    #[test]
    fn rows_given_to_set_are_stored_column_major() {
        let mut rot = RotationData::new(vec!["p".into()], 1);
        rot.set(
            0,
            0,
            [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]],
            [10.0, 11.0, 12.0],
            0.5,
        );
        let m = rot.matrices[0].unwrap();
        assert_eq!(
            m,
            [1.0, 4.0, 7.0, 0.0, 2.0, 5.0, 8.0, 0.0, 3.0, 6.0, 9.0, 0.0, 10.0, 11.0, 12.0, 1.0]
        );
    }

    #[test]
    fn a_truncated_or_unpointed_rotation_section_is_an_error_naming_the_parameter() {
        let f = with_rotations(synthetic(10, 3, 5), 6);
        let bytes = to_bytes(&f).unwrap();
        let short = &bytes[..bytes.len() - BLOCK];
        let e = parse_c3d(short, "t.c3d").unwrap_err().to_string();
        assert!(
            e.contains("ROTATION:DATA_START") && e.contains("t.c3d"),
            "{e}"
        );
        // ROTATION:DATA_START renamed away (the ROTATION group is written after POINT).
        let mut unpointed = bytes.clone();
        let at = unpointed
            .windows(10)
            .rposition(|w| w == b"DATA_START")
            .unwrap();
        unpointed[at + 9] = b'X';
        let e = parse_c3d(&unpointed, "t.c3d").unwrap_err().to_string();
        assert!(e.contains("ROTATION:DATA_START"), "{e}");
    }

    #[test]
    fn analogs_and_rotations_follow_the_points_frames_or_are_named_when_dropped() {
        // Read back, the file's parameters hold the ROTATION group.
        let mut f = reread(&with_rotations(synthetic(10, 3, 7), 8));
        f.parameters
            .group_mut("FORCE_PLATFORM")
            .set(Parameter::int16("USED", 2));
        let (analog, rotations) = (f.analog.clone(), f.rotations.clone());
        let m = f.markers(UpAxis::Z).unwrap();
        assert!(f.set_markers(&m, UpAxis::Z).unwrap().is_empty());
        assert_eq!(
            (&f.analog, &f.rotations),
            (&analog, &rotations),
            "same frames"
        );
        // Frames 3..7 of the file (numbered from its first frame): sliced to them.
        let mut part = C3dMarkers::new(m.labels.clone(), 4, m.rate_hz);
        part.first_frame = m.first_frame + 3;
        assert!(f.set_markers(&part, UpAxis::Z).unwrap().is_empty());
        assert_eq!(f.analog.values, analog.values[3 * 6..7 * 6]);
        assert_eq!(f.rotations.frames, 4);
        assert_eq!(f.rotations.matrices, rotations.matrices[3 * 2..7 * 2]);
        assert_eq!(f.rotations.reliabilities, rotations.reliabilities[6..14]);
        let back = reread(&f);
        assert_eq!(back.analog, f.analog);
        assert_eq!(back.rotations, f.rotations);
        // Frames that are not the file's (past its end, or at another rate): dropped and
        // named.
        for (first, rate) in [
            (m.first_frame + 2, m.rate_hz),
            (m.first_frame, 2.0 * m.rate_hz),
        ] {
            let mut g = f.clone();
            let mut other = C3dMarkers::new(m.labels.clone(), 3, rate);
            other.first_frame = first;
            let dropped = g.set_markers(&other, UpAxis::Z).unwrap();
            let whats: Vec<&str> = dropped.iter().map(|d| d.what.as_str()).collect();
            assert_eq!(
                whats,
                [
                    "3 analog channels × 4 frames (ANALOG, 2 samples per frame; the signals \
                     of FORCE_PLATFORM's 2 force plates)",
                    "2 rotations × 4 frames (ROTATION)"
                ]
            );
            assert!(
                dropped[0].why.contains("are not frames of the input's"),
                "{dropped:?}"
            );
            assert!(g.rotations.is_empty() && g.analog.channels == 0);
            // The stale group is not left pointing at a section that is not written.
            let back = reread(&g);
            assert_eq!(back.parameters.number("ROTATION", "USED"), Some(0.0));
            assert!(back.rotations.is_empty());
        }
    }

    #[test]
    fn rotations_past_the_last_nameable_block_are_dropped_and_named() {
        let mut f = with_rotations(synthetic(10, 3, 9), 10);
        assert_eq!(drop_rotations_that_do_not_fit(&mut f).unwrap(), None);
        // The point data would end past block 65 535 (only the frame count matters here).
        f.points.frames = 1_000_000;
        let d = drop_rotations_that_do_not_fit(&mut f).unwrap().unwrap();
        assert_eq!(d.what, "2 rotations × 10 frames (ROTATION)");
        assert!(d.why.contains("65535"), "{d:?}");
        assert!(f.rotations.is_empty());
        assert_eq!(
            d.warning(Path::new("in.c3d"), Path::new("out.c3d")),
            format!(
                "warning: in.c3d: {} not carried into out.c3d: {}",
                d.what, d.why
            )
        );
    }

    #[test]
    fn a_points_only_output_names_every_other_section() {
        let mut f = with_rotations(synthetic(10, 3, 11), 12);
        f.parameters
            .group_mut("FORCE_PLATFORM")
            .set(Parameter::int16("USED", 1));
        f.parameters
            .group_mut("EVENT")
            .set(Parameter::int16("USED", 3));
        f.parameters.group_mut("BAD\u{1b}NAME");
        let whats: Vec<String> = beyond_points(&f, "points only")
            .into_iter()
            .map(|d| d.what)
            .collect();
        assert_eq!(
            whats,
            [
                "3 analog channels × 10 frames (ANALOG, 2 samples per frame; the signals of \
                 FORCE_PLATFORM's 1 force plate)",
                "2 rotations × 10 frames (ROTATION)",
                "1 header event and 3 EVENT group events",
                "1 force plate (FORCE_PLATFORM)",
                "2 parameter groups (\"VENDOR_X\", \"BAD\\u{1b}NAME\")",
            ]
        );
        assert!(beyond_points(&C3dFile::new(PointData::new(Vec::new(), 0, 1.0)), "x").is_empty());
    }

    #[test]
    fn round_trip_more_than_65535_frames() {
        let frames = 70_000;
        let f = synthetic(frames, 1, 2);
        let bytes = to_bytes(&f).unwrap();
        // header frame range saturates; TRIAL fields carry the rest
        assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), 65535);
        let back = parse_c3d(&bytes, "long").unwrap();
        assert_eq!(back.points.frames, frames);
        assert_same_content(&f, &back);
        let end = back.parameters.get("TRIAL", "ACTUAL_END_FIELD").unwrap();
        assert_eq!(
            end.value,
            ParamValue::Int16(vec![(0x0001_1170 & 0xffff) as i16, 1])
        );
    }

    #[test]
    fn round_trip_more_than_255_labels() {
        let f = synthetic(3, 600, 3);
        let back = reread(&f);
        assert_same_content(&f, &back);
        let p = &back.parameters;
        assert_eq!(p.get("POINT", "LABELS").unwrap().dims, vec![4, 255]);
        assert_eq!(p.get("POINT", "LABELS2").unwrap().dims, vec![4, 255]);
        assert_eq!(p.get("POINT", "LABELS3").unwrap().dims, vec![4, 90]);
        assert!(p.get("POINT", "LABELS4").is_none());
        // fewer labels later: the stale LABELS2/3 go
        let mut g = back.clone();
        g.set_markers(&g.markers(UpAxis::Z).unwrap().subset(10), UpAxis::Z)
            .unwrap();
        let h = reread(&g);
        assert_eq!(h.points.labels.len(), 10);
        assert!(h.parameters.get("POINT", "LABELS2").is_none());
    }

    impl C3dMarkers {
        /// The first `n` markers.
        fn subset(&self, n: usize) -> Self {
            let mut m = Self::new(self.labels[..n].to_vec(), self.frames, self.rate_hz);
            for f in 0..self.frames {
                for k in 0..n {
                    let i = self.index(f, k).unwrap();
                    let j = m.index(f, k).unwrap();
                    m.positions_m[j] = self.positions_m[i];
                    m.kinds[j] = self.kinds[i];
                }
            }
            m
        }
    }

    #[test]
    fn intel_dec_and_mips_files_read_the_same_points() {
        let dir = shared_samples().join("sample_02");
        for kind in ["int", "real"] {
            let read = |p: &str| read_c3d(&dir.join(format!("{p}_{kind}.c3d"))).unwrap();
            let (pc, dec, sgi) = (read("pc"), read("dec"), read("sgi"));
            assert_eq!(pc.header.processor, Processor::Intel);
            assert_eq!(dec.header.processor, Processor::Dec);
            assert_eq!(sgi.header.processor, Processor::Mips);
            for other in [&dec, &sgi] {
                assert_eq!(other.points.labels, pc.points.labels);
                if kind == "int" && other.header.processor == Processor::Dec {
                    // dec_int.c3d differs from pc_int.c3d by one quantum in a few samples
                    // (as stored; ezc3d reads the same): compare to one quantum
                    let q = pc.points.scale;
                    for (a, b) in other.points.positions.iter().zip(&pc.points.positions) {
                        assert_eq!(a.is_some(), b.is_some());
                        if let (Some(a), Some(b)) = (a, b) {
                            assert!((*a - *b).abs().max_element() <= q * 1.000_001);
                        }
                    }
                    // … and in a few residual words
                    let same = other
                        .points
                        .camera_masks
                        .iter()
                        .zip(&pc.points.camera_masks)
                        .filter(|(a, b)| a == b)
                        .count();
                    assert!(same * 100 >= pc.points.camera_masks.len() * 95, "{same}");
                } else {
                    assert_eq!(other.points.positions, pc.points.positions, "{kind}");
                    assert_eq!(other.points.residuals, pc.points.residuals);
                    assert_eq!(other.points.camera_masks, pc.points.camera_masks);
                }
                assert_eq!(other.analog, pc.analog);
                // every parameter of every group, unknown FPLOC included
                assert_eq!(other.parameters.groups.len(), pc.parameters.groups.len());
                for g in &pc.parameters.groups {
                    let og = other.parameters.group(&g.name).unwrap();
                    for p in &g.params {
                        // values and dimensions (the writers' descriptions differ)
                        let q = og.param(&p.name).map(|q| (&q.dims, &q.value));
                        assert_eq!(q, Some((&p.dims, &p.value)), "{}:{}", g.name, p.name);
                    }
                }
            }
        }
        // integer and float files hold the same capture, to the integer quantisation
        let int = read_c3d(&dir.join("pc_int.c3d")).unwrap();
        let real = read_c3d(&dir.join("pc_real.c3d")).unwrap();
        for (a, b) in int.points.positions.iter().zip(&real.points.positions) {
            assert_eq!(a.is_some(), b.is_some());
            if let (Some(a), Some(b)) = (a, b) {
                assert!(
                    (*a - *b).abs().max_element() <= int.points.scale,
                    "{a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn dec_float_decodes_known_values() {
        // VAX F 1.0: sign 0, exponent 129, fraction 0 → word 0x4080, low word 0
        assert_eq!(decode_f32(Processor::Dec, [0x80, 0x40, 0, 0]), 1.0);
        assert_eq!(decode_f32(Processor::Dec, [0x80, 0xc0, 0, 0]), -1.0);
        assert_eq!(decode_f32(Processor::Dec, [0, 0, 0, 0]), 0.0);
        assert_eq!(decode_f32(Processor::Mips, 2.5f32.to_be_bytes()), 2.5);
    }

    #[test]
    fn unknown_groups_of_a_real_file_survive_a_round_trip() {
        let f = read_c3d(&shared_samples().join("sample_02/dec_real.c3d")).unwrap();
        assert!(f.parameters.group("FPLOC").is_some());
        let back = reread(&f);
        for g in &f.parameters.groups {
            let bg = back.parameters.group(&g.name).unwrap();
            assert_eq!((&bg.description, bg.locked), (&g.description, g.locked));
            for p in &g.params {
                let derived = g.name == "POINT" || (g.name == "ANALOG" && p.name == "RATE");
                if !derived {
                    assert_eq!(bg.param(&p.name), Some(p), "{}:{}", g.name, p.name);
                }
            }
        }
        assert_eq!(back.points.positions, f.points.positions);
    }

    #[test]
    fn every_truncation_is_an_error_naming_a_byte_offset() {
        let bytes = to_bytes(&synthetic(4, 3, 4)).unwrap();
        let full = parse_c3d(&bytes, "full").unwrap();
        let data_end = full.points.data_end;
        for n in 0..data_end {
            let msg = match parse_c3d(&bytes[..n], "cut") {
                Err(e) => e.to_string(),
                Ok(_) => panic!("a file cut to {n} of {data_end} bytes was accepted"),
            };
            assert!(msg.contains("byte "), "{msg}");
        }
    }

    #[test]
    fn random_mutations_never_panic() {
        let base = to_bytes(&synthetic(6, 4, 5)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let (mut ok, mut err) = (0, 0);
        for _ in 0..3000 {
            let mut b = base.clone();
            for _ in 0..rng.gen_range(1..8) {
                let i = if rng.gen_bool(0.7) {
                    rng.gen_range(0..BLOCK * 3) // header and parameters
                } else {
                    rng.gen_range(0..b.len())
                };
                b[i] = rng.gen();
            }
            match parse_c3d(&b, "mutant") {
                Ok(f) => {
                    ok += 1;
                    // whatever was read can be written (or is refused with an error)
                    let _ = to_bytes(&f);
                }
                Err(e) => {
                    err += 1;
                    assert!(e.to_string().contains("byte "), "{e}");
                }
            }
        }
        assert!(ok > 0 && err > 0, "ok {ok}, err {err}");
    }

    fn param_record_offset(bytes: &[u8], name: &str) -> usize {
        let needle = name.as_bytes();
        bytes
            .windows(needle.len())
            .position(|w| w == needle)
            .unwrap()
    }

    #[test]
    fn corrupt_files_give_errors_with_offsets() {
        let good = to_bytes(&synthetic(4, 3, 7)).unwrap();
        let check = |b: &[u8], want: &str| {
            let e = parse_c3d(b, "bad").unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("byte "), "{e}");
        };
        // wrong block counts: data start past the end of the file
        let mut b = good.clone();
        b[16..18].copy_from_slice(&200u16.to_le_bytes());
        check(&b, "data section truncated");
        // more frames than the data section holds
        let mut b = good.clone();
        b[8..10].copy_from_slice(&500u16.to_le_bytes());
        check(&b, "data section truncated");
        // parameter block pointer past the end
        let mut b = good.clone();
        b[0] = 250;
        check(&b, "processor type");
        // bad key and processor
        let mut b = good.clone();
        b[1] = 0x51;
        check(&b, "header key");
        let mut b = good.clone();
        b[BLOCK + 3] = 90;
        check(&b, "is 90, not a C3D processor type");
        // A processor byte of 255 is reported as what it is: a bad parameter-block pointer.
        let mut b = good.clone();
        b[BLOCK + 3] = 255;
        check(&b, "byte 515 is 255, not a C3D processor type");
        check(&b, "that pointer is bad");
        // A parameter name of control characters is quoted short and escaped.
        let long: String = "\u{0}\u{1}\n".repeat(100);
        let shown = excerpt(&long);
        assert!(shown.chars().count() <= EXCERPT_CHARS, "{shown}");
        assert!(
            shown.starts_with("\"\\0\\u{1}\\n") && !shown.contains('\n'),
            "{shown}"
        );
        // a parameter record pointing backwards
        let mut b = good.clone();
        let at = param_record_offset(&b, "VENDOR_X") + 8;
        b[at..at + 2].copy_from_slice(&(-6i16).to_le_bytes());
        check(&b, "points backwards");
        // dimensions whose product overflows (found by the fuzzer)
        let mut b = good.clone();
        let at = param_record_offset(&b, "BYTES") + 5 + 3;
        b[at] = 20;
        b[at + 1..at + 21].fill(255);
        check(&b, "overflow");
        // an unknown data type
        let mut b = good.clone();
        let at = param_record_offset(&b, "BYTES") + 5 + 2;
        b[at] = 3;
        check(&b, "data type 3");
    }

    #[test]
    fn the_shared_bad_parameter_section_is_an_error_at_its_offset() {
        let e = read_c3d(&shared_samples().join("sample_18/bad_parameter_section.c3d"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("byte 5782") && e.contains("points backwards"),
            "{e}"
        );
    }

    #[test]
    fn nan_coordinates_of_a_present_sample_read_as_missing_with_offset() {
        let mut f = synthetic(2, 2, 8);
        f.points.positions[1] = Some(DVec3::new(1.0, 2.0, 3.0));
        f.points.residuals[1] = 1.0;
        let mut b = to_bytes(&f).unwrap();
        let start = (usize::from(b[16]) - 1) * BLOCK;
        let at = start + 16; // point 1, x
        b[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let g = parse_c3d(&b, "nan").unwrap();
        assert_eq!(g.points.positions[1], None);
        assert_eq!(g.points.residuals[1], -1.0);
        assert_eq!(g.points.non_finite_offsets, vec![at]);
        // and the writer refuses non-finite positions
        f.points.positions[0] = Some(DVec3::new(f64::NAN, 0.0, 0.0));
        assert!(to_bytes(&f)
            .unwrap_err()
            .to_string()
            .contains("not a finite"));
    }

    #[test]
    fn markers_are_metres_in_our_world_with_provenance() {
        let mut pts = PointData::new(vec!["A".into(), "B".into()], 3, 100.0);
        pts.units = "mm".into();
        pts.positions[0] = Some(DVec3::new(1000.0, 2000.0, 3000.0));
        pts.residuals[0] = 0.5;
        pts.camera_masks[0] = 0b101;
        pts.positions[1] = Some(DVec3::new(10.0, 0.0, 0.0));
        pts.residuals[1] = 0.0;
        let f = C3dFile::new(pts);
        let m = f.markers(UpAxis::Z).unwrap();
        assert_eq!(m.position(0, 0), Some(DVec3::new(1.0, 2.0, 3.0)));
        assert_eq!(
            m.kinds[0],
            SampleKind::Measured {
                residual_m: 0.0005,
                camera_mask: 0b101
            }
        );
        assert_eq!(m.kinds[1], SampleKind::Filled);
        assert_eq!(m.kinds[2], SampleKind::Missing);
        let y = f.markers(UpAxis::Y).unwrap();
        assert_eq!(
            y.position(0, 0),
            Some(vec_zup_from_yup(DVec3::new(1.0, 2.0, 3.0)))
        );
        // back to C3D: filled stays residual 0 / mask 0; a measured sample keeps a
        // non-zero residual even when it would round to 0
        let mut m2 = m.clone();
        m2.set(
            2,
            1,
            DVec3::new(0.0, 0.0, 1.0),
            SampleKind::Measured {
                residual_m: 0.0,
                camera_mask: 3,
            },
        );
        let mut g = f.clone();
        g.set_markers(&m2, UpAxis::Z).unwrap();
        let back = reread(&g).markers(UpAxis::Z).unwrap();
        // the residual unit (POINT:SCALE) is stored as a float
        let SampleKind::Measured {
            residual_m,
            camera_mask,
        } = back.kinds[0]
        else {
            panic!("{:?}", back.kinds[0]);
        };
        assert!((residual_m - 0.0005).abs() < 1e-10 && camera_mask == 0b101);
        assert_eq!(back.kinds[1], SampleKind::Filled);
        assert!(matches!(
            back.kinds[5],
            SampleKind::Measured { camera_mask: 3, .. }
        ));
        assert!((back.position(0, 0).unwrap() - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-9);
    }

    /// Every `.c3d` under the shared samples, as paths relative to it, sorted.
    fn sample_files() -> Vec<String> {
        let root = shared_samples();
        let mut out = Vec::new();
        let mut stack = vec![root.clone()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap().flatten() {
                let p = e.path();
                if p.is_dir() {
                    stack.push(p);
                } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("c3d")) {
                    let rel = p.strip_prefix(&root).unwrap();
                    out.push(rel.to_string_lossy().into_owned());
                }
            }
        }
        out.sort();
        out
    }

    /// `f` written, with the fourth float of point `p` of frame 0 replaced by `w`.
    fn with_fourth_float(f: &C3dFile, values: &[f32]) -> C3dFile {
        let mut b = to_bytes(f).unwrap();
        let start = (usize::from(u16::from_le_bytes([b[16], b[17]])) - 1) * BLOCK;
        for (p, w) in values.iter().enumerate() {
            let at = start + p * 16 + 12;
            b[at..at + 4].copy_from_slice(&w.to_le_bytes());
        }
        parse_c3d(&b, "words").unwrap()
    }

    #[test]
    fn a_float_word_with_the_int16_sign_bit_set_is_a_missing_sample() {
        let mut pts = PointData::new((0..7).map(|i| format!("P{i}")).collect(), 1, 100.0);
        for i in 0..7 {
            pts.positions[i] = Some(DVec3::ZERO);
            pts.residuals[i] = 1.0;
        }
        let f = C3dFile::new(pts);
        // 0xFFFF as Vicon writes it, the smallest and largest sign-bit words, the largest
        // word without it, a value beyond 16 bits, a negative value, residual 0
        let g = with_fourth_float(
            &f,
            &[65535.0, 32768.0, 65535.75, 32767.0, 65536.0, -1.0, 0.0],
        );
        let p = &g.points;
        let present: Vec<bool> = p.positions.iter().map(Option::is_some).collect();
        assert_eq!(present, [false, false, false, true, true, false, true]);
        assert_eq!(p.sign_bit_missing, 3);
        // missing samples keep their mask bits, as for a negative word
        assert_eq!(&p.camera_masks[..3], &[0x7f, 0, 0x7f]);
        assert_eq!(&p.residuals[..3], &[-1.0; 3]);
        // 0x7FFF: present with mask 0x7f and residual byte 255
        assert_eq!(p.camera_masks[3], 0x7f);
        assert!((p.residuals[3] - 255.0 * p.scale).abs() < 1e-9);
        assert_eq!((p.residuals[4], p.camera_masks[4]), (0.0, 0));
        assert_eq!((p.residuals[6], p.camera_masks[6]), (0.0, 0));
        // written back as ordinary missing samples (negative words): nothing to count
        let back = reread(&g);
        assert_eq!(back.points.positions, p.positions);
        assert_eq!(back.points.camera_masks, p.camera_masks);
        assert_eq!(back.points.sign_bit_missing, 0);
    }

    #[test]
    fn vicon_missing_samples_at_the_origin_read_as_missing() {
        let f = read_c3d(&shared_samples().join("sample_23/Vicon_analysis.c3d")).unwrap();
        let p = &f.points;
        // the file's fourth floats are 0 and 65535.0 only; the 65535.0 ones are at the
        // origin and would otherwise be 26 851 samples of 86 points at (0, 0, 0)
        assert_eq!(p.sign_bit_missing, 26_851);
        let present = p.positions.iter().flatten().count();
        assert_eq!(present, 34_915);
        assert!(p.positions.iter().flatten().all(|v| *v != DVec3::ZERO));
        // what remains stores no residual: measured, provenance unknown
        let m = f.markers(UpAxis::Z).unwrap();
        assert!(m.residuals_all_zero);
        assert!(m.kinds.iter().all(|k| matches!(
            k,
            SampleKind::Missing
                | SampleKind::Measured {
                    residual_m: 0.0,
                    camera_mask: 0
                }
        )));
        // a file with real residuals beside the 65535.0 words keeps residual 0 = filled
        let g = read_c3d(&shared_samples().join("sample_17/128analogchannels.c3d")).unwrap();
        assert_eq!(g.points.sign_bit_missing, 8405);
        let gm = g.markers(UpAxis::Z).unwrap();
        assert!(!gm.residuals_all_zero);
        let filled = gm
            .kinds
            .iter()
            .filter(|k| **k == SampleKind::Filled)
            .count();
        assert_eq!(filled, 56);
    }

    #[test]
    fn a_file_without_residuals_reads_as_measured_of_unknown_provenance() {
        let mut pts = PointData::new(vec!["A".into(), "B".into()], 3, 100.0);
        for i in 0..5 {
            pts.positions[i] = Some(DVec3::new(i as f64, 1.0, 2.0));
            pts.residuals[i] = 0.0;
        }
        let f = C3dFile::new(pts);
        assert!(residuals_all_zero(&f.points));
        let m = f.markers(UpAxis::Z).unwrap();
        assert!(m.residuals_all_zero);
        let unknown = SampleKind::Measured {
            residual_m: 0.0,
            camera_mask: 0,
        };
        assert_eq!(&m.kinds[..5], &[unknown; 5]);
        assert_eq!(m.kinds[5], SampleKind::Missing);
        // … which the take reads as measured with nothing known about it
        let t = crate::cli::track::take_from_c3d(&m).unwrap();
        assert_eq!(t.provenance(0, 0), Provenance::MEASURED_UNKNOWN);
        assert_eq!(t.counts().filled(), 0);
        // written back, the samples get the smallest positive residual: still measured
        let mut g = f.clone();
        g.set_markers(&m, UpAxis::Z).unwrap();
        let back = reread(&g);
        assert!(!residuals_all_zero(&back.points));
        let bm = back.markers(UpAxis::Z).unwrap();
        assert!(bm.kinds[..5]
            .iter()
            .all(|k| matches!(k, SampleKind::Measured { camera_mask: 0, .. })));
        // one positive residual anywhere: residual 0 is filled again
        let mut h = f.clone();
        h.points.residuals[4] = 0.5;
        let hm = h.markers(UpAxis::Z).unwrap();
        assert!(!hm.residuals_all_zero);
        assert_eq!(&hm.kinds[..4], &[SampleKind::Filled; 4]);
        // no present sample: nothing to say
        let empty = C3dFile::new(PointData::new(vec!["A".into()], 2, 100.0));
        assert!(!empty.markers(UpAxis::Z).unwrap().residuals_all_zero);
        // a real file: Vicon Plug-in-Gait output with residual 0 throughout
        let pig = read_c3d(&shared_samples().join("sample_03/gait-pig.c3d")).unwrap();
        let pm = pig.markers(UpAxis::Z).unwrap();
        assert!(pm.residuals_all_zero);
        let measured = pm.kinds.iter().filter(|k| **k == unknown).count();
        assert_eq!(measured, 9162);
    }

    #[test]
    fn exact_duplicate_columns_are_listed_and_merged() {
        // a take that lists every marker three times, plus near-duplicates and empty
        // columns that must stay
        let base = ["LASI", "RASI", "LKNE"];
        let mut labels: Vec<String> = Vec::new();
        for copy in ["", "_2", "_3"] {
            labels.extend(base.iter().map(|b| format!("{b}{copy}")));
        }
        labels.extend(["NEAR", "GAP", "EMPTY1", "EMPTY2"].map(String::from));
        let frames = 5;
        let mut pts = PointData::new(labels.clone(), frames, 100.0);
        let n = labels.len();
        for f in 0..frames {
            for (k, _) in base.iter().enumerate() {
                // f32-exact, as file values are
                let v = DVec3::new(k as f64 * 100.0 + 0.25, f as f64 * 3.5, 900.0);
                let gap = k == 2 && f == 3; // LKNE missing in frame 3, in all copies
                for copy in 0..3 {
                    if !gap {
                        pts.positions[f * n + copy * 3 + k] = Some(v);
                        pts.residuals[f * n + copy * 3 + k] = 0.5;
                    }
                }
            }
            let lasi = pts.positions[f * n];
            // NEAR differs from LASI by one f32 ulp in frame 4, GAP lacks one of its samples
            pts.positions[f * n + 9] = lasi.map(|v| {
                if f == 4 {
                    let x = f64::from(f32::from_bits((v.x as f32).to_bits() + 1));
                    DVec3::new(x, v.y, v.z)
                } else {
                    v
                }
            });
            pts.positions[f * n + 10] = if f == 2 { None } else { lasi };
            for c in [9, 10] {
                pts.residuals[f * n + c] = if pts.positions[f * n + c].is_some() {
                    0.5
                } else {
                    -1.0
                };
            }
        }
        for (i, d) in pts.descriptions.iter_mut().enumerate() {
            *d = format!("point {i}");
        }
        let mut f = C3dFile::new(pts);
        f.analog = AnalogData {
            channels: 1,
            samples_per_frame: 2,
            values: (0..frames * 2).map(|k| k as f32).collect(),
        };
        assert_eq!(
            duplicate_columns(&f.points),
            vec![(0, 3), (1, 4), (2, 5), (0, 6), (1, 7), (2, 8)]
        );
        let mut m = f.markers(UpAxis::Z).unwrap();
        assert_eq!(m.duplicates.len(), 6);
        assert_eq!(m.labels.len(), n); // listed, not merged yet
        let all = m.clone();
        let merged = m.merge_duplicates();
        assert_eq!(merged[0], ("LASI".to_owned(), "LASI_2".to_owned()));
        assert_eq!(merged[5], ("LKNE".to_owned(), "LKNE_3".to_owned()));
        assert_eq!(
            describe_duplicates(&merged[..2]),
            "LASI_2 = LASI, RASI_2 = RASI"
        );
        assert!(m.duplicates.is_empty());
        assert_eq!(
            m.labels,
            ["LASI", "RASI", "LKNE", "NEAR", "GAP", "EMPTY1", "EMPTY2"]
        );
        let keep = [0, 1, 2, 9, 10, 11, 12];
        for fr in 0..frames {
            for (j, &k) in keep.iter().enumerate() {
                assert_eq!(m.position(fr, j), all.position(fr, k));
                assert_eq!(m.kinds[fr * 7 + j], all.kinds[fr * n + k]);
            }
        }
        assert!(m.merge_duplicates().is_empty());
        // written back through the source's parameters: fewer columns than the source,
        // descriptions by label, analog kept (same frame count)
        let mut g = f.clone();
        g.set_markers(&m, UpAxis::Z).unwrap();
        let back = reread(&g);
        assert_eq!(back.points.labels, m.labels);
        assert_eq!(back.points.descriptions[3], "point 9");
        assert_eq!(back.analog, f.analog);
        assert_eq!(
            back.parameters.number("POINT", "USED"),
            Some(keep.len() as f64)
        );
        let bm = back.markers(UpAxis::Z).unwrap();
        assert!(bm.duplicates.is_empty());
        for (a, b) in bm.positions_m.iter().zip(&m.positions_m) {
            assert_eq!(a.is_some(), b.is_some());
            if let (Some(a), Some(b)) = (a, b) {
                assert!((*a - *b).length() < 1e-9);
            }
        }
        // the loader records the merge; a file written through those parameters lists no
        // duplicates, whatever identical columns it holds (the stages' own)
        let mut h = f.clone();
        h.record_merged_duplicates(&merged);
        let h = reread(&h);
        assert!(h.duplicates_merged() && !f.duplicates_merged());
        assert!(h.markers(UpAxis::Z).unwrap().duplicates.is_empty());
        assert_eq!(
            h.parameters.number(TAKE_GROUP, "DUPLICATES_MERGED"),
            Some(6.0)
        );
        let text = summary(&h);
        assert!(
            text.contains("merged when the take was loaded (6: LASI_2 = LASI, RASI_2 = RASI"),
            "{text}"
        );
        assert!(text.contains("identical columns left (6)"), "{text}");
        assert!(summary(&f).contains("duplicates     6 columns identical"));
        // a record of none is a record too; names too long for a parameter are cut
        let mut h = f.clone();
        h.record_merged_duplicates(&[]);
        assert!(reread(&h).duplicates_merged());
        assert!(reread(&h)
            .parameters
            .get(TAKE_GROUP, "MERGED_COLUMNS")
            .is_none());
        let long = "L".repeat(200);
        h.record_merged_duplicates(&[(long.clone(), long)]);
        let cut = reread(&h)
            .parameters
            .get(TAKE_GROUP, "MERGED_COLUMNS")
            .unwrap()
            .dims
            .clone();
        assert_eq!(cut, vec![255, 1]);
        // unnamed columns are never merged: an empty label, anonymous trajectories
        let mut u = f.points.clone();
        u.labels[0].clear();
        u.labels[1] = "*7".to_owned();
        u.labels[4] = "*8".to_owned();
        assert_eq!(
            duplicate_columns(&u),
            vec![(2, 5), (3, 6), (2, 8)],
            "LASI_3 = LASI_2, LKNE_2 = LKNE, LKNE_3 = LKNE; RASI_3 is alone among the named"
        );
        // a real file: Plug-in-Gait's foot and toe points coincide
        let pig = read_c3d(&shared_samples().join("sample_09/PlugInC3D.c3d")).unwrap();
        let mut pm = pig.markers(UpAxis::Z).unwrap();
        assert_eq!(
            pm.merge_duplicates(),
            [("LFOO", "LTOP"), ("RFOO", "RTOP")].map(|(a, b)| (a.to_owned(), b.to_owned()))
        );
        assert_eq!(pm.labels.len(), pig.points.labels.len() - 2);
    }

    /// Files of the C3D.org collection with float samples read as missing for their
    /// word's sign bit (all at the origin with 65535.0), and how many.
    const SIGN_BIT_FILES: [(&str, usize); 4] = [
        ("sample_03/gait-pig-nz.c3d", 1996),
        ("sample_07/16bitanalog.c3d", 6399),
        ("sample_17/128analogchannels.c3d", 8405),
        ("sample_23/Vicon_analysis.c3d", 26_851),
    ];

    /// Files of the collection whose present samples all have residual 0.
    const NO_RESIDUAL_FILES: [&str; 31] = [
        "sample_00/Advanced Realtime Tracking GmbH/arthuman-sample.c3d",
        "sample_00/Innovative Sports Training/Gait with EMG.c3d",
        "sample_00/Innovative Sports Training/Static Pose.c3d",
        "sample_00/Motion Analysis Corporation/Sample_Jump2.c3d",
        "sample_00/Motion Analysis Corporation/Walk1.c3d",
        "sample_00/NexGen Ergonomics/test1.c3d",
        "sample_00/Vicon Motion Systems/pyCGM2 lower limb CGM24 Walking01.c3d",
        "sample_03/gait-pig.c3d",
        "sample_04/sub_labels.c3d",
        "sample_11/2198928.c3d",
        "sample_15/FP1.C3D",
        "sample_15/FP2.C3D",
        "sample_22/BKINtechnologies.c3d",
        "sample_23/Vicon_analysis.c3d",
        "sample_25/analogfpscale03.c3d",
        "sample_25/analogfpscale04.c3d",
        "sample_25/analogfpscale04i.c3d",
        "sample_28/dynamic.C3D",
        "sample_28/standing.C3D",
        "sample_28/type1.C3D",
        "sample_29/Facial-Sing.c3d",
        "sample_30/admarche2.c3d",
        "sample_30/marche281.c3d",
        "sample_33/bigparlove.c3d",
        "sample_34/AlbertoINT.c3d",
        "sample_34/AlbertoREAL.c3d",
        "sample_34/Basketball.c3d",
        "sample_37/ART-Human_2persons_integer.c3d",
        "sample_37/ART-Human_hands_real_no6dof.c3d",
        "sample_37/ART-Human_real.c3d",
        "sample_37/ART-Human_tools_integer_6dofLimbs.c3d",
    ];

    /// Files of the collection with exact duplicate columns, and how many are dropped.
    const DUPLICATE_FILES: [(&str, usize); 11] = [
        ("sample_00/Motion Analysis Corporation/Sample_Jump2.c3d", 4),
        ("sample_03/gait-pig-nz.c3d", 2),
        ("sample_03/gait-pig.c3d", 2),
        ("sample_04/sub_labels.c3d", 2),
        ("sample_09/PlugInC3D.c3d", 2),
        ("sample_09/PolygonC3D.c3d", 2),
        ("sample_11/2198928.c3d", 2),
        ("sample_23/Vicon_analysis.c3d", 2),
        ("sample_33/bigparlove.c3d", 14),
        // every column of 16bitanalog.c3d is (0, 0, 0) with 65535.0: missing, not 26
        // duplicates of its first column
        ("sample_07/16bitanalog.c3d", 0),
        ("sample_17/128analogchannels.c3d", 0),
    ];

    #[test]
    fn the_sample_collection_shows_each_convention_where_documented() {
        let files = sample_files();
        assert!(files.len() >= 80, "{} sample files", files.len());
        let (mut sign_bit, mut no_residual, mut dups) = (Vec::new(), Vec::new(), Vec::new());
        let mut measured_not_filled = 0;
        for rel in &files {
            let Ok(f) = read_c3d(&shared_samples().join(rel)) else {
                assert_eq!(rel, "sample_18/bad_parameter_section.c3d");
                continue;
            };
            let p = &f.points;
            if p.sign_bit_missing > 0 {
                sign_bit.push((rel.as_str(), p.sign_bit_missing));
            }
            if residuals_all_zero(p) {
                no_residual.push(rel.as_str());
                measured_not_filled += p.positions.iter().flatten().count();
            }
            let d = duplicate_columns(p).len();
            if d > 0 || DUPLICATE_FILES.iter().any(|(r, _)| r == rel) {
                dups.push((rel.as_str(), d));
            }
        }
        assert_eq!(sign_bit, SIGN_BIT_FILES);
        assert_eq!(no_residual, NO_RESIDUAL_FILES);
        // every present sample of those files used to read as filled
        assert_eq!(measured_not_filled, 1_568_127);
        let mut want = DUPLICATE_FILES.to_vec();
        want.sort_unstable();
        assert_eq!(dups, want);
    }

    #[test]
    fn trc_conversion_goes_through_the_y_up_axes() {
        let f = synthetic(5, 3, 9);
        let m = f.markers(UpAxis::Z).unwrap();
        let trc = m.to_trc();
        assert_eq!(trc.marker_names, m.labels);
        for i in 0..m.positions_m.len() {
            assert_eq!(
                trc.positions[i].map(vec_zup_from_yup),
                m.positions_m[i].map(|p| { vec_zup_from_yup(vec_yup_from_zup(p)) })
            );
        }
        let text = crate::io::trc::write_trc(&trc, crate::io::trc::TrcUnits::M);
        let parsed = crate::io::trc::parse_trc(&text, "t.trc").unwrap();
        let back = C3dMarkers::from_trc(&parsed);
        for (a, b) in back.positions_m.iter().zip(&m.positions_m) {
            match (a, b) {
                (Some(a), Some(b)) => assert!((*a - *b).length() < 1e-12),
                (None, None) => {}
                _ => panic!("presence differs"),
            }
        }
        let c3d = C3dFile::from_markers(&back, UpAxis::Z).unwrap();
        let again = reread(&c3d).markers(UpAxis::Z).unwrap();
        for (a, b) in again.positions_m.iter().zip(&back.positions_m) {
            assert_eq!(a.is_some(), b.is_some());
            if let (Some(a), Some(b)) = (a, b) {
                assert!((*a - *b).length() < 1e-6, "{a} {b}");
            }
        }
    }
}

#[cfg(test)]
mod stream_tests {
    use super::*;

    /// Three labels over 30 frames, some samples missing, filled or measured.
    fn markers() -> C3dMarkers {
        let labels: Vec<String> = ["A", "B", "*0"].map(String::from).to_vec();
        let mut m = C3dMarkers::new(labels, 30, 120.0);
        m.first_frame = 5;
        for f in 0..30 {
            for k in 0..3 {
                if (f + k) % 7 == 0 {
                    continue;
                }
                let p = DVec3::new(f as f64 * 0.01, k as f64, 1.0 + 0.001 * f as f64);
                let kind = if f % 5 == 0 {
                    SampleKind::Filled
                } else {
                    SampleKind::Measured {
                        residual_m: 0.0003 * k as f64,
                        camera_mask: (f % 128) as u8,
                    }
                };
                m.set(f, k, p, kind);
            }
        }
        m
    }

    /// Frames `first..first + n` keeping only the labels in `keep`.
    fn run(m: &C3dMarkers, first: usize, n: usize, keep: &[usize]) -> C3dMarkers {
        let labels = keep.iter().map(|&k| m.labels[k].clone()).collect();
        let mut out = C3dMarkers::new(labels, n, m.rate_hz);
        out.first_frame = m.first_frame + first as u32;
        for f in 0..n {
            for (j, &k) in keep.iter().enumerate() {
                let i = (first + f) * m.labels.len() + k;
                if let Some(p) = m.positions_m[i] {
                    out.set(f, j, p, m.kinds[i]);
                }
            }
        }
        out
    }

    #[test]
    fn a_streamed_file_is_the_file_written_at_once() {
        let dir = std::env::temp_dir().join(format!("c3d-stream-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let whole = markers();
        let at_once = dir.join("once.c3d");
        write_c3d(
            &at_once,
            &C3dFile::from_markers(&whole, UpAxis::Z).expect("file"),
        )
        .expect("writes");
        // Runs of 7, 11 and 12 frames; the third label appears only from the second run on
        // (where the first run has none of its samples, as a window that had not named it).
        let mut first_run = run(&whole, 0, 7, &[0, 1, 2]);
        for f in 0..7 {
            first_run.kinds[f * 3 + 2] = SampleKind::Missing;
            first_run.positions_m[f * 3 + 2] = None;
        }
        let mut expected = whole.clone();
        for f in 0..7 {
            expected.kinds[f * 3 + 2] = SampleKind::Missing;
            expected.positions_m[f * 3 + 2] = None;
        }
        write_c3d(
            &at_once,
            &C3dFile::from_markers(&expected, UpAxis::Z).expect("file"),
        )
        .expect("writes");
        let streamed = dir.join("streamed.c3d");
        let mut w = C3dStreamWriter::create(&streamed, UpAxis::Z).expect("creates");
        w.push(&run(&first_run, 0, 7, &[0, 1])).expect("pushes");
        w.push(&run(&whole, 7, 11, &[2, 0, 1])).expect("pushes");
        w.push(&run(&whole, 18, 12, &[1, 0, 2])).expect("pushes");
        assert!(
            !streamed.exists(),
            "nothing is at the output's name before finish"
        );
        assert_eq!(w.frames(), 30);
        w.finish().expect("finishes");
        let a = std::fs::read(&at_once).expect("reads");
        let b = std::fs::read(&streamed).expect("reads");
        assert_eq!(a.len(), b.len());
        assert!(
            a == b,
            "the streamed file differs from the one written at once"
        );
        let back = read_c3d(&streamed).expect("reads back");
        assert_eq!(back.points.frames, 30);
        assert_eq!(back.points.first_frame, 5);
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .expect("lists")
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(leftovers.is_empty(), "spool left behind: {leftovers:?}");
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[cfg(test)]
#[path = "c3d_reference.rs"]
mod reference;

#[cfg(test)]
mod reader_tests {
    use super::*;

    /// Every `.c3d` file under the shared data, sorted.
    fn sample_files() -> Vec<std::path::PathBuf> {
        fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
            let mut entries: Vec<_> = std::fs::read_dir(dir)
                .expect("read dir")
                .map(|e| e.expect("entry").path())
                .collect();
            entries.sort();
            for p in entries {
                if p.is_dir() {
                    walk(&p, out);
                } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("c3d")) {
                    out.push(p);
                }
            }
        }
        let mut out = Vec::new();
        walk(&crate::test_support::shared_data(""), &mut out);
        assert!(out.len() > 60, "{} sample files", out.len());
        out
    }

    fn outcome(r: &Result<C3dFile, IoError>) -> Result<&C3dFile, String> {
        r.as_ref().map_err(ToString::to_string)
    }

    /// A file with every section over several runs of the reader: 60 points and an analog
    /// channel over 3000 frames (2.9 MB of samples), two rotation bodies, samples missing.
    fn long_file() -> C3dFile {
        let labels: Vec<String> = (0..60).map(|i| format!("M{i:02}")).collect();
        let frames = 3000;
        let mut pts = PointData::new(labels, frames, 240.0);
        for i in 0..pts.positions.len() {
            if i % 11 != 3 {
                let x = i as f64 * 0.25;
                pts.positions[i] = Some(DVec3::new(x, -x, 1000.0 + (i % 7) as f64));
                pts.residuals[i] = if i % 13 == 0 {
                    0.0
                } else {
                    0.1 * (i % 200) as f64
                };
                pts.camera_masks[i] = (i % 128) as u8;
            }
        }
        let mut f = C3dFile::new(pts);
        f.analog = AnalogData {
            channels: 1,
            samples_per_frame: 2,
            values: (0..frames * 2).map(|k| k as f32).collect(),
        };
        let mut rot = RotationData::new(vec!["body".to_owned(), "prop".to_owned()], frames);
        for fr in (0..frames).filter(|f| f % 5 != 0) {
            let t = [fr as f64, 2.0, 3.0];
            rot.set(
                fr,
                fr % 2,
                [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
                t,
                0.5,
            );
        }
        f.rotations = rot;
        f
    }

    #[test]
    fn every_sample_file_reads_as_the_whole_file_reader_read_it() {
        for path in sample_files() {
            let data = std::fs::read(&path).expect("read");
            let what = path.display().to_string();
            let whole = reference::parse_c3d(&data, &what);
            let streamed = read_c3d(&path);
            assert_eq!(outcome(&streamed), outcome(&whole), "{what}");
            // A head read in the smallest piece, grown as the parameters need.
            let small = C3dReader::start_with(
                std::io::Cursor::new(&data[..]),
                data.len() as u64,
                &what,
                BLOCK,
            )
            .and_then(C3dReader::into_file);
            assert_eq!(outcome(&small), outcome(&whole), "{what}: 512-byte head");
        }
    }

    #[test]
    fn damaged_files_read_as_the_whole_file_reader_read_them() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
        let files = sample_files();
        let mut refused = 0;
        for path in files.iter().step_by(3) {
            let data = std::fs::read(path).expect("read");
            for k in 0..40 {
                let mut bad = data.clone();
                if k % 4 == 0 {
                    // Truncated anywhere.
                    bad.truncate(rng.gen_range(0..data.len()));
                } else {
                    // Bytes changed, mostly in the header and parameters.
                    let span = if k % 4 == 1 {
                        data.len()
                    } else {
                        data.len().min(8192)
                    };
                    for _ in 0..rng.gen_range(1..4) {
                        let at = rng.gen_range(0..span);
                        bad[at] = rng.gen();
                    }
                }
                let what = format!("{} damaged {k}", path.display());
                let whole = reference::parse_c3d(&bad, &what);
                refused += usize::from(whole.is_err());
                let streamed = parse_c3d(&bad, &what);
                if outcome(&streamed) != outcome(&whole) {
                    // Equal up to NaN (a changed byte can make a float NaN, which `==`
                    // never equates): the same values print the same.
                    assert_eq!(
                        format!("{:?}", outcome(&streamed)),
                        format!("{:?}", outcome(&whole)),
                        "{what}"
                    );
                }
            }
        }
        assert!(refused > 100, "{refused} damaged files refused");
    }

    #[test]
    fn frames_read_in_short_runs_are_the_frames_read_at_once() {
        let mut checked = 0;
        for path in sample_files() {
            let Ok(whole) = read_c3d(&path) else {
                continue;
            };
            let mut reader = C3dReader::open(&path).expect("opens");
            let mut all = C3dFrames::default();
            while reader.read_frames(7, &mut all).expect("reads") > 0 {}
            assert_eq!(all.frames, whole.points.frames, "{}", path.display());
            assert_eq!(all.positions, whole.points.positions);
            assert_eq!(all.residuals, whole.points.residuals);
            assert_eq!(all.camera_masks, whole.points.camera_masks);
            assert_eq!(all.analog, whole.analog.values);
            assert_eq!(all.rotation_matrices, whole.rotations.matrices);
            assert_eq!(all.rotation_reliabilities, whole.rotations.reliabilities);
            assert_eq!(all.non_finite_offsets, whole.points.non_finite_offsets);
            assert_eq!(all.sign_bit_missing, whole.points.sign_bit_missing);
            checked += 1;
        }
        assert!(checked > 60, "{checked} files read");
    }

    #[test]
    fn a_long_file_reads_the_same_in_runs_and_at_once() {
        let f = long_file();
        let bytes = to_bytes(&f).expect("writes");
        let whole = reference::parse_c3d(&bytes, "long").expect("reads");
        let mut reader =
            C3dReader::new(std::io::Cursor::new(&bytes[..]), bytes.len() as u64, "long")
                .expect("opens");
        assert!(
            reader.block_frames() < 3000 / 2,
            "{}",
            reader.block_frames()
        );
        let mut run = C3dFrames::default();
        let mut positions = Vec::new();
        let mut matrices = Vec::new();
        let mut runs = 0;
        while reader.read_block(&mut run).expect("reads") > 0 {
            positions.extend_from_slice(&run.positions);
            matrices.extend_from_slice(&run.rotation_matrices);
            runs += 1;
        }
        assert!(runs >= 3, "{runs} runs");
        assert_eq!(positions, whole.points.positions);
        assert_eq!(matrices, whole.rotations.matrices);
        assert_eq!(parse_c3d(&bytes, "long").expect("reads"), whole);
    }

    #[test]
    fn the_streamed_summary_is_the_summary_of_the_whole_file() {
        for path in sample_files() {
            let Ok(whole) = read_c3d(&path) else {
                continue;
            };
            let mut reader = C3dReader::open(&path).expect("opens");
            assert_eq!(
                summary_streamed(&mut reader).expect("reads"),
                summary(&whole),
                "{}",
                path.display()
            );
            let mut tally = PointTally::new(&whole.points.labels);
            tally.add(&whole.points.positions, &whole.points.residuals, 0);
            assert_eq!(
                tally.duplicates(),
                duplicate_columns(&whole.points),
                "{}",
                path.display()
            );
        }
    }

    #[test]
    fn tally_finds_duplicates_as_hashing_whole_columns_does() {
        let labels: Vec<String> = ["A", "B", "C", "*1", "*2", "D", "E"]
            .map(String::from)
            .to_vec();
        let mut p = PointData::new(labels, 4, 100.0);
        for f in 0..4 {
            let v = Some(DVec3::new(f as f64, 1.0, 2.0));
            for c in [0, 2, 3, 4] {
                p.positions[f * 7 + c] = v;
            }
            // B equals A but in frame 2; D is −0.0 where E is +0.0 (equal).
            p.positions[f * 7 + 1] = if f == 2 { None } else { v };
            p.positions[f * 7 + 5] = Some(DVec3::new(-0.0, 5.0, f as f64));
            p.positions[f * 7 + 6] = Some(DVec3::new(0.0, 5.0, f as f64));
        }
        let expected = vec![(0, 2), (5, 6)];
        assert_eq!(duplicate_columns(&p), expected);
        let mut tally = PointTally::new(&p.labels);
        // Frame by frame, as a stream.
        for f in 0..4 {
            let r = f * 7..(f + 1) * 7;
            tally.add(&p.positions[r.clone()], &p.residuals[r], 0);
        }
        assert_eq!(tally.duplicates(), expected);
    }

    /// `copy_c3d` of `bytes` against `write_c3d` of the whole file: same bytes or error.
    fn assert_copies_as_written_whole(bytes: &[u8], what: &str, dir: &Path) {
        let once = dir.join("once.c3d");
        let streamed = dir.join("streamed.c3d");
        let _ = std::fs::remove_file(&once);
        let _ = std::fs::remove_file(&streamed);
        let Ok(mut f) = parse_c3d(bytes, what) else {
            return;
        };
        let whole = drop_rotations_that_do_not_fit(&mut f).and_then(|d| {
            write_c3d(&once, &f)?;
            Ok(d)
        });
        let reader =
            C3dReader::new(std::io::Cursor::new(bytes), bytes.len() as u64, what).expect("opens");
        let copied = copy_c3d(reader, &streamed);
        match (whole, copied) {
            (Ok(a), Ok(b)) => {
                assert_eq!(a.into_iter().collect::<Vec<_>>(), b, "{what}: dropped");
                let a = std::fs::read(&once).expect("once");
                let b = std::fs::read(&streamed).expect("streamed");
                assert!(a == b, "{what}: {} vs {} bytes differ", a.len(), b.len());
            }
            (Err(a), Err(b)) => {
                assert_eq!(a.to_string(), b.to_string(), "{what}");
                assert!(!streamed.exists(), "{what}: nothing written on error");
            }
            (a, b) => panic!("{what}: whole {a:?}, streamed {b:?}"),
        }
    }

    #[test]
    fn copy_writes_the_bytes_write_c3d_writes() {
        let dir = std::env::temp_dir().join(format!("c3d-copy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        for path in sample_files() {
            let data = std::fs::read(&path).expect("read");
            assert_copies_as_written_whole(&data, &path.display().to_string(), &dir);
        }
        let long = to_bytes(&long_file()).expect("writes");
        assert_copies_as_written_whole(&long, "long file with rotations", &dir);
        // A frame rate the writer refuses (NaN in the header): the same error, no file.
        let mut bad = long.clone();
        bad[20..24].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(parse_c3d(&bad, "nan rate").is_ok());
        assert_copies_as_written_whole(&bad, "nan rate", &dir);
        assert!(!dir.join("streamed.c3d").exists());
        std::fs::remove_dir_all(&dir).ok();
    }
}
