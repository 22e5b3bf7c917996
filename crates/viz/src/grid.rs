//! Grids of RGB images (rendered camera frames) with a caption under each, for filmstrips of
//! simulated episodes.

use tiny_skia::{Color, Pixmap};

use crate::font::draw_text;
use crate::VizError;

/// One picture of the grid: RGB bytes, row-major, top row first.
pub struct Tile<'a> {
    /// `width * height * 3` bytes.
    pub rgb: &'a [u8],
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Caption drawn under the picture.
    pub label: String,
}

/// Caption strip height under each tile, pixels.
const CAPTION: u32 = 18;
/// Gap between tiles, pixels.
const GAP: u32 = 6;

/// Lays tiles out left to right in `columns` columns (all tiles take the first tile's size).
pub fn image_grid(tiles: &[Tile], columns: usize) -> Result<Pixmap, VizError> {
    let first = tiles.first().ok_or(VizError::BadGrid("image grid without tiles"))?;
    let (w, h) = (first.width, first.height);
    let columns = columns.clamp(1, tiles.len()) as u32;
    let rows = (tiles.len() as u32).div_ceil(columns);
    let width = columns * w + (columns + 1) * GAP;
    let height = rows * (h + CAPTION) + (rows + 1) * GAP;
    let mut pixmap = Pixmap::new(width, height).ok_or(VizError::BadGrid("image grid of zero size"))?;
    pixmap.fill(Color::from_rgba8(250, 250, 248, 255));
    for (i, t) in tiles.iter().enumerate() {
        if t.width != w || t.height != h || t.rgb.len() != (w * h * 3) as usize {
            return Err(VizError::BadGrid("image grid tiles differ in size"));
        }
        let (c, r) = (i as u32 % columns, i as u32 / columns);
        let x0 = GAP + c * (w + GAP);
        let y0 = GAP + r * (h + CAPTION + GAP);
        let data = pixmap.data_mut();
        for y in 0..h {
            for x in 0..w {
                let s = ((y * w + x) * 3) as usize;
                let d = (((y0 + y) * width + x0 + x) * 4) as usize;
                data[d..d + 3].copy_from_slice(&t.rgb[s..s + 3]);
                data[d + 3] = 255;
            }
        }
        draw_text(&mut pixmap, &t.label, x0 as f32, (y0 + h + 4) as f32, 1, [40, 40, 40]);
    }
    Ok(pixmap)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_land_where_the_layout_says() {
        let red = vec![[200u8, 10, 10]; 16].concat();
        let blue = vec![[10u8, 10, 200]; 16].concat();
        let tiles = [
            Tile { rgb: &red, width: 4, height: 4, label: "a".into() },
            Tile { rgb: &blue, width: 4, height: 4, label: "b".into() },
            Tile { rgb: &red, width: 4, height: 4, label: "c".into() },
        ];
        let p = image_grid(&tiles, 2).unwrap();
        assert_eq!((p.width(), p.height()), (2 * 4 + 3 * GAP, 2 * (4 + CAPTION) + 3 * GAP));
        let px = |x: u32, y: u32| p.pixel(x, y).unwrap();
        assert_eq!((px(GAP, GAP).red(), px(GAP, GAP).blue()), (200, 10));
        let x1 = GAP + 4 + GAP;
        assert_eq!((px(x1, GAP).red(), px(x1, GAP).blue()), (10, 200));
        let y1 = GAP + 4 + CAPTION + GAP;
        assert_eq!(px(GAP + 1, y1 + 1).red(), 200);
        assert!(image_grid(&[], 2).is_err());
    }
}
