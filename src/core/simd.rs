//! Hot loops built twice: for the processor's AVX2 where it has it, and for baseline x86-64.
//!
//! A loop of independent lanes runs four doubles at a time with AVX2 instead of two. The two
//! builds give the same bits: AVX2 does not bring fused multiply-add (that is a feature of its
//! own, never enabled here), so each lane does the same multiplications and additions in the
//! same order, and minimum, maximum and comparisons are exact.

/// Defines `fn $name(args) -> ret` that calls the `#[inline(always)]` function `$lanes` with
/// the same arguments, compiled for AVX2 when the processor has it.
macro_rules! avx2_dispatch {
    ($(#[$doc:meta])* $vis:vis fn $name:ident = $lanes:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                /// The lanes compiled for AVX2. Unsafe to call unless the processor has it.
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) -> $ret {
                    $lanes($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the processor has AVX2, the only feature `avx2` is built for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $lanes($($arg),*)
        }
    };
}

pub(super) use avx2_dispatch;
