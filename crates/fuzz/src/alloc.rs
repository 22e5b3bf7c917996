//! The allocation guard: a global allocator wrapper that counts bytes, so that a reader that
//! believes a length in a file and asks for gigabytes is a finding, not an out-of-memory kill.
//!
//! What it does, and why (the choice issue 20 leaves open):
//! - every request is counted: the live bytes, their peak and the largest single request since the
//!   campaign's last [`begin`]; after each iteration the campaign asks [`end`] for the largest
//!   request and for how far the live bytes rose above where they were when the iteration began;
//!   either above [`REPORT_BYTES`] (1 GiB) is a finding of kind `alloc`;
//! - requests up to [`REPORT_BYTES`] go to the system allocator;
//! - larger ones are let through, abort-free, but not to malloc: they are served by an anonymous
//!   `mmap` with `MAP_NORESERVE`, which the kernel grants up to the address space without
//!   reserving memory (only pages written cost RAM). A reader that reserves `Frames x channels`
//!   from a header claiming 10^12 frames and then fails cleanly after ten values costs nothing and
//!   the campaign goes on to minimize the input, where malloc would have failed and Rust aborted;
//! - a request above [`VIRTUAL_CAP_BYTES`] (1 TiB) is refused: returning null is how a
//!   `GlobalAlloc` fails (documented, not undefined behaviour), after which Rust aborts; before
//!   that [`crate::crash::dump_alloc`] writes the input to the armed crash file, so the finding is
//!   not lost. (Panicking inside an allocator would be undefined behaviour.)
//!
//! Memory that a reader really fills is not capped here, but watched: a thread checks the resident
//! size every 10 ms and past [`RSS_LIMIT_BYTES`] saves the input and aborts (the binary's child
//! process dies, the parent records a `crash` finding and goes on); and the binary sets its own
//! `oom_score_adj` to 1000, so that if memory runs out all the same the kernel kills the fuzzer and
//! not the training run beside it.
//!
//! The counters are process-wide atomics: allocations on rayon threads a reader starts count too.
//! The wrapper only counts when it is the global allocator: the `wbwam-fuzz` binary and this
//! crate's tests declare it with `#[global_allocator]`; [`installed`] tells whether it is.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::Relaxed};

/// A single allocation above this, or an iteration whose live bytes rose by more, is a finding.
pub const REPORT_BYTES: usize = 1 << 30;
/// A single allocation above this is refused (the process aborts after the input is saved).
pub const VIRTUAL_CAP_BYTES: usize = 1 << 40;
/// The watchdog ([`crate::crash::start_watchdog`]) saves the input and aborts when the process's
/// resident size passes this (this machine runs training beside the campaigns).
pub const RSS_LIMIT_BYTES: usize = 3 << 30;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
static LARGEST: AtomicUsize = AtomicUsize::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The counting allocator; declare it in a binary with
/// `#[global_allocator] static A: wbwam_fuzz::alloc::Guard = wbwam_fuzz::alloc::Guard;`.
pub struct Guard;

impl Guard {
    /// Records a request of `size` bytes.
    #[inline]
    fn record(size: usize) {
        if !INSTALLED.load(Relaxed) {
            INSTALLED.store(true, Relaxed);
        }
        LARGEST.fetch_max(size, Relaxed);
    }

    #[inline]
    fn added(size: usize) {
        let live = LIVE.fetch_add(size, Relaxed) + size;
        PEAK.fetch_max(live, Relaxed);
    }

    /// A request above [`REPORT_BYTES`]: reserved address space (`MAP_NORESERVE`, zero-filled), or
    /// null past [`VIRTUAL_CAP_BYTES`] or for an alignment above a page.
    fn big(size: usize, align: usize) -> *mut u8 {
        if size > VIRTUAL_CAP_BYTES || align > 4096 {
            crate::crash::dump_alloc(size);
            return std::ptr::null_mut();
        }
        // SAFETY: an anonymous private mapping; no file, no fixed address.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                size,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS | libc::MAP_NORESERVE,
                -1,
                0,
            )
        };
        if p == libc::MAP_FAILED {
            crate::crash::dump_alloc(size);
            return std::ptr::null_mut();
        }
        Self::added(size);
        p.cast()
    }
}

// SAFETY: small requests are forwarded to `System` with the caller's layout unchanged; requests
// above REPORT_BYTES (and only those: the size in the layout tells which) are page-aligned anonymous
// mappings, zero-filled, unmapped with the same size, grown or shrunk by mremap; realloc across the
// threshold copies.
unsafe impl GlobalAlloc for Guard {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        Self::record(layout.size());
        if layout.size() > REPORT_BYTES {
            return Self::big(layout.size(), layout.align());
        }
        // SAFETY: forwarded as is.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            Self::added(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        Self::record(layout.size());
        if layout.size() > REPORT_BYTES {
            return Self::big(layout.size(), layout.align());
        }
        // SAFETY: forwarded as is.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            Self::added(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if layout.size() > REPORT_BYTES {
            // SAFETY: `big` mapped exactly this size at this address.
            unsafe { libc::munmap(ptr.cast(), layout.size()) };
        } else {
            // SAFETY: forwarded as is.
            unsafe { System.dealloc(ptr, layout) };
        }
        LIVE.fetch_sub(layout.size(), Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if layout.size() <= REPORT_BYTES && new_size <= REPORT_BYTES {
            Self::record(new_size);
            // SAFETY: forwarded as is.
            let p = unsafe { System.realloc(ptr, layout, new_size) };
            if !p.is_null() {
                if new_size >= layout.size() {
                    Self::added(new_size - layout.size());
                } else {
                    LIVE.fetch_sub(layout.size() - new_size, Relaxed);
                }
            }
            return p;
        }
        if layout.size() > REPORT_BYTES && new_size > REPORT_BYTES {
            // Both mapped: the kernel moves the pages (a Vec doubling past gigabytes must not copy
            // them, nor touch the ones never written).
            Self::record(new_size);
            // SAFETY: `ptr` is a mapping of exactly `layout.size()` bytes made by `big`.
            let p = unsafe { libc::mremap(ptr.cast(), layout.size(), new_size, libc::MREMAP_MAYMOVE) };
            if p == libc::MAP_FAILED {
                crate::crash::dump_alloc(new_size);
                return std::ptr::null_mut();
            }
            if new_size >= layout.size() {
                Self::added(new_size - layout.size());
            } else {
                LIVE.fetch_sub(layout.size() - new_size, Relaxed);
            }
            return p.cast();
        }
        // Across the threshold: a new block, the common prefix copied, the old one freed.
        // SAFETY: `new_size` is non-zero (GlobalAlloc's contract) with the old, valid alignment.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        // SAFETY: as `alloc`.
        let p = unsafe { self.alloc(new_layout) };
        if !p.is_null() {
            // SAFETY: both blocks are valid for the smaller size and do not overlap.
            unsafe {
                std::ptr::copy_nonoverlapping(ptr, p, layout.size().min(new_size));
                self.dealloc(ptr, layout);
            }
        }
        p
    }
}

/// Whether [`Guard`] is the global allocator of this process (it has seen an allocation).
pub fn installed() -> bool {
    INSTALLED.load(Relaxed)
}

/// Live bytes now (0 when the guard is not installed).
pub fn live() -> usize {
    LIVE.load(Relaxed)
}

/// Starts the counters of one iteration; returns the live bytes at its start, for [`end`].
pub fn begin() -> usize {
    let live = LIVE.load(Relaxed);
    LARGEST.store(0, Relaxed);
    PEAK.store(live, Relaxed);
    live
}

/// What one iteration allocated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Usage {
    /// The largest single request, bytes.
    pub largest: usize,
    /// How far the live bytes rose above where they were at [`begin`], bytes.
    pub peak_rise: usize,
}

impl Usage {
    /// Whether this is a finding: a request or a rise above [`REPORT_BYTES`].
    pub fn over(&self) -> bool {
        self.largest > REPORT_BYTES || self.peak_rise > REPORT_BYTES
    }
}

/// The usage since [`begin`] returned `start`.
pub fn end(start: usize) -> Usage {
    Usage { largest: LARGEST.load(Relaxed), peak_rise: PEAK.load(Relaxed).saturating_sub(start) }
}

/// The process's resident set size in bytes (from `/proc/self/statm`), or 0 where unknown.
pub fn resident() -> usize {
    let Ok(text) = std::fs::read_to_string("/proc/self/statm") else { return 0 };
    let pages: usize = text.split_whitespace().nth(1).and_then(|p| p.parse().ok()).unwrap_or(0);
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    pages * usize::try_from(page).unwrap_or(4096)
}

/// Makes this process the one the kernel kills first when memory runs out (best effort): a reader
/// that fills what it allocated must not cost the training run beside the campaign.
pub fn prefer_oom_kill() {
    let _ = std::fs::write("/proc/self/oom_score_adj", "1000");
}
