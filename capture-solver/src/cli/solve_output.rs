//! The solve's files written as the solution comes, in constant memory: `solved.bvh`,
//! `solved.glb`, `ik_frames.csv`, `solved_joints.csv`, `solved.mot` and `joint_angles.csv`.
//!
//! Each block of solved frames goes at once into `ik_frames.csv` (its rows need nothing
//! else); its local transforms are computed from the coordinates (once: the only forward
//! kinematics the writer does), and the coordinates and local transforms go into a spool
//! beside the outputs (`.solved.coordinates.spool-PID`, 8 bytes per coordinate and 56 per
//! joint and frame); the per-joint facts the files' headers need (the first frame's pose,
//! which joints' translations move) are kept as the blocks pass. At the end the spool is read
//! back once, a block at a time, into the GLB (whose samples go straight to their places in
//! the file) and the text files together. What is held is one block and the skeleton, not
//! the solution, and the files are byte-identical to writing the whole solution at once
//! (tested with several block sizes). Every file is a temporary until
//! [`SolveWriter::finish`] renames it into place; an error or a dropped writer leaves none.

use std::fs::File;
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::{DAffine3, DQuat, DVec3};

use crate::io::gltf_markers::MarkerPoints;
use crate::io::temp;
use crate::io::{self, bvh_export, mot};
use crate::skeleton::animation::{AnimJoint, Animation, AnimationLayout};
use crate::skeleton::ik::{FrameReport, SkeletonTake, Termination};
use crate::skeleton::Skeleton;

/// Frames read back from the spool at a time.
const READ_FRAMES: usize = 4096;

/// A file being written under its temporary name, with the solve's error messages.
struct Pending(temp::Pending);

impl Pending {
    fn create(target: &Path, tag: &str) -> Result<Self> {
        temp::Pending::create(target, tag)
            .map(Self)
            .with_context(|| format!("creating a temporary beside {}", target.display()))
    }

    fn text(&mut self, f: impl FnOnce(&mut dyn std::fmt::Write) -> std::fmt::Result) -> Result<()> {
        io::write_text_to(&mut self.0.w, f)
            .with_context(|| format!("writing {}", self.0.target.display()))
    }

    /// Flushes and renames the file into place; returns its path.
    fn commit(self) -> Result<PathBuf> {
        let what = self.0.target.display().to_string();
        self.0.commit().with_context(|| format!("writing {what}"))
    }
}

/// The solve's outputs, written as blocks of the solution come (see the module doc).
pub struct SolveWriter {
    out: PathBuf,
    skeleton: Skeleton,
    joints: Vec<AnimJoint>,
    rate_hz: f64,
    frames: usize,
    spool: Pending,
    ik_frames: Pending,
    /// Local transforms of the first frame.
    first: Vec<DAffine3>,
    /// Per joint, whether its local translation moved from the first frame's.
    varies: Vec<bool>,
    /// Σ rms² · markers, Σ markers and the largest residual over the frames so far.
    sum2: f64,
    count: usize,
    max: Option<f64>,
    too_few_markers: usize,
}

impl SolveWriter {
    /// A writer of `skeleton`'s solution at `rate_hz` into `out` (which must exist).
    pub fn new(out: &Path, skeleton: &Skeleton, rate_hz: f64) -> Result<Self> {
        let spool = Pending::create(&out.join("solved.coordinates"), "spool")?;
        let mut ik_frames = Pending::create(&out.join("ik_frames.csv"), "tmp")?;
        ik_frames.text(|w| {
            writeln!(
                w,
                "frame,markers_used,rms_mm,max_mm,worst_marker,iterations,termination,final_cost,cold_start"
            )
        })?;
        let joints = Animation::from_coordinates(skeleton, &[], rate_hz).joints;
        Ok(Self {
            out: out.to_owned(),
            skeleton: skeleton.clone(),
            varies: vec![false; joints.len()],
            joints,
            rate_hz,
            frames: 0,
            spool,
            ik_frames,
            first: Vec::new(),
            sum2: 0.0,
            count: 0,
            max: None,
            too_few_markers: 0,
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// RMS and largest marker residual over the frames so far, metres (as
    /// [`SkeletonTake::marker_rms_max_m`] gives them for the whole solution).
    pub fn marker_rms_max_m(&self) -> (Option<f64>, Option<f64>) {
        (
            (self.count > 0).then(|| (self.sum2 / self.count as f64).sqrt()),
            self.max,
        )
    }

    /// Frames so far with too few markers to solve.
    pub fn too_few_markers(&self) -> usize {
        self.too_few_markers
    }

    /// Takes the next frames of the solution (coordinates and reports, the reports' `frame`
    /// counted over the take).
    pub fn push(&mut self, block: &SkeletonTake) -> Result<()> {
        let frames = block.frame_count();
        let dof = self.skeleton.dof_count();
        let Some(coordinates) = block.coordinates.get(..frames * dof) else {
            anyhow::bail!(
                "a solved block of {} coordinates does not hold {frames} frames of {dof}",
                block.coordinates.len()
            );
        };
        for r in &block.reports {
            self.report(r)?;
        }
        let anim = Animation::from_coordinates(&self.skeleton, coordinates, self.rate_hz);
        if self.frames == 0 && frames > 0 {
            self.first = anim.locals(0);
        }
        let first_m: Vec<DVec3> = self.first.iter().map(|a| a.translation).collect();
        anim.block()
            .mark_varying_translations(&first_m, &mut self.varies);
        // One record per frame: the coordinates, then every joint's local rotation and
        // translation (what the read-back pass would otherwise compute again).
        let n = self.joints.len();
        let mut bytes = Vec::with_capacity(frames * (dof + 7 * n) * 8);
        for f in 0..anim.frame_count() {
            let (Some(q), Some(r), Some(t)) = (
                coordinates.get(f * dof..(f + 1) * dof),
                anim.local_rotations.get(f * n..(f + 1) * n),
                anim.local_translations_m.get(f * n..(f + 1) * n),
            ) else {
                anyhow::bail!("frame {f} of a solved block has no local transforms");
            };
            let values = q
                .iter()
                .copied()
                .chain(r.iter().flat_map(DQuat::to_array))
                .chain(t.iter().flat_map(DVec3::to_array));
            for v in values {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        self.spool
            .0
            .w
            .write_all(&bytes)
            .with_context(|| format!("writing {}", self.spool.0.temp.path().display()))?;
        self.frames += frames;
        Ok(())
    }

    fn report(&mut self, r: &FrameReport) -> Result<()> {
        if let Some(rms) = r.rms_m {
            self.sum2 += rms * rms * r.markers_used as f64;
            self.count += r.markers_used;
        }
        if let Some(m) = r.max_m {
            self.max = Some(self.max.map_or(m, |x| x.max(m)));
        }
        if r.termination == Termination::TooFewMarkers {
            self.too_few_markers += 1;
        }
        let skeleton = &self.skeleton;
        let mm = |v: Option<f64>| v.map(|x| (x * 1e3).to_string()).unwrap_or_default();
        let worst = r
            .worst_marker
            .and_then(|m| skeleton.markers.get(m))
            .map_or("", |m| m.name.as_str());
        let term = serde_json::to_value(r.termination)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        let line = format!(
            "{},{},{},{},{worst},{},{term},{},{}",
            r.frame,
            r.markers_used,
            mm(r.rms_m),
            mm(r.max_m),
            r.iterations,
            r.final_cost,
            r.cold_start
        );
        self.ik_frames.text(|w| writeln!(w, "{line}"))
    }

    /// Writes every output and renames them into place: `solved.bvh`, `solved.glb` (with
    /// `markers` as animated points when given; their frames are the solution's),
    /// `ik_frames.csv`, `solved_joints.csv`, `solved.mot` and `joint_angles.csv`; returns
    /// their paths in that order.
    pub fn finish(self, markers: Option<&MarkerPoints>) -> Result<Vec<PathBuf>> {
        let Self {
            out,
            skeleton,
            joints,
            rate_hz,
            frames,
            spool,
            ik_frames,
            first,
            varies,
            ..
        } = self;
        let spool_path = spool.0.temp.path().to_owned();
        let (_, spool_guard) = spool
            .0
            .close()
            .with_context(|| format!("writing {}", spool_path.display()))?;
        let layout = AnimationLayout {
            joints: &joints,
            rate_hz,
            frames,
            first,
            translation_varies: varies,
        };
        let dof = skeleton.dof_count();
        let file =
            File::open(&spool_path).with_context(|| format!("reading {}", spool_path.display()))?;
        let mut source = SpoolBlocks {
            r: BufReader::new(file),
            left: frames,
            dof,
            joints: joints.len(),
            path: spool_path.clone(),
        };
        let mut text = TextFiles::create(&out, &skeleton, &layout)?;
        let mut anim = Animation {
            joints: joints.clone(),
            rate_hz,
            local_rotations: Vec::new(),
            local_translations_m: Vec::new(),
        };

        // One pass over the spool: each block's samples go to their places in solved.glb
        // and its rows to the text files.
        let mut glb = Pending::create(&out.join("solved.glb"), "tmp")?;
        {
            let mut failed = None;
            let what = glb.0.target.display().to_string();
            let written =
                io::gltf::write_glb(&mut glb.0.w, &what, &layout, "solved", markers, |visit| {
                    let block = match source.next() {
                        Ok(Some(block)) => block,
                        Ok(None) => return Ok(true),
                        Err(e) => {
                            failed = Some(e);
                            return Ok(true);
                        }
                    };
                    anim.local_rotations = block.rotations;
                    anim.local_translations_m = block.translations_m;
                    visit(anim.block())?;
                    if let Err(e) = text.write_block(&anim, &block.coordinates) {
                        failed = Some(e);
                        return Ok(true);
                    }
                    Ok(false)
                });
            if let Some(e) = failed {
                return Err(e);
            }
            written?;
        }
        drop(spool_guard);
        let [bvh, joints_csv, mot_file, angles] = text.commit()?;
        Ok(vec![
            bvh,
            glb.commit()?,
            ik_frames.commit()?,
            joints_csv,
            mot_file,
            angles,
        ])
    }
}

/// The text outputs (`solved.bvh`, `solved_joints.csv`, `solved.mot`, `joint_angles.csv`)
/// being written a block of frames at a time.
struct TextFiles {
    bvh: Pending,
    joints_csv: Pending,
    mot_file: Pending,
    angles: Pending,
    hierarchy: crate::io::bvh::Bvh,
    order: Vec<(usize, usize)>,
    rotation: Vec<bool>,
    dof: usize,
    rate_hz: f64,
    /// Frames written so far.
    f0: usize,
}

impl TextFiles {
    /// Creates the four files in `out` and writes their heads.
    fn create(out: &Path, skeleton: &Skeleton, layout: &AnimationLayout) -> Result<Self> {
        let frames = layout.frames;
        let mut bvh = Pending::create(&out.join("solved.bvh"), "tmp")?;
        let mut joints_csv = Pending::create(&out.join("solved_joints.csv"), "tmp")?;
        let mut mot_file = Pending::create(&out.join("solved.mot"), "tmp")?;
        let mut angles = Pending::create(&out.join("joint_angles.csv"), "tmp")?;
        let hierarchy = bvh_export::bvh_hierarchy(layout);
        let order = hierarchy.row_order();
        bvh.text(|w| hierarchy.write_head(w, frames))?;
        joints_csv.text(|w| writeln!(w, "frame,joint,x_m,y_m,z_m"))?;
        let table = mot::MotTable {
            name: "solved".into(),
            in_degrees: true,
            columns: mot::coordinate_names(skeleton),
            time_s: Vec::new(),
            rows: Vec::new(),
        };
        mot_file.text(|w| mot::write_mot_head(w, &table, frames))?;
        angles.text(|w| mot::write_joint_angles_head(w, skeleton))?;
        Ok(Self {
            bvh,
            joints_csv,
            mot_file,
            angles,
            hierarchy,
            order,
            rotation: mot::coordinate_is_rotation(skeleton),
            dof: skeleton.dof_count(),
            rate_hz: layout.rate_hz,
            f0: 0,
        })
    }

    /// Writes the rows of the next frames: `anim` holds their local transforms, and
    /// `coordinates` the same frames' coordinates.
    fn write_block(&mut self, anim: &Animation, coordinates: &[f64]) -> Result<()> {
        let (f0, rate_hz) = (self.f0, self.rate_hz);
        let count = anim.frame_count();
        let hierarchy = &mut self.hierarchy;
        hierarchy.frame_count = count;
        hierarchy.motion = vec![0.0; count * hierarchy.channel_count];
        bvh_export::set_frames(hierarchy, 0, anim.block());
        let order = &self.order;
        self.bvh
            .text(|w| (0..count).try_for_each(|f| hierarchy.write_row(w, order, f)))?;
        self.joints_csv.text(|w| {
            for f in 0..count {
                for (j, p) in anim.world_from_joints(f).iter().enumerate() {
                    let name = anim.joints.get(j).map_or("", |x| x.name.as_str());
                    writeln!(
                        w,
                        "{},{name},{},{},{}",
                        f0 + f,
                        p.translation.x,
                        p.translation.y,
                        p.translation.z
                    )?;
                }
            }
            Ok(())
        })?;
        let rows: Vec<(f64, Vec<f64>)> = coordinates
            .chunks_exact(self.dof.max(1))
            .take(count)
            .enumerate()
            .map(|(f, q)| ((f0 + f) as f64 / rate_hz, mot::mot_row(q, &self.rotation)))
            .collect();
        self.mot_file.text(|w| {
            rows.iter()
                .try_for_each(|(t, row)| mot::write_mot_row(w, *t, row))
        })?;
        self.angles.text(|w| {
            rows.iter()
                .enumerate()
                .try_for_each(|(f, (t, row))| mot::write_joint_angles_row(w, *t, f0 + f, row))
        })?;
        self.f0 += count;
        Ok(())
    }

    /// Renames the files into place: bvh, joints, mot, joint angles.
    fn commit(self) -> Result<[PathBuf; 4]> {
        Ok([
            self.bvh.commit()?,
            self.joints_csv.commit()?,
            self.mot_file.commit()?,
            self.angles.commit()?,
        ])
    }
}

/// One block read back from the spool: frames × coordinates, frames × joints local
/// rotations and translations.
struct SpooledBlock {
    coordinates: Vec<f64>,
    rotations: Vec<DQuat>,
    translations_m: Vec<DVec3>,
}

/// The spooled frames, read back a block at a time.
struct SpoolBlocks {
    r: BufReader<File>,
    left: usize,
    dof: usize,
    joints: usize,
    path: PathBuf,
}

impl SpoolBlocks {
    fn next(&mut self) -> Result<Option<SpooledBlock>> {
        if self.left == 0 {
            return Ok(None);
        }
        let frames = self.left.min(READ_FRAMES);
        let (dof, n) = (self.dof, self.joints);
        let mut bytes = vec![0u8; frames * (dof + 7 * n) * 8];
        self.r
            .read_exact(&mut bytes)
            .with_context(|| format!("reading back {}", self.path.display()))?;
        self.left -= frames;
        let values: Vec<f64> = bytes
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
            .collect();
        let mut block = SpooledBlock {
            coordinates: Vec::with_capacity(frames * dof),
            rotations: Vec::with_capacity(frames * n),
            translations_m: Vec::with_capacity(frames * n),
        };
        for record in values.chunks_exact(dof + 7 * n) {
            let (q, rest) = record.split_at(dof);
            let (r, t) = rest.split_at(4 * n);
            block.coordinates.extend_from_slice(q);
            block.rotations.extend(
                r.chunks_exact(4)
                    .filter_map(|v| <[f64; 4]>::try_from(v).ok())
                    .map(DQuat::from_array),
            );
            block.translations_m.extend(
                t.chunks_exact(3)
                    .filter_map(|v| <[f64; 3]>::try_from(v).ok())
                    .map(DVec3::from_array),
            );
        }
        Ok(Some(block))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{self, body::procedural_walk};

    fn solution(frames: usize) -> (Skeleton, SkeletonTake) {
        let motion = procedural_walk(frames as f64 / 60.0, 60.0);
        let markers = synthetic::markers::plug_in_gait(&motion).expect("places");
        let body = super::super::solve::scene_skeleton(&motion, &markers).expect("builds");
        let coordinates: Vec<f64> = (0..motion.frame_count())
            .flat_map(|f| crate::skeleton::default::truth_coordinates(&body, &motion, f))
            .collect();
        let reports = (0..motion.frame_count())
            .map(|f| FrameReport {
                frame: f,
                markers_used: 30 + f % 7,
                rms_m: (f % 5 != 0).then_some(1e-3 * (1.0 + f as f64 / 100.0)),
                max_m: (f % 5 != 0).then_some(3e-3),
                worst_marker: (f % 3 == 0).then_some(f % 10),
                iterations: f % 4,
                termination: if f % 11 == 0 {
                    Termination::TooFewMarkers
                } else {
                    Termination::StepTolerance
                },
                final_cost: 0.25 * f as f64,
                cold_start: f == 0,
            })
            .collect();
        (
            body.skeleton.clone(),
            SkeletonTake {
                dof_count: body.skeleton.dof_count(),
                coordinates,
                reports,
            },
        )
    }

    fn block(take: &SkeletonTake, from: usize, to: usize) -> SkeletonTake {
        let n = take.dof_count;
        SkeletonTake {
            dof_count: n,
            coordinates: take.coordinates[from * n..to * n].to_vec(),
            reports: take.reports[from..to].to_vec(),
        }
    }

    fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut names: Vec<_> = std::fs::read_dir(dir)
            .expect("lists")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
            .into_iter()
            .map(|n| {
                let bytes = std::fs::read(dir.join(&n)).expect("reads");
                (n, bytes)
            })
            .collect()
    }

    #[test]
    fn the_files_do_not_depend_on_how_the_solution_was_cut() {
        let (skeleton, take) = solution(9000);
        let frames = take.frame_count();
        assert!(frames > 2 * READ_FRAMES, "more than two read-back blocks");
        let root = std::env::temp_dir().join(format!("solve-output-{}", std::process::id()));
        let mut outputs = Vec::new();
        for cuts in [
            vec![frames],
            vec![1, 4095, 4097, frames],
            vec![300, 301, 7000, frames],
        ] {
            let dir = root.join(format!("{}", outputs.len()));
            std::fs::create_dir_all(&dir).expect("creates");
            let mut w = SolveWriter::new(&dir, &skeleton, 60.0).expect("creates");
            let mut from = 0;
            for to in cuts {
                w.push(&block(&take, from, to)).expect("pushes");
                from = to;
            }
            assert_eq!(w.marker_rms_max_m(), take.marker_rms_max_m());
            assert_eq!(w.too_few_markers(), frames.div_ceil(11));
            let written = w.finish(None).expect("finishes");
            assert_eq!(written.len(), 6);
            outputs.push(files(&dir));
        }
        // Only the six outputs are left: no spool, no temporary.
        let names: Vec<&str> = outputs[0].iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "ik_frames.csv",
                "joint_angles.csv",
                "solved.bvh",
                "solved.glb",
                "solved.mot",
                "solved_joints.csv"
            ]
        );
        assert_eq!(outputs[0], outputs[1]);
        assert_eq!(outputs[0], outputs[2]);
        // The same bytes as the whole-solution writers give.
        let anim = Animation::from_solution(&skeleton, &take, 60.0);
        let glb = io::gltf::glb_from_animation(&anim, "solved").expect("writes");
        let bvh = io::bvh::write_bvh(&bvh_export::bvh_from_animation(&anim));
        let find = |name: &str| {
            &outputs[0]
                .iter()
                .find(|(n, _)| n == name)
                .expect("written")
                .1
        };
        assert!(*find("solved.glb") == glb, "solved.glb differs");
        assert!(
            *find("solved.bvh") == bvh.into_bytes(),
            "solved.bvh differs"
        );
        let mut text = String::new();
        mot::write_mot_into(
            &mut text,
            &mot::mot_from_solution(&skeleton, &take, 60.0, "solved"),
        )
        .expect("formats");
        assert!(
            *find("solved.mot") == text.into_bytes(),
            "solved.mot differs"
        );
        let mut text = String::new();
        mot::write_joint_angles_csv_into(&mut text, &skeleton, &take, 60.0).expect("formats");
        assert!(
            *find("joint_angles.csv") == text.into_bytes(),
            "joint_angles.csv differs"
        );
        // The GLB is a valid container that gltf reads back, and re-packs to the same bytes.
        let doc = gltf::Glb::from_slice(&glb).expect("reads");
        assert_eq!(doc.to_vec().expect("packs"), glb);
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn a_dropped_writer_leaves_nothing() {
        let (skeleton, take) = solution(100);
        let dir = std::env::temp_dir().join(format!("solve-output-drop-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("creates");
        let mut w = SolveWriter::new(&dir, &skeleton, 60.0).expect("creates");
        w.push(&take).expect("pushes");
        drop(w);
        assert!(files(&dir).is_empty());
        std::fs::remove_dir_all(&dir).ok();
    }
}
