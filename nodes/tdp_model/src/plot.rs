//! The loss-curve PNG: training loss (blue) and validation loss (orange) against the
//! step, log-scaled loss axis with a grey line per decade. Drawn with `image` alone.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::checkpoint::History;

const W: u32 = 640;
const H: u32 = 400;
const MARGIN: u32 = 30;

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb<u8>) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let f = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * f, y0 + (y1 - y0) * f);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
            let (px, py) = (x as i64 + dx, y as i64 + dy);
            if px >= 0 && py >= 0 && (px as u32) < W && (py as u32) < H {
                img.put_pixel(px as u32, py as u32, c);
            }
        }
    }
}

/// Draws `history` to `path`.
pub fn loss_curves(history: &History, path: &Path) -> Result<(), image::ImageError> {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let all: Vec<(usize, f64)> = history
        .train
        .iter()
        .chain(&history.val)
        .copied()
        .filter(|(_, l)| l.is_finite() && *l > 0.0)
        .collect();
    let max_step = all.iter().map(|p| p.0).max().unwrap_or(1).max(1) as f64;
    let lo = all
        .iter()
        .map(|p| p.1.log10())
        .fold(f64::INFINITY, f64::min);
    let hi = all
        .iter()
        .map(|p| p.1.log10())
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() {
        (lo.floor(), hi.ceil().max(lo.floor() + 1.0))
    } else {
        (-2.0, 0.0)
    };
    let (x0, x1) = (f64::from(MARGIN), f64::from(W - MARGIN));
    let (y0, y1) = (f64::from(H - MARGIN), f64::from(MARGIN));
    let to_px = |step: usize, loss: f64| {
        (
            x0 + (x1 - x0) * step as f64 / max_step,
            y0 + (y1 - y0) * (loss.log10() - lo) / (hi - lo),
        )
    };
    let grey = Rgb([210, 210, 210]);
    let mut d = lo;
    while d <= hi {
        let y = y0 + (y1 - y0) * (d - lo) / (hi - lo);
        line(&mut img, (x0, y), (x1, y), grey);
        d += 1.0;
    }
    let black = Rgb([0, 0, 0]);
    line(&mut img, (x0, y0), (x1, y0), black);
    line(&mut img, (x0, y0), (x0, y1), black);
    for (series, color) in [
        (&history.train, Rgb([31, 119, 180])),
        (&history.val, Rgb([255, 127, 14])),
    ] {
        let pts: Vec<(f64, f64)> = series
            .iter()
            .filter(|(_, l)| l.is_finite() && *l > 0.0)
            .map(|(s, l)| to_px(*s, *l))
            .collect();
        for w in pts.windows(2) {
            line(&mut img, w[0], w[1], color);
        }
        if let [p] = pts.as_slice() {
            line(&mut img, (p.0 - 2.0, p.1), (p.0 + 2.0, p.1), color);
        }
    }
    img.save(path)
}
