//! A pool of spinning worker threads for jobs that are too short for a thread hand-over by
//! sleep and wake-up (tens of microseconds): a batch-1 decode, one product of a training step.

use crate::locks::lock_unpoisoned;
use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// A job for every thread of a pool: called with the thread's index, 0 being the caller.
pub type Job<'a> = dyn Fn(usize) + Sync + 'a;

/// [`WorkerPool::for_each`] where there is a pool and more than one item; otherwise the items in
/// turn on this thread.
pub fn for_each_item<T: Send>(
    pool: Option<&WorkerPool>,
    items: &mut [T],
    work: &(dyn Fn(usize, &mut T) + Sync),
) {
    match pool {
        Some(pool) if items.len() > 1 => pool.for_each(items, work),
        _ => items.iter_mut().enumerate().for_each(|(i, item)| work(i, item)),
    }
}

/// State shared by a pool's caller and its workers.
struct PoolShared {
    /// The current job and whether every worker must run it; written only while no worker is
    /// inside a job (see [`Gate`]).
    job: UnsafeCell<Option<(&'static Job<'static>, Attendance)>>,
    /// The wake-up signal: the number of the newest job.
    epoch: AtomicU64,
    gate: Gate,
    /// Workers that have run the current job (an [`Attendance::Everyone`] job).
    finished: AtomicUsize,
    sleeping: Vec<AtomicBool>,
    worker_panicked: AtomicBool,
    shutdown: AtomicBool,
}

// SAFETY: `job` is written by the caller before it opens the gate for a new job (Release) and read
// by a worker only after it got in through that gate (Acquire); the caller writes it again only
// once the gate is closed with no worker inside.
unsafe impl Sync for PoolShared {}

/// Which workers run a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Attendance {
    /// Every worker, each with its own share ([`WorkerPool::run`]).
    Everyone,
    /// The workers that get in before the caller has finished ([`WorkerPool::share`]).
    WhoeverIsAwake,
}

/// The door of the current job: its number (high 32 bits), whether it is closed, and how many
/// workers are inside. One word, so that a worker gets into the job it read the number of, or
/// into none.
struct Gate(AtomicU64);

const GATE_CLOSED: u64 = 1 << 31;
/// Job numbers wrap at 32 bits, the gate's share of its word.
const EPOCH_MASK: u64 = u32::MAX as u64;
const GATE_INSIDE: u64 = GATE_CLOSED - 1;

impl Gate {
    fn open(&self, epoch: u64) {
        self.0.store(epoch << 32, Ordering::Release);
    }

    /// Gets a worker in, if the gate is open: the job's number.
    fn enter(&self) -> Result<u64, u64> {
        let mut g = self.0.load(Ordering::Acquire);
        loop {
            if g & GATE_CLOSED != 0 {
                return Err(g >> 32);
            }
            match self.0.compare_exchange_weak(g, g + 1, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => return Ok(g >> 32),
                Err(now) => g = now,
            }
        }
    }

    fn leave(&self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }

    /// Closes the gate and waits for the workers inside.
    fn close_and_wait(&self) {
        let mut g = self.0.fetch_or(GATE_CLOSED, Ordering::AcqRel) | GATE_CLOSED;
        while g & GATE_INSIDE != 0 {
            std::hint::spin_loop();
            g = self.0.load(Ordering::Acquire);
        }
    }
}

/// How long an idle worker spins for the next job before it sleeps. Back-to-back jobs (the steps
/// of one answer, the products of a training step: microseconds apart) find it awake, with no
/// wake-up latency. Between a node's answers, milliseconds apart, it sleeps: a worker that kept
/// yielding for milliseconds after each answer held a core while a client on the same machine was
/// taking that answer, and doubled an rclpy client's p99 on a 2-core Xeon. The caller never waits
/// for a sleeping worker ([`WorkerPool::share`]).
const IDLE_SPIN: Duration = Duration::from_micros(300);
/// Of which the first part is a pure spin; after it the worker yields its core on every check,
/// so that other threads of the process (DDS, the caller's next input) run first.
const IDLE_PURE_SPIN: Duration = Duration::from_micros(50);

/// Persistent worker threads that run one job on several threads at once: spawning threads per
/// call would cost more than a small decode or one product of a training step. Used by
/// [`Scratch::with_threads`](super::kernels::Scratch::with_threads) and the native trainer.
pub struct WorkerPool {
    shared: Arc<PoolShared>,
    workers: Vec<JoinHandle<()>>,
    /// One job at a time.
    busy: Mutex<()>,
}

impl std::fmt::Debug for WorkerPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "WorkerPool({} threads)", self.threads())
    }
}

impl WorkerPool {
    /// A pool of `threads` threads in all: the caller plus `threads - 1` workers (0 means 1).
    pub fn new(threads: usize) -> Self {
        let workers = threads.max(1) - 1;
        let shared = Arc::new(PoolShared {
            job: UnsafeCell::new(None),
            epoch: AtomicU64::new(0),
            gate: Gate(AtomicU64::new(GATE_CLOSED)),
            finished: AtomicUsize::new(0),
            sleeping: (0..workers).map(|_| AtomicBool::new(false)).collect(),
            worker_panicked: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
        });
        let workers = (0..workers)
            .map(|w| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("worker-{}", w + 1))
                    .spawn(move || worker_loop(&shared, w))
                    .expect("cannot spawn a worker thread")
            })
            .collect();
        Self { shared, workers, busy: Mutex::new(()) }
    }

    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `job(t)` for every thread `t` of the pool (the caller runs `t = 0`) and returns when all
    /// have finished: for jobs that need every thread (each does its own share).
    pub fn run(&self, job: &Job<'_>) {
        self.dispatch(job, Attendance::Everyone);
    }

    /// Runs `job(0)` on the caller and `job(t)` on each worker `t` that is awake to start before the
    /// caller's `job(0)` has returned; returns when those have finished. For jobs that claim their
    /// work piece by piece until none is left: a worker that was asleep or not scheduled then
    /// costs nothing, where [`run`](Self::run) would wait for it.
    pub fn share(&self, job: &Job<'_>) {
        self.dispatch(job, Attendance::WhoeverIsAwake);
    }

    /// Calls `work(i, &mut items[i])` for every item, the threads claiming items one at a time as
    /// [`share`](Self::share) runs them: for items whose work is independent of each other's, so
    /// that the results do not depend on which thread did which.
    pub fn for_each<T: Send>(&self, items: &mut [T], work: &(dyn Fn(usize, &mut T) + Sync)) {
        let slots: Vec<Mutex<&mut T>> = items.iter_mut().map(Mutex::new).collect();
        let next = AtomicUsize::new(0);
        self.share(&|_| loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(slot) = slots.get(i) else {
                return;
            };
            work(i, &mut lock_unpoisoned(slot));
        });
    }

    fn dispatch(&self, job: &Job<'_>, attendance: Attendance) {
        let _one_at_a_time = lock_unpoisoned(&self.busy);
        let shared = &*self.shared;
        // SAFETY: the reference is only used by workers inside the gate, and the guard below closes
        // the gate and waits for them even if `job(0)` unwinds, so it never outlives `job`.
        let erased: &'static Job<'static> =
            unsafe { std::mem::transmute::<&Job<'_>, &'static Job<'static>>(job) };
        // SAFETY: the previous job's gate was closed with no worker inside, so none reads `job`.
        unsafe { *shared.job.get() = Some((erased, attendance)) };
        shared.finished.store(0, Ordering::Relaxed);
        // numbers of 32 bits, as the gate holds them, wrapping
        let epoch = shared.epoch.load(Ordering::Relaxed).wrapping_add(1) & EPOCH_MASK;
        shared.gate.open(epoch);
        shared.epoch.store(epoch, Ordering::SeqCst);
        for (w, handle) in self.workers.iter().enumerate() {
            if shared.sleeping[w].load(Ordering::SeqCst) {
                handle.thread().unpark();
            }
        }
        let wait = WaitForWorkers { shared, workers: self.workers.len(), attendance };
        job(0);
        drop(wait);
        if shared.worker_panicked.swap(false, Ordering::AcqRel) {
            panic!("a worker thread panicked");
        }
    }
}

/// Waits, on drop, until every worker has finished the current job (or, for a shared one, every
/// worker that got in), then closes its gate.
struct WaitForWorkers<'a> {
    shared: &'a PoolShared,
    workers: usize,
    attendance: Attendance,
}

impl Drop for WaitForWorkers<'_> {
    fn drop(&mut self) {
        if self.attendance == Attendance::Everyone {
            while self.shared.finished.load(Ordering::Acquire) < self.workers {
                std::hint::spin_loop();
            }
        }
        self.shared.gate.close_and_wait();
    }
}

fn worker_loop(shared: &PoolShared, w: usize) {
    let mut seen = 0u64;
    loop {
        if !wait_for_epoch(shared, w, seen) {
            return;
        }
        // the newest job, whatever epoch woke us: a worker late for one job may get into the next
        let epoch = match shared.gate.enter() {
            Ok(epoch) => epoch,
            Err(closed) => {
                seen = closed;
                continue;
            }
        };
        seen = epoch;
        // SAFETY: inside the gate the caller does not write `job`; see `PoolShared`.
        let (job, attendance) = unsafe { (*shared.job.get()).expect("an open gate has a job") };
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| job(w + 1))).is_err() {
            shared.worker_panicked.store(true, Ordering::Release);
        }
        if attendance == Attendance::Everyone {
            shared.finished.fetch_add(1, Ordering::AcqRel);
        }
        shared.gate.leave();
    }
}

/// Spins, then sleeps, until an epoch after `seen` is published (true) or the pool shuts down (false).
fn wait_for_epoch(shared: &PoolShared, w: usize, seen: u64) -> bool {
    let mut idle_since = Instant::now();
    let mut spins = 0u32;
    let mut yielding = false;
    loop {
        let epoch = shared.epoch.load(Ordering::Acquire);
        if epoch != seen {
            return true;
        }
        if shared.shutdown.load(Ordering::Acquire) {
            return false;
        }
        // the clock is read every 1,024 checks while spinning, on every check once yielding (a
        // yield takes longer than reading the clock)
        spins += 1;
        if !yielding && !spins.is_multiple_of(1024) {
            std::hint::spin_loop();
            continue;
        }
        let idle = idle_since.elapsed();
        if idle < IDLE_PURE_SPIN {
            continue;
        }
        if idle < IDLE_SPIN {
            yielding = true;
            std::thread::yield_now();
            continue;
        }
        yielding = false;
        // Announce the sleep, then re-check: the caller either sees `sleeping` and unparks us, or
        // we see its new epoch here (both sides use SeqCst).
        shared.sleeping[w].store(true, Ordering::SeqCst);
        if shared.epoch.load(Ordering::SeqCst) == seen && !shared.shutdown.load(Ordering::SeqCst) {
            std::thread::park();
        }
        shared.sleeping[w].store(false, Ordering::SeqCst);
        idle_since = Instant::now();
    }
}

impl Drop for WorkerPool {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        for handle in self.workers.drain(..) {
            handle.thread().unpark();
            let _ = handle.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_thread_runs_every_job_also_after_an_idle_sleep() {
        let pool = WorkerPool::new(3);
        let runs: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        for i in 0..2000 {
            if i == 1000 {
                std::thread::sleep(IDLE_SPIN * 3); // the workers park; the next job must wake them
            }
            pool.run(&|t| {
                runs[t].fetch_add(1, Ordering::Relaxed);
            });
            // run returns only when every thread has finished the job
            assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == i + 1), "job {i}");
        }
    }

    #[test]
    fn a_shared_job_is_done_by_whoever_is_awake_and_left_alone_once_it_returns() {
        let pool = WorkerPool::new(3);
        let everyone = AtomicUsize::new(0);
        for round in 0..3000 {
            if round % 700 == 0 {
                std::thread::sleep(IDLE_SPIN * 3); // the workers sleep: the caller may do it all
            }
            let (next, pieces) = (AtomicUsize::new(0), 37);
            let done: Vec<AtomicUsize> = (0..pieces).map(|_| AtomicUsize::new(0)).collect();
            let open = AtomicBool::new(true);
            pool.share(&|_| {
                // a worker that got in after share returned would find `open` false, and its
                // panic would reach the next dispatch
                assert!(
                    open.load(Ordering::SeqCst),
                    "round {round}: a worker ran the job after share returned"
                );
                loop {
                    let p = next.fetch_add(1, Ordering::Relaxed);
                    if p >= pieces {
                        return;
                    }
                    done[p].fetch_add(1, Ordering::Relaxed);
                }
            });
            open.store(false, Ordering::SeqCst);
            assert!(
                done.iter().all(|d| d.load(Ordering::Relaxed) == 1),
                "round {round}: every piece once"
            );
            // an everyone-job between shared ones: late workers of a shared job must still run it once
            if round % 3 == 0 {
                pool.run(&|_| {
                    everyone.fetch_add(1, Ordering::Relaxed);
                });
                assert_eq!(everyone.load(Ordering::Relaxed), 3 * (round / 3 + 1));
            }
        }
    }

    #[test]
    fn for_each_item_does_each_item_once_with_its_own_index() {
        let pool = WorkerPool::new(3);
        for pool in [Some(&pool), None] {
            for n in [0, 1, 2, 37] {
                let mut items: Vec<(usize, usize)> = vec![(usize::MAX, 0); n];
                for_each_item(pool, &mut items, &|i, (index, visits)| {
                    *index = i;
                    *visits += 1;
                });
                assert!(
                    items.iter().enumerate().all(|(i, &item)| item == (i, 1)),
                    "{n} items, pool {}: {items:?}",
                    pool.is_some()
                );
            }
        }
    }

    #[test]
    fn a_panicking_worker_is_reported_to_the_caller() {
        let pool = WorkerPool::new(2);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.run(&|t| assert_eq!(t, 0, "worker fails"))
        }));
        assert!(outcome.is_err());
        let ran = AtomicUsize::new(0);
        pool.run(&|_| {
            ran.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(ran.load(Ordering::Relaxed), 2, "the pool still serves after a panic");
    }
}
