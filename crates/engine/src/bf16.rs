//! bf16 inference: every weight matrix stored once as bf16, products accumulated in f32.
//!
//! A bf16 is the top 16 bits of an f32 (sign, the 8 exponent bits, 7 mantissa bits), rounded
//! to nearest even here. A [`crate::params::ParamStore`] that [`crate::params::ParamStore::store_bf16`]
//! was called on keeps a bf16 copy of each matrix beside its f32 values, and
//! [`crate::linear::Linear::forward`] then multiplies through [`crate::matmul::matmul_nt_bf16`]:
//! the input rows are rounded to bf16 on the way in, pairs of products are summed in f32 by
//! AVX-512 BF16's `vdpbf16ps`, and the outputs (activations) stay f32, so every elementwise op,
//! norm and softmax is unchanged. The weights stream from memory at half the bytes, which is
//! what sampling at batch 1 waits on. Training stays f32: `ParamStore::split` drops the copy.
//!
//! Where the CPU lacks `avx512_bf16` (or the build lacks AVX-512, or `WBWAM_SIMD` caps the
//! kernels below `avx512`), [`available`] refuses with a [`Bf16Error`]; the path is never
//! emulated.

use crate::simd::{self, SimdLevel};

/// One bf16 value: the high half of an f32's bit pattern.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[repr(transparent)]
pub struct Bf16(pub u16);

impl Bf16 {
    /// `x` rounded to the nearest bf16, ties to even; NaN stays NaN (quiet), infinities stay.
    #[inline(always)]
    pub fn from_f32(x: f32) -> Bf16 {
        let bits = x.to_bits();
        // Adding 0x7FFF plus the lowest kept bit rounds to nearest with ties to even; a carry
        // into the exponent is the correct rounding up (to infinity at the top of the range).
        // A select rather than an early return for NaN, so that loops over it vectorize.
        let rounded = (bits.wrapping_add(0x7FFF + ((bits >> 16) & 1)) >> 16) as u16;
        let quiet_nan = ((bits >> 16) as u16) | 0x0040;
        Bf16(if x.is_nan() { quiet_nan } else { rounded })
    }

    /// The f32 this bf16 stands for (exact).
    #[inline(always)]
    pub fn to_f32(self) -> f32 {
        f32::from_bits((self.0 as u32) << 16)
    }
}

crate::simd::multiversion! {
    /// `x` rounded to bf16 element by element, into `out` (same length); vectorized (each
    /// bf16 product rounds its input rows on the way in).
    pub fn round_into(x: &[f32], out: &mut [Bf16]) {
        assert_eq!(x.len(), out.len(), "bf16::round_into: lengths differ");
        out.iter_mut().zip(x).for_each(|(o, &v)| *o = Bf16::from_f32(v));
    }
}

/// A row-major `(rows, cols)` matrix of bf16 (a Linear weight `(out, in)`).
#[derive(Clone, Debug, PartialEq)]
pub struct Bf16Matrix {
    /// Rows (a Linear's outputs).
    pub rows: usize,
    /// Columns (a Linear's inputs).
    pub cols: usize,
    /// `rows * cols` values.
    pub data: Vec<Bf16>,
}

impl Bf16Matrix {
    /// The bf16 rounding of the row-major f32 matrix `x (rows, cols)`.
    pub fn from_f32(x: &[f32], rows: usize, cols: usize) -> Bf16Matrix {
        assert_eq!(
            x.len(),
            rows * cols,
            "Bf16Matrix::from_f32: {} values for {rows} x {cols}",
            x.len()
        );
        let mut data = vec![Bf16::default(); x.len()];
        round_into(x, &mut data);
        Bf16Matrix { rows, cols, data }
    }
}

/// Why bf16 inference cannot run here.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum Bf16Error {
    /// The CPU has no AVX-512 BF16 (`vdpbf16ps`).
    #[error("bf16 inference needs AVX-512 BF16 (vdpbf16ps); this CPU ({cpu}) does not have avx512_bf16. Run in f32 (leave out --bf16)")]
    NoCpuSupport {
        /// The CPU's model name.
        cpu: String,
    },
    /// The CPU has it, but the kernels run below AVX-512 (the build or `WBWAM_SIMD`).
    #[error("bf16 inference needs the AVX-512 kernels, which run at {level} here (the build needs the `avx512` feature, and WBWAM_SIMD must be unset or avx512)")]
    KernelsBelowAvx512 {
        /// The level the kernels run at.
        level: SimdLevel,
    },
}

/// Whether this CPU has AVX-512 BF16 (detected once by `std`).
pub fn cpu_has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
            && std::arch::is_x86_feature_detected!("avx512bw")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Ok where bf16 inference runs: a CPU with AVX-512 BF16 and our kernels at AVX-512.
pub fn available() -> Result<(), Bf16Error> {
    if !cpu_has_bf16() {
        return Err(Bf16Error::NoCpuSupport {
            cpu: simd::cpu_model(),
        });
    }
    match simd::level() {
        SimdLevel::Avx512 => Ok(()),
        level => Err(Bf16Error::KernelsBelowAvx512 { level }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_to_nearest_even_and_exact_where_representable() {
        // Exactly representable: 1, -2.5, the smallest normal, 65280 (0x477F).
        for x in [1.0f32, -2.5, f32::MIN_POSITIVE, 65280.0, 0.0, -0.0] {
            assert_eq!(Bf16::from_f32(x).to_f32().to_bits(), x.to_bits(), "{x}");
        }
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1.0);
        // 1 + 3 * 2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: ties go to 1 + 2^-6.
        assert_eq!(Bf16::from_f32(1.0 + 2f32.powi(-8)).to_f32(), 1.0);
        assert_eq!(
            Bf16::from_f32(1.0 + 3.0 * 2f32.powi(-8)).to_f32(),
            1.0 + 2f32.powi(-6)
        );
        // Just above halfway rounds up.
        assert_eq!(
            Bf16::from_f32(1.0 + 2f32.powi(-8) + 2f32.powi(-20)).to_f32(),
            1.0 + 2f32.powi(-7)
        );
        // The largest finite f32 rounds up to infinity; infinities and NaN survive.
        assert_eq!(Bf16::from_f32(f32::MAX).to_f32(), f32::INFINITY);
        assert_eq!(
            Bf16::from_f32(f32::NEG_INFINITY).to_f32(),
            f32::NEG_INFINITY
        );
        assert!(Bf16::from_f32(f32::NAN).to_f32().is_nan());
        // The relative error of the rounding is at most half an ulp of 8 significant bits, 2^-8.
        for i in 1..2000 {
            let x = (i as f32 * 0.7371).sin() * 10f32.powi(i % 7 - 3);
            let r = Bf16::from_f32(x).to_f32();
            assert!(((r - x) / x).abs() <= 2f32.powi(-8), "{x} -> {r}");
        }
    }

    #[test]
    fn refused_with_a_reason_where_unsupported() {
        match available() {
            Ok(()) => assert!(cpu_has_bf16() && simd::level() == SimdLevel::Avx512),
            Err(Bf16Error::NoCpuSupport { cpu }) => assert!(!cpu_has_bf16() && !cpu.is_empty()),
            Err(Bf16Error::KernelsBelowAvx512 { level }) => {
                assert!(cpu_has_bf16() && level < SimdLevel::Avx512)
            }
        }
        let msg = Bf16Error::NoCpuSupport {
            cpu: "Zen 3".into(),
        }
        .to_string();
        assert!(
            msg.contains("avx512_bf16") && msg.contains("Zen 3"),
            "{msg}"
        );
    }
}
