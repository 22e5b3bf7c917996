//! `wbwam-fuzz`: fuzzing campaigns over the readers of the workspace (see the library's docs).

use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::Parser;
use wbwam_fuzz::campaign::{self, describe, finding_name, normalize, Finding, Kind, Known, Options, Problem, Report};
use wbwam_fuzz::seeds::Shared;
use wbwam_fuzz::targets::{self, Setup, Verdict};

/// Counts every allocation: an iteration that asks for more than 1 GiB is a finding (see
/// `wbwam_fuzz::alloc` for what is let through and what is refused).
#[global_allocator]
static GUARD: wbwam_fuzz::alloc::Guard = wbwam_fuzz::alloc::Guard;

/// Seeded, structure-aware fuzzing of every reader of wbwam (stable Rust, no libFuzzer).
///
/// Each target's campaign runs in a child process: an abort, a segfault or a reader filling memory
/// (past 3 GiB resident) kills only the child, whose input was saved first; the parent records a
/// `crash` finding and starts another child for the rest of the budget.
///
/// Each iteration mutates a seed input (built by the project's writers, or a real file of
/// ../shared when present), runs one reader on it under catch_unwind and checks that an accepted
/// input gives finite, consistent outputs. A panic, a bad output, an allocation over 1 GiB or a run
/// over the slow limit is a finding: minimized and saved as crates/fuzz/found/TARGET/KIND-HASH.bin
/// (crates/fuzz/local/ when it came from shared data, which must not be committed; a finding already
/// saved there is "known": reported, not saved again). Exits non-zero
/// when a campaign has a new finding (a known one too with --strict).
///
/// Examples:
///   wbwam-fuzz list
///   wbwam-fuzz bvh --seconds 30 --seed 1
///   wbwam-fuzz all --seconds 5
///   wbwam-fuzz bvh --replay crates/fuzz/found/bvh/panic-1234abcd.bin
///   wbwam-fuzz all --replay            (every file of regressions/ and found/)
#[derive(Parser, Debug)]
#[command(name = "wbwam-fuzz", verbatim_doc_comment)]
struct Cli {
    /// A target (`list` prints them with the entry points they call), `all` for every target in
    /// turn, or `list`.
    target: String,
    /// Time budget per target, seconds of iterations (minimizing a new finding comes on top).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Stop a target after this many iterations (whichever of the two limits comes first).
    #[arg(long)]
    iterations: Option<u64>,
    /// Seed of the mutation stream: the same seed gives the same inputs on every machine.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Seconds between progress lines (0: none).
    #[arg(long, default_value_t = 10.0)]
    progress: f64,
    /// A run slower than this many seconds is a finding.
    #[arg(long, default_value_t = 5.0)]
    slow: f64,
    /// Where new findings are saved: OUT/found/TARGET/ and, from shared-data seeds, OUT/local/TARGET/
    /// (default: crates/fuzz, whose local/ git ignores).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Known findings (already in found/ or local/) fail the run too.
    #[arg(long)]
    strict: bool,
    /// Only the built-in seeds, not the files of ../shared/data and ../shared/robots.
    #[arg(long)]
    no_shared: bool,
    /// Do not minimize new findings.
    #[arg(long)]
    no_minimize: bool,
    /// Run these files once instead of a campaign (none: every file of the target's regressions/
    /// and found/ folders; with `all`, of every target).
    #[arg(long, num_args = 0..)]
    replay: Option<Vec<PathBuf>>,
    /// Write each seed of the target(s), encoded, to DIR/TARGET/NN.bin instead of a campaign (to look
    /// at them, or to start a hand-made reproducer from one).
    #[arg(long)]
    dump_seeds: Option<PathBuf>,
    /// Run the campaign in this process (no child: a crash ends the run).
    #[arg(long)]
    no_fork: bool,
    /// Internal: this process is the child of a campaign.
    #[arg(long, hide = true)]
    child: bool,
    /// Internal: the child's crash file.
    #[arg(long, hide = true)]
    crash_file: Option<PathBuf>,
    /// Internal: the child's report file.
    #[arg(long, hide = true)]
    report_file: Option<PathBuf>,
}

/// A campaign's child processes at most (one per crash, then the rest of the budget is dropped).
const MAX_CHILDREN: u64 = 12;
/// The same crash this many times ends a target's campaign (a known hang found in every child
/// would otherwise spend the budget on hang limits).
const REPEATS_TO_STOP: u64 = 3;

fn main() -> ExitCode {
    match real_main() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("wbwam-fuzz: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// True when nothing failed.
fn real_main() -> anyhow::Result<bool> {
    let cli = Cli::parse();
    let all = targets::all();
    if cli.target == "list" {
        for t in &all {
            println!("{:<16} {}", t.name, t.entry);
        }
        return Ok(true);
    }
    let chosen: Vec<_> = if cli.target == "all" {
        all
    } else {
        vec![targets::find(&cli.target).with_context(|| format!("no target `{}` (`wbwam-fuzz list` prints them)", cli.target))?]
    };
    // A reader that fills what it allocated must cost this process, not the training beside it.
    wbwam_fuzz::alloc::prefer_oom_kill();
    let setup = Setup { shared: if cli.no_shared { Shared::none() } else { Shared::find() } };
    let dir = wbwam_fuzz::crate_dir();
    let out = cli.out.clone().unwrap_or_else(|| dir.clone());
    let (found, local) = (out.join("found"), out.join("local"));
    let slow = Duration::from_secs_f64(cli.slow.max(0.001));

    if let Some(to) = &cli.dump_seeds {
        for t in &chosen {
            let h = (t.make)(&setup).with_context(|| format!("building target {}", t.name))?;
            let folder = to.join(t.name);
            std::fs::create_dir_all(&folder).with_context(|| format!("creating {}", folder.display()))?;
            for (i, s) in h.seeds().iter().enumerate() {
                let p = folder.join(format!("{i:02}.bin"));
                std::fs::write(&p, targets::encode(&s.parts, s.enc)).with_context(|| format!("writing {}", p.display()))?;
                println!("{}: {}{}", p.display(), s.name, if s.real { " (shared data: do not commit)" } else { "" });
            }
        }
        return Ok(true);
    }
    if let Some(files) = &cli.replay {
        let mut ok = true;
        for t in &chosen {
            let paths: Vec<PathBuf> = if files.is_empty() {
                ["regressions", "found", "local"]
                    .iter()
                    .flat_map(|d| wbwam_fuzz::seeds::files(&dir.join(d).join(t.name), ".bin"))
                    .collect()
            } else {
                files.clone()
            };
            if paths.is_empty() {
                continue;
            }
            let mut h = (t.make)(&setup).with_context(|| format!("building target {}", t.name))?;
            for p in paths {
                let input = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
                let (outcome, problem) = campaign::replay(h.as_mut(), &input, slow);
                let what = match (&problem, &outcome.verdict) {
                    (Some(pr), _) => {
                        ok = false;
                        format!("FAILS: {}", pr.message)
                    }
                    (None, Ok(Verdict::Rejected(e))) => format!("rejected: {e}"),
                    (None, _) => "accepted".to_owned(),
                };
                println!("{} {}: {what}", t.name, p.display());
            }
        }
        return Ok(ok);
    }

    let opts = Options {
        seconds: cli.seconds,
        iterations: cli.iterations,
        seed: cli.seed,
        progress: cli.progress,
        save_dir: Some(found.clone()),
        local_dir: Some(local.clone()),
        known: Known::load(&[found, dir.join("found")], &[local, dir.join("local")]),
        minimize: !cli.no_minimize,
        slow,
        ..Options::default()
    };
    if !cli.child {
        println!(
            "wbwam-fuzz: seed {}, {} s per target, shared data {}, robots {}, allocation guard {} MiB",
            cli.seed,
            cli.seconds,
            setup.shared.data.as_ref().map_or("absent".into(), |p| p.display().to_string()),
            setup.shared.robots.as_ref().map_or("absent".into(), |p| p.display().to_string()),
            wbwam_fuzz::alloc::REPORT_BYTES >> 20
        );
    }
    let mut reports: Vec<Report> = Vec::new();
    let mut broken: Vec<&str> = Vec::new();
    for t in &chosen {
        let r = if cli.child || cli.no_fork {
            let mut h = (t.make)(&setup).with_context(|| format!("building target {}", t.name))?;
            let seeds = h.seeds().len();
            let real = h.seeds().iter().filter(|s| s.real).count();
            if cli.no_fork {
                eprintln!("[{}] {}", t.name, t.entry);
            }
            eprintln!("[{}] {seeds} seeds, {real} from shared data", t.name);
            let opts = Options { crash_file: cli.crash_file.clone(), report_file: cli.report_file.clone(), ..opts.clone() };
            campaign::run(t.name, h.as_mut(), &opts)
        } else {
            match supervise(t.name, t.entry, &cli, &opts) {
                Ok(r) => r,
                // One target that cannot start must not hide the others' results.
                Err(e) if chosen.len() > 1 => {
                    eprintln!("wbwam-fuzz: {e:#}");
                    broken.push(t.name);
                    continue;
                }
                Err(e) => return Err(e),
            }
        };
        if cli.child {
            // The parent prints the report of all of the campaign's children.
            reports.push(r);
            continue;
        }
        for (s, e) in &r.seed_rejections {
            eprintln!("[{}] warning: seed `{s}` is rejected unmutated: {e}", t.name);
        }
        println!("{}", r.line());
        for f in &r.findings {
            println!("  {}", describe(f));
        }
        reports.push(r);
    }
    if reports.len() > 1 {
        println!("\n{:<16} {:>8} {:>11} {:>9} {:>9} {:>9} {:>9}", "target", "seconds", "iterations", "iter/s", "accepted", "rejected", "findings");
        for r in &reports {
            println!(
                "{:<16} {:>8.1} {:>11} {:>9.1} {:>9} {:>9} {:>5} new {} known",
                r.target,
                r.seconds,
                r.iterations,
                r.rate(),
                r.accepted,
                r.rejected,
                r.new_findings(),
                r.findings.len() - r.new_findings()
            );
        }
    }
    if !broken.is_empty() {
        println!("targets that could not run: {}", broken.join(", "));
    }
    let failed = !broken.is_empty() || reports.iter().any(|r| if cli.strict { !r.findings.is_empty() } else { r.new_findings() > 0 });
    Ok(!failed)
}

/// Removes the scratch folders a dead child `pid` left (a crash skips their `Drop`).
fn remove_scratch(target: &str, pid: u32) {
    let prefix = targets::scratch_prefix(target, pid);
    let tmp = std::env::temp_dir();
    for entry in std::fs::read_dir(&tmp).into_iter().flatten().flatten() {
        if entry.file_name().to_str().is_some_and(|n| n.starts_with(&prefix)) {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// Runs the campaign of `target` in child processes until its budget is spent: a child that dies
/// (abort, signal, the memory watchdog) becomes a `crash` finding with the input it saved, and the
/// next child goes on with another seed stream for the rest of the budget.
fn supervise(target: &str, entry: &str, cli: &Cli, opts: &Options) -> anyhow::Result<Report> {
    let exe = std::env::current_exe().context("finding this program to start its campaign child")?;
    let mut total = Report { target: target.to_owned(), ..Report::default() };
    let started = Instant::now();
    eprintln!("[{target}] {entry}");
    for child in 0..MAX_CHILDREN {
        let remaining = cli.seconds - total.seconds;
        // The wall limit stops a child that crashes before its first report again and again.
        if remaining <= 0.0 || started.elapsed().as_secs_f64() > 2.0 * cli.seconds + 40.0 {
            break;
        }
        let stem = std::env::temp_dir().join(format!("wbwam-fuzz-{}-{target}-{child}", std::process::id()));
        let (crash, report_file) = (stem.with_extension("crash"), stem.with_extension("json"));
        let mut cmd = Command::new(&exe);
        cmd.arg(target).arg("--child").arg("--seconds").arg(remaining.to_string());
        // Each child after a crash gets another stream, not the one that led to the crash.
        cmd.arg("--seed").arg(cli.seed.wrapping_add(child.wrapping_mul(1_000_003)).to_string());
        cmd.arg("--progress").arg(cli.progress.to_string()).arg("--slow").arg(cli.slow.to_string());
        cmd.arg("--crash-file").arg(&crash).arg("--report-file").arg(&report_file);
        if let Some(n) = cli.iterations {
            cmd.arg("--iterations").arg(n.saturating_sub(total.iterations).to_string());
        }
        if let Some(o) = &cli.out {
            cmd.arg("--out").arg(o);
        }
        for (on, flag) in [(cli.no_shared, "--no-shared"), (cli.no_minimize, "--no-minimize")] {
            if on {
                cmd.arg(flag);
            }
        }
        let mut process = cmd.spawn().context("starting the campaign child")?;
        let status = process.wait().context("waiting for the campaign child")?;
        remove_scratch(target, process.id());
        if let Ok(text) = std::fs::read_to_string(&report_file) {
            if let Ok(v) = serde_json::from_str(&text) {
                total.absorb(Report::from_json(&v));
            }
        }
        let _ = std::fs::remove_file(&report_file);
        match status.code() {
            Some(0 | 1) => break,
            Some(2) => anyhow::bail!("the campaign child of {target} failed ({status})"),
            Some(101) => anyhow::bail!("the campaign child of {target} panicked outside a reader ({status}): a bug of wbwam-fuzz, see above"),
            _ => {}
        }
        // The child died: its crash file holds the input, its reason file why.
        let input = std::fs::read(&crash).unwrap_or_default();
        let reason_file = wbwam_fuzz::crash::reason_path(&crash);
        let reason_text = std::fs::read_to_string(&reason_file).unwrap_or_default();
        let _ = std::fs::remove_file(&crash);
        let _ = std::fs::remove_file(&reason_file);
        let mut lines = reason_text.lines();
        let reason = lines.next().filter(|r| !r.is_empty()).map(str::to_owned).unwrap_or_else(|| format!("killed without a word ({status}; out of memory?)"));
        let real = lines.next() == Some("shared");
        let seed = lines.next().unwrap_or("(the crash file does not say)").to_owned();
        let signature = format!("crash: {}", normalize(&reason));
        if let Some(f) = total.findings.iter_mut().find(|f| f.problem.signature == signature) {
            f.hits += 1;
            if f.hits >= REPEATS_TO_STOP {
                eprintln!("[{target}] the same crash {} times: the rest of this target's budget is dropped", f.hits);
                break;
            }
            continue;
        }
        let known = opts.known.get(target, &signature).cloned();
        let uncommitted = !real && known.is_some() && !opts.known.committed(target, &signature);
        let problem = Problem { kind: Kind::Crash, signature, message: format!("the campaign process died ({status}): {reason}") };
        let mut f = Finding { problem, seed, real, iteration: total.iterations, found_len: input.len(), input, saved: None, known, hits: 1 };
        let dir = if real { opts.local_dir.as_ref() } else { opts.save_dir.as_ref() };
        if let (true, Some(dir), false) = (f.known.is_none() || uncommitted, dir, f.input.is_empty()) {
            match campaign::save(dir, target, &f, cli.seed) {
                Ok(p) => f.saved = Some(p),
                Err(e) => eprintln!("[{target}] could not save the crash under {}: {e}", dir.display()),
            }
        }
        eprintln!("[{target}] {} ({})", describe(&f), finding_name(Kind::Crash, &f.problem.signature));
        total.findings.push(f);
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dead_childs_scratch_folders_are_removed_and_no_others() {
        // Process ids above the kernel's maximum (2^22) belong to no live child.
        let (dead, other) = (4_200_000_001, 4_200_000_002);
        let make = |pid| tempfile::Builder::new().prefix(&targets::scratch_prefix("bvh", pid)).tempdir().unwrap().keep();
        let (a, b, c) = (make(dead), make(dead), make(other));
        std::fs::write(a.join("input.bvh"), b"HIERARCHY").unwrap();
        remove_scratch("bvh", dead);
        assert!(!a.exists() && !b.exists(), "the dead child's folders stay");
        assert!(c.exists(), "another process's folder went too");
        std::fs::remove_dir_all(c).unwrap();
    }
}
