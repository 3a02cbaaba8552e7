//! Shared by the hostile-input tests: a seeded generator of mutations (every truncation, every bit
//! flip, random substitutions, insertions and deletions), a per-thread allocation meter, and the
//! line each test prints with the number of cases it ran.
#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe, UnwindSafe};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The seed of every generator: the same cases on every run.
pub const SEED: u64 = 0x5eed_0017;

pub fn rng(stream: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(SEED ^ stream.wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// Every strict prefix of `bytes`, from the empty one up.
pub fn truncations(bytes: &[u8]) -> impl Iterator<Item = (usize, &[u8])> {
    (0..bytes.len()).map(move |len| (len, &bytes[..len]))
}

/// Every single-bit flip of `bytes`, with the byte and bit flipped.
pub fn bit_flips(bytes: &[u8]) -> impl Iterator<Item = (usize, u8, Vec<u8>)> + '_ {
    (0..bytes.len()).flat_map(move |at| {
        (0..8u8).map(move |bit| {
            let mut m = bytes.to_vec();
            m[at] ^= 1 << bit;
            (at, bit, m)
        })
    })
}

/// Byte values that turn lengths, counts and indices into extremes.
const EXTREMES: [u8; 6] = [0x00, 0xff, 0x7f, 0x80, 0x01, 0xfe];

/// One random mutation of `bytes` and a description of it: a few bytes replaced (by random or
/// extreme values), a run of bytes inserted or deleted, a 4- or 8-byte field set to an extreme
/// length, or one region copied over another.
pub fn mutate(bytes: &[u8], rng: &mut ChaCha8Rng) -> (String, Vec<u8>) {
    let mut m = bytes.to_vec();
    if m.is_empty() {
        let extra: Vec<u8> = (0..rng.gen_range(1..16)).map(|_| rng.gen()).collect();
        return (format!("{} random bytes", extra.len()), extra);
    }
    let at = rng.gen_range(0..m.len());
    let what = match rng.gen_range(0..6) {
        0 => {
            let n = rng.gen_range(1..=4).min(m.len() - at);
            m[at..at + n].iter_mut().for_each(|b| *b = rng.gen());
            format!("{n} random bytes at {at}")
        }
        1 => {
            let v = EXTREMES[rng.gen_range(0..EXTREMES.len())];
            let n = rng.gen_range(1..=8).min(m.len() - at);
            m[at..at + n].iter_mut().for_each(|b| *b = v);
            format!("{n} bytes at {at} set to {v:#04x}")
        }
        2 => {
            let extra: Vec<u8> = (0..rng.gen_range(1..=8)).map(|_| rng.gen()).collect();
            let n = extra.len();
            m.splice(at..at, extra);
            format!("{n} random bytes inserted at {at}")
        }
        3 => {
            let n = rng.gen_range(1..=8).min(m.len() - at);
            m.drain(at..at + n);
            format!("{n} bytes deleted at {at}")
        }
        4 => {
            let width = if rng.gen() { 4 } else { 8 };
            let value: u64 =
                [u64::MAX, i32::MAX as u64, u32::MAX as u64, 1 << 62, 1 << 31][rng.gen_range(0..5)];
            let n = width.min(m.len() - at);
            m[at..at + n].copy_from_slice(&value.to_le_bytes()[..n]);
            format!("{n}-byte field at {at} set to {value:#x}")
        }
        _ => {
            let from = rng.gen_range(0..m.len());
            let n = rng.gen_range(1..=32).min(m.len() - at).min(m.len() - from);
            let copied = m[from..from + n].to_vec();
            m[at..at + n].copy_from_slice(&copied);
            format!("{n} bytes from {from} copied to {at}")
        }
    };
    (what, m)
}

/// Random bytes of a random length up to `max_len`.
pub fn random_bytes(rng: &mut ChaCha8Rng, max_len: usize) -> Vec<u8> {
    let len = rng.gen_range(0..=max_len);
    (0..len).map(|_| rng.gen()).collect()
}

/// Runs `f`, turning a panic into a test failure that names the case.
pub fn no_panic<T>(case: &dyn std::fmt::Display, f: impl FnOnce() -> T + UnwindSafe) -> T {
    match catch_unwind(f) {
        Ok(v) => v,
        Err(_) => panic!("{case}: panicked (message above) instead of returning an error"),
    }
}

/// As [`no_panic`], for closures over state the test does not use after a panic.
pub fn no_panic_mut<T>(case: &dyn std::fmt::Display, f: impl FnOnce() -> T) -> T {
    no_panic(case, AssertUnwindSafe(f))
}

/// Prints how many cases a property ran, past the test harness's capture (so `cargo test` shows
/// it), for the README's figures.
pub fn report(property: &str, cases: usize) {
    let _ = writeln!(std::io::stderr(), "hostile inputs: {property}: {cases} cases");
}

/// The global allocator, metering the allocations of the threads that ask for it.
pub struct MeteredAlloc;

thread_local! {
    static METERING: Cell<bool> = const { Cell::new(false) };
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn note(delta: isize) {
    let _ = METERING.try_with(|on| {
        if on.get() {
            let live = LIVE.get() + delta;
            LIVE.set(live);
            PEAK.set(PEAK.get().max(live));
        }
    });
}

unsafe impl GlobalAlloc for MeteredAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size() as isize);
        System.alloc(layout)
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size() as isize);
        System.alloc_zeroed(layout)
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(-(layout.size() as isize));
        System.dealloc(ptr, layout)
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size as isize - layout.size() as isize);
        System.realloc(ptr, layout, new_size)
    }
}

/// What `f` allocated on this thread: the most it held at once, and what it still held at the end
/// (a leak, once `f` has dropped what it made). Needs `MeteredAlloc` as the global allocator.
pub struct Metered<T> {
    pub value: T,
    pub peak: usize,
    pub left: isize,
}

pub fn metered<T>(f: impl FnOnce() -> T) -> Metered<T> {
    LIVE.set(0);
    PEAK.set(0);
    METERING.set(true);
    let value = f();
    METERING.set(false);
    Metered { value, peak: PEAK.get().max(0) as usize, left: LIVE.get() }
}
