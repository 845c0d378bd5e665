//! Allocation accounting for the emulator's processes: a counting global allocator that
//! tells allocations made inside iceoryx2 calls from the process's own, and both from those
//! that reach the system allocator, so a test can prove that the steady-state loops of plant,
//! gate and vehicles allocate nothing.
//!
//! iceoryx2 0.10 allocates one small block per publisher loan (the `Arc` of the sample's
//! shared state, freed when the sample is sent): no public API avoids it. The allocator keeps
//! a few freed small blocks per size class and hands them out again, so that block is the
//! same memory every cycle and never reaches `malloc` (no lock, no page fault) once warm.
//! Rarer paths (the gate under load makes 132- and 182-byte blocks inside iceoryx2 calls)
//! take blocks the process put in reserve before its loop ([`reserve_recycled_blocks`]).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, Ordering};

static OWN: AtomicU64 = AtomicU64::new(0);
static IPC: AtomicU64 = AtomicU64::new(0);
static SYSTEM: AtomicU64 = AtomicU64::new(0);
static IN_IPC: AtomicBool = AtomicBool::new(false);

/// Size classes of the recycled blocks: 16, 32, .. 256 bytes, alignment up to 16.
const CLASSES: usize = 16;
const CLASS_BYTES: usize = 16;
/// Freed blocks kept per class.
const SLOTS: usize = 8;

#[allow(clippy::declare_interior_mutable_const)]
const EMPTY: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
#[allow(clippy::declare_interior_mutable_const)]
const EMPTY_CLASS: [AtomicPtr<u8>; SLOTS] = [EMPTY; SLOTS];
static RECYCLED: [[AtomicPtr<u8>; SLOTS]; CLASSES] = [EMPTY_CLASS; CLASSES];

/// The size class of a small layout, if it has one.
#[inline]
fn class_of(layout: &Layout) -> Option<usize> {
    let c = layout.size().max(1).div_ceil(CLASS_BYTES) - 1;
    (c < CLASSES && layout.align() <= CLASS_BYTES).then_some(c)
}

/// The layout every block of class `c` is allocated with (so any of them can serve any
/// request of the class).
#[inline]
fn class_layout(c: usize) -> Layout {
    // SAFETY: non-zero size, power-of-two alignment, no overflow.
    unsafe { Layout::from_size_align_unchecked((c + 1) * CLASS_BYTES, CLASS_BYTES) }
}

/// The system allocator, counting every allocation and recycling small blocks (install it
/// with `#[global_allocator]`).
pub struct CountingAllocator;

impl CountingAllocator {
    #[inline]
    unsafe fn take(&self, layout: Layout, zeroed: bool) -> *mut u8 {
        count();
        let Some(c) = class_of(&layout) else {
            SYSTEM.fetch_add(1, Ordering::Relaxed);
            // SAFETY: same contract as the caller's.
            return unsafe {
                if zeroed {
                    System.alloc_zeroed(layout)
                } else {
                    System.alloc(layout)
                }
            };
        };
        for slot in &RECYCLED[c] {
            let p = slot.swap(std::ptr::null_mut(), Ordering::Acquire);
            if !p.is_null() {
                if zeroed {
                    // SAFETY: the block has class_layout(c).size() >= layout.size() bytes.
                    unsafe { std::ptr::write_bytes(p, 0, layout.size()) };
                }
                return p;
            }
        }
        SYSTEM.fetch_add(1, Ordering::Relaxed);
        // SAFETY: a valid non-zero layout.
        unsafe {
            if zeroed {
                System.alloc_zeroed(class_layout(c))
            } else {
                System.alloc(class_layout(c))
            }
        }
    }

    #[inline]
    unsafe fn give_back(&self, ptr: *mut u8, layout: Layout) {
        let Some(c) = class_of(&layout) else {
            // SAFETY: allocated by System with this layout.
            return unsafe { System.dealloc(ptr, layout) };
        };
        for slot in &RECYCLED[c] {
            if slot
                .compare_exchange(
                    std::ptr::null_mut(),
                    ptr,
                    Ordering::Release,
                    Ordering::Relaxed,
                )
                .is_ok()
            {
                return;
            }
        }
        // SAFETY: every block of a class is allocated with class_layout(c).
        unsafe { System.dealloc(ptr, class_layout(c)) }
    }
}

// SAFETY: every block is allocated by the system allocator with a layout at least as large
// and as aligned as requested, and freed with the layout it was allocated with.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        unsafe { self.take(layout, false) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        unsafe { self.take(layout, true) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller's contract makes the new layout valid.
        let new = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        if class_of(&layout).is_none() && class_of(&new).is_none() {
            count();
            SYSTEM.fetch_add(1, Ordering::Relaxed);
            // SAFETY: allocated by System with `layout`.
            return unsafe { System.realloc(ptr, layout, new_size) };
        }
        if class_of(&layout).is_some() && class_of(&layout) == class_of(&new) {
            // The block already has room for the new size.
            return ptr;
        }
        // SAFETY: `new` is valid; both blocks hold at least min(old, new) bytes.
        unsafe {
            let fresh = self.take(new, false);
            if !fresh.is_null() {
                std::ptr::copy_nonoverlapping(ptr, fresh, layout.size().min(new_size));
                self.give_back(ptr, layout);
            }
            fresh
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { self.give_back(ptr, layout) }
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

/// Fills every size class's reserve with fresh blocks, so that a path first taken in the
/// steady state also finds a recycled block (call once, before the loop).
pub fn reserve_recycled_blocks() {
    for c in 0..CLASSES {
        let layout = class_layout(c);
        let mut blocks = [std::ptr::null_mut::<u8>(); SLOTS];
        for b in blocks.iter_mut() {
            // SAFETY: a valid non-zero layout; freed below with the same one.
            *b = unsafe { CountingAllocator.alloc(layout) };
        }
        for b in blocks.into_iter().filter(|b| !b.is_null()) {
            // SAFETY: allocated above with `layout`.
            unsafe { CountingAllocator.dealloc(b, layout) };
        }
    }
}

/// Allocation counts at one moment (differences of two are the allocations in between).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AllocationCount {
    /// Requests of the process's own code.
    pub own: u64,
    /// Requests made inside iceoryx2 calls.
    pub iceoryx2: u64,
    /// Requests, of both, that reached the system allocator (the others reused a recycled
    /// block).
    pub system: u64,
}

/// Allocations so far. Zero unless the counting allocator is installed.
pub fn allocations() -> AllocationCount {
    AllocationCount {
        own: OWN.load(Ordering::Relaxed),
        iceoryx2: IPC.load(Ordering::Relaxed),
        system: SYSTEM.load(Ordering::Relaxed),
    }
}
