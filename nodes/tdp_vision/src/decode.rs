//! sensor_msgs/Image → pixels. Colour: rgb8, bgr8, rgba8, bgra8, mono8 → RGB. Depth:
//! 16UC1 (millimetres, 0 = no data) and 32FC1 (metres, NaN/0 = no data) → metres. Any
//! 32FC1 map (camera_ingest's height map) → its floats as they are.

use image::RgbImage;
use tdp_msgs::sensor_msgs::msg::Image;

/// Why a frame cannot be used. One variant per cause, so the node can rate-limit each.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error(
        "unsupported encoding '{0}' (colour: rgb8, bgr8, rgba8, bgra8, mono8; depth: 16UC1, 32FC1)"
    )]
    UnknownEncoding(String),
    #[error("image is {width}x{height}: nothing to decode")]
    Empty { width: u32, height: u32 },
    #[error("step {step} is smaller than width {width} x {bytes_per_pixel} bytes per pixel")]
    StepTooSmall {
        step: u32,
        width: u32,
        bytes_per_pixel: u32,
    },
    #[error("data has {got} bytes, step x height needs {need}")]
    DataTooShort { got: usize, need: usize },
}

/// Depth in metres, row-major; `NaN` where the sensor has no reading.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub depth_m: Vec<f32>,
}

impl DepthImage {
    pub fn at(&self, u: u32, v: u32) -> f32 {
        self.depth_m[(v * self.width + u) as usize]
    }
}

/// Checks the geometry and returns the rows (each `width * bytes_per_pixel` long).
fn rows(msg: &Image, bytes_per_pixel: u32) -> Result<impl Iterator<Item = &[u8]>, FrameError> {
    if msg.width == 0 || msg.height == 0 {
        return Err(FrameError::Empty {
            width: msg.width,
            height: msg.height,
        });
    }
    let row_bytes = msg.width as usize * bytes_per_pixel as usize;
    if (msg.step as usize) < row_bytes {
        return Err(FrameError::StepTooSmall {
            step: msg.step,
            width: msg.width,
            bytes_per_pixel,
        });
    }
    let need = msg.step as usize * (msg.height as usize - 1) + row_bytes;
    if msg.data.len() < need {
        return Err(FrameError::DataTooShort {
            got: msg.data.len(),
            need,
        });
    }
    Ok(msg
        .data
        .chunks(msg.step as usize)
        .take(msg.height as usize)
        .map(move |r| &r[..row_bytes]))
}

/// Decodes a colour image to RGB.
pub fn decode_color(msg: &Image) -> Result<RgbImage, FrameError> {
    // (bytes per pixel, index of R, G, B; mono repeats its one channel)
    let (bpp, [r, g, b]) = match msg.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        other => return Err(FrameError::UnknownEncoding(other.into())),
    };
    let mut out = Vec::with_capacity(msg.width as usize * msg.height as usize * 3);
    for row in rows(msg, bpp)? {
        if bpp == 3 && r == 0 {
            out.extend_from_slice(row); // rgb8: one copy per row
        } else {
            for px in row.chunks_exact(bpp as usize) {
                out.extend_from_slice(&[px[r], px[g], px[b]]);
            }
        }
    }
    Ok(
        RgbImage::from_raw(msg.width, msg.height, out)
            .expect("buffer sized for width x height x 3"),
    )
}

/// Decodes a 32FC1 image to its values, row-major, in the sender's byte order.
pub fn decode_f32(msg: &Image) -> Result<Vec<f32>, FrameError> {
    if msg.encoding != "32FC1" {
        return Err(FrameError::UnknownEncoding(msg.encoding.clone()));
    }
    let big = msg.is_bigendian != 0;
    let mut out = Vec::with_capacity(msg.width as usize * msg.height as usize);
    for row in rows(msg, 4)? {
        out.extend(row.chunks_exact(4).map(|b| {
            let bytes = [b[0], b[1], b[2], b[3]];
            if big {
                f32::from_be_bytes(bytes)
            } else {
                f32::from_le_bytes(bytes)
            }
        }));
    }
    Ok(out)
}

/// Decodes a depth image to metres.
pub fn decode_depth(msg: &Image) -> Result<DepthImage, FrameError> {
    let big = msg.is_bigendian != 0;
    let mut depth_m = Vec::with_capacity(msg.width as usize * msg.height as usize);
    match msg.encoding.as_str() {
        "16UC1" | "mono16" => {
            for row in rows(msg, 2)? {
                depth_m.extend(row.chunks_exact(2).map(|b| {
                    let mm = if big {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    };
                    if mm == 0 {
                        f32::NAN
                    } else {
                        f32::from(mm) * 1e-3
                    }
                }));
            }
        }
        "32FC1" => depth_m.extend(decode_f32(msg)?.into_iter().map(|m| {
            if m.is_finite() && m > 0.0 {
                m
            } else {
                f32::NAN
            }
        })),
        other => return Err(FrameError::UnknownEncoding(other.into())),
    }
    Ok(DepthImage {
        width: msg.width,
        height: msg.height,
        depth_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(encoding: &str, width: u32, height: u32, step: u32, data: Vec<u8>) -> Image {
        Image {
            encoding: encoding.into(),
            width,
            height,
            step,
            data,
            ..Image::default()
        }
    }

    #[test]
    fn float_maps_keep_every_value_in_either_byte_order() {
        let le = image(
            "32FC1",
            2,
            1,
            12,
            [(-0.5f32).to_le_bytes(), 1.5f32.to_le_bytes(), [9; 4]].concat(),
        );
        assert_eq!(decode_f32(&le).unwrap(), [-0.5, 1.5]);
        let be = Image {
            is_bigendian: 1,
            data: [0.0f32.to_be_bytes(), 2.0f32.to_be_bytes()].concat(),
            step: 8,
            ..le.clone()
        };
        assert_eq!(decode_f32(&be).unwrap(), [0.0, 2.0]);
        // As depth, what is not a positive distance is "no reading".
        let depth = decode_depth(&le).unwrap();
        assert!(depth.depth_m[0].is_nan());
        assert_eq!(depth.depth_m[1], 1.5);
        let short = Image {
            data: vec![0; 7],
            step: 8,
            ..le.clone()
        };
        assert!(matches!(
            decode_f32(&short),
            Err(FrameError::DataTooShort { .. })
        ));
        assert!(matches!(
            decode_f32(&image("16UC1", 1, 1, 2, vec![0, 0])),
            Err(FrameError::UnknownEncoding(_))
        ));
    }

    #[test]
    fn colour_encodings_and_padded_rows() {
        // 2x2, each row padded to 8 bytes.
        let rgb = image(
            "rgb8",
            2,
            2,
            8,
            vec![1, 2, 3, 4, 5, 6, 99, 99, 7, 8, 9, 10, 11, 12, 99, 99],
        );
        assert_eq!(
            decode_color(&rgb).unwrap().into_raw(),
            [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
        );
        let bgra = image("bgra8", 1, 1, 4, vec![3, 2, 1, 255]);
        assert_eq!(decode_color(&bgra).unwrap().into_raw(), [1, 2, 3]);
        let bgr = image("bgr8", 1, 1, 3, vec![3, 2, 1]);
        assert_eq!(decode_color(&bgr).unwrap().into_raw(), [1, 2, 3]);
        let rgba = image("rgba8", 1, 1, 4, vec![1, 2, 3, 0]);
        assert_eq!(decode_color(&rgba).unwrap().into_raw(), [1, 2, 3]);
        let mono = image("mono8", 2, 1, 2, vec![7, 9]);
        assert_eq!(decode_color(&mono).unwrap().into_raw(), [7, 7, 7, 9, 9, 9]);
    }

    #[test]
    fn depth_units_byte_order_and_missing_values() {
        let le = image(
            "16UC1",
            2,
            1,
            4,
            [1500u16.to_le_bytes(), 0u16.to_le_bytes()].concat(),
        );
        let d = decode_depth(&le).unwrap();
        assert!((d.at(0, 0) - 1.5).abs() < 1e-6 && d.at(1, 0).is_nan());
        let be = Image {
            is_bigendian: 1,
            ..image("16UC1", 1, 1, 2, 800u16.to_be_bytes().to_vec())
        };
        assert!((decode_depth(&be).unwrap().at(0, 0) - 0.8).abs() < 1e-6);
        let f = image(
            "32FC1",
            2,
            1,
            8,
            [0.75f32.to_le_bytes(), f32::NAN.to_le_bytes()].concat(),
        );
        let d = decode_depth(&f).unwrap();
        assert!((d.at(0, 0) - 0.75).abs() < 1e-7 && d.at(1, 0).is_nan());
    }

    #[test]
    fn inconsistent_frames_are_refused_with_the_reason() {
        assert_eq!(
            decode_color(&image("yuv422", 1, 1, 2, vec![0; 2])).unwrap_err(),
            FrameError::UnknownEncoding("yuv422".into())
        );
        assert!(matches!(
            decode_color(&image("rgb8", 4, 1, 6, vec![0; 12])),
            Err(FrameError::StepTooSmall { .. })
        ));
        assert!(matches!(
            decode_color(&image("rgb8", 2, 2, 6, vec![0; 11])),
            Err(FrameError::DataTooShort { got: 11, need: 12 })
        ));
        assert!(matches!(
            decode_depth(&image("16UC1", 0, 1, 0, vec![])),
            Err(FrameError::Empty { .. })
        ));
        assert!(matches!(
            decode_depth(&image("rgb8", 1, 1, 3, vec![0; 3])),
            Err(FrameError::UnknownEncoding(_))
        ));
    }
}
