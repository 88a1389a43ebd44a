//! BVH (Biovision Hierarchy) motion files: a strict-but-tolerant reader and an exact writer.
//!
//! # The format
//!
//! A BVH file has two sections. `HIERARCHY` describes a tree of joints, `MOTION` holds one
//! row of numbers per frame:
//!
//! ```text
//! HIERARCHY
//! ROOT Hips
//! {
//!     OFFSET 0 0 0
//!     CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
//!     JOINT LeftHip
//!     {
//!         OFFSET 1.2 -1.6 0.7
//!         CHANNELS 3 Zrotation Yrotation Xrotation
//!         End Site
//!         {
//!             OFFSET 0 -6.8 0
//!         }
//!     }
//! }
//! MOTION
//! Frames: 2
//! Frame Time: .0083333
//! 0 17 -34 5 9 10 -6 -1 -30
//! 0 17 -34 5 9 10 -6 -1 -31
//! ```
//!
//! * `OFFSET` is the joint's origin in its parent's frame, in file units.
//! * `CHANNELS n ...` lists the joint's animated degrees of freedom in the order their values
//!   appear in a frame row. A frame row is the concatenation of every joint's channels in file
//!   (depth-first) order, so [`BvhJoint::channel_start`] is the running sum of the channel
//!   counts of the joints before it.
//! * `End Site` is a channel-less leaf that only carries an `OFFSET` (e.g. the tip of a toe).
//!
//! # Units and the rotation convention
//!
//! Everything in [`Bvh`] is kept as in the file: lengths in **file units** (whatever the
//! exporter used; the CMU conversions use 1/0.45 inch, their "scaled" versions metres) and
//! angles in **degrees**. Only [`Bvh::parent_from_joint`] and friends convert to radians.
//!
//! A joint's local transform (parent from joint) is `T · R` where
//!
//! * `T` translates by `OFFSET` for a joint without position channels, and by
//!   `(Xposition, Yposition, Zposition)` for a joint with any (a missing one of the three
//!   counts as zero): the position channels are the joint's whole translation in its parent's
//!   frame, **not added to `OFFSET`**, which then only gives the rest pose. For the root this
//!   is its absolute position. Blender's importer (`io_anim_bvh`: the pose translation is
//!   `channels − OFFSET` on top of a rest bone at `OFFSET`) and the CMU conversions (root
//!   `OFFSET 0 0 0`, the root's world position in its channels) read it so, and
//!   [`Bvh::set_local`] writes it so; and
//! * `R` is the product of the rotation channels **in file order**: `CHANNELS 3 Zrotation
//!   Yrotation Xrotation` means `R = Rz(z) · Ry(y) · Rx(x)`, each a right-handed rotation about
//!   the joint's local axis. This is the standard BVH convention (intrinsic rotations applied in
//!   the listed order).
//!
//! World transforms chain as `world(child) = world(parent) · local(child)`.
//!
//! # Tolerance and strictness
//!
//! The reader accepts any mix of spaces, tabs and CRLF/LF line ends, a leading byte-order mark,
//! keywords in any ASCII case, numbers such as `.0083333`, `-0.000000` or `1e-3`, motion values
//! spread over lines in any way (the `MOTION` section is read as a stream of numbers), joint
//! names containing spaces (the rest of the `ROOT`/`JOINT` line), a joint without `CHANNELS`
//! (no channels, as `CHANNELS 0`), `Frames:994` / `Frames : 994` spacing, and several `ROOT`s.
//! A `CHANNELS` declaration must be on one line, before the joint's children. Everything else that is wrong is an error ([`BvhError::Parse`], with the
//! 1-based line number and what was expected): unknown keywords or channel names, a `CHANNELS`
//! count that disagrees with the names on its line, repeated channels within a joint, unbalanced
//! braces, non-finite numbers (`nan`, `inf`), duplicate joint names, a missing `Frames:` or
//! `Frame Time:` line, a frame time that is not positive, and a motion section with fewer or more
//! than `Frames × channels` values (which also catches truncated files). The parser never panics
//! and does not recurse, so no input can overflow the stack.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use glam::{DAffine3, DMat3, DQuat, DVec3};

use crate::skeleton::body::{BodyJoint, Motion};

/// One channel of a BVH joint, in file order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BvhChannel {
    /// Translation along the parent-frame x axis; with any position channel the three
    /// make the joint's whole translation (the `OFFSET` is only its rest pose).
    Xposition,
    /// Translation along the parent-frame y axis; with any position channel the three
    /// make the joint's whole translation (the `OFFSET` is only its rest pose).
    Yposition,
    /// Translation along the parent-frame z axis; with any position channel the three
    /// make the joint's whole translation (the `OFFSET` is only its rest pose).
    Zposition,
    /// Rotation about the local x axis, degrees.
    Xrotation,
    /// Rotation about the local y axis, degrees.
    Yrotation,
    /// Rotation about the local z axis, degrees.
    Zrotation,
}

impl BvhChannel {
    /// All six channels, in the order `Xposition, Yposition, Zposition, Xrotation, Yrotation,
    /// Zrotation`.
    pub const ALL: [BvhChannel; 6] = [
        BvhChannel::Xposition,
        BvhChannel::Yposition,
        BvhChannel::Zposition,
        BvhChannel::Xrotation,
        BvhChannel::Yrotation,
        BvhChannel::Zrotation,
    ];

    /// The channel's name as written in a BVH file, e.g. `"Zrotation"`.
    pub fn name(self) -> &'static str {
        match self {
            BvhChannel::Xposition => "Xposition",
            BvhChannel::Yposition => "Yposition",
            BvhChannel::Zposition => "Zposition",
            BvhChannel::Xrotation => "Xrotation",
            BvhChannel::Yrotation => "Yrotation",
            BvhChannel::Zrotation => "Zrotation",
        }
    }

    /// Parses a channel name (ASCII case-insensitive, e.g. `"Zrotation"` or `"ZROTATION"`).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(name))
    }

    /// Whether this is one of the three rotation channels.
    pub fn is_rotation(self) -> bool {
        matches!(
            self,
            BvhChannel::Xrotation | BvhChannel::Yrotation | BvhChannel::Zrotation
        )
    }

    /// The axis (0 = x, 1 = y, 2 = z) this channel translates along or rotates about.
    fn axis(self) -> usize {
        match self {
            BvhChannel::Xposition | BvhChannel::Xrotation => 0,
            BvhChannel::Yposition | BvhChannel::Yrotation => 1,
            BvhChannel::Zposition | BvhChannel::Zrotation => 2,
        }
    }
}

impl fmt::Display for BvhChannel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One joint (`ROOT` or `JOINT`) of a BVH hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    /// The joint's name as in the file (unique within a [`Bvh`]).
    pub name: String,
    /// Index of the parent joint in [`Bvh::joints`]; `None` for a root. Joints are stored in
    /// file (depth-first) order, so a parent always comes before its children.
    pub parent: Option<usize>,
    /// `OFFSET`: the joint's origin in the parent's frame, file units.
    pub offset: DVec3,
    /// The joint's channels in file order (empty if it has none).
    pub channels: Vec<BvhChannel>,
    /// Index of this joint's first channel within a frame row.
    pub channel_start: usize,
    /// The `End Site` `OFFSET` (in this joint's frame, file units) if the joint has one.
    pub end_site: Option<DVec3>,
}

/// A parsed BVH file: the joint hierarchy and the motion table, exactly as in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    /// The joints in file (depth-first) order; parents before children.
    pub joints: Vec<BvhJoint>,
    /// `Frame Time:` in seconds (the reciprocal of the frame rate).
    pub frame_time_secs: f64,
    /// `Frames:`, the number of frame rows in [`Bvh::motion`].
    pub frame_count: usize,
    /// Number of channels per frame row (sum over joints of `channels.len()`).
    pub channel_count: usize,
    /// `frame_count × channel_count` values, row-major, in file units and degrees as in the file.
    pub motion: Vec<f64>,
}

/// Errors from reading or parsing a BVH file.
#[derive(Debug, thiserror::Error)]
pub enum BvhError {
    /// The text is not a valid BVH file.
    #[error("line {line}: {what}")]
    Parse {
        /// 1-based line number where the problem was found.
        line: usize,
        /// What was wrong or expected.
        what: String,
    },
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The path that was being read.
        path: String,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A parse error in a named file (wraps [`BvhError::Parse`]).
    #[error("{path}: {source}")]
    File {
        /// The path of the file that failed to parse.
        path: String,
        /// The parse error.
        source: Box<BvhError>,
    },
}

fn parse_err(line: usize, what: impl Into<String>) -> BvhError {
    BvhError::Parse {
        line: line.max(1),
        what: what.into(),
    }
}

// ---------------------------------------------------------------------------------------------
// Lexer
// ---------------------------------------------------------------------------------------------

/// A whitespace-separated word (braces are always words of their own) and its 1-based line.
#[derive(Debug, Clone, Copy)]
struct Token<'a> {
    text: &'a str,
    line: usize,
}

#[derive(Debug, Clone)]
struct Lexer<'a> {
    text: &'a str,
    pos: usize,
    /// Line of the byte at `pos`.
    line: usize,
    /// Line of the last token returned (for end-of-file errors).
    last_line: usize,
}

impl<'a> Lexer<'a> {
    fn new(text: &'a str) -> Self {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        Lexer {
            text,
            pos: 0,
            line: 1,
            last_line: 1,
        }
    }

    fn next_token(&mut self) -> Option<Token<'a>> {
        let bytes = self.text.as_bytes();
        while let Some(&b) = bytes.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        let start = self.pos;
        let first = *bytes.get(start)?;
        if first == b'{' || first == b'}' {
            self.pos += 1;
        } else {
            while let Some(&b) = bytes.get(self.pos) {
                if b.is_ascii_whitespace() || b == b'{' || b == b'}' {
                    break;
                }
                self.pos += 1;
            }
        }
        // Token boundaries are ASCII bytes, hence char boundaries; `get` keeps this panic-free.
        let text = self.text.get(start..self.pos)?;
        self.last_line = self.line;
        Some(Token {
            text,
            line: self.line,
        })
    }

    fn peek(&self) -> Option<Token<'a>> {
        self.clone().next_token()
    }

    /// The line to blame for "unexpected end of file".
    fn eof_line(&self) -> usize {
        self.last_line
    }
}

/// Describes a token (or its absence) for an error message.
fn found(tok: Option<Token<'_>>) -> String {
    match tok {
        None => "end of file".to_owned(),
        Some(t) => {
            let mut s: String = t.text.chars().take(40).collect();
            if s.len() < t.text.len() {
                s.push_str("...");
            }
            format!("'{s}'")
        }
    }
}

fn is_kw(tok: Token<'_>, kw: &str) -> bool {
    tok.text.eq_ignore_ascii_case(kw)
}

fn expect_kw<'a>(lx: &mut Lexer<'a>, kw: &str, context: &str) -> Result<Token<'a>, BvhError> {
    match lx.next_token() {
        Some(t) if is_kw(t, kw) => Ok(t),
        other => Err(parse_err(
            other.map_or(lx.eof_line(), |t| t.line),
            format!("expected '{kw}'{context}, found {}", found(other)),
        )),
    }
}

fn parse_f64(tok: Option<Token<'_>>, eof_line: usize, what: &str) -> Result<f64, BvhError> {
    let Some(t) = tok else {
        return Err(parse_err(
            eof_line,
            format!("expected {what}, found end of file"),
        ));
    };
    match t.text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(parse_err(
            t.line,
            format!("expected a finite number for {what}, found {}", found(tok)),
        )),
        Err(_) => Err(parse_err(
            t.line,
            format!("expected a number for {what}, found {}", found(tok)),
        )),
    }
}

fn parse_vec3(lx: &mut Lexer<'_>, what: &str) -> Result<DVec3, BvhError> {
    let mut v = [0.0; 3];
    for (slot, axis) in v.iter_mut().zip(["x", "y", "z"]) {
        let tok = lx.next_token();
        *slot = parse_f64(tok, lx.eof_line(), &format!("{what} {axis}"))?;
    }
    Ok(DVec3::from_array(v))
}

/// Reads `Label: value` where the label is `words` (e.g. `["Frame", "Time"]`), accepting
/// `Label:value`, `Label: value` and `Label : value`. Returns the value token.
fn labelled_value<'a>(
    lx: &mut Lexer<'a>,
    words: &[&str],
    context: &str,
) -> Result<Token<'a>, BvhError> {
    let label = format!("{}:", words.join(" "));
    let bad = |lx: &Lexer<'a>, tok: Option<Token<'a>>| {
        parse_err(
            tok.map_or(lx.eof_line(), |t| t.line),
            format!("expected '{label}'{context}, found {}", found(tok)),
        )
    };
    let Some((last, init)) = words.split_last() else {
        return Err(bad(lx, None));
    };
    for word in init {
        let tok = lx.next_token();
        match tok {
            Some(t) if is_kw(t, word) => {}
            _ => return Err(bad(lx, tok)),
        }
    }
    let tok = lx.next_token();
    let Some(t) = tok else {
        return Err(bad(lx, tok));
    };
    let head = t.text.get(..last.len());
    if !head.is_some_and(|h| h.eq_ignore_ascii_case(last)) {
        return Err(bad(lx, tok));
    }
    let mut rest = Token {
        text: t.text.get(last.len()..).unwrap_or(""),
        line: t.line,
    };
    if rest.text.is_empty() {
        match lx.next_token() {
            Some(colon) => rest = colon,
            None => return Err(bad(lx, None)),
        }
    }
    let Some(after_colon) = rest.text.strip_prefix(':') else {
        return Err(bad(lx, Some(rest)));
    };
    if after_colon.is_empty() {
        match lx.next_token() {
            Some(v) => Ok(v),
            None => Err(parse_err(
                lx.eof_line(),
                format!("expected a value after '{label}', found end of file"),
            )),
        }
    } else {
        Ok(Token {
            text: after_colon,
            line: rest.line,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Parser
// ---------------------------------------------------------------------------------------------

/// A joint whose `{` has been read but not yet its `}`.
struct Open {
    joint: usize,
    line: usize,
    has_offset: bool,
    has_channels: bool,
    has_children: bool,
}

/// The state of the (non-recursive) `HIERARCHY` parser.
struct HierarchyParser<'t, 'a> {
    lx: &'t mut Lexer<'a>,
    joints: Vec<BvhJoint>,
    channel_count: usize,
    /// Open joints, innermost last (an explicit stack: no input can overflow the call stack).
    stack: Vec<Open>,
    /// Joint name → line it was defined on.
    names: HashMap<String, usize>,
}

impl<'a> HierarchyParser<'_, 'a> {
    fn name_of(&self, index: usize) -> &str {
        self.joints.get(index).map_or("?", |j| j.name.as_str())
    }

    /// Parses everything after `HIERARCHY` up to and including `MOTION`.
    fn run(mut self) -> Result<(Vec<BvhJoint>, usize), BvhError> {
        loop {
            let Some(tok) = self.lx.next_token() else {
                return Err(self.eof_error());
            };
            if is_kw(tok, "ROOT") {
                self.root(tok)?;
            } else if is_kw(tok, "JOINT") {
                let (open, _) = top(&mut self.stack, &mut self.joints, tok.line, "JOINT")?;
                open.has_children = true;
                let parent = open.joint;
                self.open_joint(tok, Some(parent))?;
            } else if is_kw(tok, "End") {
                self.end_site(tok)?;
            } else if is_kw(tok, "OFFSET") {
                let (open, joint) = top(&mut self.stack, &mut self.joints, tok.line, "OFFSET")?;
                if open.has_offset {
                    return Err(parse_err(
                        tok.line,
                        format!("second OFFSET for joint '{}'", joint.name),
                    ));
                }
                open.has_offset = true;
                let what = format!("OFFSET of joint '{}'", joint.name);
                joint.offset = parse_vec3(self.lx, &what)?;
            } else if is_kw(tok, "CHANNELS") {
                self.channels(tok)?;
            } else if tok.text == "}" {
                self.close(tok)?;
            } else if is_kw(tok, "MOTION") {
                if let Some(open) = self.stack.last() {
                    return Err(parse_err(
                        tok.line,
                        format!(
                            "expected '}}' closing joint '{}' (opened at line {}) before MOTION",
                            self.name_of(open.joint),
                            open.line
                        ),
                    ));
                }
                if self.joints.is_empty() {
                    return Err(parse_err(tok.line, "expected ROOT before MOTION"));
                }
                return Ok((self.joints, self.channel_count));
            } else {
                let expected = if self.stack.is_empty() {
                    "ROOT or MOTION"
                } else {
                    "OFFSET, CHANNELS, JOINT, End Site or '}'"
                };
                return Err(parse_err(
                    tok.line,
                    format!("unexpected {}; expected {expected}", found(Some(tok))),
                ));
            }
        }
    }

    fn eof_error(&self) -> BvhError {
        let what = match self.stack.last() {
            Some(open) => format!(
                "unexpected end of file: expected '}}' closing joint '{}' (opened at line {})",
                self.name_of(open.joint),
                open.line
            ),
            None if self.joints.is_empty() => "unexpected end of file: expected ROOT".to_owned(),
            None => "unexpected end of file: expected MOTION".to_owned(),
        };
        parse_err(self.lx.eof_line(), what)
    }

    fn root(&mut self, kw: Token<'a>) -> Result<(), BvhError> {
        if let Some(open) = self.stack.last() {
            return Err(parse_err(
                kw.line,
                format!(
                    "ROOT inside joint '{}'; expected JOINT, End Site, OFFSET, CHANNELS or '}}'",
                    self.name_of(open.joint)
                ),
            ));
        }
        self.open_joint(kw, None)
    }

    fn open_joint(&mut self, kw: Token<'a>, parent: Option<usize>) -> Result<(), BvhError> {
        // The name is every word on the keyword's line up to '{' (names with spaces exist).
        let mut words = Vec::new();
        while let Some(t) = self.lx.peek() {
            if t.line != kw.line || t.text == "{" {
                break;
            }
            words.push(t.text);
            self.lx.next_token();
        }
        if words.is_empty() {
            return Err(parse_err(
                kw.line,
                format!(
                    "expected a joint name after '{}' on the same line, found {}",
                    kw.text,
                    found(self.lx.peek())
                ),
            ));
        }
        let name = words.join(" ");
        if let Some(&first) = self.names.get(&name) {
            return Err(parse_err(
                kw.line,
                format!("duplicate joint name '{name}' (first defined at line {first})"),
            ));
        }
        expect_kw(self.lx, "{", &format!(" after joint name '{name}'"))?;
        self.names.insert(name.clone(), kw.line);
        self.joints.push(BvhJoint {
            name,
            parent,
            offset: DVec3::ZERO,
            channels: Vec::new(),
            channel_start: self.channel_count,
            end_site: None,
        });
        self.stack.push(Open {
            joint: self.joints.len() - 1,
            line: kw.line,
            has_offset: false,
            has_channels: false,
            has_children: false,
        });
        Ok(())
    }

    fn end_site(&mut self, kw: Token<'a>) -> Result<(), BvhError> {
        let (open, _) = top(&mut self.stack, &mut self.joints, kw.line, "End Site")?;
        open.has_children = true;
        expect_kw(self.lx, "Site", " after 'End'")?;
        expect_kw(self.lx, "{", " after 'End Site'")?;
        expect_kw(self.lx, "OFFSET", " in End Site")?;
        let offset = parse_vec3(self.lx, "End Site OFFSET")?;
        expect_kw(self.lx, "}", " closing End Site")?;
        let (_, joint) = top(&mut self.stack, &mut self.joints, kw.line, "End Site")?;
        if joint.end_site.is_some() {
            return Err(parse_err(
                kw.line,
                format!("joint '{}' has a second End Site", joint.name),
            ));
        }
        joint.end_site = Some(offset);
        Ok(())
    }

    fn close(&mut self, tok: Token<'a>) -> Result<(), BvhError> {
        let Some(open) = self.stack.pop() else {
            return Err(parse_err(
                tok.line,
                "unexpected '}' outside any joint; expected ROOT or MOTION",
            ));
        };
        if !open.has_offset {
            return Err(parse_err(
                tok.line,
                format!(
                    "joint '{}' (line {}) has no OFFSET",
                    self.name_of(open.joint),
                    open.line
                ),
            ));
        }
        Ok(())
    }

    fn channels(&mut self, kw: Token<'a>) -> Result<(), BvhError> {
        let start = self.channel_count;
        let (open, joint) = top(&mut self.stack, &mut self.joints, kw.line, "CHANNELS")?;
        if open.has_channels {
            return Err(parse_err(
                kw.line,
                format!("second CHANNELS for joint '{}'", joint.name),
            ));
        }
        if open.has_children {
            return Err(parse_err(
                kw.line,
                format!(
                    "CHANNELS for joint '{}' must come before its child joints",
                    joint.name
                ),
            ));
        }
        open.has_channels = true;
        let channels = parse_channel_list(self.lx, kw, &joint.name)?;
        joint.channel_start = start;
        let count = channels.len();
        joint.channels = channels;
        self.channel_count = start
            .checked_add(count)
            .ok_or_else(|| parse_err(kw.line, "too many channels"))?;
        Ok(())
    }
}

/// The innermost open joint, or an error saying `what` is outside any joint.
fn top<'s>(
    stack: &'s mut [Open],
    joints: &'s mut [BvhJoint],
    line: usize,
    what: &str,
) -> Result<(&'s mut Open, &'s mut BvhJoint), BvhError> {
    let open = stack.last_mut().ok_or_else(|| {
        parse_err(
            line,
            format!("{what} outside any joint; expected ROOT or MOTION"),
        )
    })?;
    let joint = joints
        .get_mut(open.joint)
        .ok_or_else(|| parse_err(line, "internal error: lost joint"))?;
    Ok((open, joint))
}

/// Parses `n name...` after a `CHANNELS` keyword; all on the keyword's line.
fn parse_channel_list(
    lx: &mut Lexer<'_>,
    kw: Token<'_>,
    joint: &str,
) -> Result<Vec<BvhChannel>, BvhError> {
    let count_tok = lx.next_token();
    let count = match count_tok {
        Some(t) if t.line == kw.line => t.text.parse::<usize>().map_err(|_| {
            parse_err(
                t.line,
                format!(
                    "expected a channel count after CHANNELS, found {}",
                    found(count_tok)
                ),
            )
        })?,
        _ => {
            return Err(parse_err(
                kw.line,
                format!(
                    "expected a channel count after CHANNELS on the same line, found {}",
                    found(count_tok)
                ),
            ))
        }
    };
    if count > BvhChannel::ALL.len() {
        return Err(parse_err(
            kw.line,
            format!(
                "CHANNELS count {count} for joint '{joint}' is more than the 6 possible channels"
            ),
        ));
    }
    let mut channels = Vec::with_capacity(count);
    for listed in 0..count {
        let tok = lx.peek();
        let t = match tok {
            Some(t) if t.line == kw.line => t,
            _ => {
                return Err(parse_err(
                    kw.line,
                    format!(
                        "CHANNELS declares {count} channels for joint '{joint}' but its line \
                         lists only {listed}"
                    ),
                ))
            }
        };
        lx.next_token();
        let Some(ch) = BvhChannel::from_name(t.text) else {
            return Err(parse_err(
                t.line,
                format!(
                    "unknown channel name {} for joint '{joint}'; expected one of Xposition, \
                     Yposition, Zposition, Xrotation, Yrotation, Zrotation",
                    found(tok)
                ),
            ));
        };
        if channels.contains(&ch) {
            return Err(parse_err(
                t.line,
                format!("channel {ch} listed twice for joint '{joint}'"),
            ));
        }
        channels.push(ch);
    }
    if let Some(extra) = lx.peek() {
        if extra.line == kw.line {
            return Err(parse_err(
                kw.line,
                format!(
                    "CHANNELS declares {count} channels for joint '{joint}' but its line goes \
                     on with {}",
                    found(Some(extra))
                ),
            ));
        }
    }
    Ok(channels)
}

/// Parses `HIERARCHY ... MOTION`, returning the joints and the total channel count.
fn parse_hierarchy(lx: &mut Lexer<'_>) -> Result<(Vec<BvhJoint>, usize), BvhError> {
    expect_kw(lx, "HIERARCHY", " at the start of the file")?;
    HierarchyParser {
        lx,
        joints: Vec::new(),
        channel_count: 0,
        stack: Vec::new(),
        names: HashMap::new(),
    }
    .run()
}

/// Parses the text of a BVH file. See the [module docs](self) for what is accepted.
pub fn parse_bvh(text: &str) -> Result<Bvh, BvhError> {
    let mut lx = Lexer::new(text);
    let (joints, channel_count) = parse_hierarchy(&mut lx)?;

    let frames_tok = labelled_value(&mut lx, &["Frames"], " after MOTION")?;
    let frame_count = frames_tok.text.parse::<usize>().map_err(|_| {
        parse_err(
            frames_tok.line,
            format!(
                "expected a non-negative whole frame count after 'Frames:', found {}",
                found(Some(frames_tok))
            ),
        )
    })?;
    let time_tok = labelled_value(&mut lx, &["Frame", "Time"], " after the Frames line")?;
    let frame_time_secs = parse_f64(Some(time_tok), time_tok.line, "'Frame Time:'")?;
    if frame_time_secs <= 0.0 {
        return Err(parse_err(
            time_tok.line,
            format!("expected a positive 'Frame Time:', found {frame_time_secs}"),
        ));
    }

    let expected = frame_count.checked_mul(channel_count).ok_or_else(|| {
        parse_err(
            frames_tok.line,
            format!("Frames: {frame_count} × {channel_count} channels is too large"),
        )
    })?;
    // Every value takes at least two bytes (a digit and a separator), so never reserve more than
    // the text could hold: a bogus huge frame count must not exhaust memory before failing.
    let mut motion = Vec::with_capacity(expected.min(text.len() / 2 + 1));
    for index in 0..expected {
        let frame = index / channel_count.max(1);
        let channel = index % channel_count.max(1);
        let tok = lx.next_token();
        if tok.is_none() {
            return Err(parse_err(
                lx.eof_line(),
                format!(
                    "unexpected end of file: expected {expected} motion values ({frame_count} \
                     frames × {channel_count} channels), found only {index} (frame {frame} is \
                     incomplete)"
                ),
            ));
        }
        let what = format!("motion value of frame {frame}, channel {channel}");
        motion.push(parse_f64(tok, lx.eof_line(), &what)?);
    }
    if let Some(extra) = lx.next_token() {
        return Err(parse_err(
            extra.line,
            format!(
                "expected end of file after {expected} motion values ({frame_count} frames × \
                 {channel_count} channels), found another value {}",
                found(Some(extra))
            ),
        ));
    }

    Ok(Bvh {
        joints,
        frame_time_secs,
        frame_count,
        channel_count,
        motion,
    })
}

/// Reads and parses a BVH file. Errors name the path ([`BvhError::Io`], or [`BvhError::File`]
/// wrapping the parse error).
pub fn read_bvh(path: &Path) -> Result<Bvh, BvhError> {
    let shown = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| BvhError::Io {
        path: shown.clone(),
        source,
    })?;
    let in_file = |e: BvhError| BvhError::File {
        path: shown.clone(),
        source: Box::new(e),
    };
    let text = match std::str::from_utf8(&bytes) {
        Ok(text) => text,
        Err(e) => {
            let good = bytes.get(..e.valid_up_to()).unwrap_or(&[]);
            let line = good.split(|&b| b == b'\n').count();
            return Err(in_file(parse_err(line, "invalid UTF-8")));
        }
    };
    parse_bvh(text).map_err(in_file)
}

// ---------------------------------------------------------------------------------------------
// Writer
// ---------------------------------------------------------------------------------------------

/// Formats the BVH text of a [`Bvh`]; see [`write_bvh`].
impl fmt::Display for Bvh {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let order = self.write_order();
        self.write_head(f, self.frame_count)?;
        for frame in 0..self.frame_count {
            self.write_row(f, &order, frame)?;
        }
        Ok(())
    }
}

impl Bvh {
    /// The text before the motion rows, as [`write_bvh`] writes it, for a file of `frames`
    /// frames: the hierarchy, `MOTION`, `Frames:` and `Frame Time:`. With
    /// [`Bvh::write_row`] it writes a file whose rows are made one at a time.
    pub fn write_head(&self, f: &mut dyn fmt::Write, frames: usize) -> fmt::Result {
        let order = self.write_order();
        writeln!(f, "HIERARCHY")?;
        // (joint, depth) of the joints whose '{' is written but not yet their '}'.
        let mut open: Vec<(usize, usize)> = Vec::new();
        for &(index, depth) in &order {
            self.close_joints(f, &mut open, depth)?;
            let Some(joint) = self.joints.get(index) else {
                continue;
            };
            let pad = "\t".repeat(depth);
            let kw = if depth == 0 { "ROOT" } else { "JOINT" };
            writeln!(f, "{pad}{kw} {}", joint.name)?;
            writeln!(f, "{pad}{{")?;
            let o = joint.offset;
            writeln!(f, "{pad}\tOFFSET {} {} {}", o.x, o.y, o.z)?;
            write!(f, "{pad}\tCHANNELS {}", joint.channels.len())?;
            for ch in &joint.channels {
                write!(f, " {ch}")?;
            }
            writeln!(f)?;
            open.push((index, depth));
        }
        self.close_joints(f, &mut open, 0)?;

        writeln!(f, "MOTION")?;
        writeln!(f, "Frames: {frames}")?;
        writeln!(f, "Frame Time: {}", self.frame_time_secs)
    }

    /// Motion row `frame` of [`Bvh::motion`] as the file holds it, with its line end;
    /// `order` is [`Bvh::row_order`].
    pub fn write_row(
        &self,
        f: &mut dyn fmt::Write,
        order: &[(usize, usize)],
        frame: usize,
    ) -> fmt::Result {
        let row_start = frame.checked_mul(self.channel_count);
        let mut first = true;
        for &(index, _) in order {
            let Some(joint) = self.joints.get(index) else {
                continue;
            };
            for k in 0..joint.channels.len() {
                let value = row_start
                    .and_then(|r| r.checked_add(joint.channel_start)?.checked_add(k))
                    .and_then(|i| self.motion.get(i))
                    .copied()
                    .unwrap_or(0.0);
                if !first {
                    f.write_str(" ")?;
                }
                first = false;
                write!(f, "{value}")?;
            }
        }
        writeln!(f)
    }

    /// The order [`Bvh::write_row`] writes the joints' channels in (depth-first from the
    /// roots, with depths).
    pub fn row_order(&self) -> Vec<(usize, usize)> {
        self.write_order()
    }
}

impl Bvh {
    /// Joints in depth-first order from the roots, with their depths. For a `Bvh` from
    /// [`parse_bvh`] this is simply `0..joints.len()`. Joints not reachable from a root (only
    /// possible in a hand-built, inconsistent `Bvh`) are left out.
    fn write_order(&self) -> Vec<(usize, usize)> {
        let n = self.joints.len();
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut roots = Vec::new();
        for (i, joint) in self.joints.iter().enumerate() {
            match joint
                .parent
                .filter(|&p| p != i)
                .and_then(|p| children.get_mut(p))
            {
                Some(siblings) => siblings.push(i),
                None => roots.push(i),
            }
        }
        let mut order = Vec::with_capacity(n);
        let mut todo: Vec<(usize, usize)> = roots.iter().rev().map(|&r| (r, 0)).collect();
        while let Some((i, depth)) = todo.pop() {
            order.push((i, depth));
            if let Some(kids) = children.get(i) {
                todo.extend(kids.iter().rev().map(|&c| (c, depth + 1)));
            }
        }
        order
    }

    /// Writes the End Site and `}` of every open joint at `depth` or deeper.
    fn close_joints(
        &self,
        f: &mut dyn fmt::Write,
        open: &mut Vec<(usize, usize)>,
        depth: usize,
    ) -> fmt::Result {
        while let Some(&(index, d)) = open.last() {
            if d < depth {
                break;
            }
            open.pop();
            let pad = "\t".repeat(d);
            if let Some(end) = self.joints.get(index).and_then(|j| j.end_site) {
                writeln!(f, "{pad}\tEnd Site")?;
                writeln!(f, "{pad}\t{{")?;
                writeln!(f, "{pad}\t\tOFFSET {} {} {}", end.x, end.y, end.z)?;
                writeln!(f, "{pad}\t}}")?;
            }
            writeln!(f, "{pad}}}")?;
        }
        Ok(())
    }
}

/// Writes a [`Bvh`] as BVH text (tab-indented, LF line ends, one frame per line).
///
/// Numbers are printed with Rust's shortest round-trip formatting, so `parse_bvh(&write_bvh(b))`
/// reproduces a parsed `b` exactly (bit for bit). The writer trusts its input: joints are
/// written depth-first from the roots, each frame row takes its values via the joints'
/// `channel_start`, and a `Bvh` with no joints or with non-finite values gives text that
/// [`parse_bvh`] rejects.
pub fn write_bvh(bvh: &Bvh) -> String {
    bvh.to_string()
}

// ---------------------------------------------------------------------------------------------
// Kinematics
// ---------------------------------------------------------------------------------------------

/// `m[row][col]` of a row-major 3×3 array, 0 outside (never happens for axes 0..3).
fn at(m: &[[f64; 3]; 3], row: usize, col: usize) -> f64 {
    m.get(row).and_then(|r| r.get(col)).copied().unwrap_or(0.0)
}

/// Decomposes a unit quaternion into angles (radians) `[a, b, c]` with
/// `q = R_{axes[0]}(a) · R_{axes[1]}(b) · R_{axes[2]}(c)`, for three distinct axes. The middle
/// angle is in `[-π/2, π/2]`. Near gimbal lock the first angle is arbitrary but the third is
/// computed from it so that the product still equals `q` (no NaN, no loss of accuracy).
fn euler_from_quat(q: DQuat, axes: [usize; 3]) -> Option<[f64; 3]> {
    let [i, j, k] = axes;
    if i > 2 || j > 2 || k > 2 || i == j || j == k || i == k {
        return None;
    }
    // +1 for the cyclic orders (XYZ, YZX, ZXY), -1 for the others.
    let s = if j == (i + 1) % 3 { 1.0 } else { -1.0 };
    let r = DMat3::from_quat(q).transpose().to_cols_array_2d(); // r[row][col]
    let a = f64::atan2(-s * at(&r, j, k), at(&r, k, k));
    let b = f64::atan2(s * at(&r, i, k), at(&r, i, i).hypot(at(&r, i, j)));
    let (sa, ca) = a.sin_cos();
    let c = f64::atan2(
        s * ca * at(&r, j, i) + sa * at(&r, k, i),
        ca * at(&r, j, j) + s * sa * at(&r, k, j),
    );
    Some([a, b, c])
}

fn quat_about(axis: usize, radians: f64) -> DQuat {
    match axis {
        0 => DQuat::from_rotation_x(radians),
        1 => DQuat::from_rotation_y(radians),
        _ => DQuat::from_rotation_z(radians),
    }
}

impl Bvh {
    /// Index of the joint called `name`, if any.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The channel values of one frame (`channel_count` numbers, file units and degrees), or
    /// `None` if `frame` is out of range.
    pub fn frame(&self, frame: usize) -> Option<&[f64]> {
        if frame >= self.frame_count {
            return None;
        }
        let start = frame.checked_mul(self.channel_count)?;
        let end = start.checked_add(self.channel_count)?;
        self.motion.get(start..end)
    }

    /// Local transform (parent from joint) of `joint` at `frame`: translation = the position
    /// channels if the joint has any (missing axes zero; `offset` is not added, see the
    /// [module docs](self)), else `offset`; rotation = the rotation channels composed in file order
    /// (channels `Zrotation Yrotation Xrotation` mean `R = Rz·Ry·Rx`, the standard BVH
    /// convention; angles are degrees in the file). File units. Returns `None` if the frame or
    /// joint is out of range.
    pub fn parent_from_joint(&self, frame: usize, joint: usize) -> Option<DAffine3> {
        let row = self.frame(frame)?;
        let j = self.joints.get(joint)?;
        let end = j.channel_start.checked_add(j.channels.len())?;
        let values = row.get(j.channel_start..end)?;
        let mut translation = if j.channels.iter().any(|c| !c.is_rotation()) {
            DVec3::ZERO
        } else {
            j.offset
        };
        let mut rotation = DQuat::IDENTITY;
        for (&ch, &v) in j.channels.iter().zip(values) {
            match ch {
                BvhChannel::Xposition => translation.x = v,
                BvhChannel::Yposition => translation.y = v,
                BvhChannel::Zposition => translation.z = v,
                BvhChannel::Xrotation | BvhChannel::Yrotation | BvhChannel::Zrotation => {
                    rotation *= quat_about(ch.axis(), v.to_radians());
                }
            }
        }
        Some(DAffine3::from_rotation_translation(
            rotation.normalize(),
            translation,
        ))
    }

    /// World transform (world from joint, in file axes and file units) of every joint at
    /// `frame`, chained from the roots: `world(child) = world(parent) · local(child)`. Indexed
    /// like [`Bvh::joints`]. Returns `None` if the frame is out of range.
    pub fn world_from_joints(&self, frame: usize) -> Option<Vec<DAffine3>> {
        if frame >= self.frame_count {
            return None;
        }
        self.chain(|index, _| self.parent_from_joint(frame, index))
    }

    /// World transforms of the rest pose (every channel zero): each joint's local transform is
    /// just its `OFFSET` translation.
    pub fn rest_world_from_joints(&self) -> Vec<DAffine3> {
        self.chain(|_, joint| Some(DAffine3::from_translation(joint.offset)))
            .unwrap_or_default()
    }

    fn chain(
        &self,
        mut local: impl FnMut(usize, &BvhJoint) -> Option<DAffine3>,
    ) -> Option<Vec<DAffine3>> {
        let mut world: Vec<DAffine3> = Vec::with_capacity(self.joints.len());
        for (index, joint) in self.joints.iter().enumerate() {
            let l = local(index, joint)?;
            // A parent index that is not before this joint (never from parse_bvh) acts as root.
            let w = match joint.parent.and_then(|p| world.get(p)) {
                Some(parent_world) => *parent_world * l,
                None => l,
            };
            world.push(w);
        }
        Some(world)
    }

    /// Sets `joint`'s channels at `frame` so that [`Bvh::parent_from_joint`] gives `rotation`
    /// (and, if `translation` is given and the joint has position channels, that local
    /// translation: each position channel becomes `translation` on its axis, the `OFFSET`
    /// not subtracted, as Blender reads it; with `None` the position channels are left alone).
    ///
    /// The rotation is decomposed into the joint's own rotation channel order (any of the six
    /// Euler orders), with the middle angle in [-90°, 90°]; at or near gimbal lock the angles
    /// stay finite and still reproduce the rotation. A joint with only one or two rotation
    /// channels gets the closest such angles (exact when the rotation has that form; with one
    /// channel, the twist about its axis). Angles are written in degrees.
    ///
    /// Returns `false`, changing nothing, if the frame or joint is out of range, the quaternion
    /// is not finite or is zero, or the channel layout cannot hold a rotation (more than three
    /// rotation channels or a repeated axis — never the case for a parsed file).
    pub fn set_local(
        &mut self,
        frame: usize,
        joint: usize,
        rotation: DQuat,
        translation: Option<DVec3>,
    ) -> bool {
        if frame >= self.frame_count {
            return false;
        }
        let Some(j) = self.joints.get(joint) else {
            return false;
        };
        let length = rotation.length();
        if !rotation.is_finite() || length <= 1e-300 {
            return false;
        }
        let q = rotation / length;

        let rot_axes: Vec<usize> = j
            .channels
            .iter()
            .filter(|c| c.is_rotation())
            .map(|c| c.axis())
            .collect();
        let angles: Vec<f64> = match rot_axes.as_slice() {
            [] => Vec::new(),
            &[a] => {
                // Twist about the axis: q restricted to (w, q_a), taking w ≥ 0.
                let q = if q.w < 0.0 { -q } else { q };
                let comp = q.to_array().get(a).copied().unwrap_or(0.0);
                vec![2.0 * f64::atan2(comp, q.w)]
            }
            &[a, b] => {
                let Some([x, y, _]) = euler_from_quat(q, [a, b, 3_usize.saturating_sub(a + b)])
                else {
                    return false;
                };
                vec![x, y]
            }
            &[a, b, c] => match euler_from_quat(q, [a, b, c]) {
                Some(e) => e.to_vec(),
                None => return false,
            },
            _ => return false,
        };

        let mut new_values: Vec<Option<f64>> = Vec::with_capacity(j.channels.len());
        let mut angle_iter = angles.into_iter();
        for &ch in &j.channels {
            if ch.is_rotation() {
                new_values.push(angle_iter.next().map(f64::to_degrees));
            } else {
                let axis = ch.axis();
                new_values
                    .push(translation.map(|t| t.to_array().get(axis).copied().unwrap_or(0.0)));
            }
        }

        let Some(start) = frame
            .checked_mul(self.channel_count)
            .and_then(|r| r.checked_add(j.channel_start))
        else {
            return false;
        };
        let Some(end) = start.checked_add(j.channels.len()) else {
            return false;
        };
        if j.channel_start.saturating_add(j.channels.len()) > self.channel_count {
            return false;
        }
        let Some(slots) = self.motion.get_mut(start..end) else {
            return false;
        };
        for (slot, value) in slots.iter_mut().zip(new_values) {
            if let Some(v) = value {
                *slot = v;
            }
        }
        true
    }
}

// A BVH file as a body motion (the hierarchy of `skeleton::body`).

/// Why a motion could not be built.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// The BVH file uses what we do not model.
    #[error("BVH joint {joint}: {what}")]
    Unsupported {
        /// Joint name.
        joint: String,
        /// What is not supported.
        what: String,
    },
    /// The motion has no frames in the requested range.
    #[error("the motion has no frames (start frame {start}, {available} available)")]
    Empty {
        /// First frame asked for.
        start: usize,
        /// Frames in the file.
        available: usize,
    },
}

/// Converts a BVH motion (Y up, file units) to a Z-up motion in metres, keeping frames
/// `start..start + max_frames`. Position channels are honoured on the root only.
/// With `center`, the root path is shifted so that its horizontal extent is centred on
/// the origin (and its first frame's height is kept).
pub fn motion_from_bvh(
    bvh: &Bvh,
    scale_m_per_unit: f64,
    start: usize,
    max_frames: usize,
    center: bool,
) -> Result<Motion, MotionError> {
    let is_position = |c: &BvhChannel| {
        matches!(
            c,
            BvhChannel::Xposition | BvhChannel::Yposition | BvhChannel::Zposition
        )
    };
    let joints: Vec<BodyJoint> = bvh
        .joints
        .iter()
        .map(|j| BodyJoint {
            name: j.name.clone(),
            parent: j.parent,
            offset_m: super::axes::vec_zup_from_yup(j.offset) * scale_m_per_unit,
            end_site_m: j
                .end_site
                .map(|e| super::axes::vec_zup_from_yup(e) * scale_m_per_unit),
        })
        .collect();
    for j in bvh.joints.iter().filter(|j| j.parent.is_some()) {
        if j.channels.iter().any(is_position) {
            return Err(MotionError::Unsupported {
                joint: j.name.clone(),
                what: "position channels on a non-root joint".into(),
            });
        }
    }
    let end = bvh.frame_count.min(start.saturating_add(max_frames));
    if start >= end {
        return Err(MotionError::Empty {
            start,
            available: bvh.frame_count,
        });
    }
    let mut root_translation_m = Vec::with_capacity(end - start);
    let mut local_rotations = Vec::with_capacity((end - start) * joints.len());
    for frame in start..end {
        for (j, joint) in bvh.joints.iter().enumerate() {
            let local = bvh
                .parent_from_joint(frame, j)
                .unwrap_or(DAffine3::IDENTITY);
            let (_, rotation, translation) = local.to_scale_rotation_translation();
            local_rotations.push(super::axes::rot_zup_from_yup(rotation.normalize()));
            if joint.parent.is_none() {
                root_translation_m
                    .push(super::axes::vec_zup_from_yup(translation) * scale_m_per_unit);
            }
        }
    }
    let mut motion = Motion {
        joints,
        rate_hz: 1.0 / bvh.frame_time_secs,
        root_translation_m,
        local_rotations,
    };
    if center {
        motion.center_horizontally();
    }
    Ok(motion)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use std::fmt::Write as _;
    use std::path::PathBuf;

    const TINY: &str = "HIERARCHY\n\
ROOT Hips\n\
{\n\
\tOFFSET 0 0 0\n\
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n\
\tJOINT Leg\n\
\t{\n\
\t\tOFFSET 1 -2 0.5\n\
\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\
\t\tEnd Site\n\
\t\t{\n\
\t\t\tOFFSET 0 -3 0\n\
\t\t}\n\
\t}\n\
\tJOINT Arm\n\
\t{\n\
\t\tOFFSET -1 2 0\n\
\t\tCHANNELS 1 Xrotation\n\
\t}\n\
}\n\
MOTION\n\
Frames: 3\n\
Frame Time: .0083333\n\
0 1 2 10 20 30 1 2 3 4\n\
0.5 1.5 2.5 -10 -20 -30 -1 -2\n-3 -4\n\
-0.000000 .5 1e-3 90 0 0 0 90 0 45\n";

    fn cmu_dir() -> PathBuf {
        crate::test_support::shared_data("cmu-bvh")
    }

    fn parse_line(text: &str) -> (usize, String) {
        match parse_bvh(text) {
            Err(BvhError::Parse { line, what }) => (line, what),
            Err(other) => panic!("expected a Parse error, got {other}"),
            Ok(_) => panic!("expected a Parse error, got Ok"),
        }
    }

    fn quat_close(a: DQuat, b: DQuat, tol: f64) -> bool {
        let d1 = (a - b).length();
        let d2 = (a + b).length();
        d1.min(d2) < tol
    }

    #[test]
    fn parses_tiny() {
        let bvh = parse_bvh(TINY).unwrap();
        assert_eq!(bvh.joints.len(), 3);
        assert_eq!(bvh.channel_count, 10);
        assert_eq!(bvh.frame_count, 3);
        assert_eq!(bvh.frame_time_secs, 0.008_333_3);
        assert_eq!(bvh.motion.len(), 30);
        let leg = &bvh.joints[1];
        assert_eq!(leg.name, "Leg");
        assert_eq!(leg.parent, Some(0));
        assert_eq!(leg.offset, DVec3::new(1.0, -2.0, 0.5));
        assert_eq!(
            leg.channels,
            vec![
                BvhChannel::Zrotation,
                BvhChannel::Xrotation,
                BvhChannel::Yrotation
            ]
        );
        assert_eq!(leg.channel_start, 6);
        assert_eq!(leg.end_site, Some(DVec3::new(0.0, -3.0, 0.0)));
        assert_eq!(bvh.joints[2].parent, Some(0));
        assert_eq!(bvh.joints[2].channel_start, 9);
        assert_eq!(bvh.joints[2].end_site, None);
        assert_eq!(bvh.joint_index("Arm"), Some(2));
        assert_eq!(bvh.joint_index("arm"), None);
        assert_eq!(bvh.frame(1).unwrap()[9], -4.0);
        assert_eq!(bvh.frame(2).unwrap()[0].to_bits(), (-0.0f64).to_bits());
        assert_eq!(bvh.frame(2).unwrap()[2], 1e-3);
        assert!(bvh.frame(3).is_none());
    }

    #[test]
    fn tolerates_crlf_tabs_case_and_label_spacing() {
        let text = TINY
            .replace('\n', "\r\n")
            .replace("Frames: 3", "FRAMES :3")
            .replace("Frame Time: .0083333", "frame time:0.0083333")
            .replace("OFFSET 1 -2 0.5", "offset\t1   -2\t\t0.5   ");
        let a = parse_bvh(TINY).unwrap();
        let b = parse_bvh(&format!("\u{feff}{text}")).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn local_transform_convention() {
        let bvh = parse_bvh(TINY).unwrap();
        // Root, frame 0: translation (0,1,2) + offset 0; R = Rz(10) Ry(20) Rx(30).
        let root = bvh.parent_from_joint(0, 0).unwrap();
        let expect = DQuat::from_rotation_z(10f64.to_radians())
            * DQuat::from_rotation_y(20f64.to_radians())
            * DQuat::from_rotation_x(30f64.to_radians());
        assert!((root.translation - DVec3::new(0.0, 1.0, 2.0)).length() < 1e-15);
        let (_, root_q, _) = root.to_scale_rotation_translation();
        assert!(quat_close(root_q, expect, 1e-12));
        // Leg, frame 0: offset only, R = Rz(1) Rx(2) Ry(3).
        let leg = bvh.parent_from_joint(0, 1).unwrap();
        assert!((leg.translation - DVec3::new(1.0, -2.0, 0.5)).length() < 1e-15);
        let expect = DQuat::from_rotation_z(1f64.to_radians())
            * DQuat::from_rotation_x(2f64.to_radians())
            * DQuat::from_rotation_y(3f64.to_radians());
        let (_, leg_q, _) = leg.to_scale_rotation_translation();
        assert!(quat_close(leg_q, expect, 1e-12));
        // Frame 2: root yaw 90° about z maps the leg offset (1,-2,0.5) to (2,1,0.5) + (0,.5,1e-3).
        let world = bvh.world_from_joints(2).unwrap();
        let leg_world = world[1].translation;
        assert!((leg_world - DVec3::new(2.0, 1.5, 0.501)).length() < 1e-12);
        assert!(bvh.parent_from_joint(3, 0).is_none());
        assert!(bvh.parent_from_joint(0, 3).is_none());
        assert!(bvh.world_from_joints(3).is_none());
        let rest = bvh.rest_world_from_joints();
        assert_eq!(rest[1].translation, DVec3::new(1.0, -2.0, 0.5));
        assert_eq!(rest[2].translation, DVec3::new(-1.0, 2.0, 0.0));
    }

    #[test]
    fn position_channels_replace_the_offset() {
        // As Blender reads it: the root's position channels are its position, whatever its
        // OFFSET (which only places the rest pose).
        let bvh = parse_bvh(&TINY.replacen("OFFSET 0 0 0", "OFFSET 0 1.015 0", 1)).unwrap();
        let root = bvh.parent_from_joint(0, 0).unwrap();
        assert_eq!(root.translation, DVec3::new(0.0, 1.0, 2.0));
        assert_eq!(bvh.rest_world_from_joints()[0].translation.y, 1.015);
        // A joint with only some position channels: the others are zero, not the OFFSET.
        let mut partial = one_joint(vec![BvhChannel::Yposition, BvhChannel::Xrotation]);
        partial.motion[0] = 4.0;
        let t = partial.parent_from_joint(0, 0).unwrap().translation;
        assert_eq!(t, DVec3::new(0.0, 4.0, 0.0));
        // The writer puts the translation itself in the channels.
        let mut bvh = one_joint(vec![
            BvhChannel::Xposition,
            BvhChannel::Yposition,
            BvhChannel::Zposition,
        ]);
        assert!(bvh.set_local(1, 0, DQuat::IDENTITY, Some(DVec3::new(0.5, 1.5, -2.0))));
        assert_eq!(&bvh.motion[3..6], &[0.5, 1.5, -2.0]);
    }

    #[test]
    fn cmu_files_parse() {
        let dir = cmu_dir();
        for (file, frames, frame_time) in [
            ("131_01.bvh", 994, 0.008_333_3),
            ("131_02.bvh", 1247, 0.008_333_3),
            ("131_03.bvh", 1102, 0.008_333_3),
            ("scaled_131_01.bvh", 995, 0.008_333),
        ] {
            let bvh = read_bvh(&dir.join(file)).unwrap();
            assert_eq!(bvh.joints.len(), 31, "{file}");
            assert_eq!(bvh.frame_count, frames, "{file}");
            assert_eq!(bvh.frame_time_secs, frame_time, "{file}");
            assert!((1.0 / bvh.frame_time_secs - 120.0).abs() < 0.01, "{file}");
            assert_eq!(bvh.channel_count, 6 + 30 * 3, "{file}");
            assert_eq!(bvh.motion.len(), frames * 96, "{file}");
            assert_eq!(bvh.joints[0].name, "Hips");
            assert_eq!(bvh.joints[0].parent, None);
            assert_eq!(bvh.joints[0].channels.len(), 6);
            assert_eq!(
                bvh.joints.iter().filter(|j| j.end_site.is_some()).count(),
                7,
                "{file}"
            );
            let knee = bvh.joint_index("LeftKnee").unwrap();
            let hip = bvh.joint_index("LeftHip").unwrap();
            assert_eq!(bvh.joints[knee].parent, Some(hip), "{file}");
            // The arms use a different Euler order than the legs.
            let shoulder = bvh.joint_index("LeftShoulder").unwrap();
            assert_eq!(
                bvh.joints[shoulder].channels,
                vec![
                    BvhChannel::Zrotation,
                    BvhChannel::Xrotation,
                    BvhChannel::Yrotation
                ]
            );
            // channel_start is the running sum, parents come first.
            let mut next = 0;
            for (i, j) in bvh.joints.iter().enumerate() {
                assert_eq!(j.channel_start, next);
                next += j.channels.len();
                assert!(j.parent.is_none_or(|p| p < i));
            }
            assert!(bvh.motion.iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn cmu_scaled_forward_kinematics() {
        let dir = cmu_dir();
        let bvh = read_bvh(&dir.join("scaled_131_01.bvh")).unwrap();
        let toe = bvh.joint_index("LeftToe").unwrap();
        let mut sum = DVec3::ZERO;
        let mut chain = Vec::new();
        let mut at = Some(toe);
        while let Some(i) = at {
            sum += bvh.joints[i].offset;
            chain.push(bvh.joints[i].name.as_str());
            at = bvh.joints[i].parent;
        }
        assert_eq!(
            chain,
            [
                "LeftToe",
                "LeftAnkle",
                "LeftKnee",
                "LeftHip",
                "LHipJoint",
                "Hips"
            ]
        );
        let rest = bvh.rest_world_from_joints();
        assert!((rest[toe].translation - sum).length() < 1e-12);
        // Metres: a leg of roughly 0.9 m from hip to toe.
        assert!(sum.length() > 0.7 && sum.length() < 1.1, "{sum}");

        let hip = bvh.joint_index("LeftHip").unwrap();
        let knee = bvh.joint_index("LeftKnee").unwrap();
        let bone = bvh.joints[knee].offset.length();
        let world = bvh.world_from_joints(0).unwrap();
        let d = world[hip].translation.distance(world[knee].translation);
        assert!((d - bone).abs() < 1e-12, "{d} vs {bone}");
        // Every bone of every frame stays rigid (only the root has position channels).
        for frame in (0..bvh.frame_count).step_by(50) {
            let world = bvh.world_from_joints(frame).unwrap();
            for (i, j) in bvh.joints.iter().enumerate() {
                if let Some(p) = j.parent {
                    let d = world[p].translation.distance(world[i].translation);
                    assert!((d - j.offset.length()).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn cmu_scaled_matches_original() {
        // The scaled file is the same motion with lengths × (1/0.45) × 2.54 / 100.
        let dir = cmu_dir();
        let a = read_bvh(&dir.join("131_01.bvh")).unwrap();
        let b = read_bvh(&dir.join("scaled_131_01.bvh")).unwrap();
        let scale = 2.54 / 100.0 / 0.45;
        for (ja, jb) in a.joints.iter().zip(&b.joints) {
            assert_eq!(ja.name, jb.name);
            assert_eq!(ja.channels, jb.channels);
            assert!((ja.offset * scale - jb.offset).length() < 1e-5);
        }
        // Same local rotations (the Euler triples themselves sometimes differ by branch).
        for frame in (0..a.frame_count).step_by(7) {
            for joint in 0..a.joints.len() {
                let (_, ra, _) = a
                    .parent_from_joint(frame, joint)
                    .unwrap()
                    .to_scale_rotation_translation();
                let (_, rb, _) = b
                    .parent_from_joint(frame, joint)
                    .unwrap()
                    .to_scale_rotation_translation();
                assert!(quat_close(ra, rb, 1e-4), "frame {frame} joint {joint}");
            }
        }
    }

    fn assert_round_trip(bvh: &Bvh) {
        let text = write_bvh(bvh);
        let again = parse_bvh(&text).unwrap();
        assert_eq!(again.joints, bvh.joints);
        assert_eq!(again.frame_count, bvh.frame_count);
        assert_eq!(again.channel_count, bvh.channel_count);
        assert_eq!(
            again.frame_time_secs.to_bits(),
            bvh.frame_time_secs.to_bits()
        );
        assert_eq!(again.motion.len(), bvh.motion.len());
        assert!(again
            .motion
            .iter()
            .zip(&bvh.motion)
            .all(|(x, y)| x.to_bits() == y.to_bits()));
        assert_eq!(write_bvh(&again), text);
    }

    #[test]
    fn write_round_trip_tiny_and_awkward_values() {
        let mut bvh = parse_bvh(TINY).unwrap();
        assert_round_trip(&bvh);
        let awkward = [
            0.1,
            -0.0,
            1e-300,
            f64::MIN_POSITIVE,
            5e-324,
            1.0 / 3.0,
            -123_456_789.123_456_78,
            1e21,
            f64::MAX,
            2.0f64.sqrt(),
        ];
        for (slot, v) in bvh.motion.iter_mut().zip(awkward.iter().cycle()) {
            *slot = *v;
        }
        bvh.joints[1].offset = DVec3::new(0.1 + 0.2, -1e-17, 7.0);
        bvh.frame_time_secs = 1.0 / 120.0;
        assert_round_trip(&bvh);
    }

    #[test]
    fn write_round_trip_cmu() {
        let dir = cmu_dir();
        for file in [
            "131_01.bvh",
            "131_02.bvh",
            "131_03.bvh",
            "scaled_131_01.bvh",
        ] {
            let bvh = read_bvh(&dir.join(file)).unwrap();
            assert_round_trip(&bvh);
        }
    }

    #[test]
    fn write_handles_multiple_roots_and_no_channels() {
        let text = "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\n\
ROOT B\n{\nOFFSET 1 2 3\nCHANNELS 1 Yrotation\nJOINT C\n{\nOFFSET 0 1 0\n}\n}\n\
MOTION\nFrames: 2\nFrame Time: 0.5\n10\n20\n";
        let bvh = parse_bvh(text).unwrap();
        assert_eq!(bvh.joints.len(), 3);
        assert_eq!(bvh.joints[1].parent, None);
        assert_eq!(bvh.joints[2].parent, Some(1));
        assert!(bvh.joints[2].channels.is_empty());
        assert_eq!(bvh.channel_count, 1);
        assert_round_trip(&bvh);
        // Zero frames is valid too.
        let none = parse_bvh(
            &text
                .replace("Frames: 2", "Frames: 0")
                .replace("10\n20\n", ""),
        )
        .unwrap();
        assert_eq!(none.frame_count, 0);
        assert!(none.motion.is_empty());
        assert_round_trip(&none);
    }

    /// Deterministic pseudo-random numbers in [0, 1).
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (*state >> 11) as f64 / (1u64 << 53) as f64
    }

    fn test_rotations() -> Vec<DQuat> {
        let d = f64::to_radians;
        let mut qs = vec![
            DQuat::IDENTITY,
            DQuat::from_rotation_x(d(90.0)),
            DQuat::from_rotation_y(d(90.0)),
            DQuat::from_rotation_z(d(90.0)),
            DQuat::from_rotation_y(d(-90.0)),
            DQuat::from_rotation_x(d(180.0)),
            DQuat::from_rotation_y(d(180.0)),
            DQuat::from_rotation_z(d(-180.0)),
            DQuat::from_axis_angle(DVec3::ONE.normalize(), d(120.0)),
        ];
        // Exact and near gimbal lock for every order: middle angle ±90° (± tiny).
        for order in euler_orders() {
            for mid in [90.0, -90.0, 89.999_999_9, -90.000_000_1, 90.0 + 1e-12] {
                let axes = order.map(BvhChannel::axis);
                qs.push(
                    quat_about(axes[0], d(37.0))
                        * quat_about(axes[1], d(mid))
                        * quat_about(axes[2], d(-121.0)),
                );
            }
        }
        let mut state = 12345u64;
        for _ in 0..200 {
            let axis = DVec3::new(
                lcg(&mut state) - 0.5,
                lcg(&mut state) - 0.5,
                lcg(&mut state) - 0.5,
            );
            let angle = (lcg(&mut state) - 0.5) * std::f64::consts::TAU;
            qs.push(DQuat::from_axis_angle(
                axis.try_normalize().unwrap_or(DVec3::X),
                angle,
            ));
        }
        qs
    }

    fn euler_orders() -> [[BvhChannel; 3]; 6] {
        use BvhChannel::{Xrotation as X, Yrotation as Y, Zrotation as Z};
        [
            [X, Y, Z],
            [X, Z, Y],
            [Y, X, Z],
            [Y, Z, X],
            [Z, X, Y],
            [Z, Y, X],
        ]
    }

    fn one_joint(channels: Vec<BvhChannel>) -> Bvh {
        let n = channels.len();
        Bvh {
            joints: vec![BvhJoint {
                name: "J".into(),
                parent: None,
                offset: DVec3::new(1.0, 2.0, 3.0),
                channels,
                channel_start: 0,
                end_site: None,
            }],
            frame_time_secs: 0.01,
            frame_count: 2,
            channel_count: n,
            motion: vec![0.0; 2 * n],
        }
    }

    #[test]
    fn set_local_round_trips_every_euler_order() {
        let rotations = test_rotations();
        for order in euler_orders() {
            let mut channels = vec![
                BvhChannel::Zposition,
                BvhChannel::Xposition,
                BvhChannel::Yposition,
            ];
            channels.extend(order);
            let mut bvh = one_joint(channels);
            for (n, &q) in rotations.iter().enumerate() {
                let t = DVec3::new(n as f64, -0.5, 1e-3);
                assert!(bvh.set_local(1, 0, q, Some(t)));
                assert!(bvh.motion.iter().all(|v| v.is_finite()));
                let local = bvh.parent_from_joint(1, 0).unwrap();
                let (_, got, _) = local.to_scale_rotation_translation();
                assert!(
                    quat_close(got, q, 1e-9),
                    "order {order:?} rotation #{n} {q:?}: got {got:?}"
                );
                assert!((local.translation - t).length() < 1e-12);
                // The middle angle stays within ±90°.
                assert!(bvh.motion[4].abs() <= 90.0 + 1e-9);
                // Frame 0 untouched.
                assert!(bvh.motion[..6].iter().all(|&v| v == 0.0));
            }
            // Translation None leaves the position channels as they were.
            let before = bvh.motion[6..9].to_vec();
            assert!(bvh.set_local(1, 0, DQuat::IDENTITY, None));
            assert_eq!(&bvh.motion[6..9], &before[..]);
        }
    }

    #[test]
    fn set_local_on_cmu_joints_reproduces_frames() {
        let dir = cmu_dir();
        let bvh = read_bvh(&dir.join("131_03.bvh")).unwrap();
        let mut copy = bvh.clone();
        for frame in (0..bvh.frame_count).step_by(101) {
            for joint in 0..bvh.joints.len() {
                let local = bvh.parent_from_joint(frame, joint).unwrap();
                let (_, q, t) = local.to_scale_rotation_translation();
                assert!(copy.set_local(frame, joint, q, Some(t)));
                let again = copy.parent_from_joint(frame, joint).unwrap();
                assert!(again.abs_diff_eq(local, 1e-9));
            }
        }
    }

    #[test]
    fn set_local_partial_and_invalid_layouts() {
        // One rotation channel: exact for rotations about that axis.
        let mut bvh = one_joint(vec![BvhChannel::Yrotation]);
        let q = DQuat::from_rotation_y(2.5);
        assert!(bvh.set_local(0, 0, q, Some(DVec3::ZERO)));
        assert!((bvh.motion[0] - 2.5f64.to_degrees()).abs() < 1e-9);
        let (_, got, t) = bvh
            .parent_from_joint(0, 0)
            .unwrap()
            .to_scale_rotation_translation();
        assert!(quat_close(got, q, 1e-12));
        assert_eq!(t, DVec3::new(1.0, 2.0, 3.0)); // no position channels: offset only
                                                  // Two rotation channels: exact for rotations of that form.
        let mut bvh = one_joint(vec![BvhChannel::Zrotation, BvhChannel::Xrotation]);
        let q = DQuat::from_rotation_z(0.3) * DQuat::from_rotation_x(-1.2);
        assert!(bvh.set_local(1, 0, q, None));
        let (_, got, _) = bvh
            .parent_from_joint(1, 0)
            .unwrap()
            .to_scale_rotation_translation();
        assert!(quat_close(got, q, 1e-12));
        // Out of range, bad quaternions and repeated axes are refused without writing.
        let mut bvh = one_joint(vec![BvhChannel::Zrotation, BvhChannel::Zrotation]);
        assert!(!bvh.set_local(0, 0, q, None));
        let mut bvh = one_joint(euler_orders()[0].to_vec());
        assert!(!bvh.set_local(2, 0, q, None));
        assert!(!bvh.set_local(0, 1, q, None));
        assert!(!bvh.set_local(0, 0, DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0), None));
        assert!(!bvh.set_local(0, 0, DQuat::from_xyzw(f64::NAN, 0.0, 0.0, 1.0), None));
        assert!(bvh.motion.iter().all(|&v| v == 0.0));
        // A non-unit quaternion is normalised.
        assert!(bvh.set_local(0, 0, DQuat::from_rotation_y(0.5) * 3.0, None));
        assert!((bvh.motion[1] - 0.5f64.to_degrees()).abs() < 1e-9);
        // Inconsistent channel_start (hand-built Bvh) is refused, not a panic.
        bvh.joints[0].channel_start = 5;
        assert!(!bvh.set_local(0, 0, q, None));
        assert!(bvh.parent_from_joint(0, 0).is_none());
        assert!(bvh.world_from_joints(0).is_none());
    }

    #[test]
    fn truncated_cmu_text_is_an_error_with_a_line() {
        let dir = cmu_dir();
        let text = std::fs::read_to_string(dir.join("131_01.bvh")).unwrap();
        let motion_at = text.find("MOTION").unwrap();
        let frames_at = text.find("Frames:").unwrap();
        let data_at = text.find("Frame Time").unwrap() + 30;
        let cuts = [
            ("in the first OFFSET", text.find("OFFSET").unwrap() + 10),
            ("mid hierarchy", motion_at / 2),
            ("before the last brace", motion_at - 4),
            ("right after MOTION", motion_at + 6),
            ("inside the Frames line", frames_at + 5),
            ("after Frames", frames_at + 12),
            ("in the first row", data_at),
            ("mid motion", motion_at + (text.len() - motion_at) / 2),
            ("one line short", text.trim_end().rfind('\n').unwrap()),
        ];
        for (label, cut) in cuts {
            let prefix = &text[..cut];
            let lines = prefix.lines().count().max(1);
            let (line, what) = parse_line(prefix);
            assert!(
                line >= 1 && line <= lines,
                "{label}: line {line} of {lines}"
            );
            assert!(!what.is_empty());
            eprintln!("cut {label}: line {line}: {what}");
        }
        // The cut in the motion section blames the last line and counts the values.
        let (line, what) = parse_line(&text[..motion_at + (text.len() - motion_at) / 2]);
        assert!(what.contains("expected 95424 motion values"), "{what}");
        assert!(line > 187);
    }

    #[test]
    fn malformed_header_and_channels() {
        let cases: Vec<(String, usize, &str)> = vec![
            (String::new(), 1, "expected 'HIERARCHY'"),
            ("   \n\n".into(), 1, "expected 'HIERARCHY'"),
            (
                TINY.replace(
                    "Zrotation Xrotation Yrotation",
                    "Zrotation Xrotaton Yrotation",
                ),
                9,
                "unknown channel name 'Xrotaton'",
            ),
            (
                TINY.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"),
                9,
                "declares 4 channels",
            ),
            (
                TINY.replace("CHANNELS 3 Zrotation", "CHANNELS 2 Zrotation"),
                9,
                "declares 2 channels",
            ),
            (
                TINY.replace("CHANNELS 3 Zrotation", "CHANNELS x Zrotation"),
                9,
                "expected a channel count",
            ),
            (
                TINY.replace("CHANNELS 1 Xrotation", "CHANNELS 2 Xrotation Xrotation"),
                18,
                "listed twice",
            ),
            (
                TINY.replace("CHANNELS 1 Xrotation", "CHANNELS 99999999999999999999"),
                18,
                "expected a channel count",
            ),
        ];
        check_cases(&cases);
    }

    #[test]
    fn malformed_values_and_frames() {
        let cases: Vec<(String, usize, &str)> = vec![
            (TINY.replace("20 30 1", "20 NaN 1"), 24, "finite number"),
            (TINY.replace("20 30 1", "20 inf 1"), 24, "finite number"),
            (
                TINY.replace("OFFSET 1 -2 0.5", "OFFSET 1 nan 0.5"),
                8,
                "finite",
            ),
            (TINY.replace("-3 -4", "-3 x"), 26, "expected a number"),
            (TINY.replace("Frames: 3\n", ""), 22, "expected 'Frames:'"),
            (TINY.replace("Frames: 3", "Frames: -3"), 22, "frame count"),
            (TINY.replace("Frames: 3", "Frames: 2.5"), 22, "frame count"),
            (
                TINY.replace("Frame Time: .0083333\n", ""),
                23,
                "expected 'Frame Time:'",
            ),
            (TINY.replace(".0083333", "0"), 23, "positive 'Frame Time:'"),
            (
                TINY.replace(".0083333", "-0.01"),
                23,
                "positive 'Frame Time:'",
            ),
            (TINY.replace(".0083333", "NaN"), 23, "finite"),
            (TINY.replace("Frames: 3", "Frames: 4"), 27, "found only 30"),
            (
                TINY.replace("Frames: 3", "Frames: 2"),
                27,
                "found another value '-0.000000'",
            ),
            (format!("{TINY}7\n"), 28, "found another value '7'"),
        ];
        check_cases(&cases);
    }

    #[test]
    fn malformed_structure() {
        let cases: Vec<(String, usize, &str)> = vec![
            (
                TINY.replace("JOINT Arm", "JOINT Leg"),
                15,
                "duplicate joint name 'Leg'",
            ),
            (
                TINY.replace("\t}\n\tJOINT Arm", "\tJOINT Arm"),
                20,
                "expected '}' closing joint 'Hips'",
            ),
            (
                TINY.replace("}\nMOTION", "MOTION"),
                20,
                "expected '}' closing joint 'Hips'",
            ),
            (
                TINY[..TINY.find("MOTION").unwrap()].to_owned(),
                20,
                "end of file: expected MOTION",
            ),
            (
                TINY[..TINY.find("\tJOINT Arm").unwrap()].to_owned(),
                14,
                "closing joint 'Hips'",
            ),
            (
                TINY.replace("}\nMOTION", "}\n}\nMOTION"),
                21,
                "unexpected '}'",
            ),
            (TINY.replace("\t\tOFFSET -1 2 0\n", ""), 18, "has no OFFSET"),
            (
                TINY.replace("OFFSET 1 -2 0.5", "OFFSET 1 -2"),
                9,
                "OFFSET of joint 'Leg' z",
            ),
            (
                TINY.replace("JOINT Arm", "JOINT"),
                15,
                "expected a joint name",
            ),
            (
                TINY.replace("JOINT Arm", "JOINTS Arm"),
                15,
                "unexpected 'JOINTS'",
            ),
            (
                TINY.replace("ROOT Hips\n{", "ROOT Hips\nHIPS"),
                3,
                "expected '{'",
            ),
            (TINY.replace("End Site", "End Sight"), 10, "expected 'Site'"),
            (
                TINY.replace("HIERARCHY", "HIERARCHIE"),
                1,
                "expected 'HIERARCHY'",
            ),
            (
                "HIERARCHY\nMOTION\n".into(),
                2,
                "expected ROOT before MOTION",
            ),
            (
                TINY.replace(
                    "\tCHANNELS 1 Xrotation\n\t}",
                    "\t\tJOINT X\n{\nOFFSET 0 0 0\n}\nCHANNELS 1 Xrotation\n}",
                ),
                22,
                "must come before its child joints",
            ),
            (
                TINY.replace("Frames: 3", "Frames: 9999999999999999999"),
                22,
                "too large",
            ),
            (
                TINY.replace("Frames: 3", "Frames: 999999999999999"),
                27,
                "found only 30",
            ),
        ];
        check_cases(&cases);
    }

    fn check_cases(cases: &[(String, usize, &str)]) {
        for (text, line, needle) in cases {
            let (got_line, what) = parse_line(text);
            assert!(
                what.contains(needle),
                "expected {needle:?} in {what:?} for\n{text}"
            );
            assert_eq!(got_line, *line, "{what}");
            let err = parse_bvh(text).unwrap_err().to_string();
            assert_eq!(err, format!("line {line}: {what}"));
        }
    }

    #[test]
    fn every_prefix_and_mutation_is_handled_without_panic() {
        for len in 0..TINY.len() {
            let prefix = &TINY[..len];
            if let Err(BvhError::Parse { line, .. }) = parse_bvh(prefix) {
                assert!(line >= 1 && line <= prefix.lines().count().max(1));
            }
        }
        for len in (0..TINY.len()).step_by(97) {
            let _ = parse_bvh(&TINY[..len]);
        }
        // Deterministic byte mutations (kept ASCII so the text stays a str).
        let alphabet = b"{}0123456789.-+eE:\n\t XYZrotaionpsOFFSETCHANNELSJOINTEndSite";
        let mut state = 7u64;
        for _ in 0..3000 {
            let mut bytes = TINY.as_bytes().to_vec();
            for _ in 0..3 {
                let at = (lcg(&mut state) * bytes.len() as f64) as usize;
                let with = alphabet[(lcg(&mut state) * alphabet.len() as f64) as usize];
                match (lcg(&mut state) * 3.0) as usize {
                    0 => bytes[at] = with,
                    1 => bytes.insert(at, with),
                    _ => {
                        bytes.remove(at);
                    }
                }
            }
            let text = String::from_utf8(bytes).unwrap();
            if let Ok(bvh) = parse_bvh(&text) {
                assert_eq!(bvh.motion.len(), bvh.frame_count * bvh.channel_count);
                let _ = bvh.world_from_joints(0);
                assert_round_trip(&bvh);
            }
        }
    }

    #[test]
    fn cmu_prefixes_never_panic() {
        let dir = cmu_dir();
        let text = std::fs::read_to_string(dir.join("131_01.bvh")).unwrap();
        let hierarchy_end = text.find("MOTION").unwrap() + 200;
        for len in (0..hierarchy_end).step_by(97) {
            assert!(parse_bvh(&text[..len]).is_err());
        }
        for len in (hierarchy_end..text.len()).step_by(9973) {
            assert!(parse_bvh(&text[..len]).is_err());
        }
    }

    #[test]
    fn deep_nesting_does_not_overflow_the_stack() {
        let depth = 50_000;
        let mut text = String::from("HIERARCHY\n");
        for i in 0..depth {
            text.push_str(if i == 0 { "ROOT " } else { "JOINT " });
            let _ = write!(text, "j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Xrotation\n");
        }
        text.push_str(&"}\n".repeat(depth));
        text.push_str("MOTION\nFrames: 1\nFrame Time: 1\n");
        text.push_str(&"0 ".repeat(depth));
        let bvh = parse_bvh(&text).unwrap();
        assert_eq!(bvh.joints.len(), depth);
        let world = bvh.world_from_joints(0).unwrap();
        assert_eq!(world[depth - 1].translation.y, (depth - 1) as f64 + 1.0);
        // Unclosed at the end: an error, not a crash.
        let cut = text.find("}\n").unwrap();
        assert!(parse_bvh(&text[..cut]).is_err());
    }

    #[test]
    fn read_bvh_errors_name_the_path() {
        let missing = Path::new("/nonexistent/dir/missing.bvh");
        let err = read_bvh(missing).unwrap_err();
        assert!(matches!(err, BvhError::Io { .. }));
        assert!(err
            .to_string()
            .starts_with("/nonexistent/dir/missing.bvh: "));

        let dir = std::env::temp_dir();
        let bad = dir.join(format!("bvh-test-bad-{}.bvh", std::process::id()));
        std::fs::write(
            &bad,
            TINY.replace("Xrotation Yrotation\n", "Xrotation Wrotation\n"),
        )
        .unwrap();
        let err = read_bvh(&bad).unwrap_err();
        let shown = bad.display().to_string();
        match &err {
            BvhError::File { path, source } => {
                assert_eq!(path, &shown);
                assert!(matches!(**source, BvhError::Parse { line: 9, .. }));
            }
            other => panic!("expected File, got {other:?}"),
        }
        assert!(err
            .to_string()
            .starts_with(&format!("{shown}: line 9: unknown channel")));

        std::fs::write(&bad, b"HIERARCHY\nROOT \xff\n").unwrap();
        let err = read_bvh(&bad).unwrap_err();
        assert!(err.to_string().ends_with("line 2: invalid UTF-8"), "{err}");

        std::fs::write(&bad, TINY).unwrap();
        assert_eq!(read_bvh(&bad).unwrap(), parse_bvh(TINY).unwrap());
        let _ = std::fs::remove_file(&bad);
    }
}
