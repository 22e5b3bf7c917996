//! The pair store: write/open round trip, split by capture as the corpus, atomic replacement,
//! rejected inputs.

mod common;

use common::{captures, joint_names, sequences, SmoothMap, D_E};
use wbwam_adapter::pairs::{write_pairs, PairSet, DOF_DIR, MOTION_DIR, PAIRS_FILE};
use wbwam_adapter::AdapterError;
use wbwam_corpus::split::{split_of, Split, HELDOUT_FRACTION};
use wbwam_corpus::store::Corpus;
use wbwam_motion::skeleton::POSE_DIM;

#[test]
fn write_open_round_trip_keeps_every_array_and_the_corpus_split() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("pairs");
    let caps = captures(12, 3);
    let mut seqs = sequences(&caps, 45, &SmoothMap::new(1), 2);
    // Two sequences of one capture (two takes of the same recording) share their split side.
    let mut twin = seqs[0].clone();
    twin.id = "synthetic/twin".into();
    seqs.push(twin);
    seqs.reverse(); // input order does not matter
    let summary = write_pairs(&dir, "g1", &joint_names(), seqs.clone()).unwrap();
    assert_eq!((summary.sequences, summary.frames, summary.d_e), (16, 16 * 45, D_E));
    let held_out = seqs.iter().filter(|s| split_of(&s.capture, HELDOUT_FRACTION) == Split::Heldout).count();
    assert!(held_out >= 3);
    assert_eq!(summary.heldout.sequences, held_out);
    assert_eq!(summary.train.frames + summary.heldout.frames, summary.frames);
    assert!(dir.join(PAIRS_FILE).is_file() && dir.join(DOF_DIR).join("shard-00000.safetensors").is_file());
    let names: Vec<String> = std::fs::read_dir(tmp.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names, vec!["pairs".to_string()], "no temporary directory left");

    let set = PairSet::open(&dir).unwrap();
    assert_eq!(set.info().robot, "g1");
    assert_eq!(set.info().joint_names, joint_names());
    assert_eq!(set.info().lacking_joints.len(), 6, "the G1 table: neck, head, collars, toes");
    assert_eq!(set.sequences().len(), 16);
    seqs.sort_by(|a, b| a.id.cmp(&b.id));
    for (i, want) in seqs.iter().enumerate() {
        let got = set.sequence(i);
        assert_eq!(&got, want, "sequence {i} round trips");
        let e = &set.sequences()[i];
        assert_eq!(e.split, split_of(&want.capture, HELDOUT_FRACTION), "{}: the corpus's split rule", e.id);
        assert_eq!(set.dof(i), want.dof.as_slice());
        assert_eq!(set.poses(i), want.poses.as_slice());
    }
    // The 63-D side is a plain corpus that corpus tools open.
    let corpus = Corpus::open(&dir.join(MOTION_DIR)).unwrap();
    assert_eq!(corpus.sequences(), set.sequences());

    // Frame access: every frame of a side once, in order, aligned across dof and poses.
    let train = set.frames(Split::Train);
    let held = set.frames(Split::Heldout);
    assert_eq!(train.len() + held.len(), 16 * 45);
    assert_eq!(held.len(), summary.heldout.frames);
    let r = train.get(47);
    assert_eq!((r.seq, r.frame), (train.sequences()[1], 2));
    let s = set.sequence(r.seq);
    assert_eq!(set.dof_frame(r), &s.dof[2 * D_E..3 * D_E]);
    assert_eq!(set.pose_frame(r), &s.poses[2 * POSE_DIM..3 * POSE_DIM]);
    let spread = held.evenly(10);
    assert_eq!(spread.len(), 10);
    assert_eq!(spread[0], held.get(0));
    assert_eq!(held.evenly(10_000).len(), held.len());
}

#[test]
fn shards_follow_the_corpus_and_writes_replace_atomically() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("pairs");
    let seqs = sequences(&captures(4, 1), 30, &SmoothMap::new(3), 4);
    write_pairs(&dir, "g1", &joint_names(), seqs.clone()).unwrap();
    let old = PairSet::open(&dir).unwrap();
    // Replacing a store: the new one is read, the opened one still reads what it read.
    write_pairs(&dir, "g1", &joint_names(), seqs[..2].to_vec()).unwrap();
    assert_eq!(PairSet::open(&dir).unwrap().sequences().len(), 2);
    assert_eq!(old.sequences().len(), 5);
    // A directory that is not a pair store is not replaced; an interrupted write is not opened.
    let other = tmp.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "keep").unwrap();
    assert!(matches!(write_pairs(&other, "g1", &joint_names(), seqs.clone()), Err(AdapterError::RefuseOverwrite { .. })));
    assert!(matches!(PairSet::open(&other), Err(AdapterError::NotPairs { .. })));
    // A corrupted dof shard is caught by its checksum.
    let shard = dir.join(DOF_DIR).join("shard-00000.safetensors");
    let mut bytes = std::fs::read(&shard).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&shard, &bytes).unwrap();
    let err = PairSet::open(&dir).unwrap_err();
    assert!(err.to_string().contains("sha256"), "{err}");
    // Another format version is refused.
    let info = dir.join(PAIRS_FILE);
    let text = std::fs::read_to_string(&info).unwrap().replacen("\"format_version\": 1", "\"format_version\": 7", 1);
    std::fs::write(&info, text).unwrap();
    assert!(matches!(PairSet::open(&dir), Err(AdapterError::UnsupportedVersion { found: Some(7), .. })));
}

#[test]
fn bad_inputs_are_rejected_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("pairs");
    let seqs = sequences(&captures(3, 1), 20, &SmoothMap::new(5), 6);
    let mut short = seqs.clone();
    short[1].dof.pop();
    assert!(matches!(write_pairs(&dir, "g1", &joint_names(), short), Err(AdapterError::BadSequence { .. })));
    let mut nan = seqs.clone();
    nan[0].dof[3] = f32::NAN;
    assert!(matches!(write_pairs(&dir, "g1", &joint_names(), nan), Err(AdapterError::BadSequence { .. })));
    let mut dup = seqs.clone();
    dup.push(seqs[0].clone());
    assert!(matches!(write_pairs(&dir, "g1", &joint_names(), dup), Err(AdapterError::BadSequence { .. })));
    let mut names = joint_names();
    names[4] = names[3].clone();
    assert!(matches!(write_pairs(&dir, "g1", &names, seqs.clone()), Err(AdapterError::BadJointNames { .. })));
    // The corpus's own checks apply to the 63-D side (here: 60 fps instead of 30).
    let mut fast = seqs.clone();
    fast[2].fps = 60.0;
    assert!(matches!(write_pairs(&dir, "g1", &joint_names(), fast), Err(AdapterError::Corpus(_))));
    assert!(!dir.exists());
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
    assert!(leftovers.is_empty(), "no partial directory left");
}
