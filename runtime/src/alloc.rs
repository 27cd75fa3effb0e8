//! A global allocator that recycles small blocks per thread, so the loop's steady state asks
//! the system allocator for nothing.
//!
//! Why: iceoryx2 0.10 boxes a small shared state for every loan (`send_copy` and
//! `loan_slice*` each allocate one and free it on send), which the loop cannot avoid while
//! it publishes actions, telemetry and keyframes every tick. Blocks of up to
//! [`MAX_POOLED`] bytes are therefore kept on per-thread free lists (size classes of 16 to
//! 256 bytes, at most [`POOL_DEPTH`] blocks each) and handed out again in O(1) without a
//! lock; everything else goes to the backing allocator unchanged. After warm-up a tick's
//! allocations are all served from these lists — the allocation test counts the calls that
//! reach the backing allocator and asserts 0.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ptr::null_mut;

/// Largest block size served from the pools.
pub const MAX_POOLED: usize = 256;
/// Blocks kept per size class and thread; beyond this, frees go back to the system.
pub const POOL_DEPTH: u32 = 128;
const CLASSES: [usize; 5] = [16, 32, 64, 128, 256];
const CLASS_ALIGN: usize = 16;

/// Where a thread's kept blocks go when it exits: the backing allocator's `dealloc`, erased.
type Release = (unsafe fn(*const (), *mut u8, Layout), *const ());

/// One thread's free lists. Dropped when the thread exits, handing its blocks back to the
/// backing allocator: without that, every short-lived thread (the mapper's loss spawns
/// workers each step) took up to 40 KiB of blocks with it, and the process grew by MiB a minute.
struct Lists {
    heads: [Cell<*mut u8>; 5],
    depths: [Cell<u32>; 5],
    release: Cell<Option<Release>>,
}

impl Drop for Lists {
    fn drop(&mut self) {
        let Some((release, inner)) = self.release.get() else {
            return;
        };
        for (class, head) in self.heads.iter().enumerate() {
            let mut block = head.replace(null_mut());
            while !block.is_null() {
                // SAFETY: a kept block stores the next pointer in its first word, and came
                // from the backing allocator with this class's layout
                let next = unsafe { *(block as *mut *mut u8) };
                unsafe { release(inner, block, class_layout(class)) };
                block = next;
            }
            self.depths[class].set(0);
        }
    }
}

thread_local! {
    static LISTS: Lists = const {
        Lists {
            heads: [const { Cell::new(null_mut()) }; 5],
            depths: [const { Cell::new(0) }; 5],
            release: Cell::new(None),
        }
    };
}

/// # Safety
/// `inner` points at a live `A` (the pool's backing allocator, which outlives the thread).
unsafe fn release_to<A: GlobalAlloc>(inner: *const (), block: *mut u8, layout: Layout) {
    unsafe { (*(inner as *const A)).dealloc(block, layout) }
}

fn class_of(layout: Layout) -> Option<usize> {
    if layout.align() > CLASS_ALIGN || layout.size() > MAX_POOLED {
        return None;
    }
    CLASSES.iter().position(|&c| layout.size() <= c)
}

fn class_layout(class: usize) -> Layout {
    // SAFETY: non-zero power-of-two sizes with a power-of-two alignment
    unsafe { Layout::from_size_align_unchecked(CLASSES[class], CLASS_ALIGN) }
}

/// Recycles small blocks per thread over the backing allocator `A`.
///
/// Meant to be a `static` (`#[global_allocator]`): a thread's kept blocks are handed back to
/// `A` when the thread exits, so the pool must outlive every thread that frees into it.
pub struct PoolAllocator<A: GlobalAlloc = System> {
    inner: A,
}

impl<A: GlobalAlloc> PoolAllocator<A> {
    pub const fn new(inner: A) -> Self {
        PoolAllocator { inner }
    }
}

impl PoolAllocator<System> {
    pub const fn system() -> Self {
        PoolAllocator { inner: System }
    }
}

unsafe impl<A: GlobalAlloc> GlobalAlloc for PoolAllocator<A> {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let Some(class) = class_of(layout) else {
            return self.inner.alloc(layout);
        };
        let popped = LISTS
            .try_with(|lists| {
                let head = lists.heads[class].get();
                if !head.is_null() {
                    // SAFETY: a pooled block stores the next pointer in its first word
                    lists.heads[class].set(unsafe { *(head as *mut *mut u8) });
                    lists.depths[class].set(lists.depths[class].get() - 1);
                }
                head
            })
            .unwrap_or(null_mut());
        if !popped.is_null() {
            return popped;
        }
        self.inner.alloc(class_layout(class))
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let Some(class) = class_of(layout) else {
            return self.inner.dealloc(ptr, layout);
        };
        let kept = LISTS
            .try_with(|lists| {
                let depth = &lists.depths[class];
                if depth.get() >= POOL_DEPTH {
                    return false;
                }
                if lists.release.get().is_none() {
                    let inner = &self.inner as *const A as *const ();
                    lists.release.set(Some((release_to::<A>, inner)));
                }
                // SAFETY: the block is at least 16 bytes and 16-aligned: room for a pointer
                unsafe { *(ptr as *mut *mut u8) = lists.heads[class].get() };
                lists.heads[class].set(ptr);
                depth.set(depth.get() + 1);
                true
            })
            .unwrap_or(false);
        if !kept {
            self.inner.dealloc(ptr, class_layout(class));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicI64, Ordering};

    static POOL: PoolAllocator = PoolAllocator::system();

    /// Blocks the backing allocator has handed out and not had back.
    static LIVE: AtomicI64 = AtomicI64::new(0);
    struct Live;
    unsafe impl GlobalAlloc for Live {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            LIVE.fetch_add(1, Ordering::SeqCst);
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            LIVE.fetch_sub(1, Ordering::SeqCst);
            unsafe { System.dealloc(ptr, layout) }
        }
    }
    static LIVE_POOL: PoolAllocator<Live> = PoolAllocator::new(Live);

    /// The leak this guards against: short-lived threads that free small blocks into their
    /// lists and exit. Each thread here keeps 5 × 20 blocks when it ends; all come back.
    #[test]
    fn an_exiting_thread_hands_its_blocks_back() {
        for _ in 0..50 {
            std::thread::spawn(|| {
                let blocks: Vec<(*mut u8, Layout)> = (0..100)
                    .map(|i| {
                        let l = Layout::from_size_align(16 << (i % 5), 8).unwrap();
                        (unsafe { LIVE_POOL.alloc(l) }, l)
                    })
                    .collect();
                for (b, l) in blocks {
                    unsafe { LIVE_POOL.dealloc(b, l) };
                }
                LISTS.with(|l| assert!(l.depths.iter().all(|d| d.get() == 20)));
            })
            .join()
            .unwrap();
        }
        assert_eq!(
            LIVE.load(Ordering::SeqCst),
            0,
            "blocks left behind by exited threads"
        );
    }

    #[test]
    fn blocks_are_recycled_and_large_ones_pass_through() {
        let pool = &POOL;
        unsafe {
            let l = Layout::from_size_align(40, 8).unwrap();
            let a = pool.alloc(l);
            a.write_bytes(0xab, 40);
            pool.dealloc(a, l);
            // same class (64 B): the same block comes back
            let b = pool.alloc(Layout::from_size_align(50, 16).unwrap());
            assert_eq!(a, b);
            pool.dealloc(b, Layout::from_size_align(50, 16).unwrap());
            let big = Layout::from_size_align(4096, 8).unwrap();
            let c = pool.alloc(big);
            assert!(!c.is_null());
            c.write_bytes(1, 4096);
            pool.dealloc(c, big);
            let aligned = Layout::from_size_align(32, 64).unwrap();
            let d = pool.alloc(aligned);
            assert_eq!(d as usize % 64, 0, "over-aligned requests bypass the pool");
            pool.dealloc(d, aligned);
        }
    }

    #[test]
    fn a_pool_is_bounded() {
        let pool = &POOL;
        let l = Layout::from_size_align(16, 8).unwrap();
        let blocks: Vec<*mut u8> = (0..POOL_DEPTH + 10)
            .map(|_| unsafe { pool.alloc(l) })
            .collect();
        for &b in &blocks {
            unsafe { pool.dealloc(b, l) };
        }
        LISTS.with(|l| assert_eq!(l.depths[0].get(), POOL_DEPTH));
    }
}
