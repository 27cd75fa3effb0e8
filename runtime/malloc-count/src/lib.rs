//! Counts calls to the malloc family, per thread and in total, so the onboard loop can report
//! what C and C++ libraries (OpenCV) allocate in each stage of a tick.
//!
//! Preload it (`LD_PRELOAD=target/release/libvantage_malloc_count.so vantage …`): the dynamic
//! linker then resolves every `malloc`, `calloc`, `realloc` and aligned allocation of the
//! process — libstdc++'s `operator new` and Rust's system allocator included — to the
//! functions below, which bump a counter and forward to glibc's `__libc_*` entry points
//! (no `dlsym`, so nothing here allocates). The runtime finds the counters with `dlsym` and
//! reports nothing when this library is absent. `free` is not interposed.

use std::cell::Cell;
use std::ffi::c_void;
use std::sync::atomic::{AtomicU64, Ordering};

extern "C" {
    fn __libc_malloc(size: usize) -> *mut c_void;
    fn __libc_calloc(n: usize, size: usize) -> *mut c_void;
    fn __libc_realloc(p: *mut c_void, size: usize) -> *mut c_void;
    fn __libc_memalign(align: usize, size: usize) -> *mut c_void;
}

thread_local! {
    // const-initialised and without a destructor: plain static TLS, no lazy allocation
    static THREAD: Cell<u64> = const { Cell::new(0) };
}
static TOTAL: AtomicU64 = AtomicU64::new(0);

#[inline]
fn bump() {
    TOTAL.fetch_add(1, Ordering::Relaxed);
    let _ = THREAD.try_with(|c| c.set(c.get() + 1));
}

/// Allocations made so far by the calling thread.
#[no_mangle]
pub extern "C" fn vantage_malloc_count_thread() -> u64 {
    THREAD.try_with(|c| c.get()).unwrap_or(0)
}

/// Allocations made so far by the whole process.
#[no_mangle]
pub extern "C" fn vantage_malloc_count_total() -> u64 {
    TOTAL.load(Ordering::Relaxed)
}

/// # Safety
/// The C `malloc` contract.
#[no_mangle]
pub unsafe extern "C" fn malloc(size: usize) -> *mut c_void {
    bump();
    __libc_malloc(size)
}

/// # Safety
/// The C `calloc` contract.
#[no_mangle]
pub unsafe extern "C" fn calloc(n: usize, size: usize) -> *mut c_void {
    bump();
    __libc_calloc(n, size)
}

/// # Safety
/// The C `realloc` contract.
#[no_mangle]
pub unsafe extern "C" fn realloc(p: *mut c_void, size: usize) -> *mut c_void {
    bump();
    __libc_realloc(p, size)
}

/// # Safety
/// The C `memalign` contract.
#[no_mangle]
pub unsafe extern "C" fn memalign(align: usize, size: usize) -> *mut c_void {
    bump();
    __libc_memalign(align, size)
}

/// # Safety
/// The C11 `aligned_alloc` contract.
#[no_mangle]
pub unsafe extern "C" fn aligned_alloc(align: usize, size: usize) -> *mut c_void {
    bump();
    __libc_memalign(align, size)
}

/// # Safety
/// The POSIX `posix_memalign` contract.
#[no_mangle]
pub unsafe extern "C" fn posix_memalign(out: *mut *mut c_void, align: usize, size: usize) -> i32 {
    bump();
    if align < std::mem::size_of::<usize>() || !align.is_power_of_two() {
        return libc_einval();
    }
    let p = __libc_memalign(align, size);
    if p.is_null() && size != 0 {
        return libc_enomem();
    }
    *out = p;
    0
}

const fn libc_einval() -> i32 {
    22
}

const fn libc_enomem() -> i32 {
    12
}
