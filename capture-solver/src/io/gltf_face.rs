//! Heads with morph targets in glTF: reading a mesh's neutral positions and its morph
//! targets' POSITION deltas (the way Blender, Maya and game engines store blend shapes;
//! shape names from the mesh's `extras.targetNames`, as Blender writes them), writing a head
//! GLB (the synthetic generator's), and appending a morph-target `weights` animation to a
//! GLB with nothing else in it changed (the JSON is edited as JSON and the binary chunk is
//! only appended to, as [`super::gltf_retarget::glb_with_animation`] does).
//!
//! Positions are the mesh's own frame (glTF, Y up, metres), as stored.

use std::borrow::Cow;

use serde_json::{json, Value};

use super::IoError;

fn err(what: &str, msg: impl Into<String>) -> IoError {
    IoError::Format {
        what: what.to_owned(),
        offset: 0,
        msg: msg.into(),
    }
}

/// A triangle mesh with morph targets.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MorphMesh {
    /// The mesh's name.
    pub name: String,
    /// Neutral vertex positions, mesh frame, metres.
    pub positions: Vec<[f32; 3]>,
    /// Triangles, vertex indices (empty when read: only positions and targets are used).
    pub triangles: Vec<[u32; 3]>,
    /// Target names, in the order of `targets`.
    pub target_names: Vec<String>,
    /// Per target, a POSITION delta per vertex.
    pub targets: Vec<Vec<[f32; 3]>>,
    /// The glTF mesh index (when read from a file).
    pub mesh_index: usize,
    /// Nodes that instance the mesh (when read from a file).
    pub nodes: Vec<usize>,
}

/// Reads mesh `mesh` (by name; the first mesh with morph targets when `None`), primitive
/// `primitive`, of a GLB: its positions, morph targets' POSITION deltas and target names.
/// `what` names the file in errors.
pub fn read_morph_mesh(
    bytes: &[u8],
    what: &str,
    mesh: Option<&str>,
    primitive: usize,
) -> Result<MorphMesh, IoError> {
    let gltf =
        gltf::Gltf::from_slice(bytes).map_err(|e| err(what, format!("not a glTF/GLB: {e}")))?;
    let blob = gltf.blob.as_deref();
    let chosen = match mesh {
        Some(name) => gltf
            .meshes()
            .find(|m| m.name() == Some(name))
            .ok_or_else(|| {
                let names: Vec<String> = gltf
                    .meshes()
                    .map(|m| m.name().unwrap_or("(unnamed)").to_owned())
                    .collect();
                err(
                    what,
                    format!("no mesh named {name:?} (the file has {})", names.join(", ")),
                )
            })?,
        None => gltf
            .meshes()
            .find(|m| m.primitives().any(|p| p.morph_targets().len() > 0))
            .ok_or_else(|| {
                err(
                    what,
                    "no mesh has morph targets: a face model's head needs its blend shapes as \
                     glTF morph targets (Blender: shape keys, exported with \"Shape Keys\" on)",
                )
            })?,
    };
    let mesh_name = chosen.name().unwrap_or("(unnamed)").to_owned();
    let prim = chosen.primitives().nth(primitive).ok_or_else(|| {
        err(
            what,
            format!(
                "mesh {mesh_name:?} has {} primitives, no primitive {primitive}",
                chosen.primitives().len()
            ),
        )
    })?;
    if prim.morph_targets().len() == 0 {
        return Err(err(
            what,
            format!("mesh {mesh_name:?} primitive {primitive} has no morph targets"),
        ));
    }
    let reader = prim.reader(|b| match b.source() {
        gltf::buffer::Source::Bin => blob,
        gltf::buffer::Source::Uri(_) => None,
    });
    let positions: Vec<[f32; 3]> = reader
        .read_positions()
        .ok_or_else(|| {
            err(
                what,
                format!("mesh {mesh_name:?}: no POSITION data in the binary chunk"),
            )
        })?
        .collect();
    let mut targets = Vec::new();
    for (t, (pos, _, _)) in reader.read_morph_targets().enumerate() {
        let deltas: Vec<[f32; 3]> = match pos {
            Some(p) => p.collect(),
            None => vec![[0.0; 3]; positions.len()],
        };
        if deltas.len() != positions.len() {
            return Err(err(
                what,
                format!(
                    "mesh {mesh_name:?}: morph target {t} has {} deltas for {} vertices",
                    deltas.len(),
                    positions.len()
                ),
            ));
        }
        targets.push(deltas);
    }
    if let Some(bad) = positions
        .iter()
        .chain(targets.iter().flatten())
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(err(
            what,
            format!("mesh {mesh_name:?}: value {bad} of its positions or deltas is not finite"),
        ));
    }
    // `extras` are not parsed by the gltf crate as built here: read them from the JSON.
    let json_chunk: Cow<[u8]> = match gltf::binary::Glb::from_slice(bytes) {
        Ok(glb) => glb.json,
        Err(_) => Cow::Borrowed(bytes),
    };
    let names: Vec<String> = serde_json::from_slice::<Value>(&json_chunk)
        .ok()
        .and_then(|doc| {
            doc.get("meshes")?
                .get(chosen.index())?
                .get("extras")?
                .get("targetNames")
                .and_then(Value::as_array)
                .map(|a| {
                    a.iter()
                        .map(|n| n.as_str().unwrap_or_default().to_owned())
                        .collect()
                })
        })
        .unwrap_or_default();
    let target_names = (0..targets.len())
        .map(|t| {
            names
                .get(t)
                .filter(|n| !n.is_empty())
                .cloned()
                .unwrap_or_else(|| format!("shape_{t}"))
        })
        .collect();
    let nodes = gltf
        .nodes()
        .filter(|n| n.mesh().is_some_and(|m| m.index() == chosen.index()))
        .map(|n| n.index())
        .collect();
    Ok(MorphMesh {
        name: mesh_name,
        positions,
        triangles: Vec::new(),
        target_names,
        targets,
        mesh_index: chosen.index(),
        nodes,
    })
}

/// Appends `values` (f32) to `bin` as a buffer view; returns its JSON.
fn push_view(bin: &mut Vec<u8>, bytes: &[u8], target: Option<u32>) -> Value {
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let offset = bin.len();
    bin.extend_from_slice(bytes);
    let mut v = json!({ "buffer": 0, "byteOffset": offset, "byteLength": bytes.len() });
    if let Some(t) = target {
        v["target"] = json!(t);
    }
    v
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

fn vec3_min_max(values: &[[f32; 3]]) -> (Value, Value) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for v in values {
        for i in 0..3 {
            lo[i] = lo[i].min(v[i]);
            hi[i] = hi[i].max(v[i]);
        }
    }
    if values.is_empty() {
        (json!([0.0, 0.0, 0.0]), json!([0.0, 0.0, 0.0]))
    } else {
        (json!(lo), json!(hi))
    }
}

/// A GLB holding `mesh` as one node (at the scene's root) with its morph targets, target
/// names in the mesh's `extras.targetNames` and default weights 0.
pub fn head_glb(mesh: &MorphMesh) -> Result<Vec<u8>, IoError> {
    let what = "head glb";
    let n = mesh.positions.len();
    if n == 0 || mesh.triangles.is_empty() {
        return Err(err(what, "the mesh has no vertices or no triangles"));
    }
    if mesh.targets.iter().any(|t| t.len() != n) || mesh.targets.len() != mesh.target_names.len() {
        return Err(err(
            what,
            "morph targets do not match the vertices or the names",
        ));
    }
    if mesh.triangles.iter().flatten().any(|&i| i as usize >= n) {
        return Err(err(what, "a triangle names a vertex out of range"));
    }
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    views.push(push_view(
        &mut bin,
        &f32_bytes(mesh.positions.iter().flatten().copied()),
        Some(34962),
    ));
    let (lo, hi) = vec3_min_max(&mesh.positions);
    accessors.push(
        json!({ "bufferView": 0, "componentType": 5126, "count": n, "type": "VEC3",
                           "min": lo, "max": hi }),
    );
    let indices: Vec<u8> = mesh
        .triangles
        .iter()
        .flatten()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    views.push(push_view(&mut bin, &indices, Some(34963)));
    accessors.push(json!({ "bufferView": 1, "componentType": 5125,
                           "count": mesh.triangles.len() * 3, "type": "SCALAR" }));
    let mut targets = Vec::new();
    for t in &mesh.targets {
        views.push(push_view(
            &mut bin,
            &f32_bytes(t.iter().flatten().copied()),
            Some(34962),
        ));
        let (lo, hi) = vec3_min_max(t);
        accessors.push(
            json!({ "bufferView": views.len() - 1, "componentType": 5126, "count": n,
                               "type": "VEC3", "min": lo, "max": hi }),
        );
        targets.push(json!({ "POSITION": accessors.len() - 1 }));
    }
    let mut doc = json!({
        "asset": { "version": "2.0",
                   "generator": format!("capture-solver {}", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [ { "name": "head", "nodes": [0] } ],
        "nodes": [ { "name": mesh.name, "mesh": 0 } ],
        "meshes": [ {
            "name": mesh.name,
            "primitives": [ { "attributes": { "POSITION": 0 }, "indices": 1, "mode": 4,
                              "targets": targets } ],
            "weights": vec![0.0; mesh.targets.len()],
            "extras": { "targetNames": mesh.target_names },
        } ],
        "buffers": [ { "byteLength": bin.len() } ],
        "bufferViews": views,
        "accessors": accessors,
    });
    if mesh.targets.is_empty() {
        // glTF forbids empty arrays: a mesh without targets has neither key.
        if let Some(m) = doc["meshes"].get_mut(0).and_then(Value::as_object_mut) {
            m.remove("weights");
            m.remove("extras");
        }
        if let Some(p) = doc["meshes"][0]["primitives"]
            .get_mut(0)
            .and_then(Value::as_object_mut)
        {
            p.remove("targets");
        }
    }
    let text = serde_json::to_vec(&doc).map_err(|e| err(what, e.to_string()))?;
    glb_bytes(text, bin, what)
}

fn glb_bytes(json: Vec<u8>, mut bin: Vec<u8>, what: &str) -> Result<Vec<u8>, IoError> {
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: Cow::Owned(json),
        bin: Some(Cow::Owned(bin)),
    }
    .to_vec()
    .map_err(|e| err(what, e.to_string()))
}

/// `original` (a GLB) with one animation `name` added that drives the morph-target
/// `weights` of every node in `nodes`: keyframes at `times_s` (increasing), `weights` row
/// per keyframe (as many values per row as the mesh has targets), linear interpolation.
/// Its accessors and buffer views are appended and its data appended to the binary chunk;
/// nothing else in the file changes.
pub fn glb_with_weights_animation(
    original: &[u8],
    what: &str,
    name: &str,
    nodes: &[usize],
    times_s: &[f32],
    weights: &[f32],
) -> Result<Vec<u8>, IoError> {
    if times_s.is_empty() || nodes.is_empty() {
        return Err(err(what, "no keyframes or no node to animate"));
    }
    if weights.len() % times_s.len() != 0 || weights.is_empty() {
        return Err(err(what, "the weights are not a whole row per keyframe"));
    }
    let mut glb = super::gltf_append::GlbAppend::open(original, what, "the head")?;
    let t0 = times_s.first().copied().unwrap_or(0.0);
    let t1 = times_s.last().copied().unwrap_or(0.0);
    let input = glb.push_f32(times_s, "SCALAR", times_s.len(), Some((t0, t1)))?;
    let output = glb.push_f32(weights, "SCALAR", weights.len(), None)?;
    let channels: Vec<Value> = nodes
        .iter()
        .map(|n| json!({ "sampler": 0, "target": { "node": n, "path": "weights" } }))
        .collect();
    glb.push_animation(&json!({
        "name": name,
        "channels": channels,
        "samplers": [ { "input": input, "output": output, "interpolation": "LINEAR" } ],
    }))?;
    glb.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> MorphMesh {
        MorphMesh {
            name: "Head".into(),
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            target_names: vec!["up".into(), "out".into()],
            targets: vec![
                vec![[0.0, 0.1, 0.0]; 4],
                vec![
                    [0.0, 0.0, 0.0],
                    [0.0, 0.0, 0.2],
                    [0.0, 0.0, 0.0],
                    [0.0, 0.0, 0.0],
                ],
            ],
            ..MorphMesh::default()
        }
    }

    #[test]
    fn a_written_head_reads_back_with_its_targets_and_names() {
        let glb = head_glb(&quad()).expect("writes");
        let m = read_morph_mesh(&glb, "h.glb", None, 0).expect("reads");
        assert_eq!(m.positions, quad().positions);
        assert_eq!(m.targets, quad().targets);
        assert_eq!(m.target_names, ["up", "out"]);
        assert_eq!(m.nodes, [0]);
    }

    #[test]
    fn the_weights_animation_is_appended_and_nothing_else_changes() {
        let glb = head_glb(&quad()).expect("writes");
        let out = glb_with_weights_animation(
            &glb,
            "h.glb",
            "face",
            &[0],
            &[0.0, 0.5],
            &[0.0, 1.0, 0.5, 0.25],
        )
        .expect("appends");
        let before = gltf::binary::Glb::from_slice(&glb).expect("glb");
        let after = gltf::binary::Glb::from_slice(&out).expect("glb");
        let (b0, b1) = (before.bin.expect("bin"), after.bin.expect("bin"));
        assert_eq!(&b1[..b0.len()], &b0[..]);
        let doc = gltf::Gltf::from_slice(&out).expect("valid");
        assert_eq!(doc.animations().count(), 1);
        let m = read_morph_mesh(&out, "h.glb", None, 0).expect("reads");
        assert_eq!(m.targets, quad().targets);
    }

    #[test]
    fn a_glb_without_morph_targets_is_refused_naming_the_file() {
        let mut q = quad();
        q.targets.clear();
        q.target_names.clear();
        let glb = head_glb(&q).expect("writes");
        let e = read_morph_mesh(&glb, "plain.glb", None, 0)
            .expect_err("no targets")
            .to_string();
        assert!(
            e.contains("plain.glb") && e.contains("morph targets"),
            "{e}"
        );
        let e = read_morph_mesh(&glb, "plain.glb", Some("Face"), 0)
            .expect_err("no such mesh")
            .to_string();
        assert!(e.contains("Face"), "{e}");
        assert!(read_morph_mesh(b"junk", "j.glb", None, 0).is_err());
    }
}
