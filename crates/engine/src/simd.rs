//! Runtime dispatch to AVX-512, AVX2 + FMA and vectorizable scalar math.
//!
//! The workspace builds for baseline x86-64 (SSE2), so plain loops would never use the wide
//! registers of the machines this runs on. [`multiversion!`] compiles a function body again with
//! AVX-512 and with AVX2 + FMA enabled and picks the copy of [`level`] at run time; the math
//! below is branch-free `f32` code (no libm calls) so that LLVM vectorizes the loops that use it.
//! The matrix kernels in [`crate::matmul`] are intrinsics, one copy per level.
//!
//! The level is the CPU's, capped by the build (without the `avx512` feature, nothing of the
//! engine, `gemm` included, runs AVX-512: an AVX2 measurement on an AVX-512 machine) and by the
//! environment variable `WBWAM_SIMD` (`avx512`, `avx2` or `scalar`), which caps our own kernels
//! only: `gemm` dispatches by itself ([`gemm_level`]).

use std::sync::OnceLock;

/// An instruction-set level of the engine's kernels, narrowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SimdLevel {
    /// Baseline x86-64 (or another architecture): plain loops, `gemm` for products.
    Scalar,
    /// AVX2 and FMA: 8 lanes, 16 registers.
    Avx2,
    /// AVX-512 F, VL, DQ, BW and FMA: 16 lanes, 32 registers, mask registers.
    Avx512,
}

impl SimdLevel {
    /// The name `WBWAM_SIMD` and the benchmarks use.
    pub fn name(self) -> &'static str {
        match self {
            SimdLevel::Scalar => "scalar",
            SimdLevel::Avx2 => "avx2",
            SimdLevel::Avx512 => "avx512",
        }
    }
}

impl std::fmt::Display for SimdLevel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A `WBWAM_SIMD` this process cannot honour.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SimdError {
    /// Not one of the level names.
    #[error("WBWAM_SIMD={value}: expected avx512, avx2 or scalar")]
    Unknown { value: String },
    /// A level above what the CPU has or the build compiled.
    #[error("WBWAM_SIMD={asked}: not on this CPU or build (the CPU runs {cpu}, the build compiles up to {build}; an AVX-512 build needs the `avx512` feature)")]
    Unavailable { asked: SimdLevel, cpu: SimdLevel, build: SimdLevel },
}

impl std::str::FromStr for SimdLevel {
    type Err = SimdError;
    fn from_str(s: &str) -> Result<Self, SimdError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "scalar" => Ok(SimdLevel::Scalar),
            "avx2" => Ok(SimdLevel::Avx2),
            "avx512" => Ok(SimdLevel::Avx512),
            _ => Err(SimdError::Unknown { value: s.to_string() }),
        }
    }
}

/// The widest level this CPU runs; detected once by `std`.
pub fn cpu_level() -> SimdLevel {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx512f") && has!("avx512vl") && has!("avx512dq") && has!("avx512bw") && has!("fma") {
            return SimdLevel::Avx512;
        }
        if has!("avx2") && has!("fma") {
            return SimdLevel::Avx2;
        }
    }
    SimdLevel::Scalar
}

/// The widest level this build compiles: AVX-512 with the `avx512` feature (the default).
pub fn build_level() -> SimdLevel {
    if cfg!(feature = "avx512") {
        SimdLevel::Avx512
    } else {
        SimdLevel::Avx2
    }
}

/// The level `gemm` runs at: it picks AVX-512 by itself where the CPU has it and the build
/// enabled it (its `x86-v4` feature, through our `avx512`), else AVX2 + FMA; `WBWAM_SIMD`
/// does not reach it.
pub fn gemm_level() -> SimdLevel {
    cpu_level().min(build_level())
}

/// `WBWAM_SIMD` as asked, None when unset or empty; an error for an unknown name or a level
/// above the CPU's or the build's. The CLI checks it at start so that a typo is an error.
pub fn requested_level() -> Result<Option<SimdLevel>, SimdError> {
    let Some(value) = std::env::var("WBWAM_SIMD").ok().filter(|v| !v.trim().is_empty()) else {
        return Ok(None);
    };
    let asked: SimdLevel = value.parse()?;
    let (cpu, build) = (cpu_level(), build_level());
    if asked > cpu.min(build) {
        return Err(SimdError::Unavailable { asked, cpu, build });
    }
    Ok(Some(asked))
}

/// The level our own kernels run at: the CPU's, capped by the build and by `WBWAM_SIMD` (an
/// invalid `WBWAM_SIMD` is ignored here; see [`requested_level`]). Read once per process.
#[inline]
pub fn level() -> SimdLevel {
    static LEVEL: OnceLock<SimdLevel> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        let widest = cpu_level().min(build_level());
        requested_level().ok().flatten().map_or(widest, |asked| asked.min(widest))
    })
}

/// The level of every part of the engine, as benchmark reports print them.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Levels {
    /// Our kernels ([`level`]).
    pub kernels: &'static str,
    /// `gemm`'s ([`gemm_level`]).
    pub gemm: &'static str,
    /// The CPU's ([`cpu_level`]).
    pub cpu: &'static str,
    /// The build's widest ([`build_level`]).
    pub build: &'static str,
    /// `WBWAM_SIMD` when set to a valid level.
    pub requested: Option<&'static str>,
}

/// The levels this process runs at.
pub fn levels() -> Levels {
    let requested = requested_level().ok().flatten().map(SimdLevel::name);
    Levels { kernels: level().name(), gemm: gemm_level().name(), cpu: cpu_level().name(), build: build_level().name(), requested }
}

impl std::fmt::Display for Levels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let env = self.requested.unwrap_or("unset");
        write!(f, "our kernels {} (WBWAM_SIMD {env}), gemm {} (CPU {}, build up to {})", self.kernels, self.gemm, self.cpu, self.build)
    }
}

/// The CPU's model name from `/proc/cpuinfo` ("unknown CPU" elsewhere), for benchmark reports:
/// every figure says which CPU it ran on.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|m| m.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Defines `fn name(args) -> ret` whose body is compiled three times, for AVX-512, for AVX2 +
/// FMA and for the baseline target, and runs the copy of [`level`]. The body is an
/// `#[inline(always)]` inner function, so everything it calls with `#[inline(always)]` (the
/// math below) is vectorized with the wide registers too, and `f32::mul_add` becomes one FMA
/// instruction (only the baseline copy, for CPUs older than 2013, pays a libm call for it).
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn imp($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
                unsafe fn wide($($arg: $ty),*) $(-> $ret)? {
                    imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                    imp($($arg),*)
                }
                match $crate::simd::level() {
                    // SAFETY: the CPU supports every feature `wide` is compiled with (level
                    // never exceeds what it detected).
                    $crate::simd::SimdLevel::Avx512 => return unsafe { wide($($arg),*) },
                    // SAFETY: as above, for `avx2`.
                    $crate::simd::SimdLevel::Avx2 => return unsafe { avx2($($arg),*) },
                    $crate::simd::SimdLevel::Scalar => {}
                }
            }
            imp($($arg),*)
        }
    };
}
pub(crate) use multiversion;

/// `exp(x)` in f32 (Cephes `expf`: range reduction by ln 2, degree-5 polynomial), within 2 ulp
/// on [-87, 88]; inputs below -87.3 give 0 (as the softmax of a masked key needs), above 88.7
/// they saturate. Rounding uses the 1.5 * 2^23 trick instead of `round`, which would be a call
/// on baseline x86-64.
#[inline(always)]
#[allow(clippy::excessive_precision)] // the published coefficients, as given
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_375;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23
    let under = x < -87.336_54;
    let x = x.clamp(-87.336_54, 88.722_83);
    // t holds round(x log2 e) in its low mantissa bits; reading them through the bit pattern
    // (not `as i32`, whose saturation LLVM scalarizes) keeps the whole function vectorized.
    let t = x.mul_add(LOG2E, ROUND);
    let n = t - ROUND;
    let ni = t.to_bits() as i32 - ROUND.to_bits() as i32;
    let r = n.mul_add(-LN2_LO, n.mul_add(-LN2_HI, x));
    let mut p = 1.987_569_1e-4f32;
    p = p.mul_add(r, 1.398_199_9e-3);
    p = p.mul_add(r, 8.333_452e-3);
    p = p.mul_add(r, 4.166_579_6e-2);
    p = p.mul_add(r, 1.666_666_5e-1);
    p = p.mul_add(r, 5.000_000_1e-1);
    let y = (p * r).mul_add(r, r) + 1.0;
    // 2^n by building the exponent bits; n is in [-126, 128] here, so split it in two halves to
    // stay inside the normal range at both ends.
    let h = ni >> 1;
    let s1 = f32::from_bits(((h + 127) as u32) << 23);
    let s2 = f32::from_bits(((ni - h + 127) as u32) << 23);
    if under {
        0.0
    } else {
        y * s1 * s2
    }
}

/// The logistic `1 / (1 + exp(-x))`, through [`exp`]; saturates cleanly to 0 and 1.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `erf(x)` in f32 by the rational approximation Eigen and TensorFlow use for float
/// (`generic_fast_erf_float`, degree-13 odd numerator over degree-8 even denominator), inputs
/// clamped to [-4, 4] (outside it erf rounds to +-1 in f32); absolute error below 5e-7.
#[inline(always)]
#[allow(clippy::excessive_precision)] // the published coefficients, as given
pub fn erf(a: f32) -> f32 {
    let x = a.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = -2.726_142_3e-10f32;
    p = p.mul_add(x2, 2.770_681_4e-08);
    p = p.mul_add(x2, -2.101_024e-06);
    p = p.mul_add(x2, -5.692_506_4e-05);
    p = p.mul_add(x2, -7.349_906_3e-04);
    p = p.mul_add(x2, -2.954_6e-03);
    p = p.mul_add(x2, -1.609_603_3e-02);
    p *= x;
    let mut q = -1.456_607_2e-05f32;
    q = q.mul_add(x2, -2.133_740_6e-04);
    q = q.mul_add(x2, -1.682_827e-03);
    q = q.mul_add(x2, -7.373_329_2e-03);
    q = q.mul_add(x2, -1.426_473_9e-02);
    p / q
}

/// `sum(x)` with 16 independent partial sums, so that it vectorizes (a serial f32 sum cannot be
/// reordered by the compiler); the rounding differs from a serial sum, usually for the better.
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 16];
    let chunks = x.chunks_exact(16);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for l in 0..16 {
            acc[l] += c[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum(a * b)` over the shorter length, vectorized as [`sum`].
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..16 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `max(x)` (NEG_INFINITY for an empty slice) with 16 lanes, so that it vectorizes.
#[inline(always)]
pub fn max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 16];
    let chunks = x.chunks_exact(16);
    let tail = chunks.remainder().iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    for c in chunks {
        for l in 0..16 {
            acc[l] = acc[l].max(c[l]);
        }
    }
    acc.iter().fold(tail, |m, &v| m.max(v))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_sigmoid_erf_against_std_and_tables() {
        for i in -2175..=2200 {
            let x = i as f32 * 0.04;
            let (got, want) = (exp(x) as f64, (x as f64).exp());
            assert!(((got - want) / want).abs() < 3e-7, "exp({x}) = {got} vs {want}");
            assert!((sigmoid(x) as f64 - 1.0 / (1.0 + (-x as f64).exp())).abs() < 2e-7, "sigmoid({x})");
        }
        assert_eq!(exp(-100.0), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert!(exp(100.0).is_finite());
        // erf values from tables (Abramowitz & Stegun, table 7.1).
        for (x, want) in [(0.0f32, 0.0f32), (0.5, 0.520_499_9), (1.0, 0.842_700_8), (2.0, 0.995_322_3), (-1.5, -0.966_105_1), (5.0, 1.0)] {
            assert!((erf(x) - want).abs() < 5e-7, "erf({x}) = {} vs {want}", erf(x));
        }
    }

    #[test]
    fn lane_reductions() {
        let x: Vec<f32> = (0..37).map(|i| i as f32 - 20.0).collect();
        assert_eq!(sum(&x), x.iter().sum::<f32>());
        assert_eq!(dot(&x, &x), x.iter().map(|v| v * v).sum::<f32>());
        assert_eq!(max(&x), 16.0);
        assert_eq!(max(&[]), f32::NEG_INFINITY);
    }

    multiversion! {
        fn sum_of_exp(x: &[f32]) -> f32 {
            x.iter().map(|&v| exp(v)).sum()
        }
    }

    #[test]
    fn levels_parse_order_and_cap() {
        assert_eq!("AVX2".parse::<SimdLevel>(), Ok(SimdLevel::Avx2));
        assert_eq!(" scalar".parse::<SimdLevel>(), Ok(SimdLevel::Scalar));
        assert!(matches!("sse4".parse::<SimdLevel>(), Err(SimdError::Unknown { .. })));
        assert!(SimdLevel::Scalar < SimdLevel::Avx2 && SimdLevel::Avx2 < SimdLevel::Avx512);
        for l in [SimdLevel::Scalar, SimdLevel::Avx2, SimdLevel::Avx512] {
            assert_eq!(l.name().parse::<SimdLevel>(), Ok(l));
        }
        assert!(level() <= cpu_level().min(build_level()));
        assert_eq!(gemm_level(), cpu_level().min(build_level()));
    }

    #[test]
    fn dispatch_runs_either_copy() {
        let x = [0.0f32, 1.0, -1.0];
        let want = 1.0 + std::f32::consts::E + 1.0 / std::f32::consts::E;
        assert!((sum_of_exp(&x) - want).abs() < 1e-6);
    }
}
