//! A counting global allocator: current and peak heap bytes of the whole process.
//!
//! `goniod compare` reports the peak memory of each candidate's fit and output. Measuring
//! that in a child process per candidate would repeat the shared fits; counting allocations
//! in-process is exact for heap memory and cheap (two relaxed atomics per call). What it
//! measures: bytes requested from the allocator and still live, at their highest since the
//! last [`reset_peak`]; not stack, not code, not memory-mapped files, and not the allocator's
//! own overhead. Other threads' allocations in the same window count too, so peaks measured
//! while unrelated work runs are upper bounds.
//!
//! The binary registers [`Counting`] with `#[global_allocator]`; in the library's own tests
//! (and any program that does not register it) [`current`] and [`peak`] stay 0, and
//! [`is_active`] says so.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

/// The system allocator, counting live bytes and their peak.
pub struct Counting;

fn grow(n: usize) {
    let now = CURRENT.fetch_add(n, Ordering::Relaxed) + n;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

fn shrink(n: usize) {
    CURRENT.fetch_sub(n, Ordering::Relaxed);
}

// SAFETY: every call is forwarded unchanged to `System`; the counters are bookkeeping only.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc(layout);
        if !p.is_null() {
            grow(layout.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc_zeroed(layout);
        if !p.is_null() {
            grow(layout.size());
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        shrink(layout.size());
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = System.realloc(ptr, layout, new_size);
        if !p.is_null() {
            if new_size >= layout.size() {
                grow(new_size - layout.size());
            } else {
                shrink(layout.size() - new_size);
            }
        }
        p
    }
}

/// Live heap bytes now (0 without the counting allocator).
pub fn current() -> usize {
    CURRENT.load(Ordering::Relaxed)
}

/// Highest live heap bytes since the last [`reset_peak`].
pub fn peak() -> usize {
    PEAK.load(Ordering::Relaxed)
}

/// Starts a new measurement window: the peak becomes the current value.
pub fn reset_peak() {
    PEAK.store(current(), Ordering::Relaxed);
}

/// True when the counting allocator is registered (something has been counted).
pub fn is_active() -> bool {
    current() > 0 || peak() > 0
}

/// Runs `f` and returns its result with the peak heap bytes above the starting level during
/// the call (`None` without the counting allocator).
pub fn measure<T>(f: impl FnOnce() -> T) -> (T, Option<u64>) {
    reset_peak();
    let base = current();
    let out = f();
    let p = peak();
    let active = is_active();
    (out, active.then(|| p.saturating_sub(base) as u64))
}

/// The counting allocator as a comparison's memory meter (`goniod::fit::compare::Meter`).
pub struct AllocMeter;

impl crate::fit::compare::Meter for AllocMeter {
    fn measure(&self, f: &mut dyn FnMut()) -> Option<u64> {
        measure(f).1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_only_when_registered() {
        // The library's test binary does not register the allocator, so nothing is counted
        // and measure says "unknown" rather than 0 bytes.
        let (v, p) = measure(|| vec![0u8; 1 << 20]);
        assert_eq!(v.len(), 1 << 20);
        if !is_active() {
            assert_eq!(p, None);
        }
    }
}
