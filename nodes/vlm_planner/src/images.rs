//! The two image encodings the planner receives: colour (rgb8/bgr8/rgba8/bgra8, from the
//! camera driver or camera_ingest's top-down view) and the 32FC1 height map. Rows are
//! read by `step`, so padded images work.

use image::RgbImage;
use tdp_msgs::sensor_msgs::msg::Image;

fn rows(msg: &Image, bytes_per_pixel: usize) -> Result<Vec<&[u8]>, String> {
    let (w, h, step) = (msg.width as usize, msg.height as usize, msg.step as usize);
    if w == 0 || h == 0 {
        return Err(format!("empty {w}x{h} image"));
    }
    if step < w * bytes_per_pixel || msg.data.len() < step * (h - 1) + w * bytes_per_pixel {
        return Err(format!(
            "{w}x{h} {} with step {step} does not fit {} data bytes",
            msg.encoding,
            msg.data.len()
        ));
    }
    Ok(msg
        .data
        .chunks(step)
        .take(h)
        .map(|r| &r[..w * bytes_per_pixel])
        .collect())
}

/// Colour to RGB.
pub fn rgb(msg: &Image) -> Result<RgbImage, String> {
    let (bpp, order): (usize, [usize; 3]) = match msg.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        other => {
            return Err(format!(
                "colour encoding '{other}' (expected rgb8, bgr8, rgba8 or bgra8)"
            ))
        }
    };
    let mut out = Vec::with_capacity(msg.width as usize * msg.height as usize * 3);
    for row in rows(msg, bpp)? {
        for px in row.chunks_exact(bpp) {
            out.extend(order.iter().map(|c| px[*c]));
        }
    }
    RgbImage::from_raw(msg.width, msg.height, out).ok_or_else(|| "image size overflow".into())
}

/// A 32FC1 image (little-endian) to floats.
pub fn f32_map(msg: &Image) -> Result<Vec<f32>, String> {
    if msg.encoding != "32FC1" {
        return Err(format!(
            "height map encoding '{}' (expected 32FC1)",
            msg.encoding
        ));
    }
    if msg.is_bigendian != 0 {
        return Err("big-endian 32FC1 is not supported".into());
    }
    Ok(rows(msg, 4)?
        .into_iter()
        .flat_map(|r| {
            r.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_and_reordered_images_decode() {
        let msg = Image {
            width: 2,
            height: 2,
            encoding: "bgr8".into(),
            step: 8,
            data: vec![1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0],
            ..Image::default()
        };
        let img = rgb(&msg).unwrap();
        assert_eq!(img.get_pixel(0, 0).0, [3, 2, 1]);
        assert_eq!(img.get_pixel(1, 1).0, [12, 11, 10]);
        let bad = Image {
            data: vec![0; 5],
            ..msg.clone()
        };
        assert!(rgb(&bad).is_err());
        assert!(rgb(&Image {
            encoding: "mono16".into(),
            ..msg
        })
        .is_err());
        let h = Image {
            width: 2,
            height: 1,
            encoding: "32FC1".into(),
            step: 8,
            data: [0.5f32.to_le_bytes(), 1.5f32.to_le_bytes()].concat(),
            ..Image::default()
        };
        assert_eq!(f32_map(&h).unwrap(), [0.5, 1.5]);
    }
}
