//! Which vector routes the hot loops may take, detected once at run time.
//!
//! Every vector route of the workspace has a portable twin with the same operations in the
//! same order, so the route changes the speed, never the bits. Two switches in the
//! environment force slower routes, for comparisons and for the tests of the portable
//! ones: `SURROGATE_NO_AVX512` (set to anything) turns the AVX-512 routes off,
//! `SURROGATE_NO_AVX2` the AVX2+FMA routes; with both set every loop runs its portable
//! route. Builds stay portable (no `target-cpu`): the routes are chosen per call from the
//! cached detection.

use std::sync::OnceLock;

/// The widest vector route in use (ordered by width).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SimdLevel {
    /// Scalar code only (the compiler may still vectorise it).
    Portable,
    /// 256-bit AVX2 with FMA.
    Avx2Fma,
    /// 512-bit AVX-512 (F, BW, VL).
    Avx512,
}

impl SimdLevel {
    /// `portable`, `AVX2+FMA` or `AVX-512`.
    pub fn as_str(self) -> &'static str {
        match self {
            SimdLevel::Portable => "portable",
            SimdLevel::Avx2Fma => "AVX2+FMA",
            SimdLevel::Avx512 => "AVX-512",
        }
    }
}

fn env_off(name: &str) -> bool {
    std::env::var_os(name).is_some()
}

/// Whether the CPU has AVX-512 F, BW and VL (whatever the switches say).
pub fn cpu_has_avx512() -> bool {
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vl")
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// Whether the CPU has AVX2 and FMA (whatever the switches say).
pub fn cpu_has_avx2_fma() -> bool {
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// Whether the AVX-512 routes run: the CPU has them and `SURROGATE_NO_AVX512` is not set.
pub fn avx512() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| cpu_has_avx512() && !env_off("SURROGATE_NO_AVX512"))
}

/// Whether the AVX2+FMA routes run: the CPU has them and `SURROGATE_NO_AVX2` is not set.
pub fn avx2_fma() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| cpu_has_avx2_fma() && !env_off("SURROGATE_NO_AVX2"))
}

/// The widest route in use for f64 loops (AVX-512, else AVX2+FMA, else portable).
pub fn level() -> SimdLevel {
    if avx512() {
        SimdLevel::Avx512
    } else if avx2_fma() {
        SimdLevel::Avx2Fma
    } else {
        SimdLevel::Portable
    }
}

/// Whether the CPU can run the routes of `level` (whatever the switches say): what a test
/// that calls a route directly must check first.
pub fn cpu_supports(level: SimdLevel) -> bool {
    match level {
        SimdLevel::Portable => true,
        SimdLevel::Avx2Fma => cpu_has_avx2_fma(),
        SimdLevel::Avx512 => cpu_has_avx512(),
    }
}

/// Every level, narrowest first (for tests that run each route the CPU supports and name
/// the ones they skip).
pub const ALL_LEVELS: [SimdLevel; 3] = [SimdLevel::Portable, SimdLevel::Avx2Fma, SimdLevel::Avx512];

/// The levels this CPU supports and the ones it does not, as `(ran, skipped)` name lists,
/// printed by the route tests.
pub fn route_report() -> (Vec<&'static str>, Vec<&'static str>) {
    let mut ran = Vec::new();
    let mut skipped = Vec::new();
    for l in ALL_LEVELS {
        if cpu_supports(l) { ran.push(l.as_str()) } else { skipped.push(l.as_str()) }
    }
    (ran, skipped)
}
