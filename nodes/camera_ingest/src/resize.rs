//! Aspect-preserving resize with a centre crop: the policy sees the middle of the frame
//! at its input size, undistorted.

use fast_image_resize::images::{Image as FirImage, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
use image::RgbImage;

/// Scales `src` so it covers `width_px` x `height_px`, then keeps the centre; bilinear
/// (convolution) filtering so downscaling averages rather than aliases.
pub fn resize_center_crop(
    src: &RgbImage,
    width_px: u32,
    height_px: u32,
    resizer: &mut Resizer,
) -> RgbImage {
    if src.width() == width_px && src.height() == height_px {
        return src.clone();
    }
    let source = ImageRef::new(src.width(), src.height(), src.as_raw(), PixelType::U8x3)
        .expect("an RgbImage buffer is width x height x 3");
    let mut destination = FirImage::new(width_px, height_px, PixelType::U8x3);
    let options = ResizeOptions::new()
        .resize_alg(ResizeAlg::Convolution(FilterType::Bilinear))
        .fit_into_destination(Some((0.5, 0.5)));
    resizer
        .resize(&source, &mut destination, &options)
        .expect("same pixel type on both sides");
    RgbImage::from_raw(width_px, height_px, destination.into_vec())
        .expect("buffer sized for the destination")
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
}
