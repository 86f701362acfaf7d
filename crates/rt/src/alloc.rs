//! A counting global allocator: counts the allocations (and reallocations and frees) made
//! on threads that called [`watch_this_thread`]. The daemon installs it and reports the
//! count for its RT thread in telemetry; the count must stay 0 after warm-up.
//!
//! ```text
//! #[global_allocator]
//! static ALLOC: reblend_rt::alloc::CountingAlloc = reblend_rt::alloc::CountingAlloc;
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

static WATCHED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static ON: Cell<bool> = const { Cell::new(false) };
    static MINE: Cell<u64> = const { Cell::new(0) };
    static ASIDE: Cell<Option<u64>> = const { Cell::new(None) };
}

/// The system allocator, counting on watched threads.
pub struct CountingAlloc;

#[inline]
fn note() {
    // try_with: no panic during thread teardown; const thread-local: no allocation.
    if let Ok(Some(n)) = ASIDE.try_with(Cell::get) {
        let _ = ASIDE.try_with(|c| c.set(Some(n + 1)));
    } else if ON.try_with(Cell::get).unwrap_or(false) {
        WATCHED.fetch_add(1, Ordering::Relaxed);
        let _ = MINE.try_with(|c| c.set(c.get() + 1));
    }
}

// SAFETY: forwards every call to `System` unchanged; the bookkeeping neither allocates
// nor touches the memory handed out.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        note();
        unsafe { System.dealloc(p, l) }
    }
}

/// From now on, count this thread's allocations (call after warm-up).
pub fn watch_this_thread() {
    ON.with(|c| c.set(true));
}

/// Stop counting this thread (before deliberately allocating, e.g. at shutdown).
pub fn unwatch_this_thread() {
    ON.with(|c| c.set(false));
}

/// Allocations counted on watched threads since start.
pub fn watched_allocations() -> u64 {
    WATCHED.load(Ordering::Relaxed)
}

/// Allocations counted on *this* thread while it was watched (tests run in parallel
/// threads: this count is not disturbed by the others).
pub fn this_thread_allocations() -> u64 {
    MINE.try_with(Cell::get).unwrap_or(0)
}

/// Runs `f` with this thread's allocations counted apart, not in
/// [`watched_allocations`], and returns that count. For the one call a link makes when
/// its peer (re)connects (`rt::board_link`): the count is reported, never hidden.
pub fn set_aside(f: impl FnOnce()) -> u64 {
    ASIDE.with(|c| c.set(Some(0)));
    f();
    ASIDE.with(|c| c.replace(None)).unwrap_or(0)
}

/// Allocations (and frees) this thread makes while `f` runs.
pub fn count_in(f: impl FnOnce()) -> u64 {
    let before = this_thread_allocations();
    watch_this_thread();
    f();
    unwatch_this_thread();
    this_thread_allocations() - before
}
