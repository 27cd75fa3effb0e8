//! The run-time choice of a kernel's SIMD build, and what the kernels share for it.

/// `fn NAME(args) -> T { BODY }` defines `NAME`, whose body is compiled three times: as it
/// is, for AVX2 with FMA, and for AVX-512 (F, VL, BW, DQ), the build chosen at each call by
/// what the CPU has (a cached flag) and, in tests, the thread's [`with_tier`] limit. `BODY`
/// is plain Rust written so that the compiler
/// vectorises it; in the SIMD builds its loops run on 256- or 512-bit lanes. It sees a
/// `const FAST: bool`, true in the SIMD builds, for [`mul_add`] and explicit intrinsics.
macro_rules! dispatch {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block
    ) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn portable<const FAST: bool>($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                if $crate::simd::avx512_runs() {
                    #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma")]
                    #[allow(clippy::too_many_arguments)]
                    unsafe fn avx512($($arg: $ty),*) $(-> $ret)? {
                        portable::<true>($($arg),*)
                    }
                    // SAFETY: the CPU has AVX-512 F/VL/BW/DQ, AVX2 and FMA (checked above)
                    return unsafe { avx512($($arg),*) };
                }
                if $crate::simd::allowed($crate::simd::Tier::Avx2)
                    && std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    #[target_feature(enable = "avx2,fma")]
                    #[allow(clippy::too_many_arguments)]
                    unsafe fn avx2_fma($($arg: $ty),*) $(-> $ret)? {
                        portable::<true>($($arg),*)
                    }
                    // SAFETY: the CPU has AVX2 and FMA (checked above)
                    return unsafe { avx2_fma($($arg),*) };
                }
            }
            portable::<false>($($arg),*)
        }
    };
}

pub(crate) use dispatch;

/// A kernel build, in the order of preference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Tier {
    /// Only the tests ask for it: a CPU without AVX2 runs it by default.
    #[cfg_attr(not(test), allow(dead_code))]
    Portable,
    Avx2,
    Avx512,
}

thread_local! {
    /// The best build this thread's kernels may choose (tests compare the builds on one
    /// CPU); None: whatever the CPU has.
    static LIMIT: std::cell::Cell<Option<Tier>> = const { std::cell::Cell::new(None) };
}

/// Whether this thread's kernels may choose `tier` (if the CPU has it).
#[inline]
pub(crate) fn allowed(tier: Tier) -> bool {
    LIMIT.with(|l| l.get().is_none_or(|limit| tier <= limit))
}

/// `f()` with this thread's kernels limited to `tier` and the builds below it.
#[cfg(test)]
pub(crate) fn with_tier<R>(tier: Tier, f: impl FnOnce() -> R) -> R {
    let before = LIMIT.with(|l| l.replace(Some(tier)));
    let out = f();
    LIMIT.with(|l| l.set(before));
    out
}

/// Whether the kernels' AVX-512 build runs: the CPU has F, VL, BW and DQ (and AVX2 and FMA).
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn avx512() -> bool {
    use std::arch::is_x86_feature_detected as has;
    has!("avx512f") && has!("avx512vl") && has!("avx512bw") && has!("avx512dq") && has!("fma")
}

/// Whether a kernel's AVX-512 build is the one chosen on this thread (the CPU has it and
/// [`with_tier`] allows it): what [`dispatch`] asks, for a kernel that tunes to it.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn avx512_runs() -> bool {
    allowed(Tier::Avx512) && avx512()
}

/// `a · b + c`, fused when `FMA` (the CPU has it: otherwise `mul_add` is a library call).
#[inline(always)]
pub(crate) fn mul_add<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// The sum of four partial histograms, pairwise. A kernel that scatters votes takes them in
/// turn, so that neighbouring samples (which mostly vote into the same bins) do not wait on
/// each other's adds.
#[inline(always)]
pub(crate) fn sum4<const N: usize>(parts: &[[f32; N]; 4]) -> [f32; N] {
    std::array::from_fn(|k| (parts[0][k] + parts[1][k]) + (parts[2][k] + parts[3][k]))
}
