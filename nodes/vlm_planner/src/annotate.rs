//! The prompt image: the top-down view scaled up, the grid drawn on it with a text id in
//! every cell, the end effector's cell ringed, and a legend panel (height levels, axes)
//! on the right. Text uses the public-domain 8x8 bitmap font of `font8x8`, scaled by
//! whole pixels so it stays crisp.

use fast_image_resize::Resizer;
use image::codecs::png::{CompressionType, FilterType as PngFilter, PngEncoder};
use image::{ImageEncoder, Rgb, RgbImage};
use tdp_geometry::{Cell, VoxelGrid};
use tdp_vision::draw::{fill_rect, text};

use crate::config::AnnotationSettings;

const WHITE: [u8; 3] = [255, 255, 255];
const BLACK: [u8; 3] = [0, 0, 0];
const RING: [u8; 3] = [255, 220, 0];
const PANEL: [u8; 3] = [32, 32, 32];

/// The top-down view at prompt size, and the same with grid, ids, ring and legend.
#[derive(Debug, Clone)]
pub struct PromptImages {
    pub raw: RgbImage,
    pub annotated: RgbImage,
}

/// Builds both prompt images. `start` (the end effector's voxel) gets a ring.
pub fn prompt_images(
    topdown: &RgbImage,
    grid: &VoxelGrid,
    settings: &AnnotationSettings,
    start: Option<Cell>,
) -> PromptImages {
    let size = settings.size_px;
    let raw = scale(topdown, size, size);
    let panel_w = size / 3;
    let mut img = RgbImage::from_pixel(size + panel_w, size, Rgb(PANEL));
    image::imageops::replace(&mut img, &raw, 0, 0);
    let [rows, cols, levels] = grid.dims();
    let cell_w = size as f64 / f64::from(cols);
    let cell_h = size as f64 / f64::from(rows);
    // Grid lines: thin and semi-transparent so the objects under them stay visible.
    for c in 0..=cols {
        let x = ((f64::from(c) * cell_w) as i64).min(i64::from(size) - 2);
        fill_rect(&mut img, x - 1, 0, 3, i64::from(size), WHITE, 0.6);
    }
    for r in 0..=rows {
        let y = ((f64::from(r) * cell_h) as i64).min(i64::from(size) - 2);
        fill_rect(&mut img, 0, y - 1, i64::from(size), 3, WHITE, 0.6);
    }
    // Ids in each cell's top-left corner (the centre is where the object usually is).
    let scale = (settings.label_height_px / 8).max(1);
    for i in 0..rows {
        for j in 0..cols {
            let id = grid.cell_id(i, j);
            let x0 = (f64::from(j) * cell_w) as i64 + 4;
            // Row 0 is at the bottom of the image.
            let y0 = (f64::from(rows - 1 - i) * cell_h) as i64 + 4;
            label(&mut img, x0, y0, &id, scale);
        }
    }
    if let Some(c) = start {
        let centre = grid.center_of(c);
        let (u, v) = grid.pixel_of(&centre, size, size);
        let r = cell_w.min(cell_h) * 0.3;
        ring(&mut img, u, v, r, r * 0.18, RING);
    }
    // Legend: levels top to bottom like heights, then the axes.
    let lo = grid.min_in_base().z;
    let step = (grid.max_in_base().z - lo) / f64::from(levels);
    let small = (scale / 2).max(1);
    let line = 8 * small as i64 + 8;
    let mut y = 12;
    let x = i64::from(size) + 10;
    text(&mut img, x, y, "LEVELS", small, WHITE);
    y += line;
    text(&mut img, x, y, "(above table)", small, WHITE);
    y += line + 4;
    for k in (0..levels).rev() {
        let a = (f64::from(k) * step * 100.0).round() as i64;
        let b = (f64::from(k + 1) * step * 100.0).round() as i64;
        text(
            &mut img,
            x,
            y,
            &format!("{k}: {a:>2}-{b:>2} cm"),
            small,
            WHITE,
        );
        y += line;
    }
    y += line;
    for t in [
        "ROBOT: bottom",
        "edge of image",
        "",
        "a->f: robot's",
        "left -> right",
        "1->6: near",
        "robot -> far",
    ] {
        text(&mut img, x, y, t, small, WHITE);
        y += line;
    }
    if start.is_some() {
        y += line;
        ring(
            &mut img,
            (x + 4 * small as i64) as f64,
            (y + 4 * small as i64) as f64,
            4.0 * f64::from(small),
            1.5 * f64::from(small),
            RING,
        );
        text(&mut img, x + 12 * small as i64, y, "gripper", small, RING);
    }
    PromptImages {
        raw,
        annotated: img,
    }
}

/// Draws a voxel path (cell centres joined, colour from blue at the start to red at the
/// end, each point numbered with its level) on an image from [`prompt_images`].
pub fn draw_path(img: &mut RgbImage, grid: &VoxelGrid, size_px: u32, cells: &[Cell]) {
    let colour = |t: f64| {
        [
            (255.0 * t) as u8,
            (80.0 + 60.0 * (1.0 - t)) as u8,
            (255.0 * (1.0 - t)) as u8,
        ]
    };
    let points: Vec<(f64, f64)> = cells
        .iter()
        .map(|c| grid.pixel_of(&grid.center_of(*c), size_px, size_px))
        .collect();
    let n = points.len().max(2) - 1;
    for (s, w) in points.windows(2).enumerate() {
        let t = s as f64 / n as f64;
        segment(img, w[0], w[1], 5.0, colour(t));
    }
    for (s, (p, c)) in points.iter().zip(cells).enumerate() {
        let t = s as f64 / n as f64;
        ring(img, p.0, p.1, 9.0, 9.0, colour(t));
        text(
            img,
            p.0 as i64 - 3,
            p.1 as i64 - 3,
            &c.k.to_string(),
            1,
            WHITE,
        );
    }
}

/// `src` scaled to `width_px` x `height_px` (tdp_vision's resizer).
pub fn scale(src: &RgbImage, width_px: u32, height_px: u32) -> RgbImage {
    tdp_vision::resize::scale(src, width_px, height_px, &mut Resizer::new())
}

/// PNG bytes, fast compression (the prompt image is encoded per request).
pub fn encode_png(img: &RgbImage) -> Vec<u8> {
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, PngFilter::Sub)
        .write_image(
            img.as_raw(),
            img.width(),
            img.height(),
            image::ExtendedColorType::Rgb8,
        )
        .expect("encoding an in-memory RGB image cannot fail");
    out
}

fn blend(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3], alpha: f64) {
    fill_rect(img, x, y, 1, 1, c, alpha);
}

/// White text on a dark translucent box: readable on any table colour.
fn label(img: &mut RgbImage, x: i64, y: i64, s: &str, scale: u32) {
    let sc = i64::from(scale);
    let w = s.chars().count() as i64 * 8 * sc;
    fill_rect(img, x - sc, y - sc, w + 2 * sc, 8 * sc + 2 * sc, BLACK, 0.6);
    text(img, x, y, s, scale, WHITE);
}

/// A ring of outer radius `r` and width `w` (`w >= r`: a disc).
fn ring(img: &mut RgbImage, cx: f64, cy: f64, r: f64, w: f64, c: [u8; 3]) {
    let inner = (r - w).max(0.0);
    let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
    let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
            if d <= r && d >= inner {
                blend(img, x, y, c, 1.0);
            }
        }
    }
}

fn segment(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), width: f64, c: [u8; 3]) {
    let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
    let steps = (len.ceil() as usize).max(1);
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        ring(
            img,
            a.0 + (b.0 - a.0) * t,
            a.1 + (b.1 - a.1) * t,
            width / 2.0,
            width,
            c,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;

    fn setup() -> (VoxelGrid, AnnotationSettings) {
        let v = PlannerConfig::embedded().validate().unwrap();
        (v.grid, v.config.annotation)
    }

    #[test]
    fn every_cell_carries_a_readable_label_where_its_cell_is() {
        let (grid, s) = setup();
        let view = RgbImage::from_pixel(300, 300, Rgb([200, 180, 150]));
        let out = prompt_images(&view, &grid, &s, None);
        assert_eq!(out.raw.dimensions(), (768, 768));
        assert_eq!(out.annotated.dimensions(), (768 + 256, 768));
        // Each cell is 128 px; its label box (dark) starts at the top-left corner and the
        // text (white) is 32 px high. Check cell "a1" (bottom-left) and "f6" (top-right).
        for (i, j) in [(0u32, 0u32), (5, 5), (2, 3)] {
            let x0 = j * 128 + 4;
            let y0 = (5 - i) * 128 + 4;
            let white = (0..32)
                .flat_map(|dy| (0..64).map(move |dx| (x0 + dx, y0 + dy)))
                .filter(|(x, y)| out.annotated.get_pixel(*x, *y).0 == WHITE)
                .count();
            assert!(white > 100, "cell ({i},{j}) label has {white} white pixels");
            // The middle of the cell is the view, untouched.
            let mid = out.annotated.get_pixel(j * 128 + 64, (5 - i) * 128 + 80).0;
            assert_eq!(mid, [200, 180, 150]);
        }
        let text_of = |s: &str| {
            let mut img = RgbImage::new(80, 16);
            text(&mut img, 0, 0, s, 2, WHITE);
            img
        };
        assert_ne!(text_of("a1"), text_of("a2"), "glyphs differ");
    }

    #[test]
    fn the_start_ring_and_the_path_land_on_their_cells() {
        let (grid, s) = setup();
        let view = RgbImage::from_pixel(300, 300, Rgb([90, 90, 90]));
        let start = Cell { i: 1, j: 4, k: 3 };
        let out = prompt_images(&view, &grid, &s, Some(start));
        // Ring around the centre of e2: 128 px cells, column 4, second row from the bottom.
        let (cx, cy) = (4 * 128 + 64, 4 * 128 + 64);
        let r = (128.0 * 0.3 - 3.0) as u32;
        assert_eq!(out.annotated.get_pixel(cx + r, cy).0, RING);
        assert_eq!(out.annotated.get_pixel(cx, cy).0, [90, 90, 90], "hollow");
        let mut img = out.annotated.clone();
        draw_path(&mut img, &grid, 768, &[start, Cell { i: 2, j: 4, k: 3 }]);
        assert_ne!(img.get_pixel(cx, cy - 64).0, [90, 90, 90], "segment drawn");
        let png = encode_png(&img);
        let back = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(back, img);
    }
}
