//! Drawing on RGB images without a font file: 8x8 bitmap text and alpha-blended
//! rectangles, the one text drawer of the prompt images, evaluation plots and loss curves.

use image::RgbImage;

/// Alpha blending in integers over whole row slices: the grid and labels cover a good
/// part of a 1024x768 image per request.
pub fn fill_rect(img: &mut RgbImage, x: i64, y: i64, w: i64, h: i64, c: [u8; 3], alpha: f64) {
    let (iw, ih) = (i64::from(img.width()), i64::from(img.height()));
    let (x0, x1) = (x.max(0), (x + w).min(iw));
    let (y0, y1) = (y.max(0), (y + h).min(ih));
    if x0 >= x1 || y0 >= y1 {
        return;
    }
    let a = (alpha.clamp(0.0, 1.0) * 256.0).round() as u32;
    let keep = 256 - a;
    let src = c.map(|v| u32::from(v) * a + 128);
    let stride = iw as usize * 3;
    let buf: &mut [u8] = img.as_mut();
    for yy in y0..y1 {
        let row = &mut buf
            [yy as usize * stride + x0 as usize * 3..yy as usize * stride + x1 as usize * 3];
        if a == 256 {
            for px in row.chunks_exact_mut(3) {
                px.copy_from_slice(&c);
            }
        } else {
            for px in row.chunks_exact_mut(3) {
                for ch in 0..3 {
                    px[ch] = ((u32::from(px[ch]) * keep + src[ch]) >> 8) as u8;
                }
            }
        }
    }
}

/// 8x8 bitmap text (font8x8) at `scale`, clipped to the image: the one text drawer
/// (prompt images, evaluation plots, loss curves).
pub fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, scale: u32, c: [u8; 3]) {
    let sc = i64::from(scale);
    for (n, ch) in s.chars().enumerate() {
        let glyph = font8x8::legacy::BASIC_LEGACY
            .get(ch as usize)
            .copied()
            .unwrap_or([0; 8]);
        let gx = x + n as i64 * 8 * sc;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                // Bit 0 is the leftmost pixel.
                if bits >> col & 1 == 1 {
                    fill_rect(img, gx + col * sc, y + row as i64 * sc, sc, sc, c, 1.0);
                }
            }
        }
    }
}
