//! What survives a crash that unwinding cannot catch: an abort (a double panic, an allocation the
//! system refused, [`crate::alloc`]'s cap, `std::process::abort` in a dependency), a segmentation
//! fault or bus error in C code (OpenH264 decodes the MP4 target's samples), a stack overflow, a
//! reader filling memory (the [`start_watchdog`] thread). The campaign [`arm`]s a crash file per
//! target and, before each iteration, tells this module where the input is ([`set_current`]); the
//! signal handlers installed here (and the allocator's refusal path, and the watchdog) write that
//! input to the crash file and the reason to `FILE.reason`, name them on stderr, then let the
//! process die as it would have. The `wbwam-fuzz` binary runs each campaign in a child process and
//! turns such a death into a finding of kind `crash`, then goes on with the rest of the budget.
//!
//! Everything done on that path is async-signal-safe: `write`, `fsync`, `sigaction` on files and a
//! message prepared when the file was armed; nothing allocates.

use std::ffi::c_int;
use std::fs::File;
use std::os::fd::{IntoRawFd, RawFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicPtr, AtomicU64, AtomicUsize, Ordering::SeqCst};
use std::sync::OnceLock;

static FD: AtomicI32 = AtomicI32::new(-1);
static REASON_FD: AtomicI32 = AtomicI32::new(-1);
static CUR_REAL: AtomicBool = AtomicBool::new(false);
static SEED: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static SEED_LEN: AtomicUsize = AtomicUsize::new(0);
static MSG: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static MSG_LEN: AtomicUsize = AtomicUsize::new(0);
static CUR: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static CUR_LEN: AtomicUsize = AtomicUsize::new(0);
static DUMPED: AtomicBool = AtomicBool::new(false);
/// When the current input started running, milliseconds after [`epoch`]; 0 when none runs.
static STARTED_MS: AtomicU64 = AtomicU64::new(0);
/// An input running longer than this is a hang (the watchdog saves it and aborts); 0: no limit.
static HANG_MS: AtomicU64 = AtomicU64::new(0);

/// The signals whose default action kills the process and that a reader can raise.
const SIGNALS: [c_int; 5] = [libc::SIGSEGV, libc::SIGBUS, libc::SIGILL, libc::SIGFPE, libc::SIGABRT];
/// The actions in place before ours (Rust's own SIGSEGV/SIGBUS handler reports stack overflows).
static OLD: OnceLock<[libc::sigaction; 5]> = OnceLock::new();

/// A crash file armed for one target; disarmed (and removed, when nothing was written) on drop.
pub struct Armed {
    path: PathBuf,
}

impl Armed {
    /// Where the input of a crash goes.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Armed {
    fn drop(&mut self) {
        for fd in [FD.swap(-1, SeqCst), REASON_FD.swap(-1, SeqCst)] {
            if fd >= 0 {
                // SAFETY: `fd` came from `into_raw_fd` in `arm` and is closed exactly once, here.
                unsafe { libc::close(fd) };
            }
        }
        clear_current();
        if !DUMPED.load(SeqCst) {
            let _ = std::fs::remove_file(&self.path);
            let _ = std::fs::remove_file(reason_path(&self.path));
        }
    }
}

/// Where the reason of a crash goes beside its input: `FILE.reason`, three lines (the reason,
/// `shared` or `builtin` for the seed the input came from, the seed's name).
pub fn reason_path(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".reason");
    PathBuf::from(p)
}

/// The default crash file of `target`: in the temporary folder, not in the checkout (an abort must
/// not leave files for `git add`).
pub fn default_path(target: &str) -> PathBuf {
    std::env::temp_dir().join(format!("wbwam-fuzz-{}-{target}.crash", std::process::id()))
}

/// Arms the crash file `path` for `target`, installing the signal handlers on the first call.
pub fn arm(target: &str, path: &Path) -> std::io::Result<Armed> {
    install();
    let path = path.to_path_buf();
    let fd: RawFd = File::create(&path)?.into_raw_fd();
    let reason_fd: RawFd = File::create(reason_path(&path))?.into_raw_fd();
    let message = format!(
        "\nwbwam-fuzz: target {target} crashed; the input is in {} (run it with `wbwam-fuzz {target} --replay {}`)\n",
        path.display(),
        path.display()
    )
    .into_bytes()
    .into_boxed_slice();
    let len = message.len();
    // Leaked on purpose: a signal handler may read it at any time (a few hundred bytes per target).
    let old = MSG.swap(Box::leak(message).as_mut_ptr(), SeqCst);
    let _ = old;
    MSG_LEN.store(len, SeqCst);
    DUMPED.store(false, SeqCst);
    for (slot, new) in [(&FD, fd), (&REASON_FD, reason_fd)] {
        let previous = slot.swap(new, SeqCst);
        if previous >= 0 {
            // SAFETY: a file armed before and not disarmed; closed once.
            unsafe { libc::close(previous) };
        }
    }
    Ok(Armed { path })
}

/// The input the current iteration runs on (`real`: derived from shared data; `seed`: the name of
/// the seed it was mutated from); both must stay alive until [`clear_current`].
pub fn set_current(input: &[u8], real: bool, seed: &str) {
    CUR_REAL.store(real, SeqCst);
    SEED_LEN.store(0, SeqCst);
    SEED.store(seed.as_ptr().cast_mut(), SeqCst);
    SEED_LEN.store(seed.len(), SeqCst);
    CUR_LEN.store(0, SeqCst);
    CUR.store(input.as_ptr().cast_mut(), SeqCst);
    CUR_LEN.store(input.len(), SeqCst);
    STARTED_MS.store(now_ms().max(1), SeqCst);
}

/// No input is running.
pub fn clear_current() {
    STARTED_MS.store(0, SeqCst);
    SEED_LEN.store(0, SeqCst);
    SEED.store(std::ptr::null_mut(), SeqCst);
    CUR_LEN.store(0, SeqCst);
    CUR.store(std::ptr::null_mut(), SeqCst);
}

/// Milliseconds since the first call (a monotonic clock for the watchdog).
fn now_ms() -> u64 {
    static EPOCH: OnceLock<std::time::Instant> = OnceLock::new();
    EPOCH.get_or_init(std::time::Instant::now).elapsed().as_millis() as u64
}

/// Sets the hang limit: an input that runs longer is saved and the process aborted by the
/// watchdog (a reader in an endless loop cannot be stopped from outside its thread otherwise).
pub fn set_hang_limit(limit: std::time::Duration) {
    now_ms();
    HANG_MS.store(limit.as_millis() as u64, SeqCst);
}

/// `write(2)` of all of `bytes` to `fd`, giving up on an error (async-signal-safe).
fn write_all(fd: RawFd, mut bytes: &[u8]) {
    while !bytes.is_empty() {
        // SAFETY: `bytes` is a valid slice for its length.
        let n = unsafe { libc::write(fd, bytes.as_ptr().cast(), bytes.len()) };
        if n <= 0 {
            return;
        }
        bytes = &bytes[n as usize..];
    }
}

/// Writes the current input to the armed file and `reason` plus the file's name to stderr, once.
/// Async-signal-safe; does nothing after the first call until the next [`arm`].
pub fn dump(reason: &[u8]) {
    if DUMPED.swap(true, SeqCst) {
        return;
    }
    let fd = FD.load(SeqCst);
    let (ptr, len) = (CUR.load(SeqCst), CUR_LEN.load(SeqCst));
    if fd >= 0 && !ptr.is_null() {
        // SAFETY: `set_current` stored a live slice's pointer and length; the campaign clears it
        // before the slice is dropped.
        write_all(fd, unsafe { std::slice::from_raw_parts(ptr, len) });
        // SAFETY: plain fsync of a file descriptor we own.
        unsafe { libc::fsync(fd) };
    }
    let rfd = REASON_FD.load(SeqCst);
    if rfd >= 0 {
        write_all(rfd, reason);
        write_all(rfd, if CUR_REAL.load(SeqCst) { b"\nshared\n" } else { b"\nbuiltin\n" });
        let (seed, seed_len) = (SEED.load(SeqCst), SEED_LEN.load(SeqCst));
        if !seed.is_null() {
            // SAFETY: as the input: set by `set_current`, alive until `clear_current`.
            write_all(rfd, unsafe { std::slice::from_raw_parts(seed, seed_len) });
            write_all(rfd, b"\n");
        }
        // SAFETY: as above.
        unsafe { libc::fsync(rfd) };
    }
    write_all(2, b"\nwbwam-fuzz: ");
    write_all(2, reason);
    let (msg, msg_len) = (MSG.load(SeqCst), MSG_LEN.load(SeqCst));
    if fd >= 0 && !msg.is_null() {
        // SAFETY: the leaked message of `arm`, never freed.
        write_all(2, unsafe { std::slice::from_raw_parts(msg, msg_len) });
    } else {
        write_all(2, b"\n");
    }
}

/// [`dump`] for an allocation of `size` bytes refused by [`crate::alloc`] (formats on the stack).
pub fn dump_alloc(size: usize) {
    let mut buf = [0u8; 96];
    let head = b"refused an allocation of ";
    buf[..head.len()].copy_from_slice(head);
    let mut n = head.len();
    let mut digits = [0u8; 20];
    let mut d = 0;
    let mut v = size;
    loop {
        digits[d] = b'0' + (v % 10) as u8;
        d += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    for i in (0..d).rev() {
        buf[n] = digits[i];
        n += 1;
    }
    let tail = b" bytes (past the guard's cap)";
    buf[n..n + tail.len()].copy_from_slice(tail);
    n += tail.len();
    dump(&buf[..n]);
}

extern "C" fn on_signal(sig: c_int, _info: *mut libc::siginfo_t, _ctx: *mut libc::c_void) {
    let reason: &[u8] = match sig {
        libc::SIGSEGV => b"segmentation fault (SIGSEGV; a stack overflow is reported below by Rust)",
        libc::SIGBUS => b"bus error (SIGBUS)",
        libc::SIGILL => b"illegal instruction (SIGILL)",
        libc::SIGFPE => b"arithmetic exception (SIGFPE)",
        _ => b"abort (SIGABRT)",
    };
    dump(reason);
    // Put the previous action back and return: a fault re-executes and reaches it (Rust's handler
    // prints "has overflowed its stack"), and abort() raises SIGABRT again with the default action.
    if let (Some(old), Some(i)) = (OLD.get(), SIGNALS.iter().position(|&s| s == sig)) {
        // SAFETY: restoring an action sigaction gave us.
        unsafe { libc::sigaction(sig, &old[i], std::ptr::null_mut()) };
    }
}

/// Installs the handlers once per process.
fn install() {
    OLD.get_or_init(|| {
        // SAFETY: zeroed sigaction structs are valid (empty masks, no flags), filled by the kernel.
        let mut old: [libc::sigaction; 5] = unsafe { std::mem::zeroed() };
        for (i, &sig) in SIGNALS.iter().enumerate() {
            // SAFETY: as above; the handler only calls async-signal-safe functions.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_signal as extern "C" fn(c_int, *mut libc::siginfo_t, *mut libc::c_void) as usize;
                action.sa_flags = libc::SA_SIGINFO | libc::SA_ONSTACK;
                libc::sigemptyset(&mut action.sa_mask);
                libc::sigaction(sig, &action, &mut old[i]);
            }
        }
        old
    });
}

/// Starts, once per process, a thread that checks the resident size every 10 ms and, past
/// `limit` bytes, saves the current input ([`dump`]) and aborts: a reader that fills memory must
/// end as a finding, not as the kernel's out-of-memory kill of whatever process it picks. It also
/// ends an input running past the hang limit ([`set_hang_limit`]) the same way.
pub fn start_watchdog(limit: usize) {
    static STARTED: OnceLock<()> = OnceLock::new();
    STARTED.get_or_init(|| {
        let spawned = std::thread::Builder::new().name("wbwam-fuzz-rss".into()).spawn(move || loop {
            std::thread::sleep(std::time::Duration::from_millis(10));
            if crate::alloc::resident() > limit {
                dump(b"resident size passed the watchdog's limit (a reader filled memory)");
                std::process::abort();
            }
            let (started, hang) = (STARTED_MS.load(SeqCst), HANG_MS.load(SeqCst));
            if started > 0 && hang > 0 && now_ms().saturating_sub(started) > hang {
                dump(b"an input ran past the hang limit (an endless loop?)");
                std::process::abort();
            }
        });
        if let Err(e) = spawned {
            eprintln!("wbwam-fuzz: no memory watchdog ({e})");
        }
    });
}
