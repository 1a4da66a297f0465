//! `tdp eval --video`: an animated GIF per episode: front camera | wrist camera |
//! camera_ingest's top-down view with the sub-task's voxel path (blue at its start to
//! red at its end, as the planner draws it) and the executed TCP path (yellow dots, by
//! forward kinematics of the measured joints), a few frames per sim second, each frame
//! labelled with the sim time and the sub-tasks judged so far (ok / FAIL). Beside it,
//! one PNG per sub-task: the planner's prompt image (the annotated top-down view a VLM is
//! shown) with the path it was given drawn on it.

use std::path::Path;

use anyhow::Context;
use image::codecs::gif::{GifEncoder, Repeat};
use image::imageops::FilterType;
use image::{Delay, Frame, Rgb, RgbImage, RgbaImage};
use nalgebra::Point3;
use tdp_geometry::{Cell, VoxelGrid};
use tdp_msgs::sensor_msgs::msg::{Image, JointState};

/// Frames kept per sim second.
const FPS: f64 = 4.0;
/// Each camera image is scaled to this height [px].
const CAMERA_PX: u32 = 128;
/// Height of the label strip under the cameras [px].
const LABEL_PX: u32 = 24;

/// Collects the episode's frames. Only the newest wrist image, top-down view and joint
/// positions are kept as they arrive (1 kHz joints, 30 Hz cameras); they are decoded,
/// and the TCP computed, only for the few front frames a second that go into the video.
pub struct VideoRecorder {
    grid: VoxelGrid,
    frames: Vec<(f64, RgbImage)>,
    wrist: Option<Image>,
    topdown: Option<Image>,
    /// The current sub-task's voxel path.
    path: Vec<Cell>,
    /// The newest complete arm joint positions, and the TCP at each kept frame.
    q_rad: Option<[f64; 7]>,
    /// The arm's joints by the planner's names (what the twin publishes).
    arm: tdp_geometry::JointMap,
    trail: Vec<Point3<f64>>,
    /// The planner's annotated top-down view with each sub-task's path.
    annotation: vlm_planner::config::AnnotationSettings,
    plans: Vec<RgbImage>,
    /// A path that came before any top-down view.
    unplanned: Option<Vec<Cell>>,
    /// Frames the cameras sent that could not be decoded (counted, not fatal).
    pub undecodable: usize,
}

impl VideoRecorder {
    /// `grid`: the voxel grid the top-down view covers.
    pub fn new(grid: VoxelGrid) -> Self {
        let planner = vlm_planner::config::PlannerConfig::embedded();
        Self {
            grid,
            frames: Vec::new(),
            wrist: None,
            topdown: None,
            path: Vec::new(),
            q_rad: None,
            arm: tdp_geometry::JointMap::new(&planner.joints.arm),
            trail: Vec::new(),
            annotation: planner.annotation,
            plans: Vec::new(),
            unplanned: None,
            undecodable: 0,
        }
    }

    pub fn on_topdown(&mut self, msg: Image) {
        self.topdown = Some(msg);
        // The first sub-task's path usually comes before the first top-down view.
        if let Some(cells) = self.unplanned.take() {
            self.draw_plan(&cells);
        }
    }

    /// A sub-task's voxel path; its plan image is drawn on the newest top-down view (or
    /// the first one, when none has come yet).
    pub fn on_path(&mut self, cells: Vec<Cell>) {
        // A latched path may arrive twice.
        if cells == self.path {
            return;
        }
        if self.topdown.is_some() {
            self.draw_plan(&cells);
        } else {
            self.unplanned = Some(cells.clone());
        }
        self.path = cells;
    }

    fn draw_plan(&mut self, cells: &[Cell]) {
        let view = (self.topdown.as_ref()).and_then(|m| decode(&mut self.undecodable, m, None));
        if let Some(view) = view {
            let size = self.annotation.size_px;
            let start = cells.first().copied();
            let mut plan =
                vlm_planner::annotate::prompt_images(&view, &self.grid, &self.annotation, start)
                    .annotated;
            vlm_planner::annotate::draw_path(&mut plan, &self.grid, size, cells);
            self.plans.push(plan);
        }
    }

    /// Writes `plan_1.png`, `plan_2.png`, ... (one per sub-task path) into `dir`.
    pub fn write_plans(&self, dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
        let mut written = Vec::new();
        for (k, plan) in self.plans.iter().enumerate() {
            let path = dir.join(format!("plan_{}.png", k + 1));
            std::fs::write(&path, vlm_planner::annotate::encode_png(plan))
                .with_context(|| format!("{}", path.display()))?;
            written.push(path);
        }
        Ok(written)
    }

    /// The arm's joint state (by name, any order); incomplete or NaN states are skipped.
    pub fn on_joint_state(&mut self, msg: &JointState) {
        if let Ok(q) = self.arm.positions(msg) {
            self.q_rad = Some(std::array::from_fn(|j| q[j]));
        }
    }

    /// The TCP of the newest joint positions (forward kinematics).
    fn tcp(&self) -> Option<Point3<f64>> {
        let q = self.q_rad.as_ref()?;
        Some(Point3::from(
            tdp_geometry::fr3::base_from_tcp(q).translation.vector,
        ))
    }

    /// The top-down panel: the view (grey until one arrives), the path, the TCP trail.
    fn topdown_panel(&mut self) -> RgbImage {
        let view = (self.topdown.as_ref()).and_then(|m| decode(&mut self.undecodable, m, None));
        let mut panel = match view {
            Some(t) => vlm_planner::annotate::scale(&t, CAMERA_PX, CAMERA_PX),
            None => RgbImage::from_pixel(CAMERA_PX, CAMERA_PX, Rgb([90; 3])),
        };
        vlm_planner::annotate::draw_path(&mut panel, &self.grid, CAMERA_PX, &self.path);
        let inside = |v: i64| (0..i64::from(CAMERA_PX)).contains(&v);
        for p in &self.trail {
            let (u, v) = self.grid.pixel_of(p, CAMERA_PX, CAMERA_PX);
            for (du, dv) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (x, y) = (u as i64 + du, v as i64 + dv);
                if inside(x) && inside(y) {
                    panel.put_pixel(x as u32, y as u32, Rgb([255, 220, 0]));
                }
            }
        }
        panel
    }

    pub fn on_wrist(&mut self, msg: Image) {
        self.wrist = Some(msg);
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
        let Some(front) = decode(&mut self.undecodable, msg, Some(CAMERA_PX)) else {
            return;
        };
        if let Some(tcp) = self.tcp() {
            self.trail.push(tcp);
        }
        let wrist = (self.wrist.as_ref())
            .and_then(|m| decode(&mut self.undecodable, m, Some(CAMERA_PX)))
            .unwrap_or_else(|| RgbImage::new(CAMERA_PX, CAMERA_PX));
        let topdown = self.topdown_panel();
        let mut all = RgbImage::new(front.width() + wrist.width() + CAMERA_PX, CAMERA_PX);
        image::imageops::replace(&mut all, &front, 0, 0);
        image::imageops::replace(&mut all, &wrist, i64::from(front.width()), 0);
        let x = i64::from(front.width() + wrist.width());
        image::imageops::replace(&mut all, &topdown, x, 0);
        self.frames.push((t_s, all));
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

/// A colour image, scaled to `height_px` high when given; a frame that cannot be decoded
/// is counted in `undecodable`.
fn decode(undecodable: &mut usize, msg: &Image, height_px: Option<u32>) -> Option<RgbImage> {
    let Ok(img) = tdp_vision::decode_color(msg) else {
        *undecodable += 1;
        return None;
    };
    Some(match height_px {
        Some(h) => {
            let w = (img.width() * h / img.height().max(1)).max(1);
            image::imageops::resize(&img, w, h, FilterType::Triangle)
        }
        None => img,
    })
}

fn text(img: &mut RgbImage, x: u32, y: u32, s: &str, c: [u8; 3]) {
    tdp_vision::draw::text(img, i64::from(x), i64::from(y), s, 1, c);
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
        let grid = VoxelGrid::new(
            Point3::new(0.2, -0.3, 0.0),
            Point3::new(0.8, 0.3, 0.5),
            [6, 6, 6],
        )
        .unwrap();
        let mut video = VideoRecorder::new(grid);
        video.on_wrist(frame(64, 64, 200));
        // The first path before any top-down view: its plan is drawn on the first view.
        video.on_path(vec![Cell { i: 0, j: 0, k: 3 }, Cell { i: 5, j: 5, k: 0 }]);
        video.on_topdown(frame(256, 256, 120));
        // The FR3's default start pose: the TCP at x ~0.31 m, y 0, z ~0.49 m.
        let names = (1..=7).map(|j| format!("fr3_joint{j}")).collect();
        let q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
        video.on_joint_state(&JointState {
            name: names,
            position: q.to_vec(),
            ..JointState::default()
        });
        let tcp = video.tcp().unwrap();
        assert!(
            (tcp.x - 0.307).abs() < 0.01 && tcp.y.abs() < 1e-3,
            "{tcp:?}"
        );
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
        // 160x120 scaled to 170x128, beside the 128x128 wrist and top-down panels; the
        // label strip below.
        assert_eq!(
            (dec.width(), dec.height()),
            (170 + 2 * 128, 128 + LABEL_PX as u16)
        );
        let mut n = 0;
        while let Some(f) = dec.read_next_frame().unwrap() {
            assert_eq!(f.delay, 25, "1/4 s in 10 ms units");
            if n == 0 {
                // Top-left pixel: the front camera's grey 40; right half: the wrist's 200.
                let px = |x: usize, y: usize| f.buffer[(y * f.width as usize + x) * 4];
                assert!(px(5, 5).abs_diff(40) < 8, "{}", px(5, 5));
                assert!(px(250, 5).abs_diff(200) < 8, "{}", px(250, 5));
                // The top-down panel: its grey 120 where nothing is drawn, and the TCP
                // trail (yellow: red high, blue low) where the start pose projects.
                assert!(px(298 + 120, 120).abs_diff(120) < 8, "{}", px(418, 120));
                let (u, v) = video.grid.pixel_of(&tcp, 128, 128);
                let at =
                    |x: usize, y: usize, c: usize| f.buffer[(y * f.width as usize + x) * 4 + c];
                let (x, y) = (298 + u as usize, v as usize);
                assert!(
                    at(x, y, 0) > 200 && at(x, y, 2) < 60,
                    "{:?}",
                    (at(x, y, 0), at(x, y, 2))
                );
            }
            n += 1;
        }
        assert_eq!(
            n, 6,
            "frames up to t = 1.5 s: 0, 0.27, 0.53, 0.8, 1.07, 1.33"
        );

        // One plan image per path: the prompt image (768 px view + legend panel) with
        // the path drawn from a1 (bottom left, blue line) to the red point at f6 (top right).
        let plans = video.write_plans(dir.path()).unwrap();
        assert_eq!(plans, vec![dir.path().join("plan_1.png")]);
        let plan = image::open(&plans[0]).unwrap().into_rgb8();
        assert_eq!(plan.dimensions(), (768 + 256, 768));
        let on_path = |x: u32, y: u32| plan.get_pixel(x, y).0;
        let [r, _, b] = on_path(64 + 20, 768 - 64 - 20);
        assert!(b > 150 && r < 100, "start of the path is blue: {r} {b}");
        let [r, _, b] = on_path(768 - 64 + 7, 64);
        assert!(r > 150 && b < 100, "end of the path is red: {r} {b}");
    }
}
