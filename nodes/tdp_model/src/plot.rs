//! The loss-curve PNG: training loss (blue) and validation loss (orange) against the
//! step, log-scaled loss axis with a grey line per decade, labelled. Drawn with `image`
//! and the bitmap text of [`tdp_vision::draw`].

use std::path::Path;

use image::{Rgb, RgbImage};
use tdp_vision::draw::text;

use crate::checkpoint::History;

const W: u32 = 640;
const H: u32 = 400;
/// Room for the decade labels (left), the step labels (bottom), title and legend (top).
const LEFT: u32 = 56;
const RIGHT: u32 = 30;
const BOTTOM: u32 = 44;
const TOP: u32 = 40;
const TRAIN: Rgb<u8> = Rgb([31, 119, 180]);
const VAL: Rgb<u8> = Rgb([255, 127, 14]);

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
    let (x0, x1) = (f64::from(LEFT), f64::from(W - RIGHT));
    let (y0, y1) = (f64::from(H - BOTTOM), f64::from(TOP));
    let to_px = |step: usize, loss: f64| {
        (
            x0 + (x1 - x0) * step as f64 / max_step,
            y0 + (y1 - y0) * (loss.log10() - lo) / (hi - lo),
        )
    };
    let grey = Rgb([210, 210, 210]);
    let black = Rgb([0, 0, 0]);
    let label = |img: &mut RgbImage, x: f64, y: f64, s: &str, c: Rgb<u8>| {
        text(img, x as i64, y as i64, s, 1, c.0);
    };
    let mut d = lo;
    while d <= hi {
        let y = y0 + (y1 - y0) * (d - lo) / (hi - lo);
        line(&mut img, (x0, y), (x1, y), grey);
        let decade = format!("1e{d:.0}");
        label(
            &mut img,
            x0 - 8.0 * (decade.len() as f64 + 1.0),
            y - 4.0,
            &decade,
            black,
        );
        d += 1.0;
    }
    line(&mut img, (x0, y0), (x1, y0), black);
    line(&mut img, (x0, y0), (x0, y1), black);
    for f in [0.0, 0.25, 0.5, 0.75, 1.0] {
        let x = x0 + (x1 - x0) * f;
        line(&mut img, (x, y0), (x, y0 + 4.0), black);
        let step = format!("{:.0}", max_step * f);
        label(
            &mut img,
            x - 4.0 * step.len() as f64,
            y0 + 8.0,
            &step,
            black,
        );
    }
    label(&mut img, (x0 + x1) / 2.0 - 16.0, y0 + 24.0, "step", black);
    label(&mut img, x0, 8.0, "loss (log scale)", black);
    label(&mut img, x0 + 160.0, 8.0, "- training", TRAIN);
    label(
        &mut img,
        x0 + 272.0,
        8.0,
        "- validation (held-out demos)",
        VAL,
    );
    for (series, color) in [(&history.train, TRAIN), (&history.val, VAL)] {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curves_and_their_labels_are_drawn() {
        let history = History {
            train: vec![(0, 1.0), (100, 0.1), (200, 0.01)],
            val: vec![(100, 0.2), (200, 0.05)],
        };
        let path = std::env::temp_dir().join(format!("tdp_loss_{}.png", std::process::id()));
        loss_curves(&history, &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        std::fs::remove_file(&path).unwrap();
        let count = |c: Rgb<u8>, xs: std::ops::Range<u32>, ys: std::ops::Range<u32>| {
            xs.flat_map(|x| ys.clone().map(move |y| (x, y)))
                .filter(|&(x, y)| *img.get_pixel(x, y) == c)
                .count()
        };
        let black = Rgb([0, 0, 0]);
        // Both curves inside the axes; the training curve spans two decades, the
        // validation one less.
        let (plot_x, plot_y) = (LEFT + 2..W - RIGHT, TOP..H - BOTTOM - 1);
        assert!(count(TRAIN, plot_x.clone(), plot_y.clone()) > 300);
        assert!(count(VAL, plot_x, plot_y) > 100);
        // A label per decade (1e-2 .. 1e0) left of the axis, step labels below it, and
        // the legend above it.
        let decade_rows = |d: f64| {
            let y = (H - BOTTOM) as f64 - (H - BOTTOM - TOP) as f64 * (d + 2.0) / 2.0;
            (y as u32 - 4)..(y as u32 + 5)
        };
        for d in [-2.0, -1.0, 0.0] {
            assert!(
                count(black, 0..LEFT - 4, decade_rows(d)) > 20,
                "decade 1e{d}"
            );
        }
        assert!(
            count(black, LEFT..W, H - BOTTOM + 6..H) > 100,
            "step labels"
        );
        assert!(count(TRAIN, 0..W, 0..TOP - 8) > 20, "legend: training");
        assert!(count(VAL, 0..W, 0..TOP - 8) > 20, "legend: validation");
    }
}
