//! Appending to an existing GLB without re-printing it: the JSON chunk is edited as JSON
//! (top-level entries kept as raw text, so unknown extensions and extras survive), new buffer
//! views and accessors are appended after the file's own, their data after the binary chunk's,
//! and buffer 0 (the binary chunk, which must have no `uri`) grows to fit. What the file held
//! before keeps its bytes and its indices.

use std::collections::BTreeMap;

use serde_json::value::RawValue;
use serde_json::{json, Value};

use super::IoError;

fn err(what: &str, msg: impl Into<String>) -> IoError {
    IoError::Format {
        what: what.to_owned(),
        offset: 0,
        msg: msg.into(),
    }
}

/// A GLB being appended to (see the module doc).
pub struct GlbAppend<'w> {
    what: &'w str,
    doc: BTreeMap<String, Box<RawValue>>,
    buffers: Vec<Value>,
    bin: Vec<u8>,
    views: Vec<Box<RawValue>>,
    accessors: Vec<Box<RawValue>>,
    animations: Vec<Box<RawValue>>,
}

impl<'w> GlbAppend<'w> {
    /// Opens `original` (a GLB; `what` names it in errors and says what it must be when its
    /// buffer 0 has a `uri`, e.g. "the head").
    pub fn open(original: &[u8], what: &'w str, role: &str) -> Result<Self, IoError> {
        let glb = gltf::binary::Glb::from_slice(original)
            .map_err(|e| err(what, format!("not a GLB: {e}")))?;
        let doc: BTreeMap<String, Box<RawValue>> =
            serde_json::from_slice(&glb.json).map_err(|e| err(what, format!("JSON chunk: {e}")))?;
        let array = |key: &str| -> Result<Vec<Box<RawValue>>, IoError> {
            doc.get(key).map_or(Ok(Vec::new()), |r| {
                serde_json::from_str(r.get()).map_err(|e| err(what, format!("{key}: {e}")))
            })
        };
        let mut buffers: Vec<Value> = doc.get("buffers").map_or(Ok(Vec::new()), |r| {
            serde_json::from_str(r.get()).map_err(|e| err(what, format!("buffers: {e}")))
        })?;
        match buffers.first() {
            Some(b) if b.get("uri").is_some() => {
                return Err(err(
                    what,
                    format!(
                        "buffers[0] has a uri: {role} must be a GLB whose buffer 0 is its binary chunk"
                    ),
                ));
            }
            Some(_) => {}
            None => buffers.push(json!({ "byteLength": 0 })),
        }
        let (views, accessors, animations) = (
            array("bufferViews")?,
            array("accessors")?,
            array("animations")?,
        );
        Ok(Self {
            what,
            buffers,
            bin: glb.bin.as_deref().map(<[u8]>::to_vec).unwrap_or_default(),
            views,
            accessors,
            animations,
            doc,
        })
    }

    fn raw(&self, v: &Value) -> Result<Box<RawValue>, IoError> {
        RawValue::from_string(v.to_string()).map_err(|e| err(self.what, e.to_string()))
    }

    /// Appends `values` as one buffer view (4-byte aligned) and an f32 accessor of `count`
    /// elements of `type_` (`"SCALAR"`, `"VEC3"`, …) over it, with a one-component min/max
    /// when given (animation inputs); returns the accessor's index.
    pub fn push_f32(
        &mut self,
        values: &[f32],
        type_: &str,
        count: usize,
        min_max: Option<(f32, f32)>,
    ) -> Result<usize, IoError> {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        for v in values {
            self.bin.extend_from_slice(&v.to_le_bytes());
        }
        let view = json!({ "buffer": 0, "byteOffset": offset, "byteLength": values.len() * 4 });
        let view = self.raw(&view)?;
        self.views.push(view);
        let mut a = json!({
            "bufferView": self.views.len() - 1,
            "componentType": 5126,
            "count": count,
            "type": type_,
        });
        if let Some((lo, hi)) = min_max {
            a["min"] = json!([lo]);
            a["max"] = json!([hi]);
        }
        let a = self.raw(&a)?;
        self.accessors.push(a);
        Ok(self.accessors.len() - 1)
    }

    /// Appends an animation (its JSON: name, channels, samplers).
    pub fn push_animation(&mut self, animation: &Value) -> Result<(), IoError> {
        let a = self.raw(animation)?;
        self.animations.push(a);
        Ok(())
    }

    /// The GLB with everything appended.
    pub fn finish(mut self) -> Result<Vec<u8>, IoError> {
        let what = self.what;
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        if let Some(b) = self.buffers.get_mut(0) {
            b["byteLength"] = json!(self.bin.len());
        }
        let to_raw = |v: &[Box<RawValue>]| -> Result<Box<RawValue>, IoError> {
            serde_json::value::to_raw_value(v).map_err(|e| err(what, e.to_string()))
        };
        let buffers = Value::from(std::mem::take(&mut self.buffers));
        let buffers = self.raw(&buffers)?;
        self.doc.insert("bufferViews".into(), to_raw(&self.views)?);
        self.doc
            .insert("accessors".into(), to_raw(&self.accessors)?);
        self.doc
            .insert("animations".into(), to_raw(&self.animations)?);
        self.doc.insert("buffers".into(), buffers);
        let text = serde_json::to_vec(&self.doc).map_err(|e| err(what, e.to_string()))?;
        gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length: 0,
            },
            json: std::borrow::Cow::Owned(text),
            bin: Some(std::borrow::Cow::Owned(self.bin)),
        }
        .to_vec()
        .map_err(|e| err(what, e.to_string()))
    }
}
