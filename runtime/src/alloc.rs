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

thread_local! {
    static HEADS: [Cell<*mut u8>; 5] = const {
        [const { Cell::new(null_mut()) }; 5]
    };
    static DEPTHS: [Cell<u32>; 5] = const { [const { Cell::new(0) }; 5] };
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
        let popped = HEADS
            .try_with(|heads| {
                let head = heads[class].get();
                if !head.is_null() {
                    // SAFETY: a pooled block stores the next pointer in its first word
                    heads[class].set(unsafe { *(head as *mut *mut u8) });
                    let _ = DEPTHS.try_with(|d| d[class].set(d[class].get() - 1));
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
        let kept = DEPTHS
            .try_with(|d| {
                if d[class].get() >= POOL_DEPTH {
                    return false;
                }
                let pushed = HEADS.try_with(|heads| {
                    // SAFETY: the block is at least 16 bytes and 16-aligned: room for a pointer
                    unsafe { *(ptr as *mut *mut u8) = heads[class].get() };
                    heads[class].set(ptr);
                });
                if pushed.is_ok() {
                    d[class].set(d[class].get() + 1);
                }
                pushed.is_ok()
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

    #[test]
    fn blocks_are_recycled_and_large_ones_pass_through() {
        let pool = PoolAllocator::system();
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
        let pool = PoolAllocator::system();
        let l = Layout::from_size_align(16, 8).unwrap();
        let blocks: Vec<*mut u8> = (0..POOL_DEPTH + 10)
            .map(|_| unsafe { pool.alloc(l) })
            .collect();
        for &b in &blocks {
            unsafe { pool.dealloc(b, l) };
        }
        DEPTHS.with(|d| assert_eq!(d[0].get(), POOL_DEPTH));
    }
}
