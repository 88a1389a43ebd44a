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
//! Entry points: [`read_c3d`] / [`parse_c3d`] read; [`write_c3d`] / [`to_bytes`] write.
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
//! * A residual of exactly 0 marks a sample that was not measured directly (interpolated
//!   or filled; C3D user guide, Vicon). [`C3dMarkers`] reads it as [`SampleKind::Filled`]
//!   and the writer stores filled samples as residual 0 and camera mask 0; a measured
//!   sample whose residual would round to 0 is stored with the smallest positive residual
//!   so it stays measured.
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
//! # Writing
//!
//! The writer derives from [`PointData`] and [`AnalogData`] the parameters that describe
//! them (`POINT:USED`, `SCALE`, `RATE`, `FRAMES`, `DATA_START`, `LABELS*`, `DESCRIPTIONS*`,
//! `UNITS`, `ANALOG:USED`, `ANALOG:RATE`, `TRIAL:ACTUAL_*_FIELD` when present or needed);
//! every other parameter and group is written back verbatim. `parse_c3d(&to_bytes(f)?)`
//! gives `f` back for any file read from Intel float data; integer and DEC data come back
//! as the same values in float form.

use std::fmt::Write as _;
use std::path::Path;

use glam::DVec3;
use serde::Serialize;

use crate::io::axes::{vec_yup_from_zup, vec_zup_from_yup};
use crate::io::trc::Trc;
use crate::io::{write_atomic, IoError};

/// Bytes per C3D block.
pub const BLOCK: usize = 512;
/// Labels per `POINT:LABELS*` parameter (a parameter dimension is one byte).
pub const LABELS_PER_PARAMETER: usize = 255;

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
    /// Byte offset just past the data section the header describes (0 for new data).
    pub data_end: usize,
    /// Positions in the file's units and axes; `None` for a missing sample.
    pub positions: Vec<Option<DVec3>>,
    /// Residuals in the file's units: ≥ 0 for a present sample (0 = interpolated or
    /// filled), −1 for a missing sample.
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
        }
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
        }
    }

    /// The points as [`C3dMarkers`]: positions converted by `POINT:UNITS` to metres and by
    /// `up` to our Z-up world; residual 0 read as [`SampleKind::Filled`].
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
        for i in 0..pts.positions.len().min(m.positions_m.len()) {
            let Some(p) = pts.positions[i] else { continue };
            let r = pts.residuals.get(i).copied().unwrap_or(0.0);
            m.positions_m[i] = Some(up.world_from_file(p * k));
            m.kinds[i] = if r == 0.0 {
                SampleKind::Filled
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
    /// axes), keeping every parameter. Analog data are kept when the frame count is
    /// unchanged and dropped otherwise.
    pub fn set_markers(&mut self, markers: &C3dMarkers, up: UpAxis) -> Result<(), IoError> {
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
        if markers.frames != self.points.frames {
            self.analog.values.clear();
            self.analog.channels = 0;
            self.analog.samples_per_frame = 0;
        }
        self.points = pts;
        Ok(())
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
        f.set_markers(markers, up)?;
        Ok(f)
    }
}

// ---------------------------------------------------------------------------------------
// Reading

/// Bounds-checked reads in a processor format; every failure names the byte offset.
struct Reader<'a> {
    data: &'a [u8],
    what: &'a str,
    processor: Processor,
}

impl Reader<'_> {
    fn err(&self, offset: usize, msg: impl Into<String>) -> IoError {
        IoError::Format {
            what: self.what.to_owned(),
            offset,
            msg: msg.into(),
        }
    }

    fn bytes(&self, offset: usize, n: usize, field: &str) -> Result<&[u8], IoError> {
        offset
            .checked_add(n)
            .and_then(|end| self.data.get(offset..end))
            .ok_or_else(|| {
                self.err(
                    offset,
                    format!(
                        "{field}: needs {n} bytes, the file ends at byte {}",
                        self.data.len()
                    ),
                )
            })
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

/// Reads a C3D file (see the module docs).
pub fn read_c3d(path: &Path) -> Result<C3dFile, IoError> {
    let data = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    parse_c3d(&data, &path.display().to_string())
}

/// Parses the bytes of a C3D file. `what` names the file in errors.
pub fn parse_c3d(data: &[u8], what: &str) -> Result<C3dFile, IoError> {
    let mut r = Reader {
        data,
        what,
        processor: Processor::Intel,
    };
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
            format!("processor type {code} is not 84 (Intel), 85 (DEC) or 86 (MIPS)"),
        )
    })?;
    if data.len() < BLOCK {
        return Err(r.err(
            data.len(),
            format!(
                "the header needs {BLOCK} bytes, the file has {}",
                data.len()
            ),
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

    let parameters = parse_parameters(&r, param_start)?;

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
    let analog_format_unsigned = parameters
        .string("ANALOG", "FORMAT")
        .is_some_and(|s| s.trim().eq_ignore_ascii_case("UNSIGNED"));
    let frame_bytes = (n_points * 4 + channels * analog_per_frame) * word;
    let needed = frame_bytes
        .checked_mul(frames)
        .and_then(|b| b.checked_add(data_start))
        .ok_or_else(|| r.err(16, "data section size overflows"))?;
    if needed > data.len() {
        return Err(r.err(
            data.len(),
            format!(
                "data section truncated: {frames} frames of {frame_bytes} bytes from byte \
                 {data_start} need {needed} bytes, the file has {}",
                data.len()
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

    let n = n_points * frames;
    let mut positions = Vec::with_capacity(n);
    let mut residuals = Vec::with_capacity(n);
    let mut camera_masks = Vec::with_capacity(n);
    let mut analog_values = Vec::with_capacity(channels * analog_per_frame * frames);
    let mut non_finite = Vec::new();
    let p = r.processor;
    // With nothing stored per frame there is nothing to read (and the TRIAL fields may
    // claim billions of frames).
    let frames_to_read = if frame_bytes == 0 { 0 } else { frames };
    for f in 0..frames_to_read {
        let base = data_start + f * frame_bytes;
        let frame = data
            .get(base..base + frame_bytes)
            .ok_or_else(|| r.err(base, "data section truncated"))?;
        for pt in 0..n_points {
            let off = pt * 4 * word;
            let (xyz, w_word, missing) = if float_points {
                let v = |k: usize| {
                    let o = off + 4 * k;
                    decode_f32(p, [frame[o], frame[o + 1], frame[o + 2], frame[o + 3]])
                };
                let w = v(3);
                // The fourth float holds the packed word as an integer value; a negative
                // value is a missing sample whatever its integer part.
                // A value outside 16 bits carries no mask or residual (ezc3d reads it
                // as mask 0, residual 0, and so do we).
                let word = if w.abs() < 65536.0 { w as i32 } else { 0 };
                ([v(0), v(1), v(2)].map(f64::from), word, w < 0.0)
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
            camera_masks.push(((w_word >> 8) & 0x7f) as u8);
            if missing {
                positions.push(None);
                residuals.push(-1.0);
            } else if xyz.iter().all(|c| c.is_finite()) {
                positions.push(Some(DVec3::from_array(xyz)));
                residuals.push(f64::from(w_word & 0xff) * scale_abs);
            } else {
                // NaN or infinite coordinates with a valid residual (model outputs in some
                // Vicon files): a missing sample, counted.
                positions.push(None);
                residuals.push(-1.0);
                non_finite.push(base + off);
            }
        }
        let a0 = n_points * 4 * word;
        for k in 0..channels * analog_per_frame {
            let o = a0 + k * word;
            let v = if float_points {
                decode_f32(p, [frame[o], frame[o + 1], frame[o + 2], frame[o + 3]])
            } else if analog_format_unsigned {
                f32::from(decode_i16(p, [frame[o], frame[o + 1]]) as u16)
            } else {
                f32::from(decode_i16(p, [frame[o], frame[o + 1]]))
            };
            analog_values.push(v);
        }
    }

    Ok(C3dFile {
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
            non_finite_offsets: non_finite,
            data_end: needed,
            positions,
            residuals,
            camera_masks,
        },
        analog: AnalogData {
            channels,
            samples_per_frame: analog_per_frame,
            values: analog_values,
        },
    })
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
        if pos >= r.data.len() {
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
                        format!("parameter {name}: dimensions {dims:?} overflow"),
                    )
                })?;
            let size = match type_code {
                -1 | 1 => 1,
                2 => 2,
                4 => 4,
                t => {
                    return Err(r.err(
                        next_at + 2,
                        format!("parameter {name}: data type {t} is not -1, 1, 2 or 4"),
                    ))
                }
            };
            let n_bytes = count
                .checked_mul(size)
                .ok_or_else(|| r.err(q, format!("parameter {name}: {count} values overflow")))?;
            let raw = r.bytes(q, n_bytes, &format!("parameter {name}: data"))?;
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
            let dlen = r.u8(q, &format!("parameter {name}: description length"))? as usize;
            let description =
                latin1(r.bytes(q + 1, dlen, &format!("parameter {name}: description"))?);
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
    let p = &file.points;
    let n = p.labels.len() * p.frames;
    if p.positions.len() != n || p.residuals.len() != n || p.camera_masks.len() != n {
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
    if a.values.len() != an * p.frames {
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
    for (i, pos) in p.positions.iter().enumerate() {
        if let Some(v) = pos {
            if !v.is_finite() || v.abs().max_element() > f64::from(f32::MAX) {
                let m = p.labels.len().max(1);
                return Err(format!(
                    "frame {}, point {}: position {v} is not a finite float",
                    i / m,
                    i % m
                ));
            }
        }
    }
    Ok(())
}

/// Parameters for writing: `file.parameters` with the data-describing ones replaced.
fn synced_parameters(file: &C3dFile, data_block: u16) -> Parameters {
    let mut params = file.parameters.clone();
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

/// Serialises `file` as an Intel, float C3D file (see the module docs).
pub fn to_bytes(file: &C3dFile) -> Result<Vec<u8>, IoError> {
    let fail = |msg: String| IoError::Format {
        what: "C3D writer".to_owned(),
        offset: 0,
        msg,
    };
    check_shapes(file).map_err(fail)?;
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
    for f in 0..frames_to_write {
        for pt in 0..n_points {
            let i = f * n_points + pt;
            if let Some(v) = p.positions[i] {
                for c in v.to_array() {
                    out.extend_from_slice(&(c as f32).to_le_bytes());
                }
                let res = p.residuals[i].max(0.0);
                let byte = if scale > 0.0 {
                    (res / scale).round().clamp(0.0, 255.0) as i32
                } else {
                    0
                };
                let byte = if res > 0.0 { byte.max(1) } else { byte };
                let mask = i32::from(p.camera_masks[i] & 0x7f);
                out.extend_from_slice(&(((mask << 8) | byte) as f32).to_le_bytes());
            } else {
                // Negative (missing) with the stored mask in bits 8–14: −1 when all seven
                // bits are set, as most writers store a missing sample.
                let mask = i32::from(p.camera_masks[i] & 0x7f);
                let w = (mask << 8) + 255 - 32768;
                out.extend_from_slice(&[0; 12]);
                out.extend_from_slice(&(w as f32).to_le_bytes());
            }
        }
        for v in &a.values[f * per_frame..(f + 1) * per_frame] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    let padded = out.len().div_ceil(BLOCK) * BLOCK;
    out.resize(padded, 0);
    Ok(out)
}

/// Writes `file` atomically (see [`to_bytes`]).
pub fn write_c3d(path: &Path, file: &C3dFile) -> Result<(), IoError> {
    let bytes = to_bytes(file)?;
    write_atomic(path, |w| std::io::Write::write_all(w, &bytes))
}

/// A one-line-per-field summary of a file (for `capture-solver c3d info`).
pub fn summary(file: &C3dFile) -> String {
    let p = &file.points;
    let present = p.positions.iter().filter(|x| x.is_some()).count();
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
    let _ = writeln!(
        s,
        "present        {present} of {} samples",
        p.positions.len()
    );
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
/// the analog shape and every group with its parameter names.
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
        check(&b, "processor type 90");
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
