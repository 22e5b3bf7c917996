//! A campaign: iterations of mutate, run, check for one target within a budget, findings minimized
//! and saved, a progress line now and then, and a report.
//!
//! Findings are saved as `DIR/TARGET/KIND-HASH.bin` (the bytes of the file the reader read) with
//! `KIND-HASH.txt` beside it (the signature on the first line, then the message, the seed and how to
//! replay). The hash is of the signature (kind, where, normalized message), so the same bug found
//! twice is one file. New findings go to `found/` (`--out`), or to `local/` (ignored by git) when
//! they derive from a shared-data seed. A finding whose signature is already in `found/` or
//! `local/` is *known*: counted and reported, not saved again, and it fails the campaign only with
//! `--strict`.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering::SeqCst};
use std::sync::{Mutex, Once};
use std::time::{Duration, Instant};

use rand::{Rng as _, SeedableRng};

use crate::alloc::{self, Usage};
use crate::minimize::{self, Budget};
use crate::mutate::{stack_depth, MAX_INPUT};
use crate::targets::{encode, Harness, Part, Verdict};
use crate::{crash, Rng};

/// What kind of finding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    /// The reader panicked.
    Panic,
    /// The reader accepted the input and returned a non-finite or inconsistent value.
    BadOutput,
    /// One iteration asked for more than [`alloc::REPORT_BYTES`] at once or in all.
    Alloc,
    /// One iteration took longer than the campaign's slow limit.
    Slow,
    /// The process died (abort, signal, the memory watchdog): recorded by the parent process.
    Crash,
}

impl Kind {
    /// The name in file names and reports.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Panic => "panic",
            Kind::BadOutput => "bad-output",
            Kind::Alloc => "alloc",
            Kind::Slow => "slow",
            Kind::Crash => "crash",
        }
    }
}

/// A failure of one run: its kind, the signature that identifies the bug, the full message.
#[derive(Clone, Debug, PartialEq)]
pub struct Problem {
    /// Kind.
    pub kind: Kind,
    /// `kind: where: normalized message`: equal for the same bug on different inputs.
    pub signature: String,
    /// What happened, in full (the panic message and location, the failed check).
    pub message: String,
}

/// A caught panic: its message and where it was raised, when the hook saw it.
#[derive(Clone, Debug, PartialEq)]
pub struct Panicked {
    /// The payload as text.
    pub message: String,
    /// `file:line:column`, when known.
    pub location: Option<String>,
}

/// One run of a reader.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// The verdict, or the panic.
    pub verdict: Result<Verdict, Panicked>,
    /// What it allocated.
    pub usage: Usage,
    /// How long it took.
    pub elapsed: Duration,
}

thread_local! {
    static IN_RUN: Cell<bool> = const { Cell::new(false) };
    /// Whether this thread runs a campaign (its panics outside a reader are the harness's own).
    static CAMPAIGN_THREAD: Cell<bool> = const { Cell::new(false) };
    static LAST_HERE: RefCell<Option<(String, String)>> = const { RefCell::new(None) };
}
/// Campaigns running (panics on other threads, rayon's, are recorded while any is).
static ACTIVE: AtomicUsize = AtomicUsize::new(0);
/// The last panic seen on a thread that is not running a reader itself (a rayon worker).
static LAST_ELSEWHERE: Mutex<Option<(String, String)>> = Mutex::new(None);
static HOOK: Once = Once::new();

fn payload_text(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_owned()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(a panic payload that is not text)".to_owned()
    }
}

/// Installs, once, a panic hook that stays silent for panics inside a reader run (or on any thread
/// while a campaign runs) and records their location, and defers to the previous hook otherwise.
pub fn install_hook() {
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let location = info.location().map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column())).unwrap_or_default();
            let record = (payload_text(info.payload()), location);
            if IN_RUN.with(Cell::get) {
                LAST_HERE.with(|l| *l.borrow_mut() = Some(record));
            } else if ACTIVE.load(SeqCst) > 0 && !CAMPAIGN_THREAD.with(Cell::get) {
                // A reader's helper thread (rayon): its panic reaches the reader's caller.
                *LAST_ELSEWHERE.lock().unwrap_or_else(|e| e.into_inner()) = Some(record);
            } else {
                // The harness itself: a bug of this crate, to be seen.
                previous(info);
            }
        }));
    });
}

/// Counts a running campaign for the hook while alive.
struct Active;

impl Active {
    fn enter() -> Active {
        install_hook();
        CAMPAIGN_THREAD.with(|c| c.set(true));
        ACTIVE.fetch_add(1, SeqCst);
        Active
    }
}

impl Drop for Active {
    fn drop(&mut self) {
        ACTIVE.fetch_sub(1, SeqCst);
        CAMPAIGN_THREAD.with(|c| c.set(false));
    }
}

/// Runs the harness's reader on `input` once, catching a panic, counting allocations and time.
/// `real` and `seed`: whether the input derives from shared data and from which seed (written into
/// a crash's reason file).
pub fn execute(h: &mut dyn Harness, input: &[u8], real: bool, seed: &str) -> Outcome {
    install_hook();
    crash::set_current(input, real, seed);
    LAST_HERE.with(|l| *l.borrow_mut() = None);
    *LAST_ELSEWHERE.lock().unwrap_or_else(|e| e.into_inner()) = None;
    let start_live = alloc::begin();
    let t0 = Instant::now();
    IN_RUN.with(|c| c.set(true));
    let r = catch_unwind(AssertUnwindSafe(|| h.run(input)));
    IN_RUN.with(|c| c.set(false));
    let elapsed = t0.elapsed();
    let usage = alloc::end(start_live);
    crash::clear_current();
    let verdict = r.map_err(|payload| {
        let message = payload_text(payload.as_ref());
        let here = LAST_HERE.with(|l| l.borrow_mut().take());
        let elsewhere = LAST_ELSEWHERE.lock().unwrap_or_else(|e| e.into_inner()).take();
        let location = here.or(elsewhere).map(|(_, loc)| loc).filter(|l| !l.is_empty());
        Panicked { message, location }
    });
    Outcome { verdict, usage, elapsed }
}

/// A message reduced to what identifies the bug: numbers become `N`, paths `<path>`.
pub fn normalize(message: &str) -> String {
    let mut out = String::new();
    for word in message.split_whitespace() {
        if !out.is_empty() {
            out.push(' ');
        }
        if word.contains('/') {
            out.push_str("<path>");
            continue;
        }
        let mut in_digits = false;
        for c in word.chars().filter(|c| !c.is_control()) {
            if c.is_ascii_digit() {
                if !in_digits {
                    out.push('N');
                }
                in_digits = true;
            } else {
                in_digits = false;
                out.push(c);
            }
        }
        if out.len() > 160 {
            break;
        }
    }
    out.chars().take(160).collect()
}

/// `text` with the contents of every `[...]` replaced by `_`.
fn unbracket(text: &str) -> String {
    let mut out = String::new();
    let mut depth = 0usize;
    for c in text.chars() {
        match c {
            '[' => {
                if depth == 0 {
                    out.push_str("[_");
                }
                depth += 1;
            }
            ']' if depth > 0 => {
                depth -= 1;
                if depth == 0 {
                    out.push(']');
                }
            }
            _ if depth > 0 => {}
            _ => out.push(c),
        }
    }
    out
}

/// A panic's source file without line and column, and dependencies' without the registry prefix
/// (`mp4-0.14.0/src/mp4box/stts.rs`), so that an edit elsewhere in the file keeps the signature.
fn source_file(location: &str) -> String {
    let file = location.split(':').next().unwrap_or(location);
    match file.find("/registry/src/") {
        Some(i) => {
            let rest = &file[i + "/registry/src/".len()..];
            rest.split_once('/').map_or(rest, |(_, r)| r).to_owned()
        }
        None => file.to_owned(),
    }
}

/// `text` cut to `n` characters, control characters escaped (an error may quote a whole mutated
/// field, NUL bytes and all).
pub fn shorten(text: &str, n: usize) -> String {
    let mut s = String::new();
    for (i, c) in text.chars().enumerate() {
        if i == n {
            s.push_str(" [...]");
            break;
        }
        if c.is_control() {
            s.extend(c.escape_default());
        } else {
            s.push(c);
        }
    }
    s
}

/// The finding an outcome is, if any (a panic first, then a bad output, an allocation, slowness).
pub fn classify(o: &Outcome, slow: Duration) -> Option<Problem> {
    match &o.verdict {
        Err(p) => {
            let at = p.location.as_deref().map(source_file).unwrap_or_else(|| "unknown location".into());
            let message = shorten(&format!("panicked at {}: {}", p.location.as_deref().unwrap_or("?"), p.message), 600);
            return Some(Problem { kind: Kind::Panic, signature: format!("panic: {at}: {}", normalize(&p.message)), message });
        }
        Ok(Verdict::Bad(m)) => {
            // The value after ` = ` is the input's, not the bug's; so are indices and names in
            // brackets (a NaN in any column of a file is one bug, not one per column name).
            let what = m.split(" = ").next().unwrap_or(m);
            let signature = format!("bad-output: {}", normalize(&unbracket(what)));
            return Some(Problem { kind: Kind::BadOutput, signature, message: shorten(m, 600) });
        }
        Ok(_) => {}
    }
    if o.usage.over() {
        let mib = |b: usize| b as f64 / (1 << 20) as f64;
        let message = format!(
            "allocated {:.0} MiB in one request and {:.0} MiB in all (the limit is {} MiB); the reader then {}",
            mib(o.usage.largest),
            mib(o.usage.peak_rise),
            alloc::REPORT_BYTES >> 20,
            match &o.verdict {
                Ok(Verdict::Accepted) => "accepted the input".to_owned(),
                Ok(Verdict::Rejected(e)) => format!("rejected it: {}", shorten(e, 300)),
                _ => "failed".to_owned(),
            }
        );
        let which = if o.usage.largest > alloc::REPORT_BYTES { "one request" } else { "in all" };
        return Some(Problem { kind: Kind::Alloc, signature: format!("alloc: over the limit {which}"), message });
    }
    if o.elapsed > slow {
        let message = format!("one run took {:.1} s (the limit is {:.1} s)", o.elapsed.as_secs_f64(), slow.as_secs_f64());
        return Some(Problem { kind: Kind::Slow, signature: "slow: over the limit".into(), message });
    }
    None
}

/// How long one input may run before the watchdog calls it a hang: twice the slow limit, at least
/// 10 s (slow machines, a training run beside the campaign).
pub fn hang_limit(slow: Duration) -> Duration {
    (slow * 2).max(Duration::from_secs(10))
}

/// FNV-1a, for stable file names and per-target seed streams.
pub fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The file name (without extension) of a finding with this signature.
pub fn finding_name(kind: Kind, signature: &str) -> String {
    format!("{}-{:08x}", kind.name(), fnv(signature.as_bytes()) as u32)
}

/// Signatures of the findings already saved, per target: committed ones (`found/`) and local ones
/// (`local/`, derived from shared data, which a fresh clone lacks).
#[derive(Clone, Debug, Default)]
pub struct Known {
    map: HashMap<(String, String), (PathBuf, bool)>,
}

impl Known {
    /// Reads the `.txt` of every finding under each of the `committed` and `local` roots
    /// (`ROOT/TARGET/NAME.txt`, first line `signature: ...`).
    pub fn load(committed: &[PathBuf], local: &[PathBuf]) -> Known {
        let mut map = HashMap::new();
        // Local first, so that a committed copy of the same signature wins.
        for (root, is_committed) in local.iter().map(|r| (r, false)).chain(committed.iter().map(|r| (r, true))) {
            for target in std::fs::read_dir(root).into_iter().flatten().flatten() {
                let tname = target.file_name().to_string_lossy().into_owned();
                for f in std::fs::read_dir(target.path()).into_iter().flatten().flatten() {
                    let p = f.path();
                    if p.extension().is_some_and(|e| e == "txt") {
                        if let Some(sig) = std::fs::read_to_string(&p).ok().and_then(|t| t.lines().next().and_then(|l| l.strip_prefix("signature: ")).map(str::to_owned)) {
                            map.insert((tname.clone(), sig), (p.with_extension("bin"), is_committed));
                        }
                    }
                }
            }
        }
        Known { map }
    }

    /// The saved reproducer of this target's finding with `signature`, if known.
    pub fn get(&self, target: &str, signature: &str) -> Option<&PathBuf> {
        self.map.get(&(target.to_owned(), signature.to_owned())).map(|(p, _)| p)
    }

    /// Whether the finding with `signature` is known from a committed reproducer (`found/`).
    pub fn committed(&self, target: &str, signature: &str) -> bool {
        self.map.get(&(target.to_owned(), signature.to_owned())).is_some_and(|(_, c)| *c)
    }

    /// How many are known.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
}

/// How a campaign runs.
#[derive(Clone, Debug)]
pub struct Options {
    /// Wall-time budget, seconds (minimization of new findings comes on top).
    pub seconds: f64,
    /// Stop after this many iterations (whichever of the two comes first).
    pub iterations: Option<u64>,
    /// The seed of the mutation stream (mixed with the target's name).
    pub seed: u64,
    /// Seconds between progress lines on stderr; 0 for none.
    pub progress: f64,
    /// Where new findings from built-in seeds are saved (`found/`); `None`: not saved.
    pub save_dir: Option<PathBuf>,
    /// Where new findings from shared-data seeds are saved (`local/`, ignored by git).
    pub local_dir: Option<PathBuf>,
    /// Findings already saved.
    pub known: Known,
    /// Whether to minimize new findings.
    pub minimize: bool,
    /// Limits of one minimization.
    pub budget: Budget,
    /// A run slower than this is a finding.
    pub slow: Duration,
    /// Where a crash writes its input (default: [`crash::default_path`]).
    pub crash_file: Option<PathBuf>,
    /// Where the report is written as JSON, every 200 ms and at the end (for the parent
    /// process of the binary, which sums the reports of a campaign's restarts).
    pub report_file: Option<PathBuf>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            seconds: 10.0,
            iterations: None,
            seed: 0,
            progress: 10.0,
            save_dir: None,
            local_dir: None,
            known: Known::default(),
            minimize: true,
            budget: Budget::default(),
            slow: Duration::from_secs(5),
            crash_file: None,
            report_file: None,
        }
    }
}

/// One finding of a campaign.
#[derive(Clone, Debug)]
pub struct Finding {
    /// What went wrong.
    pub problem: Problem,
    /// The seed its input was mutated from.
    pub seed: String,
    /// Whether that seed is shared data.
    pub real: bool,
    /// The iteration that found it.
    pub iteration: u64,
    /// Bytes of the input as found.
    pub found_len: usize,
    /// The (minimized) input: the bytes of the file the reader read.
    pub input: Vec<u8>,
    /// Where it was saved.
    pub saved: Option<PathBuf>,
    /// The reproducer already saved for this signature, when it was known.
    pub known: Option<PathBuf>,
    /// Iterations that hit it (the first included).
    pub hits: u64,
}

/// What a campaign did.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// The target.
    pub target: String,
    /// Seconds spent iterating (without minimization).
    pub seconds: f64,
    /// Iterations run.
    pub iterations: u64,
    /// Inputs the reader accepted (and whose outputs passed the checks).
    pub accepted: u64,
    /// Inputs the reader rejected with an error.
    pub rejected: u64,
    /// Distinct findings.
    pub findings: Vec<Finding>,
    /// Seeds the reader rejected unmutated (a seed should be valid; printed as a warning).
    pub seed_rejections: Vec<(String, String)>,
    /// Whether the allocation guard was active.
    pub guarded: bool,
}

impl Report {
    /// The report as JSON (findings without their input bytes).
    pub fn to_json(&self) -> serde_json::Value {
        let findings: Vec<serde_json::Value> = self
            .findings
            .iter()
            .map(|f| {
                serde_json::json!({
                    "kind": f.problem.kind.name(), "signature": f.problem.signature, "message": f.problem.message,
                    "seed": f.seed, "real": f.real, "iteration": f.iteration, "found_len": f.found_len,
                    "len": f.input.len(), "saved": f.saved, "known": f.known, "hits": f.hits,
                })
            })
            .collect();
        serde_json::json!({
            "target": self.target, "seconds": self.seconds, "iterations": self.iterations, "accepted": self.accepted,
            "rejected": self.rejected, "guarded": self.guarded, "findings": findings,
            "seed_rejections": self.seed_rejections,
        })
    }

    /// A report read back from [`Report::to_json`] (inputs empty; `len` bytes each were saved).
    pub fn from_json(v: &serde_json::Value) -> Report {
        let s = |v: &serde_json::Value, k: &str| v[k].as_str().unwrap_or_default().to_owned();
        let kind = |name: &str| match name {
            "panic" => Kind::Panic,
            "bad-output" => Kind::BadOutput,
            "alloc" => Kind::Alloc,
            "slow" => Kind::Slow,
            _ => Kind::Crash,
        };
        let findings = v["findings"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|f| Finding {
                        problem: Problem { kind: kind(&s(f, "kind")), signature: s(f, "signature"), message: s(f, "message") },
                        seed: s(f, "seed"),
                        real: f["real"].as_bool().unwrap_or(false),
                        iteration: f["iteration"].as_u64().unwrap_or(0),
                        found_len: f["found_len"].as_u64().unwrap_or(0) as usize,
                        input: vec![0; f["len"].as_u64().unwrap_or(0) as usize],
                        saved: f["saved"].as_str().map(PathBuf::from),
                        known: f["known"].as_str().map(PathBuf::from),
                        hits: f["hits"].as_u64().unwrap_or(1),
                    })
                    .collect()
            })
            .unwrap_or_default();
        let seed_rejections = v["seed_rejections"]
            .as_array()
            .map(|a| a.iter().map(|p| (p[0].as_str().unwrap_or_default().to_owned(), p[1].as_str().unwrap_or_default().to_owned())).collect())
            .unwrap_or_default();
        Report {
            target: s(v, "target"),
            seconds: v["seconds"].as_f64().unwrap_or(0.0),
            iterations: v["iterations"].as_u64().unwrap_or(0),
            accepted: v["accepted"].as_u64().unwrap_or(0),
            rejected: v["rejected"].as_u64().unwrap_or(0),
            findings,
            seed_rejections,
            guarded: v["guarded"].as_bool().unwrap_or(false),
        }
    }

    /// Adds the counts and findings of a later part of the same campaign (after a crash restart).
    pub fn absorb(&mut self, later: Report) {
        self.seconds += later.seconds;
        self.iterations += later.iterations;
        self.accepted += later.accepted;
        self.rejected += later.rejected;
        self.guarded |= later.guarded;
        for f in later.findings {
            match self.findings.iter_mut().find(|g| g.problem.signature == f.problem.signature) {
                Some(g) => g.hits += f.hits,
                None => self.findings.push(f),
            }
        }
        for r in later.seed_rejections {
            if !self.seed_rejections.contains(&r) {
                self.seed_rejections.push(r);
            }
        }
    }

    /// Iterations per second.
    pub fn rate(&self) -> f64 {
        if self.seconds > 0.0 {
            self.iterations as f64 / self.seconds
        } else {
            0.0
        }
    }

    /// Findings not known before this campaign.
    pub fn new_findings(&self) -> usize {
        self.findings.iter().filter(|f| f.known.is_none()).count()
    }

    /// The one-line summary.
    pub fn line(&self) -> String {
        format!(
            "{}: {:.1} s, {} iterations, {:.1} iterations/s, accepted {}, rejected {}, findings {} ({} new, {} known){}",
            self.target,
            self.seconds,
            self.iterations,
            self.rate(),
            self.accepted,
            self.rejected,
            self.findings.len(),
            self.new_findings(),
            self.findings.len() - self.new_findings(),
            if self.guarded { "" } else { " [allocation guard not installed]" }
        )
    }
}

/// Saves a finding's input and description under `dir/target/` (`campaign_seed` for the record);
/// returns the `.bin` path.
pub fn save(dir: &Path, target: &str, f: &Finding, campaign_seed: u64) -> std::io::Result<PathBuf> {
    let folder = dir.join(target);
    std::fs::create_dir_all(&folder)?;
    let name = finding_name(f.problem.kind, &f.problem.signature);
    let bin = folder.join(format!("{name}.bin"));
    std::fs::write(&bin, &f.input)?;
    // The replay line names the file as the checkout does, where it is in this crate.
    let shown = bin.strip_prefix(crate::crate_dir()).map_or_else(|_| bin.display().to_string(), |r| format!("crates/fuzz/{}", r.display()));
    let txt = format!(
        "signature: {}\nmessage: {}\ntarget: {target}\nseed input: {}\nfound: iteration {} of --seed {campaign_seed}, {} bytes, minimized to {}\nreplay: cargo run --release -p wbwam-fuzz -- {target} --replay {}\n",
        f.problem.signature,
        f.problem.message.replace('\n', " "),
        f.seed,
        f.iteration,
        f.found_len,
        f.input.len(),
        shown
    );
    std::fs::write(bin.with_extension("txt"), txt)?;
    Ok(bin)
}

/// Runs a campaign of `target` with harness `h`.
pub fn run(target: &str, h: &mut dyn Harness, opts: &Options) -> Report {
    let _active = Active::enter();
    crash::start_watchdog(alloc::RSS_LIMIT_BYTES);
    crash::set_hang_limit(hang_limit(opts.slow));
    let crash_file = opts.crash_file.clone().unwrap_or_else(|| crash::default_path(target));
    let _armed = match crash::arm(target, &crash_file) {
        Ok(a) => Some(a),
        Err(e) => {
            eprintln!("[{target}] no crash file at {}: {e}", crash_file.display());
            None
        }
    };
    let mut rng = Rng::seed_from_u64(opts.seed ^ fnv(target.as_bytes()));
    let seeds = h.seeds().to_vec();
    let mut report = Report { target: target.to_owned(), ..Default::default() };
    if seeds.is_empty() {
        return report;
    }
    let firsts: Vec<Vec<u8>> = seeds.iter().map(|s| s.parts.first().map(|p| p.1.clone()).unwrap_or_default()).collect();
    let others: Vec<&[u8]> = firsts.iter().map(Vec::as_slice).collect();
    let mut pool: Vec<(usize, Vec<Part>)> = Vec::new();
    let mut by_signature: HashMap<String, usize> = HashMap::new();
    let start = Instant::now();
    let mut busy = Duration::ZERO;
    let mut last_progress = Instant::now();
    let mut last_written = Instant::now();
    let max_iterations = opts.iterations.unwrap_or(u64::MAX);
    while report.iterations < max_iterations && busy.as_secs_f64() < opts.seconds {
        let it_start = Instant::now();
        let i = report.iterations;
        // The seeds first, as they are: each should be accepted, and a seed that fails is a finding.
        let (si, parts, raw_bytes) = if (i as usize) < seeds.len() {
            let si = i as usize;
            (si, seeds[si].parts.clone(), None)
        } else {
            let (si, mut parts) = if !pool.is_empty() && rng.gen_bool(0.25) {
                let (si, p) = &pool[rng.gen_range(0..pool.len())];
                (*si, p.clone())
            } else {
                let si = rng.gen_range(0..seeds.len());
                (si, seeds[si].parts.clone())
            };
            for _ in 0..stack_depth(&mut rng) {
                h.mutate(&mut rng, &mut parts, &others);
            }
            if parts.iter().map(|p| p.1.len()).sum::<usize>() > MAX_INPUT {
                parts = seeds[si].parts.clone();
                h.mutate(&mut rng, &mut parts, &others);
            }
            let mut bytes = encode(&parts, seeds[si].enc);
            let raw = h.mutate_raw(&mut rng, seeds[si].enc, &mut bytes);
            (si, parts, raw.then_some(bytes))
        };
        let seed = &seeds[si];
        let bytes = match &raw_bytes {
            Some(b) => b.clone(),
            None => encode(&parts, seed.enc),
        };
        let outcome = execute(h, &bytes, seed.real, &seed.name);
        report.iterations += 1;
        match &outcome.verdict {
            Ok(Verdict::Accepted) => report.accepted += 1,
            Ok(Verdict::Rejected(e)) => {
                report.rejected += 1;
                if (i as usize) < seeds.len() {
                    report.seed_rejections.push((seed.name.clone(), e.clone()));
                }
            }
            _ => {}
        }
        let problem = classify(&outcome, opts.slow);
        if problem.is_none() && outcome.verdict.as_ref().is_ok_and(Verdict::accepted) && raw_bytes.is_none() && (i as usize) >= seeds.len() {
            // Accepted mutants are mutated further later: inputs that got past the checks reach
            // deeper code with one more mutation than a seed does.
            if pool.len() < 64 {
                pool.push((si, parts.clone()));
            } else {
                let k = rng.gen_range(0..pool.len());
                pool[k] = (si, parts.clone());
            }
        }
        busy += it_start.elapsed();
        if let Some(problem) = problem {
            if let Some(&k) = by_signature.get(&problem.signature) {
                report.findings[k].hits += 1;
            } else {
                let known = opts.known.get(target, &problem.signature).cloned();
                // Saved when new; and when only a local copy (from shared data) is known and this
                // input is built-in, so that a fresh clone's `found/` knows the bug too.
                let uncommitted = !seed.real && known.is_some() && !opts.known.committed(target, &problem.signature);
                let to_save = known.is_none() || uncommitted;
                let dir = if seed.real { opts.local_dir.clone() } else { opts.save_dir.clone() };
                let mut f = Finding {
                    problem,
                    seed: seed.name.clone(),
                    real: seed.real,
                    iteration: i,
                    found_len: bytes.len(),
                    input: bytes.clone(),
                    saved: None,
                    known,
                    hits: 1,
                };
                let save_now = |f: &mut Finding| {
                    if let (true, Some(dir)) = (to_save, &dir) {
                        match save(dir, target, f, opts.seed) {
                            Ok(p) => f.saved = Some(p),
                            Err(e) => eprintln!("[{target}] could not save a finding under {}: {e}", dir.display()),
                        }
                    }
                };
                // Saved as found first: a candidate of the minimization may crash the process (an
                // MP4 cut short can make the reader loop), and the finding must survive that.
                save_now(&mut f);
                if let Some(path) = &opts.report_file {
                    // So that the parent lists the finding even if minimizing it crashes.
                    let mut partial = report.clone();
                    partial.seconds = busy.as_secs_f64();
                    partial.findings.push(f.clone());
                    let _ = std::fs::write(path, partial.to_json().to_string());
                }
                if to_save && opts.minimize {
                    let sig = f.problem.signature.clone();
                    let (slow, real, name) = (opts.slow, seed.real, seed.name.as_str());
                    let mut same = |candidate: &[u8]| classify(&execute(h, candidate, real, name), slow).is_some_and(|p| p.signature == sig);
                    f.input = match &raw_bytes {
                        None => {
                            let enc = seed.enc;
                            let small = minimize::parts(parts.clone(), &mut |c: &[Part]| same(&encode(c, enc)), opts.budget);
                            encode(&small, enc)
                        }
                        Some(b) => minimize::bytes(b.clone(), &mut same, opts.budget),
                    };
                    save_now(&mut f);
                }
                eprintln!("[{target}] {}", describe(&f));
                by_signature.insert(f.problem.signature.clone(), report.findings.len());
                report.findings.push(f);
            }
        }
        if opts.progress > 0.0 && last_progress.elapsed().as_secs_f64() >= opts.progress {
            last_progress = Instant::now();
            report.seconds = busy.as_secs_f64();
            eprintln!("[{target}] {:.0} s: {}", start.elapsed().as_secs_f64(), progress_line(&report));
        }
        if let Some(path) = &opts.report_file {
            // Often enough that a crash soon after the start does not lose the counts.
            if last_written.elapsed() >= Duration::from_millis(200) || report.iterations == seeds.len() as u64 {
                last_written = Instant::now();
                report.seconds = busy.as_secs_f64();
                report.guarded = alloc::installed();
                let _ = std::fs::write(path, report.to_json().to_string());
            }
        }
    }
    report.seconds = busy.as_secs_f64();
    report.guarded = alloc::installed();
    if let Some(path) = &opts.report_file {
        let _ = std::fs::write(path, report.to_json().to_string());
    }
    report
}

fn progress_line(r: &Report) -> String {
    format!("{} iterations ({:.1}/s), {} accepted, {} rejected, {} findings", r.iterations, r.rate(), r.accepted, r.rejected, r.findings.len())
}

/// A finding in a few lines, for reports.
pub fn describe(f: &Finding) -> String {
    let status = match (&f.known, &f.saved) {
        (Some(k), _) => format!("known ({})", k.display()),
        (None, Some(p)) => format!("NEW, saved to {}", p.display()),
        (None, None) => "NEW, not saved".into(),
    };
    format!(
        "{} [{status}]\n    {}\n    from seed `{}`, iteration {}, {} bytes (found at {}), hit {} time(s)",
        f.problem.kind.name(),
        f.problem.message,
        f.seed,
        f.iteration,
        f.input.len(),
        f.found_len,
        f.hits
    )
}

/// Runs one saved input: its outcome and the finding it is, if any.
pub fn replay(h: &mut dyn Harness, input: &[u8], slow: Duration) -> (Outcome, Option<Problem>) {
    let _active = Active::enter();
    crash::start_watchdog(alloc::RSS_LIMIT_BYTES);
    crash::set_hang_limit(hang_limit(slow));
    let outcome = execute(h, input, false, "(replayed file)");
    let problem = classify(&outcome, slow);
    (outcome, problem)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signatures_ignore_numbers_paths_and_lines() {
        assert_eq!(normalize("the len is 78 but the index is 78"), "the len is N but the index is N");
        assert_eq!(normalize("/tmp/x/input.bvh:12: bad"), "<path> bad");
        assert_eq!(unbracket("non-finite float32[obs\0state][12]"), "non-finite float32[_][_]");
        assert_eq!(unbracket("joints[3].offset[2]"), "joints[_].offset[_]");
        assert_eq!(source_file("crates/motion/src/bvh.rs:395:55"), "crates/motion/src/bvh.rs");
        assert_eq!(
            source_file("/root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/mp4-0.14.0/src/mp4box/stts.rs:10:5"),
            "mp4-0.14.0/src/mp4box/stts.rs"
        );
        assert_eq!(finding_name(Kind::Panic, "a"), finding_name(Kind::Panic, "a"));
        assert_ne!(finding_name(Kind::Panic, "a"), finding_name(Kind::Panic, "b"));
    }

    #[test]
    fn reports_round_trip_through_json() {
        let f = Finding {
            problem: Problem { kind: Kind::Alloc, signature: "alloc: over the limit one request".into(), message: "m".into() },
            seed: "s".into(),
            real: true,
            iteration: 9,
            found_len: 30,
            input: vec![0; 12],
            saved: Some(PathBuf::from("/x.bin")),
            known: None,
            hits: 2,
        };
        let r = Report { target: "t".into(), seconds: 1.5, iterations: 10, accepted: 3, rejected: 6, findings: vec![f], seed_rejections: vec![("a".into(), "b".into())], guarded: true };
        let back = Report::from_json(&r.to_json());
        assert_eq!(back.line(), r.line());
        assert_eq!(back.findings[0].problem, r.findings[0].problem);
        assert_eq!((back.findings[0].hits, back.findings[0].input.len(), back.findings[0].real), (2, 12, true));
        let mut total = back.clone();
        total.absorb(back);
        assert_eq!((total.iterations, total.findings.len(), total.findings[0].hits), (20, 1, 4));
    }
}
