//! Finds the per-thread C heap counter of the `vantage-malloc-count` interposer when it is
//! preloaded (`LD_PRELOAD`); without it the loop reports no C allocation figure at all.

/// Allocations made so far by the calling thread.
pub type Counter = extern "C" fn() -> u64;

/// The interposer's per-thread counter, if the library is loaded in this process.
pub fn c_heap_counter() -> Option<Counter> {
    // SAFETY: dlsym with a NUL-terminated name; the symbol, when present, has this signature
    // (defined in runtime/malloc-count/src/lib.rs).
    unsafe {
        let p = libc::dlsym(libc::RTLD_DEFAULT, c"vantage_malloc_count_thread".as_ptr());
        (!p.is_null()).then(|| std::mem::transmute::<*mut libc::c_void, Counter>(p))
    }
}

/// `libvantage_malloc_count.so` as cargo builds it beside `exe`: in the same directory (a
/// binary in `target/<profile>/`) or the one above (a test in `target/<profile>/deps/`).
pub fn interposer_beside(exe: &std::path::Path) -> Option<std::path::PathBuf> {
    let dir = exe.parent()?;
    [dir, dir.parent()?]
        .into_iter()
        .map(|d| d.join("libvantage_malloc_count.so"))
        .find(|p| p.exists())
}
