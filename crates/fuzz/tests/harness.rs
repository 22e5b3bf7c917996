//! The harness tested: regressions replay clean, every target runs a small seeded budget without a
//! new finding, the mutation engine is deterministic for a seed, and a deliberately broken toy
//! reader (a panic; an allocation of 2 GiB) is caught, minimized and reported.

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::SeedableRng;
use wbwam_fuzz::campaign::{self, Kind, Known, Options};
use wbwam_fuzz::targets::{self, encode, Enc, Harness, Part, Seed, Setup, Verdict};
use wbwam_fuzz::Rng;

/// The allocation guard, as in the binary (the alloc test needs it).
#[global_allocator]
static GUARD: wbwam_fuzz::alloc::Guard = wbwam_fuzz::alloc::Guard;

/// The allocation counters and the panic hook are per process: tests that run campaigns in this
/// process take turns.
static IN_PROCESS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    IN_PROCESS.lock().unwrap_or_else(|e| e.into_inner())
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_wbwam-fuzz")
}

fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every regression reproducer replays clean against its target, each target in a child process
/// (a regression that crashes again must fail this test, not end the test binary).
#[test]
fn regressions_replay_clean() {
    let root = crate_dir().join("regressions");
    let mut replayed = 0;
    for t in targets::all() {
        let files = wbwam_fuzz::seeds::files(&root.join(t.name), ".bin");
        if files.is_empty() {
            continue;
        }
        replayed += files.len();
        let out = Command::new(bin()).arg(t.name).arg("--no-shared").arg("--replay").args(&files).output().expect("run wbwam-fuzz");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{}: a regression fails again ({}):\n{text}\n{}", t.name, out.status, String::from_utf8_lossy(&out.stderr));
        for f in &files {
            assert!(text.contains(&f.display().to_string()), "{} not replayed:\n{text}", f.display());
        }
    }
    eprintln!("{replayed} regression files replayed");
}

/// Every target runs 200 seeded iterations from the built-in seeds without a new finding (known
/// ones, in `found/`, are open bugs reported to the readers' owners). Run through the binary, so
/// that a crash (an abort, a stack overflow) is a finding of the supervisor, not the end of this test.
#[test]
fn every_target_runs_a_seeded_budget() {
    let out_dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin())
        .args(["all", "--iterations", "200", "--seconds", "120", "--no-shared", "--progress", "0", "--no-minimize", "--seed", "0"])
        .arg("--out")
        .arg(out_dir.path())
        .output()
        .expect("run wbwam-fuzz");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}");
    assert!(out.status.success(), "new findings or a broken target ({}):\n{stdout}\n{stderr}", out.status);
    for t in targets::all() {
        let line = stdout.lines().find(|l| l.starts_with(&format!("{}: ", t.name))).unwrap_or_else(|| panic!("no report line of {}:\n{stdout}", t.name));
        assert!(!line.contains("allocation guard not installed") || line.contains(" 0 iterations"), "{line}");
    }
    // Every built-in seed is accepted as it is: a seed the reader rejects exercises nothing.
    assert!(!stderr.contains("is rejected unmutated"), "{stderr}");
    // Nothing new was saved.
    assert!(wbwam_fuzz::seeds::files(&out_dir.path().join("found"), "").is_empty());
}

/// The same seed gives the same mutants; another seed gives others.
#[test]
fn mutation_engine_is_deterministic() {
    let _serial = serial();
    let setup = Setup::default();
    for name in ["bvh", "humanoid-npz", "policy-obs", "mp4", "corpus-shard", "lerobot-parquet", "stage1-config"] {
        let t = targets::find(name).unwrap();
        let h = (t.make)(&setup).unwrap();
        let mutants = |seed: u64| -> Vec<Vec<u8>> {
            let mut rng = Rng::seed_from_u64(seed);
            let others: Vec<&[u8]> = h.seeds().iter().map(|s| s.parts[0].1.as_slice()).collect();
            (0..60)
                .map(|i| {
                    let s = &h.seeds()[i % h.seeds().len()];
                    let mut parts = s.parts.clone();
                    for _ in 0..3 {
                        h.mutate(&mut rng, &mut parts, &others);
                    }
                    let mut bytes = encode(&parts, s.enc);
                    h.mutate_raw(&mut rng, s.enc, &mut bytes);
                    bytes
                })
                .collect()
        };
        let (a, b, c) = (mutants(7), mutants(7), mutants(8));
        assert_eq!(a, b, "{name}: the same seed gave other mutants");
        assert_ne!(a, c, "{name}: another seed gave the same mutants");
        let seeds: Vec<Vec<u8>> = h.seeds().iter().map(|s| encode(&s.parts, s.enc)).collect();
        assert!(a.iter().filter(|m| !seeds.contains(m)).count() > 50, "{name}: mutants should differ from the seeds");
    }
    // A whole campaign, counts included, is reproducible too.
    let t = targets::find("stage2-config").unwrap();
    let run = |seed| {
        let mut h = (t.make)(&setup).unwrap();
        let opts = Options { iterations: Some(500), seconds: 60.0, seed, progress: 0.0, ..Options::default() };
        let r = campaign::run(t.name, h.as_mut(), &opts);
        (r.iterations, r.accepted, r.rejected)
    };
    assert_eq!(run(3), run(3));
}

/// A reader of `key = number` lines that panics on an absurd number (any the mutations put in:
/// NaN, infinities, 1e308), or allocates 2 GiB when a line says `alloc`.
struct Toy {
    seeds: Vec<Seed>,
}

impl Toy {
    fn new() -> Toy {
        let text: String = (0..20).map(|i| format!("key{i} = {}.5\n", i * 3)).collect();
        Toy { seeds: vec![Seed::one("toy", text.into_bytes(), Enc::Plain)] }
    }
}

impl Harness for Toy {
    fn seeds(&self) -> &[Seed] {
        &self.seeds
    }

    fn mutate(&self, rng: &mut Rng, parts: &mut Vec<Part>, others: &[&[u8]]) {
        let dict = wbwam_fuzz::mutate::Dict::default().with(&["alloc"]);
        wbwam_fuzz::mutate::text::mutate(rng, &mut parts[0].1, wbwam_fuzz::mutate::text::Flavor::Plain, &dict, others);
    }

    fn run(&mut self, input: &[u8]) -> Verdict {
        let text = String::from_utf8_lossy(input);
        for token in text.split_whitespace() {
            if token == "alloc" {
                let v: Vec<u8> = Vec::with_capacity(2 << 30);
                return Verdict::Rejected(format!("reserved {} bytes", v.capacity()));
            }
            if let Ok(v) = token.parse::<f64>() {
                if !v.is_finite() || v.abs() > 1e300 {
                    panic!("toy reader: absurd value {v}");
                }
            }
        }
        Verdict::Accepted
    }
}

#[test]
fn a_panicking_toy_reader_is_caught_and_minimized() {
    let _serial = serial();
    let mut toy = Toy::new();
    let seed_len = toy.seeds[0].parts[0].1.len();
    let opts = Options { iterations: Some(3000), seconds: 60.0, progress: 0.0, ..Options::default() };
    let r = campaign::run("toy", &mut toy, &opts);
    let panic = r.findings.iter().find(|f| f.problem.kind == Kind::Panic).expect("the toy's panic is found");
    assert!(panic.problem.signature.contains("toy reader: absurd value"), "{}", panic.problem.signature);
    assert!(panic.problem.signature.contains("tests/harness.rs"), "where it panicked: {}", panic.problem.signature);
    assert!(panic.input.len() < seed_len / 4, "minimized from {seed_len} to {} bytes: {:?}", panic.input.len(), String::from_utf8_lossy(&panic.input));
    // The minimized input still fails the same way.
    let (_, p) = campaign::replay(&mut toy, &panic.input, opts.slow);
    assert_eq!(p.map(|p| p.signature), Some(panic.problem.signature.clone()));
    // The campaign went on after the panic: the rest of the iterations ran.
    assert_eq!(r.iterations, 3000);
    assert!(r.accepted > 0);
}

#[test]
fn an_allocation_over_the_limit_is_a_finding_not_an_abort() {
    let _serial = serial();
    let mut toy = Toy::new();
    let (outcome, problem) = campaign::replay(&mut toy, b"key = 1\nalloc\n", std::time::Duration::from_secs(5));
    assert!(wbwam_fuzz::alloc::installed());
    assert!(matches!(outcome.verdict, Ok(Verdict::Rejected(_))), "{:?}", outcome.verdict);
    let problem = problem.expect("2 GiB is over the limit");
    assert_eq!(problem.kind, Kind::Alloc, "{problem:?}");
    assert!(outcome.usage.largest >= 2 << 30);
    // Below the limit is no finding.
    let (_, none) = campaign::replay(&mut toy, b"key = 1\n", std::time::Duration::from_secs(5));
    assert_eq!(none, None);
}

#[test]
fn known_findings_are_recognized_by_signature() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("toy");
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join("panic-1.txt"), "signature: panic: x.rs: boom N\nmessage: boom 3\n").unwrap();
    let known = Known::load(&[dir.path().to_path_buf()], &[]);
    assert_eq!(known.len(), 1);
    assert_eq!(known.get("toy", "panic: x.rs: boom N"), Some(&folder.join("panic-1.bin")));
    assert!(known.committed("toy", "panic: x.rs: boom N"));
    assert!(!Known::load(&[], &[dir.path().to_path_buf()]).committed("toy", "panic: x.rs: boom N"));
    assert_eq!(known.get("bvh", "panic: x.rs: boom N"), None);
    // The signature of a finding ignores numbers and paths, so one bug is one file.
    assert_eq!(campaign::normalize("index 78 out of range for /tmp/x/y.bvh"), campaign::normalize("index 126 out of range for /tmp/z.bvh"));
}

/// Every target builds from the built-in seeds alone (a fresh checkout without ../shared).
#[test]
fn every_target_builds_without_shared_data() {
    let setup = Setup::default();
    for t in targets::all() {
        let h = (t.make)(&setup).unwrap_or_else(|e| panic!("{}: {e:#}", t.name));
        assert!(!h.seeds().is_empty(), "{}", t.name);
        assert!(h.seeds().iter().all(|s| !s.real), "{}", t.name);
    }
    let names: Vec<&str> = targets::all().iter().map(|t| t.name).collect();
    let mut sorted = names.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), names.len(), "target names are unique");
    assert!(Path::new(bin()).is_file());
}
