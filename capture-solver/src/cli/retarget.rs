//! `capture-solver retarget`: the solved motion (solved.glb or solved.bvh) onto a character
//! given as a skinned GLB (or a BVH skeleton). Writes `retargeted.glb` (the character, untouched, with one
//! animation added), `retargeted.bvh` (the character's skeleton, its bind pose as rest) and
//! `retarget.json` (the mapping used and the figures), and prints the mapping.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use glam::{DAffine3, DQuat};

use crate::io::{self, gltf_retarget};
use crate::retarget::{self, mapping, Rig, SourceTake};
use crate::skeleton::animation::{AnimJoint, Animation};

/// Arguments of `retarget`.
#[derive(Debug, Clone, clap::Args)]
#[command(
    after_help = "Example:\n  capture-solver retarget --source demo-out/solved.glb --target character.glb --out retargeted"
)]
pub struct RetargetArgs {
    /// The motion: our solved.glb (or any skinned, animated GLB) or solved.bvh (metres).
    #[arg(long)]
    pub source: PathBuf,
    /// The character: a skinned GLB (its first skin is the skeleton), or a BVH skeleton
    /// (metres, its rest pose as bind pose; then only retargeted.bvh is written).
    #[arg(long)]
    pub target: PathBuf,
    /// Output folder (created with its parents).
    #[arg(long)]
    pub out: PathBuf,
    /// JSON object of target joint name → source joint name, replacing or adding to the
    /// pairs found by name.
    #[arg(long)]
    pub mapping: Option<PathBuf>,
    /// Do not keep the source's foot contacts (no leg IK): rotations and root motion only.
    #[arg(long)]
    pub no_foot_lock: bool,
    /// A foot joint is in contact within this height above its lowest in the take, mm.
    #[arg(long, default_value_t = 30.0)]
    pub contact_height_mm: f64,
    /// ... and slower than this, m/s.
    #[arg(long, default_value_t = 0.15)]
    pub contact_speed_mps: f64,
}

fn read_source(path: &Path) -> Result<SourceTake> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("bvh") => {
            let bvh = io::bvh::read_bvh(path).with_context(|| format!("{}", path.display()))?;
            Ok(gltf_retarget::take_from_bvh(&bvh))
        }
        Some("glb") => {
            let bytes =
                std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            let rig = gltf_retarget::rig_from_glb(&bytes, &path.display().to_string())?;
            rig.take
                .with_context(|| format!("{}: no animation to retarget", path.display()))
        }
        _ => bail!(
            "{}: the source must be a .glb or .bvh file (solved.glb, solved.bvh)",
            path.display()
        ),
    }
}

fn read_mapping(path: &Path) -> Result<BTreeMap<String, String>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: expected a JSON object of target joint name to source joint name",
            path.display()
        )
    })
}

/// The target's skeleton as an animation in world-aligned joint frames (BVH's convention:
/// identity rotations at rest), its rest pose the rig's rest pose.
fn target_animation(rig: &Rig, locals: &[DAffine3], rate_hz: f64) -> Animation {
    let n = rig.nodes.len();
    let rest_world = rig.world_from_locals(&rig.rest_locals());
    let joints: Vec<usize> = (0..n).filter(|&i| rig.nodes[i].joint).collect();
    let joint_of: BTreeMap<usize, usize> =
        joints.iter().enumerate().map(|(k, &i)| (i, k)).collect();
    let joint_parent = |i: usize| {
        let mut a = rig.nodes.get(i).and_then(|x| x.parent);
        while let Some(p) = a {
            if let Some(&k) = joint_of.get(&p) {
                return Some(k);
            }
            a = rig.nodes.get(p).and_then(|x| x.parent);
        }
        None
    };
    let rot = |a: &DAffine3| a.to_scale_rotation_translation().1.normalize();
    let anim_joints: Vec<AnimJoint> = joints
        .iter()
        .map(|&i| {
            let parent = joint_parent(i);
            let base = parent
                .and_then(|k| joints.get(k))
                .and_then(|&p| rest_world.get(p))
                .map_or(glam::DVec3::ZERO, |w| w.translation);
            AnimJoint {
                name: rig.nodes[i].name.clone(),
                parent,
                offset_m: rest_world
                    .get(i)
                    .map_or(glam::DVec3::ZERO, |w| w.translation)
                    - base,
                end_site_m: None,
            }
        })
        .collect();
    let frames = locals.len().checked_div(n).unwrap_or(0);
    let mut local_rotations = Vec::with_capacity(frames * joints.len());
    let mut local_translations_m = Vec::with_capacity(frames * joints.len());
    for f in 0..frames {
        let world = rig.world_from_locals(locals.get(f * n..(f + 1) * n).unwrap_or(&[]));
        let aligned: Vec<DQuat> = joints
            .iter()
            .map(|&i| match (world.get(i), rest_world.get(i)) {
                (Some(w), Some(r0)) => (rot(w) * rot(r0).inverse()).normalize(),
                _ => DQuat::IDENTITY,
            })
            .collect();
        for (k, j) in anim_joints.iter().enumerate() {
            let g = aligned.get(k).copied().unwrap_or_default();
            if let Some(p) = j.parent {
                let gp = aligned.get(p).copied().unwrap_or_default();
                local_rotations.push((gp.inverse() * g).normalize());
                local_translations_m.push(j.offset_m);
            } else {
                local_rotations.push(g);
                local_translations_m.push(
                    joints
                        .get(k)
                        .and_then(|&i| world.get(i))
                        .map_or(j.offset_m, |w| w.translation),
                );
            }
        }
    }
    Animation {
        joints: anim_joints,
        rate_hz,
        local_rotations,
        local_translations_m,
    }
}

/// Runs `capture-solver retarget`.
pub fn run(args: &RetargetArgs) -> Result<()> {
    let source = read_source(&args.source)?;
    let target_name = args.target.display().to_string();
    let target_is_bvh = args
        .target
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("bvh"));
    // A GLB target keeps its bytes (the output is that file plus an animation); a BVH target
    // (metres, its rest pose as bind pose) gets a BVH only.
    let (target_rig, glb_target) = if target_is_bvh {
        let bvh = io::bvh::read_bvh(&args.target).with_context(|| target_name.clone())?;
        (gltf_retarget::take_from_bvh(&bvh).rig, None)
    } else {
        let bytes =
            std::fs::read(&args.target).with_context(|| format!("reading {target_name}"))?;
        let rig = gltf_retarget::rig_from_glb(&bytes, &target_name)?;
        (rig.rig.clone(), Some((bytes, rig)))
    };
    let overrides = match &args.mapping {
        Some(p) => read_mapping(p)?,
        None => BTreeMap::new(),
    };
    let pairs = mapping::pair_by_name(
        source
            .rig
            .nodes
            .iter()
            .filter(|n| n.joint)
            .map(|n| n.name.as_str()),
        target_rig
            .nodes
            .iter()
            .filter(|n| n.joint)
            .map(|n| n.name.as_str()),
        &overrides,
    );
    println!("joint mapping (target <- source), {} pairs:", pairs.len());
    for p in &pairs {
        println!("  {:<14} {:<28} <- {}", p.canonical, p.target, p.source);
    }
    let contacts = retarget::ContactConfig {
        enabled: !args.no_foot_lock,
        height_m: args.contact_height_mm * 1e-3,
        speed_mps: args.contact_speed_mps,
        ..retarget::ContactConfig::default()
    };
    let done = retarget::retarget(&source, &target_rig, &pairs, &contacts)
        .with_context(|| format!("retargeting {} onto {target_name}", args.source.display()))?;
    let r = &done.report;
    println!(
        "foot contacts kept (left, right): {:?}{}",
        r.contacts,
        if contacts.enabled {
            ""
        } else {
            " (--no-foot-lock)"
        }
    );
    println!(
        "rest alignment: up to {:.1} deg; legs {} m -> {} m, root motion x{:.3}; {} frames at {:.1} Hz",
        r.alignment_rad.iter().copied().fold(0.0, f64::max).to_degrees(),
        r.source_leg_m.map_or("?".into(), |x| format!("{x:.3}")),
        r.target_leg_m.map_or("?".into(), |x| format!("{x:.3}")),
        r.leg_scale,
        r.frames,
        done.rate_hz
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut written = Vec::new();
    if let Some((bytes, glb_rig)) = &glb_target {
        let tracks = gltf_retarget::tracks_from_locals(
            &glb_rig.gltf_nodes,
            &done.locals,
            &done.rotated,
            done.translated,
        );
        let glb = gltf_retarget::glb_with_animation(
            bytes,
            &target_name,
            "retargeted",
            done.rate_hz,
            &tracks,
        )?;
        let glb_path = args.out.join("retargeted.glb");
        io::write_atomic(&glb_path, |w| std::io::Write::write_all(w, &glb))?;
        written.push(glb_path);
    }
    let anim = target_animation(&target_rig, &done.locals, done.rate_hz);
    let bvh_path = args.out.join("retargeted.bvh");
    io::write_text_atomic(
        &bvh_path,
        &io::bvh::write_bvh(&io::bvh_export::bvh_from_animation(&anim)),
    )?;
    written.push(bvh_path);
    let json_path = args.out.join("retarget.json");
    let report = serde_json::json!({
        "source": args.source.display().to_string(),
        "target": target_name,
        "mapping": pairs.iter().map(|p| serde_json::json!({
            "canonical": p.canonical, "target": p.target, "source": p.source,
        })).collect::<Vec<_>>(),
        "report": r,
    });
    io::write_text_atomic(&json_path, &serde_json::to_string_pretty(&report)?)?;
    written.push(json_path);
    for p in &written {
        println!("wrote {}", p.display());
    }
    Ok(())
}
