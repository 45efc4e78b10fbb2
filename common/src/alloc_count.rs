//! A counting global allocator for tests that prove a code path allocates nothing (or only what
//! it must). It counts per thread, so other test threads do not disturb a measurement.
//!
//! ```no_run
//! #[global_allocator]
//! static GLOBAL: flexjoint_common::alloc_count::CountingAllocator = flexjoint_common::alloc_count::CountingAllocator;
//! fn main() {
//!     let before = flexjoint_common::alloc_count::allocations_on_this_thread();
//!     let v = vec![1u8];
//!     assert_eq!(flexjoint_common::alloc_count::allocations_on_this_thread() - before, 1);
//!     drop(v);
//! }
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // const-initialised: touching it never allocates (which would recurse into the allocator).
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// Forwards to the system allocator and counts `alloc` and `realloc` calls per thread.
#[derive(Debug, Default)]
pub struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to `System`; only a thread-local counter is added.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations made by the calling thread so far (0 forever unless [`CountingAllocator`] is the
/// global allocator of the binary).
#[inline]
pub fn allocations_on_this_thread() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}
