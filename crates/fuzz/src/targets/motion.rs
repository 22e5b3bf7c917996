//! Human motion readers: BVH (plain and gzip) and the SMPL-family npz files (AMASS, per-frame
//! SMPL-X), plus the canonical npz that `wbwam motion convert` writes.

use wbwam_motion::bvh::Bvh;
use wbwam_motion::npz::{read_canonical_npz, write_canonical_npz};
use wbwam_motion::smpl::{read_smpl_npz, SmplMotion, SmplOptions};
use wbwam_motion::source::{load_motion, Loaded};
use wbwam_motion::CanonicalMotion;

use super::{input_path, npz_seed, scratch, write_input, Enc, Harness, Kind, Seed, Setup, Simple, TargetDef, Verdict};
use crate::finite;
use crate::mutate::npy::{encode, f32s, f64s, unicode};
use crate::mutate::text::Flavor;
use crate::seeds;

/// The motion targets.
pub fn targets() -> Vec<TargetDef> {
    vec![
        TargetDef { name: "bvh", entry: "wbwam_motion::bvh::Bvh::read, wbwam_motion::source::load_motion (a .bvh file)", make: |s| bvh(s, false) },
        TargetDef { name: "bvh-gz", entry: "wbwam_motion::bvh::Bvh::read, wbwam_motion::source::load_motion (a .bvh.gz file)", make: |s| bvh(s, true) },
        TargetDef { name: "amass-npz", entry: "wbwam_motion::smpl::read_smpl_npz, wbwam_motion::source::load_motion (AMASS `poses` layout)", make: amass },
        TargetDef { name: "smplx-npz", entry: "wbwam_motion::smpl::read_smpl_npz, wbwam_motion::source::load_motion (per-frame SMPL-X layout)", make: smplx },
        TargetDef { name: "canonical-npz", entry: "wbwam_motion::npz::read_canonical_npz", make: canonical },
    ]
}

/// Checks of a canonical motion: positive fps, finite arrays of whole frames.
pub fn check_motion(what: &str, m: &CanonicalMotion) -> Result<(), String> {
    finite::positive(&format!("{what}.fps"), m.fps)?;
    finite::all(&format!("{what}.poses"), &m.poses)?;
    finite::all(&format!("{what}.root_orient"), &m.root_orient)?;
    finite::all(&format!("{what}.trans"), &m.trans)?;
    let t = m.frames();
    if m.poses.len() != t * 63 || m.root_orient.len() != 3 * t || m.trans.len() != 3 * t {
        return Err(format!(
            "inconsistent {what}: {} pose floats, {} root_orient, {} trans",
            m.poses.len(),
            m.root_orient.len(),
            m.trans.len()
        ));
    }
    Ok(())
}

fn check_bvh(b: &Bvh) -> Result<(), String> {
    finite::positive("frame_time", b.frame_time)?;
    finite::all("values", &b.values)?;
    for (j, joint) in b.joints.iter().enumerate() {
        finite::all(&format!("joints[{j}].offset"), &joint.offset)?;
        if let Some(e) = joint.end_site {
            finite::all(&format!("joints[{j}].end_site"), &e)?;
        }
    }
    let declared: usize = b.joints.iter().map(|j| j.channels.len()).sum();
    if declared != b.channels || (b.channels > 0 && b.values.len() % b.channels != 0) {
        return Err(format!("inconsistent bvh: {} channels declared by joints, {} per frame, {} values", declared, b.channels, b.values.len()));
    }
    Ok(())
}

fn check_loaded(l: &Loaded) -> Result<(), String> {
    finite::positive("native.fps", l.native.fps)?;
    finite::all("native.values", &l.native.values)?;
    check_motion("motion", &l.motion)
}

/// The BVH seeds: the synthetic generator's four kinds of clip, and the smallest file of each rig
/// folder of the shared data, each cut to a few frames.
fn bvh_seeds(setup: &Setup, enc: Enc) -> Vec<Seed> {
    let mut seeds: Vec<Seed> = wbwam_motion::synthetic::generate(7, 1, 0.5, 30.0)
        .into_iter()
        .map(|c| Seed::one(format!("synthetic {}", c.name), c.bvh.into_bytes(), enc))
        .collect();
    if let Some(data) = &setup.shared.data {
        for dir in ["cmu/mb31", "cmu/daz", "cmu/cc", "cmu/max31", "bandai/dataset-1/data", "humanoid/lafan1_human_bvh"] {
            let Some(path) = seeds::smallest(&data.join(dir), ".bvh.gz") else { continue };
            let Some(text) = seeds::read_maybe_gz(&path) else { continue };
            let text = seeds::trim_bvh(&String::from_utf8_lossy(&text), 12);
            seeds.push(Seed::one(format!("shared {dir}/{}", path.file_name().unwrap_or_default().to_string_lossy()), text.into_bytes(), enc).real());
        }
    }
    seeds
}

const BVH_WORDS: &[&str] = &["HIERARCHY", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:", "Frame", "Time:", "Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"];

fn bvh(setup: &Setup, gz: bool) -> anyhow::Result<Box<dyn Harness>> {
    let enc = if gz { Enc::Gzip } else { Enc::Plain };
    let dir = scratch(if gz { "bvh-gz" } else { "bvh" })?;
    let path = input_path(&dir, if gz { "input.bvh.gz" } else { "input.bvh" });
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        Verdict::of(Bvh::read(&path), check_bvh).then(|| Verdict::of(load_motion(&path, None, 30.0), check_loaded))
    };
    Ok(Box::new(Simple::new(bvh_seeds(setup, enc), Kind::Text(Flavor::Bvh), BVH_WORDS, Box::new(run))))
}

/// A smooth (T, width) array of axis-angle-sized values.
fn wave(t: usize, width: usize, scale: f64) -> Vec<f64> {
    (0..t * width).map(|i| scale * ((i % width) as f64 * 0.37 + (i / width) as f64 * 0.11).sin()).collect()
}

fn member(name: &str, bytes: Vec<u8>) -> (String, Vec<u8>) {
    (format!("{name}.npy"), bytes)
}

/// SMPL-family checks: the motion, the shape coefficients, the raw maximum.
fn check_smpl(s: &SmplMotion) -> Result<(), String> {
    check_motion("motion", &s.motion)?;
    finite::all("betas", &s.betas)?;
    finite::one("raw_max_abs_axis_angle", s.raw_max_abs_axis_angle)
}

fn smpl_harness(target: &'static str, seeds: Vec<Seed>) -> anyhow::Result<Box<dyn Harness>> {
    let dir = scratch(target)?;
    let path = input_path(&dir, "input.npz");
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        Verdict::of(read_smpl_npz(&path, &SmplOptions::default()), check_smpl)
            .then(|| Verdict::of(load_motion(&path, None, 30.0), check_loaded))
    };
    let words = ["poses", "trans", "betas", "gender", "mocap_framerate", "mocap_frame_rate", "fps", "body_pose", "global_orient", "root_orient", "transl", "dmpls"];
    Ok(Box::new(Simple::new(seeds, Kind::Npz, &words, Box::new(run))))
}

/// AMASS-style seeds: SMPL+H (156), SMPL-X (165) and SMPL (72) `poses`, with `trans`, a frame rate
/// under each of its names, `betas` and `gender`; one compressed as `np.savez_compressed` does.
fn amass(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let t = 10;
    let mut seeds = Vec::new();
    for (width, fps_key, enc) in [(156, "mocap_framerate", Enc::ZipStored), (165, "mocap_frame_rate", Enc::ZipDeflated), (72, "fps", Enc::ZipStored)] {
        let parts = vec![
            member("poses", encode("<f8", &[t, width], &f64s(&wave(t, width, 0.4)))),
            member("trans", encode("<f8", &[t, 3], &f64s(&wave(t, 3, 1.0)))),
            member(fps_key, encode("<f8", &[], &f64s(&[120.0]))),
            member("betas", encode("<f8", &[16], &f64s(&[0.1; 16]))),
            member("gender", encode("<U6", &[], &unicode("female", 6))),
        ];
        seeds.push(Seed { name: format!("synthetic AMASS width {width}"), real: false, parts, enc });
    }
    smpl_harness("amass-npz", seeds)
}

/// Per-frame SMPL-X seeds: `global_orient`/`body_pose`/`transl` (float32, as estimators write),
/// per-frame `betas`, `fps`; and the `root_orient`/`trans`, (T, 21, 3) and (T, 69) variants.
fn smplx(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let t = 8;
    let f32w = |width: usize, scale: f64| f32s(&wave(t, width, scale).iter().map(|&v| v as f32).collect::<Vec<f32>>());
    let a = vec![
        member("global_orient", encode("<f4", &[t, 3], &f32w(3, 0.5))),
        member("body_pose", encode("<f4", &[t, 63], &f32w(63, 0.4))),
        member("transl", encode("<f4", &[t, 3], &f32w(3, 1.0))),
        member("betas", encode("<f4", &[t, 10], &f32w(10, 0.2))),
        member("fps", encode("<f8", &[], &f64s(&[30.0]))),
    ];
    let b = vec![
        member("root_orient", encode("<f8", &[t, 3], &f64s(&wave(t, 3, 0.5)))),
        member("body_pose", encode("<f8", &[t, 21, 3], &f64s(&wave(t, 63, 0.4)))),
        member("trans", encode("<f8", &[t, 3], &f64s(&wave(t, 3, 1.0)))),
        member("mocap_framerate", encode("<i8", &[], &60i64.to_le_bytes())),
    ];
    let c = vec![
        member("global_orient", encode("<f8", &[t, 3], &f64s(&wave(t, 3, 0.5)))),
        member("body_pose", encode("<f8", &[t, 69], &f64s(&wave(t, 69, 0.4)))),
        member("fps", encode("<f4", &[], &f32s(&[25.0]))),
    ];
    let seeds = vec![
        Seed { name: "synthetic SMPL-X per-frame float32".into(), real: false, parts: a, enc: Enc::ZipStored },
        Seed { name: "synthetic SMPL-X root_orient (T, 21, 3)".into(), real: false, parts: b, enc: Enc::ZipDeflated },
        Seed { name: "synthetic SMPL (T, 69) without transl".into(), real: false, parts: c, enc: Enc::ZipStored },
    ];
    smpl_harness("smplx-npz", seeds)
}

/// The canonical npz, written by the project's writer from a smooth synthetic motion.
fn canonical(_: &Setup) -> anyhow::Result<Box<dyn Harness>> {
    let dir = scratch("canonical-npz")?;
    let t = 6;
    let to32 = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
    let motion = CanonicalMotion { fps: 30.0, poses: to32(wave(t, 63, 0.4)), root_orient: to32(wave(t, 3, 0.5)), trans: to32(wave(t, 3, 1.0)) };
    let seed_path = dir.path().join("seed.npz");
    write_canonical_npz(&seed_path, &motion, "wbwam-synth")?;
    let seeds = vec![npz_seed("canonical npz of a synthetic motion", &seed_path)?];
    let path = input_path(&dir, "input.npz");
    let run = move |input: &[u8]| {
        let _keep = &dir;
        if let Err(v) = write_input(&path, input) {
            return v;
        }
        Verdict::of(read_canonical_npz(&path), |(m, _)| check_motion("motion", m))
    };
    let words = ["poses", "root_orient", "trans", "fps", "joint_names", "parents", "rest_offsets", "source_rig"];
    Ok(Box::new(Simple::new(seeds, Kind::Npz, &words, Box::new(run))))
}

