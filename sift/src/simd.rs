//! The run-time choice of a kernel's AVX2 build.

/// `fn NAME(args) -> T = PORTABLE;` defines `NAME`, which calls `PORTABLE(args)` compiled a
/// second time for AVX2 when the CPU has it (checked at each call: a cached flag), and as it
/// is otherwise. `PORTABLE` is `#[inline(always)]` plain Rust written so that the compiler
/// vectorises it; inlined into the AVX2 copy, its loops run on 256-bit lanes.
macro_rules! dispatch {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? = $portable:ident;
    ) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                    $portable($($arg),*)
                }
                // SAFETY: the CPU has AVX2 (checked above)
                return unsafe { avx2($($arg),*) };
            }
            $portable($($arg),*)
        }
    };
}

pub(crate) use dispatch;
