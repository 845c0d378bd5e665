//! Allocation accounting for the emulator's processes: a counting global allocator that
//! tells allocations made inside iceoryx2 calls from the process's own, so a test can prove
//! that the steady-state loops of plant, gate and vehicles allocate nothing themselves.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

static OWN: AtomicU64 = AtomicU64::new(0);
static IPC: AtomicU64 = AtomicU64::new(0);
static IN_IPC: AtomicBool = AtomicBool::new(false);

/// The system allocator, counting every allocation (install it with `#[global_allocator]`).
pub struct CountingAllocator;

// SAFETY: forwards to the system allocator unchanged; only counts.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[inline]
fn count() {
    if IN_IPC.load(Ordering::Relaxed) {
        IPC.fetch_add(1, Ordering::Relaxed);
    } else {
        OWN.fetch_add(1, Ordering::Relaxed);
    }
}

/// Runs `f` with its allocations counted as iceoryx2's (the processes are single-threaded).
#[inline]
pub fn in_ipc<R>(f: impl FnOnce() -> R) -> R {
    let outer = IN_IPC.swap(true, Ordering::Relaxed);
    let r = f();
    IN_IPC.store(outer, Ordering::Relaxed);
    r
}

/// Allocations so far: `(own, inside iceoryx2 calls)`. Zero unless the counting allocator is
/// installed.
pub fn allocations() -> (u64, u64) {
    (OWN.load(Ordering::Relaxed), IPC.load(Ordering::Relaxed))
}
