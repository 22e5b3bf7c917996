//! Resizing RGB frames to the codec's size: the one resize used by the codec's fit, its training
//! and its deployment (the demonstrations' 224 x 224 frames become 128 x 128).

/// Resizes an RGB `u8` image (`height x width x 3`, row-major HWC) to `out_height x out_width` by
/// area averaging (a box filter): output pixel `(y, x)` is the mean of the input over the rectangle
/// `[y * height / out_height, (y + 1) * height / out_height) x [x * width / out_width, ...)`, input
/// pixels weighted by their overlap with it (fractional at the edges), rounded to the nearest `u8`.
///
/// For downscaling (224 -> 128, a factor 1.75) this is the antialiasing filter: every input pixel
/// contributes with the same total weight, so there is no aliasing and the mean colour is kept.
/// Upscaling degenerates to nearest neighbour with a linear blend across pixel borders; an equal
/// size returns the input unchanged. Separable (rows, then columns) in f32.
///
/// Panics if `rgb.len() != width * height * 3` or a size is zero (a caller's bug, as in [`crate::psnr`]).
pub fn resize_rgb_area(rgb: &[u8], width: usize, height: usize, out_width: usize, out_height: usize) -> Vec<u8> {
    assert_eq!(rgb.len(), width * height * 3, "resize_rgb_area: {} bytes for {width}x{height}x3", rgb.len());
    assert!(width > 0 && height > 0 && out_width > 0 && out_height > 0, "resize_rgb_area: zero size");
    if (width, height) == (out_width, out_height) {
        return rgb.to_vec();
    }
    let wx = area_weights(width, out_width);
    let wy = area_weights(height, out_height);
    // Horizontal pass: height x out_width x 3.
    let mut rows = vec![0f32; height * out_width * 3];
    for y in 0..height {
        let src = &rgb[y * width * 3..(y + 1) * width * 3];
        let dst = &mut rows[y * out_width * 3..(y + 1) * out_width * 3];
        for (x, taps) in wx.iter().enumerate() {
            let mut acc = [0f32; 3];
            for &(s, w) in taps {
                for c in 0..3 {
                    acc[c] += w * f32::from(src[s * 3 + c]);
                }
            }
            dst[x * 3..x * 3 + 3].copy_from_slice(&acc);
        }
    }
    // Vertical pass, rounded.
    let line = out_width * 3;
    let mut out = vec![0u8; out_height * line];
    for (y, taps) in wy.iter().enumerate() {
        let dst = &mut out[y * line..(y + 1) * line];
        for (i, d) in dst.iter_mut().enumerate() {
            let v: f32 = taps.iter().map(|&(s, w)| w * rows[s * line + i]).sum();
            *d = (v + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// For each of `dst` output samples, the input samples it overlaps and their weights (summing to 1):
/// output `o` covers `[o * src / dst, (o + 1) * src / dst)` in input coordinates.
fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let r = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let (lo, hi) = (o as f64 * r, ((o + 1) as f64 * r).min(src as f64));
            let first = lo.floor() as usize;
            let last = (hi.ceil() as usize).clamp(first + 1, src);
            let taps: Vec<(usize, f64)> = (first..last)
                .map(|s| (s, (hi.min(s as f64 + 1.0) - lo.max(s as f64)).max(0.0)))
                .filter(|&(_, w)| w > 0.0)
                .collect();
            let total: f64 = taps.iter().map(|t| t.1).sum();
            taps.into_iter().map(|(s, w)| (s, (w / total) as f32)).collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resize_averages_blocks() {
        // 4x4 -> 2x2 averages 2x2 blocks exactly.
        let mut img = vec![0u8; 4 * 4 * 3];
        for y in 0..4 {
            for x in 0..4 {
                for c in 0..3 {
                    img[(y * 4 + x) * 3 + c] = (10 * (y * 4 + x) + c) as u8;
                }
            }
        }
        let out = resize_rgb_area(&img, 4, 4, 2, 2);
        // Block (0,0): pixels 0, 1, 4, 5 -> mean 25 (+c).
        assert_eq!(&out[0..3], &[25, 26, 27]);
        // Block (1,1): pixels 10, 11, 14, 15 -> 125.
        assert_eq!(&out[9..12], &[125, 126, 127]);
        assert_eq!(resize_rgb_area(&img, 4, 4, 4, 4), img);
    }

    #[test]
    fn fractional_resize_keeps_constant_and_mean() {
        let img = vec![77u8; 224 * 224 * 3];
        assert!(resize_rgb_area(&img, 224, 224, 128, 128).iter().all(|&v| v == 77));
        // A horizontal ramp: the mean is kept to rounding.
        let ramp: Vec<u8> = (0..224 * 224).flat_map(|i| [(i % 224) as u8; 3]).collect();
        let out = resize_rgb_area(&ramp, 224, 224, 128, 128);
        let mean = |v: &[u8]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64;
        assert!((mean(&ramp) - mean(&out)).abs() < 0.5, "{} vs {}", mean(&ramp), mean(&out));
        for taps in area_weights(224, 128) {
            assert!((taps.iter().map(|t| t.1).sum::<f32>() - 1.0).abs() < 1e-6);
            assert!(taps.len() <= 3);
        }
    }
}
