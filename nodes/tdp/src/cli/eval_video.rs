//! `tdp eval --video`: an animated GIF per episode, front | wrist camera side by side at
//! a few frames per sim second, each frame labelled with the sim time and how far the
//! episode has got (the sub-tasks judged so far, ✓/✗ as ok/FAIL).

use std::path::Path;

use anyhow::Context;
use image::codecs::gif::{GifEncoder, Repeat};
use image::imageops::FilterType;
use image::{Delay, Frame, Rgb, RgbImage, RgbaImage};
use tdp_msgs::sensor_msgs::msg::Image;

/// Frames kept per sim second.
const FPS: f64 = 4.0;
/// Each camera image is scaled to this height [px].
const CAMERA_PX: u32 = 128;
/// Height of the label strip under the cameras [px].
const LABEL_PX: u32 = 24;

/// Collects the episode's camera frames as they arrive (the latest wrist frame beside
/// each kept front frame).
#[derive(Default)]
pub struct VideoRecorder {
    frames: Vec<(f64, RgbImage)>,
    wrist: Option<RgbImage>,
    /// Frames the cameras sent that could not be decoded (counted, not fatal).
    pub undecodable: usize,
}

impl VideoRecorder {
    fn decode(&mut self, msg: &Image) -> Option<RgbImage> {
        match camera_ingest::decode::decode_color(msg) {
            Ok(img) => {
                let w = (img.width() * CAMERA_PX / img.height().max(1)).max(1);
                Some(image::imageops::resize(
                    &img,
                    w,
                    CAMERA_PX,
                    FilterType::Triangle,
                ))
            }
            Err(_) => {
                self.undecodable += 1;
                None
            }
        }
    }

    pub fn on_wrist(&mut self, msg: &Image) {
        if let Some(img) = self.decode(msg) {
            self.wrist = Some(img);
        }
    }

    /// A front frame at sim time `t_s`; kept when it is 1/FPS after the last kept one.
    pub fn on_front(&mut self, msg: &Image, t_s: f64) {
        if self
            .frames
            .last()
            .is_some_and(|(last, _)| t_s < last + 1.0 / FPS - 1e-6)
        {
            return;
        }
        let Some(front) = self.decode(msg) else {
            return;
        };
        let wrist = self
            .wrist
            .clone()
            .unwrap_or_else(|| RgbImage::new(CAMERA_PX, CAMERA_PX));
        let mut both = RgbImage::new(front.width() + wrist.width(), CAMERA_PX);
        image::imageops::replace(&mut both, &front, 0, 0);
        image::imageops::replace(&mut both, &wrist, i64::from(front.width()), 0);
        self.frames.push((t_s, both));
    }

    pub fn frames(&self) -> usize {
        self.frames.len()
    }

    /// Writes the GIF (real-time playback) up to sim time `end_s`. `title` heads every
    /// frame; `judged` holds (sim time, sub-task label, success) of each judgement.
    pub fn write_gif(
        &self,
        path: &Path,
        title: &str,
        judged: &[(f64, String, bool)],
        end_s: f64,
    ) -> anyhow::Result<()> {
        let file = std::fs::File::create(path).with_context(|| format!("{}", path.display()))?;
        let mut gif = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
        gif.set_repeat(Repeat::Infinite)?;
        let delay = Delay::from_numer_denom_ms((1000.0 / FPS) as u32, 1);
        for (t_s, cams) in self.frames.iter().filter(|(t, _)| *t <= end_s + 1e-6) {
            let mut img = RgbImage::from_pixel(cams.width(), CAMERA_PX + LABEL_PX, Rgb([255; 3]));
            image::imageops::replace(&mut img, cams, 0, 0);
            text(
                &mut img,
                2,
                CAMERA_PX + 2,
                &format!("{title}  t={t_s:.1}s"),
                [0; 3],
            );
            let mut x = 2;
            for (_, label, ok) in judged.iter().filter(|(t, ..)| t <= t_s) {
                let (s, c) = if *ok {
                    (format!("{label} ok "), [0, 130, 0])
                } else {
                    (format!("{label} FAIL "), [200, 0, 0])
                };
                text(&mut img, x, CAMERA_PX + 13, &s, c);
                x += 8 * s.len() as u32;
            }
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(img).into_rgba8();
            gif.encode_frame(Frame::from_parts(rgba, 0, 0, delay))?;
        }
        Ok(())
    }
}

fn text(img: &mut RgbImage, x: u32, y: u32, s: &str, c: [u8; 3]) {
    vlm_planner::annotate::text(img, i64::from(x), i64::from(y), s, 1, c);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32, v: u8) -> Image {
        Image {
            height: h,
            width: w,
            encoding: "rgb8".into(),
            step: w * 3,
            data: vec![v; (w * h * 3) as usize],
            ..Image::default()
        }
    }

    #[test]
    fn keeps_frames_at_the_video_rate_and_writes_a_gif_an_independent_decoder_reads() {
        let mut video = VideoRecorder::default();
        video.on_wrist(&frame(64, 64, 200));
        // 30 Hz for 2 s: 8 frames at 4 per second.
        for k in 0..60 {
            video.on_front(&frame(160, 120, 40), f64::from(k) / 30.0);
        }
        assert_eq!(video.frames(), 8);
        let mut bad = frame(4, 4, 0);
        bad.encoding = "weird".into();
        video.on_front(&bad, 5.0);
        assert_eq!((video.frames(), video.undecodable), (8, 1));

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("episode.gif");
        let judged = vec![(1.0, "Pick 1".to_string(), true)];
        video.write_gif(&path, "seed 7", &judged, 1.5).unwrap();
        // Read back with the gif crate's decoder (image only wraps its encoder).
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut dec = opts.read_info(std::fs::File::open(&path).unwrap()).unwrap();
        // 160x120 scaled to 170x128, beside the 128x128 wrist; the label strip below.
        assert_eq!(
            (dec.width(), dec.height()),
            (170 + 128, 128 + LABEL_PX as u16)
        );
        let mut n = 0;
        while let Some(f) = dec.read_next_frame().unwrap() {
            assert_eq!(f.delay, 25, "1/4 s in 10 ms units");
            if n == 0 {
                // Top-left pixel: the front camera's grey 40; right half: the wrist's 200.
                let px = |x: usize, y: usize| f.buffer[(y * f.width as usize + x) * 4];
                assert!(px(5, 5).abs_diff(40) < 8, "{}", px(5, 5));
                assert!(px(250, 5).abs_diff(200) < 8, "{}", px(250, 5));
            }
            n += 1;
        }
        assert_eq!(
            n, 6,
            "frames up to t = 1.5 s: 0, 0.27, 0.53, 0.8, 1.07, 1.33"
        );
    }
}
