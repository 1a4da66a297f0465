//! The planner's view: the front RGB-D frame reprojected orthographically onto the table
//! plane over the voxel grid's box, keeping the highest point per pixel, with a height
//! map in metres above the table. Pixels no ray reached (shadows behind objects, the
//! region behind the robot's arm) are filled with the table's colour at table height, so
//! the VLM sees a table there, not a black hole.

use image::{Rgb, RgbImage};
use nalgebra::Isometry3;
use tdp_geometry::VoxelGrid;

use tdp_vision::{DepthImage, Intrinsics};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TopDownError {
    #[error(
        "colour is {color:?} but depth is {depth:?}: aligned depth must match the colour image"
    )]
    MismatchedResolution {
        color: (u32, u32),
        depth: (u32, u32),
    },
    #[error("camera_info is {info:?} but the images are {image:?}")]
    MismatchedIntrinsics { info: (u32, u32), image: (u32, u32) },
}

/// A top-down view: `rgb` and `height_m` share the grid's pixel mapping
/// ([`VoxelGrid::pixel_of`]); `observed` says which pixels a ray reached.
#[derive(Debug, Clone)]
pub struct TopDown {
    pub rgb: RgbImage,
    pub height_m: Vec<f32>,
    pub observed: Vec<bool>,
}

impl TopDown {
    pub fn height_at(&self, u: u32, v: u32) -> f32 {
        self.height_m[(v * self.rgb.width() + u) as usize]
    }
}

/// Points this far below the table still count (depth noise) [m].
const BELOW_TABLE_TOLERANCE_M: f64 = 0.02;
/// The largest splat (half width, top-down pixels) one camera pixel may paint.
const MAX_SPLAT_HALF_PX: f64 = 4.0;
/// Observed points lower than this above the table are table [m].
const TABLE_LEVEL_M: f32 = 0.01;

/// Builds the top-down view of one aligned colour + depth frame.
pub fn top_down(
    color: &RgbImage,
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    base_from_camera: &Isometry3<f64>,
    grid: &VoxelGrid,
    width_px: u32,
    height_px: u32,
) -> Result<TopDown, TopDownError> {
    if color.dimensions() != (depth.width, depth.height) {
        return Err(TopDownError::MismatchedResolution {
            color: color.dimensions(),
            depth: (depth.width, depth.height),
        });
    }
    if (intrinsics.width_px, intrinsics.height_px) != color.dimensions() {
        return Err(TopDownError::MismatchedIntrinsics {
            info: (intrinsics.width_px, intrinsics.height_px),
            image: color.dimensions(),
        });
    }
    let n = (width_px * height_px) as usize;
    let mut heights = vec![f32::NEG_INFINITY; n];
    let mut rgb = RgbImage::new(width_px, height_px);
    let table_z = grid.min_in_base().z;
    let extent = grid.max_in_base() - grid.min_in_base();
    let metres_per_px = (extent.x / f64::from(height_px)).min(extent.y / f64::from(width_px));
    let top_z = grid.max_in_base().z;
    for v in 0..depth.height {
        for u in 0..depth.width {
            let d = depth.at(u, v);
            if !d.is_finite() {
                continue;
            }
            let p =
                base_from_camera * intrinsics.deproject(f64::from(u), f64::from(v), f64::from(d));
            if p.z < table_z - BELOW_TABLE_TOLERANCE_M || p.z > top_z {
                continue;
            }
            let (pu, pv) = grid.pixel_of(&p, width_px, height_px);
            if !(0.0..f64::from(width_px)).contains(&pu)
                || !(0.0..f64::from(height_px)).contains(&pv)
            {
                continue;
            }
            // A camera pixel covers about depth / f metres of table: paint every top-down
            // pixel its footprint touches, so footprints of neighbouring camera pixels
            // abut (rounding the half width down left 1-px speckle wherever a camera
            // pixel covered 1-2 top-down pixels).
            let half = ((f64::from(d) / intrinsics.fx / metres_per_px) * 0.5)
                .clamp(0.0, MAX_SPLAT_HALF_PX);
            let h = (p.z - table_z).max(0.0) as f32;
            let c = color.get_pixel(u, v).0;
            let (v0, v1) = ((pv - half).floor() as i64, (pv + half).floor() as i64);
            let (u0, u1) = ((pu - half).floor() as i64, (pu + half).floor() as i64);
            for sv in v0.max(0)..=v1.min(i64::from(height_px) - 1) {
                for su in u0.max(0)..=u1.min(i64::from(width_px) - 1) {
                    let idx = (sv as u32 * width_px + su as u32) as usize;
                    if h > heights[idx] {
                        heights[idx] = h;
                        rgb.as_mut()[idx * 3..idx * 3 + 3].copy_from_slice(&c);
                    }
                }
            }
        }
    }
    let mut observed: Vec<bool> = heights.iter().map(|h| h.is_finite()).collect();
    fill_sampling_gaps(&mut rgb, &mut heights, &mut observed, width_px, height_px);
    let table = table_colour(&rgb, &heights, &observed);
    for (idx, seen) in observed.iter().enumerate() {
        if !seen {
            heights[idx] = 0.0;
            rgb.as_mut()[idx * 3..idx * 3 + 3].copy_from_slice(&table.0);
        }
    }
    Ok(TopDown {
        rgb,
        height_m: heights,
        observed,
    })
}

/// Far from the camera, projected points are sparser than top-down pixels; a hole with
/// most neighbours observed is such a gap (not a shadow) and takes its highest neighbour.
fn fill_sampling_gaps(
    rgb: &mut RgbImage,
    heights: &mut [f32],
    observed: &mut [bool],
    w: u32,
    h: u32,
) {
    for _ in 0..2 {
        let mut fills = Vec::new();
        for v in 1..h.saturating_sub(1) {
            for u in 1..w.saturating_sub(1) {
                let idx = (v * w + u) as usize;
                if observed[idx] {
                    continue;
                }
                let mut best: Option<usize> = None;
                let mut count = 0;
                for (du, dv) in [
                    (-1i32, -1i32),
                    (0, -1),
                    (1, -1),
                    (-1, 0),
                    (1, 0),
                    (-1, 1),
                    (0, 1),
                    (1, 1),
                ] {
                    let n = ((v as i32 + dv) as u32 * w + (u as i32 + du) as u32) as usize;
                    if observed[n] {
                        count += 1;
                        if best.is_none_or(|b| heights[n] > heights[b]) {
                            best = Some(n);
                        }
                    }
                }
                if let (true, Some(b)) = (count >= 5, best) {
                    fills.push((idx, b));
                }
            }
        }
        for (idx, from) in fills {
            heights[idx] = heights[from];
            let c = *rgb.get_pixel(from as u32 % w, from as u32 / w);
            rgb.put_pixel(idx as u32 % w, idx as u32 / w, c);
            observed[idx] = true;
        }
    }
}

/// The median colour of what was seen at table level (grey if nothing was).
fn table_colour(rgb: &RgbImage, heights: &[f32], observed: &[bool]) -> Rgb<u8> {
    let mut channels: [Vec<u8>; 3] = Default::default();
    for (idx, seen) in observed.iter().enumerate() {
        if *seen && heights[idx] < TABLE_LEVEL_M {
            for (c, values) in channels.iter_mut().enumerate() {
                values.push(rgb.as_raw()[idx * 3 + c]);
            }
        }
    }
    if channels[0].is_empty() {
        return Rgb([128, 128, 128]);
    }
    Rgb(std::array::from_fn(|c| {
        let values = &mut channels[c];
        values.sort_unstable();
        values[values.len() / 2]
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    use tdp_vision::synthetic::{render, table_color, SceneBox};

    const BOX: [u8; 3] = [220, 30, 30];

    /// A front camera 1.3 m in front of the robot, 0.9 m up, looking back at the table;
    /// a 10 cm box at (0.5, 0).
    fn scene() -> (RgbImage, DepthImage, Intrinsics, Isometry3<f64>) {
        let k = Intrinsics::new(300.0, 300.0, 160.0, 120.0, 320, 240).unwrap();
        let eye = Point3::new(1.3, 0.0, 0.9);
        // Optical frame: z toward the target, y down in the image (world "up" is -y).
        let base_from_camera =
            Isometry3::face_towards(&eye, &Point3::new(0.5, 0.0, 0.0), &-Vector3::z());
        let b = SceneBox {
            min_in_base: Point3::new(0.45, -0.05, 0.0),
            max_in_base: Point3::new(0.55, 0.05, 0.1),
            color: BOX,
        };
        let (color, depth) = render(&k, &base_from_camera, &[b]);
        (color, depth, k, base_from_camera)
    }

    /// The default workspace: 0.6 x 0.6 x 0.5 m in front of the robot.
    fn grid() -> VoxelGrid {
        VoxelGrid::new(
            Point3::new(0.2, -0.3, 0.0),
            Point3::new(0.8, 0.3, 0.5),
            [6, 6, 6],
        )
        .unwrap()
    }

    #[test]
    fn a_box_appears_where_it_is_at_its_height_and_its_shadow_is_table() {
        let (color, depth, k, base_from_camera) = scene();
        let grid = grid();
        let (w, h) = (120u32, 120u32); // 5 mm per pixel
        let view = top_down(&color, &depth, &k, &base_from_camera, &grid, w, h).unwrap();
        let pixel = |x: f64, y: f64| {
            let (u, v) = grid.pixel_of(&Point3::new(x, y, 0.0), w, h);
            (u as u32, v as u32)
        };
        // On the box: its colour, 10 cm up.
        let (u, v) = pixel(0.5, 0.0);
        assert_eq!(view.rgb.get_pixel(u, v).0, BOX);
        assert!(
            (view.height_at(u, v) - 0.1).abs() < 0.005,
            "{}",
            view.height_at(u, v)
        );
        // On open table: the table's texture, height 0.
        let (u, v) = pixel(0.7, 0.2);
        let table = [table_color(0.7, 0.2), table_color(0.75, 0.2)];
        assert!(table.contains(&view.rgb.get_pixel(u, v).0));
        assert!(view.height_at(u, v).abs() < 0.005);
        // Behind the box seen from the camera (x < 0.45): occluded, filled as table.
        let (u, v) = pixel(0.41, 0.0);
        assert!(
            !view.observed[(v * w + u) as usize],
            "this pixel is in the box's shadow"
        );
        let table = [table_color(0.0, 0.0), table_color(0.05, 0.0)];
        assert!(
            table.contains(&view.rgb.get_pixel(u, v).0),
            "shadows are table, not black: {:?}",
            view.rgb.get_pixel(u, v)
        );
        assert_eq!(view.height_at(u, v), 0.0);
        // The box's footprint is where the box is: its edges within a pixel.
        let box_pixels = view.height_m.iter().filter(|h| **h > 0.05).count();
        let expected = (0.1f64 / 0.005).powi(2) as usize;
        assert!(
            (box_pixels as f64 - expected as f64).abs() < 0.2 * expected as f64,
            "{box_pixels} vs {expected}"
        );
    }

    /// A camera pixel that covers 1-2 top-down pixels must paint all of them: rounding
    /// its half width down painted one, leaving most of an open table speckled
    /// (unobserved, then filled as "table" whatever was there).
    #[test]
    fn an_open_table_is_painted_solid_when_a_camera_pixel_covers_a_few_view_pixels() {
        let (color, depth, k, base_from_camera) = scene();
        let grid = grid();
        // 2.5 mm per view pixel; the camera sees ~4 mm per pixel on the table.
        for (w, h) in [(240u32, 240u32), (320, 320)] {
            let view = top_down(&color, &depth, &k, &base_from_camera, &grid, w, h).unwrap();
            let (mut seen, mut all) = (0, 0);
            for x in [0.56, 0.6, 0.65, 0.7] {
                for y in [-0.15, -0.1, -0.05, 0.05, 0.1, 0.15] {
                    for dx in 0..8 {
                        let p = Point3::new(x + dx as f64 * 0.0011, y, 0.0);
                        let (u, v) = grid.pixel_of(&p, w, h);
                        all += 1;
                        seen += usize::from(view.observed[(v as u32 * w + u as u32) as usize]);
                    }
                }
            }
            assert_eq!(
                seen,
                all,
                "{w}x{h}: {} of {all} table pixels unobserved",
                all - seen
            );
        }
    }

    #[test]
    fn mismatched_frames_are_refused() {
        let (color, depth, k, pose) = scene();
        let grid = grid();
        let small = DepthImage {
            width: 10,
            height: 10,
            depth_m: vec![1.0; 100],
        };
        assert!(matches!(
            top_down(&color, &small, &k, &pose, &grid, 60, 60),
            Err(TopDownError::MismatchedResolution { .. })
        ));
        let other_k = Intrinsics { width_px: 640, ..k };
        assert!(matches!(
            top_down(&color, &depth, &other_k, &pose, &grid, 60, 60),
            Err(TopDownError::MismatchedIntrinsics { .. })
        ));
    }
}
