//! A handheld prop: a rigid body of markers held by a joint of the body (a hand), turning in
//! the hand on a seeded curve, with its true pose per frame.
//!
//! Its centroids are drawn from random streams of their own and appended after the body's
//! (and the body's ghosts), so a scene with a prop has exactly the body centroids of the same
//! scene without it.

use glam::{DAffine3, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::body::Motion;
use super::markers::MarkerDef;
use super::SynthError;

/// One marker of a prop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PropMarker {
    /// Name (the take names it `prop:name`).
    pub name: String,
    /// Position in the prop's frame, metres.
    pub in_prop_m: [f64; 3],
}

/// A span in which every camera loses one of the prop's markers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PropOcclusion {
    /// The marker's name.
    pub marker: String,
    /// Start, seconds.
    pub start_secs: f64,
    /// Length, seconds.
    pub duration_secs: f64,
}

/// `prop` of scene.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PropConfig {
    /// The prop's name.
    pub name: String,
    /// The joint that holds it.
    pub joint: String,
    /// The prop's origin in the joint's frame, metres.
    pub joint_from_prop_m: [f64; 3],
    /// Its markers.
    pub markers: Vec<PropMarker>,
    /// Amplitude of the prop's turning in the hand, degrees (on each of three axes).
    pub wobble_deg: f64,
    /// Its slowest frequency, Hz (the others are 1.7× and 2.3× it, with seeded phases).
    pub wobble_hz: f64,
    /// Spans in which a marker is lost by every camera.
    pub occlusions: Vec<PropOcclusion>,
}

impl Default for PropConfig {
    fn default() -> Self {
        let m = |name: &str, p: [f64; 3]| PropMarker {
            name: name.to_owned(),
            in_prop_m: p,
        };
        Self {
            name: "prop".into(),
            joint: "rhand".into(),
            joint_from_prop_m: [0.0, 0.0, -0.09],
            markers: vec![
                m("grip", [0.04, 0.0, 0.0]),
                m("tip", [0.33, 0.01, 0.01]),
                m("left", [0.15, 0.06, 0.0]),
                m("top", [0.22, -0.04, 0.05]),
                m("low", [0.27, 0.03, -0.05]),
            ],
            wobble_deg: 25.0,
            wobble_hz: 0.3,
            occlusions: Vec::new(),
        }
    }
}

/// A prop's truth in a generated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct PropTruth {
    /// The config it came from.
    pub config: PropConfig,
    /// Label of its first marker in the take (the body's markers come first).
    pub first_label: u32,
    /// `world_from_prop` per frame.
    pub world_from_prop: Vec<DAffine3>,
    /// Per marker, the frames in which it is lost by every camera.
    pub lost: Vec<Vec<std::ops::Range<usize>>>,
}

impl PropTruth {
    /// The markers in the prop's frame.
    pub fn marker_in_prop_m(&self) -> Vec<DVec3> {
        self.config
            .markers
            .iter()
            .map(|m| DVec3::from_array(m.in_prop_m))
            .collect()
    }

    /// True marker positions at a frame, world.
    pub fn markers_at(&self, frame: usize) -> Vec<DVec3> {
        let w = self
            .world_from_prop
            .get(frame)
            .copied()
            .unwrap_or(DAffine3::IDENTITY);
        self.marker_in_prop_m()
            .iter()
            .map(|p| w.transform_point3(*p))
            .collect()
    }

    /// Whether marker `k` is lost by every camera at `frame`.
    pub fn lost_at(&self, k: usize, frame: usize) -> bool {
        self.lost
            .get(k)
            .is_some_and(|e| e.iter().any(|r| r.contains(&frame)))
    }

    /// Names of its markers in the take, `prop:marker`.
    pub fn take_names(&self) -> Vec<String> {
        self.config
            .markers
            .iter()
            .map(|m| format!("{}:{}", self.config.name, m.name))
            .collect()
    }
}

/// Checks the prop config, naming the field.
pub fn validate(c: &PropConfig, motion: &Motion) -> Result<(), SynthError> {
    let bad = |field, what: String| Err(SynthError::Config { field, what });
    if motion.joint(&c.joint).is_none() {
        return bad("prop.joint", format!("the body has no joint {:?}", c.joint));
    }
    if c.markers.len() < 3 {
        return bad(
            "prop.markers",
            format!("needs at least 3, got {}", c.markers.len()),
        );
    }
    if !(c.wobble_deg.is_finite() && c.wobble_hz.is_finite() && c.wobble_hz >= 0.0) {
        return bad("prop.wobble_deg", "wobble must be finite".into());
    }
    for o in &c.occlusions {
        if !c.markers.iter().any(|m| m.name == o.marker) {
            return bad(
                "prop.occlusions.marker",
                format!("the prop has no marker {:?}", o.marker),
            );
        }
        if !(o.start_secs.is_finite() && o.duration_secs.is_finite() && o.duration_secs >= 0.0) {
            return bad(
                "prop.occlusions",
                "start and duration must be finite".into(),
            );
        }
    }
    Ok(())
}

/// The prop's pose per frame: `world_from_joint · joint_from_prop(t)`, where the prop turns
/// in the hand by three sinusoids (seeded phases) about the joint frame's axes.
pub fn generate(
    c: &PropConfig,
    motion: &Motion,
    seed: u64,
    frames: usize,
    rate_hz: f64,
    first_label: u32,
) -> Result<PropTruth, SynthError> {
    validate(c, motion)?;
    let joint = motion.joint(&c.joint).unwrap_or(0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(u64::MAX - 3);
    let phases: [f64; 3] = [
        rng.gen_range(0.0..std::f64::consts::TAU),
        rng.gen_range(0.0..std::f64::consts::TAU),
        rng.gen_range(0.0..std::f64::consts::TAU),
    ];
    let amp = c.wobble_deg.to_radians();
    let offset = DVec3::from_array(c.joint_from_prop_m);
    let world_from_prop = (0..frames)
        .map(|f| {
            let t = f as f64 / rate_hz;
            let w = std::f64::consts::TAU * c.wobble_hz * t;
            let turn = DQuat::from_rotation_z(amp * (w + phases[0]).sin())
                * DQuat::from_rotation_y(amp * (1.7 * w + phases[1]).sin())
                * DQuat::from_rotation_x(amp * (2.3 * w + phases[2]).sin());
            motion.world_from_joints(f)[joint] * DAffine3::from_rotation_translation(turn, offset)
        })
        .collect();
    let lost = c
        .markers
        .iter()
        .map(|m| {
            c.occlusions
                .iter()
                .filter(|o| o.marker == m.name)
                .map(|o| {
                    let a = (o.start_secs * rate_hz).round().max(0.0) as usize;
                    let b = ((o.start_secs + o.duration_secs) * rate_hz)
                        .round()
                        .max(0.0) as usize;
                    a.min(frames)..b.min(frames)
                })
                .collect()
        })
        .collect();
    Ok(PropTruth {
        config: c.clone(),
        first_label,
        world_from_prop,
        lost,
    })
}

/// The prop's markers as marker definitions of the holding joint at the rest pose (for the
/// body's occlusion exclusions).
pub fn rest_markers(c: &PropConfig, motion: &Motion) -> Vec<MarkerDef> {
    let joint = motion.joint(&c.joint).unwrap_or(0);
    let offset = DVec3::from_array(c.joint_from_prop_m);
    c.markers
        .iter()
        .map(|m| MarkerDef {
            name: m.name.clone(),
            joint,
            joint_from_marker_m: offset + DVec3::from_array(m.in_prop_m),
        })
        .collect()
}
