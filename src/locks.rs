//! Locks that keep working after a panic on another thread.
//!
//! A poisoned lock only says that some holder panicked. Everything this crate guards (counters, a
//! queue, log sinks, a worker's slot) stays valid across such a panic, and the node must go on
//! counting, queueing and logging rather than panic in turn, so the poison is ignored.

use std::sync::{Condvar, Mutex, MutexGuard};

/// Locks `mutex`, ignoring poison.
pub fn lock_unpoisoned<T: ?Sized>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|e| e.into_inner())
}

/// Waits on `ready` with `guard`, ignoring poison.
pub fn wait_unpoisoned<'a, T>(ready: &Condvar, guard: MutexGuard<'a, T>) -> MutexGuard<'a, T> {
    ready.wait(guard).unwrap_or_else(|e| e.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lock_poisoned_by_a_panic_still_locks() {
        let m = std::sync::Arc::new(Mutex::new(1));
        let held = std::sync::Arc::clone(&m);
        let _ = std::thread::spawn(move || {
            let _g = held.lock().unwrap();
            panic!("poison it");
        })
        .join();
        assert!(m.is_poisoned());
        *lock_unpoisoned(&m) += 1;
        assert_eq!(*lock_unpoisoned(&m), 2);
    }
}
