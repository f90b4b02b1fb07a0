//! The global allocator: mimalloc, with a count of the bytes the process holds, and no
//! transparent huge pages.
//!
//! The estimator's records are allocated on one thread (Zenoh's receive thread, the
//! workers) and freed on another (the MCAP logger); mimalloc's thread-free lists handle
//! that cross-thread traffic without the contention of glibc's arenas
//! (docs/performance.md). The count (one relaxed atomic per allocation) lets `shoal soak`
//! tell memory the program holds from memory the allocator keeps resident for it.
//!
//! mimalloc marks its arenas `MADV_HUGEPAGE`; the kernel's khugepaged then collapses
//! partly used 2 MiB ranges of them into huge pages at times of its own, filling their
//! free 4 KiB pages, so that resident memory climbs in steps of megabytes while the live
//! heap stays flat, and never comes back (docs/operations.md, "Memory"). The process
//! turns huge pages off for itself at startup ([`disable_transparent_huge_pages`]).

use std::alloc::{GlobalAlloc, Layout};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

use mimalloc::MiMalloc;

/// mimalloc, counting live bytes.
pub struct CountingMiMalloc;

static LIVE_BYTES: AtomicUsize = AtomicUsize::new(0);

/// Bytes allocated and not yet freed, MiB (what the program holds, without the
/// allocator's own pages, free blocks and metadata).
pub fn live_mib() -> f64 {
    LIVE_BYTES.load(Relaxed) as f64 / (1024.0 * 1024.0)
}

// SAFETY: every call is forwarded to mimalloc with the caller's arguments unchanged; the
// count is a side effect that touches no memory the allocator hands out.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for CountingMiMalloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded as received.
        let p = unsafe { MiMalloc.alloc(layout) };
        if !p.is_null() {
            LIVE_BYTES.fetch_add(layout.size(), Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded as received.
        let p = unsafe { MiMalloc.alloc_zeroed(layout) };
        if !p.is_null() {
            LIVE_BYTES.fetch_add(layout.size(), Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded as received.
        unsafe { MiMalloc.dealloc(ptr, layout) };
        LIVE_BYTES.fetch_sub(layout.size(), Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: forwarded as received.
        let p = unsafe { MiMalloc.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            // On failure the old block stays allocated and the count unchanged.
            LIVE_BYTES.fetch_add(new_size, Relaxed);
            LIVE_BYTES.fetch_sub(layout.size(), Relaxed);
        }
        p
    }
}

/// Turns transparent huge pages off for this process (`PR_SET_THP_DISABLE`: no huge
/// page faults, khugepaged skips the process), whatever the system's setting. Called first
/// thing in `main`. A kernel without the flag (before Linux 3.15) keeps its behaviour.
pub fn disable_transparent_huge_pages() {
    // SAFETY: prctl(PR_SET_THP_DISABLE) takes integers only and sets a flag of the
    // calling process; it touches no memory of ours.
    #[allow(unsafe_code)]
    let _ = unsafe { libc::prctl(libc::PR_SET_THP_DISABLE, 1, 0, 0, 0) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_count_follows_allocations_and_frees() {
        // Other tests allocate concurrently: compare with a margin far below the block.
        let block = 64 << 20;
        let before = live_mib();
        let v = vec![1u8; block];
        let during = live_mib();
        assert!(during - before > 48.0, "{before} -> {during}");
        drop(v);
        let after = live_mib();
        assert!(during - after > 48.0, "{during} -> {after}");
    }

    #[test]
    fn huge_pages_are_off_after_the_call() {
        disable_transparent_huge_pages();
        // SAFETY: as above, a read of the same flag.
        #[allow(unsafe_code)]
        let flag = unsafe { libc::prctl(libc::PR_GET_THP_DISABLE, 0, 0, 0, 0) };
        assert_eq!(flag, 1);
    }
}
