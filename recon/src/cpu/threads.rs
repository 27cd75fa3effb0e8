//! How many threads the CPU fast path shares its work among, and the work queue that shares
//! it: items (tiles, colour channels) are handed out in order to whichever thread is free, so
//! a thread that drew cheap tiles takes more of them. Every item's result is computed by one
//! thread in a fixed order and combined in item order afterwards, so images and gradients
//! are the same to the bit for any thread count (`tests/footprint.rs`).

use std::num::NonZeroUsize;
use std::sync::{Mutex, PoisonError};

/// A thread count, at least one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Threads(NonZeroUsize);

impl Threads {
    /// The calling thread alone (no thread is spawned).
    pub const ONE: Threads = Threads(NonZeroUsize::MIN);

    /// `n` threads; `None` for 0.
    pub fn new(n: usize) -> Option<Threads> {
        NonZeroUsize::new(n).map(Threads)
    }

    /// As many as the process may run at once (`std::thread::available_parallelism`).
    pub fn all() -> Threads {
        Threads(std::thread::available_parallelism().unwrap_or(NonZeroUsize::MIN))
    }

    pub fn get(self) -> usize {
        self.0.get()
    }

    /// Calls `work` on every item, the calling thread and `get() − 1` scoped threads taking
    /// the next item whenever they are free. Returns when every item is done; a panic in
    /// `work` is re-raised here.
    pub fn each<I>(self, items: I, work: impl Fn(I::Item) + Sync)
    where
        I: Iterator + Send,
        I::Item: Send,
    {
        if self.get() == 1 {
            items.for_each(work);
            return;
        }
        let queue = Mutex::new(items);
        // the lock is held only to take the next item; a panicking worker cannot leave the
        // iterator half-advanced, so a poisoned lock is still usable
        let next = || queue.lock().unwrap_or_else(PoisonError::into_inner).next();
        let run = || {
            while let Some(item) = next() {
                work(item);
            }
        };
        std::thread::scope(|scope| {
            for _ in 1..self.get() {
                scope.spawn(run);
            }
            run();
        });
    }
}

impl Default for Threads {
    /// Every core: what an offline mapper wants. The onboard mapper asks for fewer
    /// (`mapper.threads` in the runtime's settings).
    fn default() -> Self {
        Threads::all()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn every_item_is_worked_once_for_any_count() {
        for n in [1, 2, 3, 8] {
            let mut slots = vec![0u32; 97];
            Threads::new(n)
                .unwrap()
                .each(slots.iter_mut().enumerate(), |(i, s)| *s += i as u32 + 1);
            let want: Vec<u32> = (1..=97).collect();
            assert_eq!(slots, want, "{n} threads");
        }
    }

    #[test]
    fn more_than_one_thread_takes_items() {
        // each item waits until two threads are inside `work` at once: with one thread
        // taking every item this would spin until the deadline and fail
        let inside = AtomicUsize::new(0);
        let met = AtomicUsize::new(0);
        Threads::new(2).unwrap().each(0..2, |_| {
            inside.fetch_add(1, Ordering::SeqCst);
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
            while inside.load(Ordering::SeqCst) < 2 && std::time::Instant::now() < deadline {
                std::hint::spin_loop();
            }
            if inside.load(Ordering::SeqCst) == 2 {
                met.fetch_add(1, Ordering::SeqCst);
            }
        });
        assert_eq!(met.load(Ordering::SeqCst), 2);
    }

    #[test]
    fn zero_threads_is_refused() {
        assert_eq!(Threads::new(0), None);
        assert_eq!(Threads::ONE.get(), 1);
        assert!(Threads::all().get() >= 1);
    }
}
