//! Aspect-preserving resize with a centre crop: the policy sees the middle of the frame
//! (or of its region of interest) at its input size, undistorted.

use fast_image_resize::images::{Image as FirImage, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
use image::RgbImage;
use serde::Deserialize;

/// The whole frame as a region of interest.
pub const FULL_FRAME: [f64; 4] = [0.0, 0.0, 1.0, 1.0];

fn full_frame() -> [f64; 4] {
    FULL_FRAME
}

/// The policy images: their size and the part of the front frame they show. One type
/// for camera_ingest (which publishes them) and the dataset (which builds them from bags).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyImage {
    pub width_px: u32,
    pub height_px: u32,
    /// Region of interest of the front camera's frame, [left, top, right, bottom] as
    /// fractions of its width and height (default the whole frame): cropping to the
    /// workspace before resizing gives small objects more pixels. The wrist camera
    /// always shows its whole frame.
    #[serde(default = "full_frame")]
    pub front_roi: [f64; 4],
}

impl PolicyImage {
    /// Why this cannot work, if it cannot.
    pub fn check(&self) -> Result<(), String> {
        let (w, h) = (self.width_px, self.height_px);
        if w == 0 || h == 0 || w > 4096 || h > 4096 {
            return Err(format!("{w}x{h} px is not a usable image size (1..=4096)"));
        }
        let [l, t, r, b] = self.front_roi;
        let inside = |v: f64| (0.0..=1.0).contains(&v);
        if !([l, t, r, b].into_iter().all(inside) && l < r && t < b) {
            return Err(format!(
                "front_roi {:?} is not [left, top, right, bottom] with 0 <= left < right <= 1 \
                 and 0 <= top < bottom <= 1 (fractions of the frame)",
                self.front_roi
            ));
        }
        Ok(())
    }

    /// Whether the front image is cropped to a region of interest.
    pub fn has_front_roi(&self) -> bool {
        self.front_roi != FULL_FRAME
    }

    /// The front camera's policy image.
    pub fn front(&self, src: &RgbImage, resizer: &mut Resizer) -> RgbImage {
        resize_region(src, self.front_roi, self.width_px, self.height_px, resizer)
    }

    /// The wrist camera's policy image.
    pub fn wrist(&self, src: &RgbImage, resizer: &mut Resizer) -> RgbImage {
        resize_center_crop(src, self.width_px, self.height_px, resizer)
    }
}

/// Crops `src` to the region `roi` ([left, top, right, bottom], fractions of the frame),
/// then as [`resize_center_crop`]: the region's centre at the destination's aspect ratio,
/// scaled to `width_px` x `height_px`.
pub fn resize_region(
    src: &RgbImage,
    roi: [f64; 4],
    width_px: u32,
    height_px: u32,
    resizer: &mut Resizer,
) -> RgbImage {
    let (sw, sh) = (f64::from(src.width()), f64::from(src.height()));
    let [l, t, r, b] = roi;
    let (mut left, mut top) = (l * sw, t * sh);
    let (mut width, mut height) = (((r - l) * sw).max(1.0), ((b - t) * sh).max(1.0));
    let aspect = f64::from(width_px) / f64::from(height_px);
    if width / height > aspect {
        let keep = height * aspect;
        left += (width - keep) / 2.0;
        width = keep;
    } else {
        let keep = width / aspect;
        top += (height - keep) / 2.0;
        height = keep;
    }
    resize_crop(
        src,
        [left, top, width, height],
        width_px,
        height_px,
        resizer,
    )
}

/// `src` scaled to exactly `width_px` x `height_px` (stretched if the aspect differs).
pub fn scale(src: &RgbImage, width_px: u32, height_px: u32, resizer: &mut Resizer) -> RgbImage {
    let whole = [0.0, 0.0, f64::from(src.width()), f64::from(src.height())];
    resize_crop(src, whole, width_px, height_px, resizer)
}

/// The pixel region `[left, top, width, height]` of `src` scaled to `width_px` x `height_px`
/// (bilinear convolution, SIMD).
fn resize_crop(
    src: &RgbImage,
    [left, top, width, height]: [f64; 4],
    width_px: u32,
    height_px: u32,
    resizer: &mut Resizer,
) -> RgbImage {
    let (sw, sh) = (f64::from(src.width()), f64::from(src.height()));
    if (left, top, width, height) == (0.0, 0.0, sw, sh)
        && src.width() == width_px
        && src.height() == height_px
    {
        return src.clone();
    }
    if src.width() == 0 || src.height() == 0 {
        return RgbImage::new(width_px, height_px);
    }
    let source = ImageRef::new(src.width(), src.height(), src.as_raw(), PixelType::U8x3)
        .expect("an RgbImage buffer is width x height x 3");
    let mut destination = FirImage::new(width_px, height_px, PixelType::U8x3);
    let options = ResizeOptions::new()
        .resize_alg(ResizeAlg::Convolution(FilterType::Bilinear))
        .crop(left, top, width, height);
    resizer
        .resize(&source, &mut destination, &options)
        .expect("same pixel type on both sides");
    RgbImage::from_raw(width_px, height_px, destination.into_vec())
        .expect("buffer sized for the destination")
}

/// Scales `src` so it covers `width_px` x `height_px`, then keeps the centre;
/// bilinear (convolution) filtering so downscaling averages rather than aliases.
pub fn resize_center_crop(
    src: &RgbImage,
    width_px: u32,
    height_px: u32,
    resizer: &mut Resizer,
) -> RgbImage {
    resize_region(src, FULL_FRAME, width_px, height_px, resizer)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wide_frames_lose_their_sides_not_their_shape() {
        // 8x4: left quarter red, middle half green, right quarter blue.
        let src = RgbImage::from_fn(8, 4, |x, _| match x {
            0 | 1 => image::Rgb([255, 0, 0]),
            2..=5 => image::Rgb([0, 255, 0]),
            _ => image::Rgb([0, 0, 255]),
        });
        let out = resize_center_crop(&src, 4, 4, &mut Resizer::new());
        assert_eq!(out.dimensions(), (4, 4));
        // The centre crop keeps exactly the green middle half.
        assert!(
            out.pixels().all(|p| p.0 == [0, 255, 0]),
            "{:?}",
            out.as_raw()
        );
        let same = resize_center_crop(&src, 8, 4, &mut Resizer::new());
        assert_eq!(same, src);
    }

    #[test]
    fn a_region_of_interest_is_what_the_policy_sees() {
        // 8x8: blue at x 3..8, y 1..7 on red: the region x 4..8, y 2..6 and the one pixel
        // around it that the bilinear filter also reads.
        let src = RgbImage::from_fn(8, 8, |x, y| {
            if (3..8).contains(&x) && (1..7).contains(&y) {
                image::Rgb([0, 0, 255])
            } else {
                image::Rgb([255, 0, 0])
            }
        });
        let image = PolicyImage {
            width_px: 2,
            height_px: 2,
            front_roi: [0.5, 0.25, 1.0, 0.75],
        };
        image.check().unwrap();
        let out = image.front(&src, &mut Resizer::new());
        assert!(
            out.pixels().all(|p| p.0 == [0, 0, 255]),
            "{:?}",
            out.as_raw()
        );
        // The wrist image ignores the region: the whole frame, its top left mostly red.
        let wrist = image.wrist(&src, &mut Resizer::new());
        let [red, _, blue] = wrist.get_pixel(0, 0).0;
        assert!(red > 150 && blue < 100, "{wrist:?}");
        // A wide region keeps its centre at the destination's (square) aspect: x 2..6 of
        // y 2..6, one red column and three blue ones.
        let wide = resize_region(&src, [0.0, 0.25, 1.0, 0.75], 1, 1, &mut Resizer::new());
        let [red, _, blue] = wide.get_pixel(0, 0).0;
        assert!(
            red > 20 && blue > 2 * red,
            "mostly blue, some red: {wide:?}"
        );
        for bad in [
            [0.5, 0.0, 0.5, 1.0],
            [0.0, 0.0, 1.1, 1.0],
            [f64::NAN, 0.0, 1.0, 1.0],
        ] {
            let err = PolicyImage {
                front_roi: bad,
                ..image
            }
            .check()
            .unwrap_err();
            assert!(err.contains("front_roi"), "{err}");
        }
    }
}
