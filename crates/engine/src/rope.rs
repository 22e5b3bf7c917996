//! Rotary position embedding, per token of a sample, in two layouts.
//!
//! - 1-D, rotate-half (the Motion Expert reference): for a head vector `x` of size `hd`,
//!   `x1 = x[..hd/2]`, `x2 = x[hd/2..]`, `freq_j = theta^(-2j/hd)`, angle `= pos * freq_j`,
//!   `out = [x1 cos - x2 sin, x2 cos + x1 sin]`.
//! - 3-D, interleaved (Wan2.2's video tokens): pair `j` is `(x[2j], x[2j+1])`, rotated as a complex
//!   number; of the `c = hd/2` pairs the first `c - 2(c/3)` turn with the frame index, the next
//!   `c/3` with the row, the last `c/3` with the column, each axis with its own frequencies
//!   `theta^(-k/c_axis)`. (Wan rotates in f64 and rounds; the tables here are f64 angles rounded
//!   to f32 cos/sin, within 1e-7 of it.)

use rayon::prelude::*;

/// How a head's channels pair up for the rotation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RopeLayout {
    /// Pair `j` is `(x[j], x[j + hd/2])`.
    RotateHalf,
    /// Pair `j` is `(x[2j], x[2j + 1])`.
    Interleaved,
}

/// cos/sin tables `(tokens, hd/2)`, one row per token of a sample, computed in f64 as the
/// reference does. Row `r` of a `(batch * tokens, ..)` buffer is token `r % tokens`.
#[derive(Clone, Debug)]
pub struct Rope {
    /// Head width.
    pub head_dim: usize,
    /// Channel pairing.
    pub layout: RopeLayout,
    /// Tokens per sample.
    pub tokens: usize,
    cos: Vec<f32>,
    sin: Vec<f32>,
}

impl Rope {
    /// Tables for tokens `0..tokens` at positions `0..tokens`.
    pub fn new(tokens: usize, head_dim: usize, theta: f64) -> Rope {
        Rope::at_positions(0..tokens, head_dim, theta)
    }

    /// Tables for one token at each of `positions` (in token order): a stream whose tokens share
    /// another stream's time axis, e.g. starting at an offset.
    pub fn at_positions(positions: impl IntoIterator<Item = usize>, head_dim: usize, theta: f64) -> Rope {
        let half = head_dim / 2;
        let (mut cos, mut sin) = (Vec::new(), Vec::new());
        for p in positions {
            for j in 0..half {
                let ang = p as f64 * theta.powf(-(2.0 * j as f64) / head_dim as f64);
                cos.push(ang.cos() as f32);
                sin.push(ang.sin() as f32);
            }
        }
        Rope { head_dim, layout: RopeLayout::RotateHalf, tokens: cos.len() / half, cos, sin }
    }

    /// Wan2.2's 3-D tables for a `frames x height x width` grid of tokens (width fastest), the
    /// frame index running over `frames` (a stream that starts after the first frame starts
    /// there).
    pub fn grid_3d(frames: std::ops::Range<usize>, height: usize, width: usize, head_dim: usize, theta: f64) -> Rope {
        let c = head_dim / 2;
        let (ch, cw) = (c / 3, c / 3);
        let ct = c - ch - cw;
        let inv = |k: usize, n: usize| theta.powf(-(k as f64) / n as f64);
        let (mut cos, mut sin) = (Vec::new(), Vec::new());
        for f in frames {
            for h in 0..height {
                for w in 0..width {
                    let angles = (0..ct).map(|k| f as f64 * inv(k, ct)).chain((0..ch).map(|k| h as f64 * inv(k, ch))).chain((0..cw).map(|k| w as f64 * inv(k, cw)));
                    for a in angles {
                        cos.push(a.cos() as f32);
                        sin.push(a.sin() as f32);
                    }
                }
            }
        }
        Rope { head_dim, layout: RopeLayout::Interleaved, tokens: cos.len() / c, cos, sin }
    }

    /// Rotates `x (batch * positions, heads * hd)` in place; `inverse` rotates by minus the angle
    /// (the backward pass, since the rotation is orthogonal). Rows go over the rayon pool only
    /// when there are enough of them to pay for the fork-join.
    pub fn apply(&self, x: &mut [f32], heads: usize, inverse: bool) {
        let inner = heads * self.head_dim;
        let rows_per_task = crate::parallel::rows_per_task(x.len() / inner, inner);
        if x.len() < crate::parallel::PAR_MIN {
            rotate_rows(self, x, 0, heads, inverse);
        } else {
            x.par_chunks_mut(rows_per_task * inner).enumerate().for_each(|(i, chunk)| rotate_rows(self, chunk, i * rows_per_task, heads, inverse));
        }
    }
}

crate::simd::multiversion! {
    /// Rotates whole rows `x (rows, heads * hd)` whose first row is row `first` of the batch.
    fn rotate_rows(rope: &Rope, x: &mut [f32], first: usize, heads: usize, inverse: bool) {
        let (hd, half, t) = (rope.head_dim, rope.head_dim / 2, rope.tokens);
        let sign = if inverse { -1.0f32 } else { 1.0 };
        for (r, xr) in x.chunks_exact_mut(heads * hd).enumerate() {
            let pos = (first + r) % t;
            let (c, s) = (&rope.cos[pos * half..(pos + 1) * half], &rope.sin[pos * half..(pos + 1) * half]);
            for h in xr.chunks_exact_mut(hd) {
                match rope.layout {
                    RopeLayout::RotateHalf => {
                        let (x1, x2) = h.split_at_mut(half);
                        for j in 0..half {
                            let (a, b) = (x1[j], x2[j]);
                            let sn = sign * s[j];
                            x1[j] = a * c[j] - b * sn;
                            x2[j] = b * c[j] + a * sn;
                        }
                    }
                    RopeLayout::Interleaved => {
                        for (j, pair) in h.chunks_exact_mut(2).enumerate() {
                            let (a, b) = (pair[0], pair[1]);
                            let sn = sign * s[j];
                            pair[0] = a * c[j] - b * sn;
                            pair[1] = a * sn + b * c[j];
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_preserves_norm_and_inverts() {
        let rope = Rope::new(5, 8, 10000.0);
        let x0: Vec<f32> = (0..2 * 5 * 16).map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.3).collect();
        let mut x = x0.clone();
        rope.apply(&mut x, 2, false);
        for (a, b) in x.chunks(8).zip(x0.chunks(8)) {
            let na: f32 = a.iter().map(|v| v * v).sum();
            let nb: f32 = b.iter().map(|v| v * v).sum();
            assert!((na - nb).abs() < 1e-4);
        }
        // position 0 is the identity; position 1, pair j=0 rotates by exactly 1 rad.
        assert_eq!(&x[..16], &x0[..16]);
        let (a, b) = (x0[16], x0[20]);
        assert!((x[16] - (a * 1f32.cos() - b * 1f32.sin())).abs() < 1e-6);
        rope.apply(&mut x, 2, true);
        for (a, b) in x.iter().zip(&x0) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    /// Wan2.2-5B's head (128): 22 pairs on the frame, 21 on the row, 21 on the column; a token's
    /// pairs turn only with their own axis, and the frame range shifts the frame index.
    #[test]
    fn grid_3d_splits_the_pairs_between_frame_row_and_column() {
        let rope = Rope::grid_3d(1..3, 2, 3, 128, 10000.0);
        assert_eq!(rope.tokens, 2 * 2 * 3);
        let angle = |tok: usize, j: usize| rope.sin[tok * 64 + j].atan2(rope.cos[tok * 64 + j]);
        // Token 0 is (f 1, h 0, w 0): pair 0 turns by 1 rad, the row and column pairs not at all.
        assert!((angle(0, 0) - 1.0).abs() < 1e-6);
        assert!((22..64).all(|j| angle(0, j) == 0.0));
        // Token 4 is (f 1, h 1, w 1): pair 22 (the row's first) and pair 43 (the column's) by 1 rad.
        assert!((angle(4, 22) - 1.0).abs() < 1e-6 && (angle(4, 43) - 1.0).abs() < 1e-6);
        assert!((angle(4, 21) - 10000f32.powf(-21.0 / 22.0)).abs() < 1e-6);
        // Interleaved: pair j is channels 2j, 2j+1.
        let mut x = vec![0.0f32; 12 * 128];
        x[0] = 1.0;
        rope.apply(&mut x, 1, false);
        assert!((x[0] - 1f32.cos()).abs() < 1e-6 && (x[1] - 1f32.sin()).abs() < 1e-6);
    }

    #[test]
    fn an_offset_stream_rotates_like_the_same_positions_of_a_longer_one() {
        let (full, tail) = (Rope::new(6, 8, 10000.0), Rope::at_positions(2..6, 8, 10000.0));
        let x0: Vec<f32> = (0..6 * 8).map(|i| ((i * 5 % 11) as f32 - 5.0) * 0.2).collect();
        let (mut a, mut b) = (x0.clone(), x0[2 * 8..].to_vec());
        full.apply(&mut a, 1, false);
        tail.apply(&mut b, 1, false);
        assert_eq!(tail.tokens, 4);
        assert_eq!(&a[2 * 8..], &b[..]);
    }
}
