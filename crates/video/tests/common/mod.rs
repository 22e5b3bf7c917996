//! Deterministic synthetic frames shared by the tests and the benchmark.

/// Frame `i` of a moving, textured test scene, HWC `u8` RGB of `height * width * 3` bytes.
///
/// A diagonal colour gradient scrolling 2 px/frame, an 8 px checker texture (+-24 levels) drifting
/// 1 px/frame, and three solid squares (24..40 px) moving 3..5 px/frame: smooth shading, hard edges
/// and motion, roughly what a rendered scene holds, and every frame differs from its neighbours.
pub fn frame(i: usize, width: usize, height: usize) -> Vec<u8> {
    let mut rgb = vec![0u8; width * height * 3];
    let squares = [
        (24usize, 3usize, 1usize, [230u8, 40, 40]),
        (32, 4, 2, [40, 200, 60]),
        (40, 5, 3, [50, 70, 220]),
    ];
    for y in 0..height {
        for x in 0..width {
            let checker: i32 = if ((x + i) / 8 + y / 8).is_multiple_of(2) { 24 } else { -24 };
            let base = [
                ((x + 2 * i) * 255 / width) % 256,
                y * 255 / height,
                ((x + y + 3 * i) / 2) % 256,
            ];
            let mut px = base.map(|c| (c as i32 + checker).clamp(0, 255) as u8);
            for &(size, vx, vy, color) in &squares {
                let sx = (vx * i + size * vx) % (width - size);
                let sy = (vy * i + size * vy * 2) % (height - size);
                if (sx..sx + size).contains(&x) && (sy..sy + size).contains(&y) {
                    px = color;
                }
            }
            rgb[(y * width + x) * 3..][..3].copy_from_slice(&px);
        }
    }
    rgb
}
