//! The one voxel-grid mapping. Everything that turns a base-frame point into a cell, a
//! cell into a point, a cell into the id a VLM reads, or a point into a top-down pixel
//! calls this module.
//!
//! Conventions (the robot base frame `fr3_link0`, REP 103: x forward, y left, z up):
//! - The grid covers the box `[workspace_min, workspace_max]`, split into M rows, N
//!   columns and K levels (6 x 6 x 6 by default).
//! - Row `i` runs along +x: row 0 is nearest the robot. Column `j` runs along −y: column
//!   0 is on the robot's left. Level `k` runs along +z from the table.
//! - The top-down image looks down at the table with the robot at the bottom edge: image
//!   right = −y, image down = −x. So columns go left to right and rows bottom to top, as
//!   MOKA labels them: id = column letter + row number, "a1" = bottom-left cell.
//! - Flat index = (i * N + j) * K + k, as in `tdp_msgs/VoxelTrajectory`.

use nalgebra::Point3;
use tdp_msgs::geometry_msgs::msg::Point;
use tdp_msgs::tdp_msgs::msg::VoxelTrajectory;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    #[error("grid dimensions must be 1..=64 rows and levels and 1..=26 columns, got {0:?}")]
    BadDims([u32; 3]),
    #[error(
        "workspace box must be finite with positive extent on every axis: min {min:?}, max {max:?}"
    )]
    EmptyBox { min: [f64; 3], max: [f64; 3] },
    #[error("cell id '{0}' is not a column letter followed by a row number (e.g. \"b3\")")]
    BadCellId(String),
    #[error("cell ({i}, {j}, {k}) is outside the {m}x{n}x{l} grid")]
    OutOfGrid {
        i: u32,
        j: u32,
        k: u32,
        m: u32,
        n: u32,
        l: u32,
    },
    #[error("voxel grid of {got} cells does not match dims {dims:?}")]
    SizeMismatch { got: usize, dims: [u32; 3] },
}

/// A cell: row i, column j, level k.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Cell {
    pub i: u32,
    pub j: u32,
    pub k: u32,
}

/// The most cells along any axis (columns are also limited to the 26 letters).
pub const MAX_DIM: u32 = 64;

/// How far past a face a path must go, as a share of the cell edge across it, before it
/// counts as entering the next cell. The FR3's start pose rests on a column face (y = 0
/// within 0.3 mm), and without a margin its recorded paths entered the cell beside it and
/// came back, a start no planner draws (1 cm on the 10 cm cells).
pub const ENTRY_MARGIN_OF_EDGE: f64 = 0.1;

/// The grid over the workspace box.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelGrid {
    min_in_base: Point3<f64>,
    max_in_base: Point3<f64>,
    dims: [u32; 3],
}

impl VoxelGrid {
    pub fn new(
        min_in_base: Point3<f64>,
        max_in_base: Point3<f64>,
        dims: [u32; 3],
    ) -> Result<Self, GridError> {
        // Bounded, so that cell counts and flat indices cannot overflow (a message can
        // carry any dims).
        if dims.iter().any(|d| !(1..=MAX_DIM).contains(d)) || dims[1] > 26 {
            return Err(GridError::BadDims(dims));
        }
        let extent = max_in_base - min_in_base;
        let finite = min_in_base
            .iter()
            .chain(max_in_base.iter())
            .all(|v| v.is_finite());
        if !(finite && extent.x > 0.0 && extent.y > 0.0 && extent.z > 0.0) {
            return Err(GridError::EmptyBox {
                min: min_in_base.coords.into(),
                max: max_in_base.coords.into(),
            });
        }
        Ok(Self {
            min_in_base,
            max_in_base,
            dims,
        })
    }

    pub fn dims(&self) -> [u32; 3] {
        self.dims
    }

    pub fn cell_count(&self) -> usize {
        self.dims.iter().map(|d| *d as usize).product()
    }

    pub fn min_in_base(&self) -> Point3<f64> {
        self.min_in_base
    }

    pub fn max_in_base(&self) -> Point3<f64> {
        self.max_in_base
    }

    /// The shortest of the three cell edges [m].
    pub fn smallest_cell_edge_m(&self) -> f64 {
        let extent = self.max_in_base - self.min_in_base;
        (0..3)
            .map(|a| extent[a] / f64::from(self.dims[a]))
            .fold(f64::INFINITY, f64::min)
    }

    /// Fractions (0..1) of the box along (row, column, level) for a point.
    fn fractions(&self, p: &Point3<f64>) -> [f64; 3] {
        let (lo, hi) = (self.min_in_base, self.max_in_base);
        [
            (p.x - lo.x) / (hi.x - lo.x),
            (hi.y - p.y) / (hi.y - lo.y),
            (p.z - lo.z) / (hi.z - lo.z),
        ]
    }

    /// The cell holding `p`, or `None` outside the box (the max faces belong to the box).
    pub fn cell_of(&self, p: &Point3<f64>) -> Option<Cell> {
        let f = self.fractions(p);
        if f.iter().any(|x| !(0.0..=1.0).contains(x)) {
            return None;
        }
        let idx = |x: f64, n: u32| ((x * f64::from(n)) as u32).min(n - 1);
        Some(Cell {
            i: idx(f[0], self.dims[0]),
            j: idx(f[1], self.dims[1]),
            k: idx(f[2], self.dims[2]),
        })
    }

    /// The cell nearest `p` (points outside the box are clamped onto it).
    pub fn nearest_cell(&self, p: &Point3<f64>) -> Cell {
        self.cell_of(&self.clamped(p))
            .expect("a clamped point lies in the box")
    }

    /// `p` moved onto the box along each axis it leaves it.
    fn clamped(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(p.coords.zip_zip_map(
            &self.min_in_base.coords,
            &self.max_in_base.coords,
            |v, lo, hi| v.clamp(lo, hi),
        ))
    }

    /// The centre of a cell in the base frame.
    pub fn center_of(&self, c: Cell) -> Point3<f64> {
        let (lo, hi) = (self.min_in_base, self.max_in_base);
        let frac = |n: u32, d: u32| (f64::from(n) + 0.5) / f64::from(d);
        Point3::new(
            lo.x + frac(c.i, self.dims[0]) * (hi.x - lo.x),
            hi.y - frac(c.j, self.dims[1]) * (hi.y - lo.y),
            lo.z + frac(c.k, self.dims[2]) * (hi.z - lo.z),
        )
    }

    pub fn contains(&self, c: Cell) -> bool {
        c.i < self.dims[0] && c.j < self.dims[1] && c.k < self.dims[2]
    }

    fn check(&self, c: Cell) -> Result<Cell, GridError> {
        if self.contains(c) {
            Ok(c)
        } else {
            let [m, n, l] = self.dims;
            Err(GridError::OutOfGrid {
                i: c.i,
                j: c.j,
                k: c.k,
                m,
                n,
                l,
            })
        }
    }

    pub fn flat_index(&self, c: Cell) -> Result<u32, GridError> {
        let c = self.check(c)?;
        Ok((c.i * self.dims[1] + c.j) * self.dims[2] + c.k)
    }

    pub fn cell_at(&self, flat: u32) -> Result<Cell, GridError> {
        let [_, n, l] = self.dims;
        self.check(Cell {
            i: flat / (n * l),
            j: (flat / l) % n,
            k: flat % l,
        })
    }

    /// "b3": column letter (left to right) and row number (from the robot, 1-based).
    pub fn cell_id(&self, i: u32, j: u32) -> String {
        format!("{}{}", char::from(b'a' + j as u8), i + 1)
    }

    /// The (row, column) of an id like "b3" (case-insensitive, spaces ignored).
    pub fn parse_cell_id(&self, id: &str) -> Result<(u32, u32), GridError> {
        let id = id.trim().to_ascii_lowercase();
        let bad = || GridError::BadCellId(id.clone());
        let mut chars = id.chars();
        let letter = chars
            .next()
            .filter(char::is_ascii_lowercase)
            .ok_or_else(bad)?;
        let row: u32 = chars.as_str().parse().map_err(|_| bad())?;
        let (i, j) = (
            row.checked_sub(1).ok_or_else(bad)?,
            u32::from(letter as u8 - b'a'),
        );
        self.check(Cell { i, j, k: 0 }).map(|_| (i, j))
    }

    /// The top-down pixel (u right, v down; continuous, pixel centres at +0.5) of `p` in
    /// an image of `width_px` x `height_px` covering the box's x-y extent.
    pub fn pixel_of(&self, p: &Point3<f64>, width_px: u32, height_px: u32) -> (f64, f64) {
        let f = self.fractions(p);
        (
            f[1] * f64::from(width_px),
            (1.0 - f[0]) * f64::from(height_px),
        )
    }

    /// The base-frame (x, y) on the table under top-down pixel (u, v).
    pub fn point_of_pixel(&self, u: f64, v: f64, width_px: u32, height_px: u32) -> (f64, f64) {
        let (lo, hi) = (self.min_in_base, self.max_in_base);
        let x = lo.x + (1.0 - v / f64::from(height_px)) * (hi.x - lo.x);
        let y = hi.y - u / f64::from(width_px) * (hi.y - lo.y);
        (x, y)
    }

    /// A path as the cells it enters, in order, each newly entered cell once (points
    /// outside the box count as the nearest cell). A cell counts as entered once the
    /// path is [`ENTRY_MARGIN_OF_EDGE`] of an edge past the face it crossed, so a TCP
    /// resting on a face enters one cell, not both by noise. This is how demonstrations
    /// are voxelised.
    pub fn voxelise_path(&self, points: &[Point3<f64>]) -> Vec<Cell> {
        let mut cells: Vec<Cell> = Vec::new();
        for p in points {
            let c = self.nearest_cell(p);
            let stays = cells
                .last()
                .is_some_and(|&last| last == c || self.within_margin_of(last, p));
            if !stays {
                cells.push(c);
            }
        }
        cells
    }

    /// Whether `p` (clamped onto the box) lies in cell `c` grown by the entry margin.
    fn within_margin_of(&self, c: Cell, p: &Point3<f64>) -> bool {
        let f = self.fractions(&self.clamped(p));
        [c.i, c.j, c.k]
            .iter()
            .zip(self.dims)
            .zip(f)
            .all(|((&at, n), f)| {
                let in_cells = f * f64::from(n) - f64::from(at);
                (-ENTRY_MARGIN_OF_EDGE..=1.0 + ENTRY_MARGIN_OF_EDGE).contains(&in_cells)
            })
    }

    /// Waypoints joined by straight lines, as the cells the lines enter: each segment is
    /// sampled at a quarter of the smallest cell edge, so consecutive cells are
    /// neighbours, as in a voxelised demonstration (where a sparse list of waypoints
    /// would give cells far apart that no training path ever had).
    pub fn voxelise_polyline(&self, waypoints: &[Point3<f64>]) -> Vec<Cell> {
        let step = self.smallest_cell_edge_m() / 4.0;
        let mut points = Vec::new();
        for w in waypoints.windows(2) {
            let d = w[1] - w[0];
            let n = (d.norm() / step).ceil().clamp(1.0, 1e5) as usize;
            points.extend((0..n).map(|s| w[0] + d * (s as f64 / n as f64)));
        }
        points.extend(waypoints.last());
        self.voxelise_path(&points)
    }

    /// The trajectory message: the grid with visiting orders (1, 2, …) and the ordered
    /// flat indices. A cell visited twice keeps its first order.
    pub fn to_message(&self, cells: &[Cell]) -> Result<VoxelTrajectory, GridError> {
        let mut voxels = vec![0u8; self.cell_count()];
        let mut waypoints = Vec::with_capacity(cells.len());
        for (order, c) in cells.iter().enumerate() {
            let flat = self.flat_index(*c)?;
            let slot = &mut voxels[flat as usize];
            if *slot == 0 {
                *slot = u8::try_from(order + 1).unwrap_or(u8::MAX);
            }
            waypoints.push(flat);
        }
        let point = |p: Point3<f64>| Point {
            x: p.x,
            y: p.y,
            z: p.z,
        };
        Ok(VoxelTrajectory {
            dims: self.dims,
            workspace_min: point(self.min_in_base),
            workspace_max: point(self.max_in_base),
            voxels,
            waypoints,
            ..VoxelTrajectory::default()
        })
    }

    /// The grid a trajectory message describes, and its cells in order.
    pub fn from_message(msg: &VoxelTrajectory) -> Result<(Self, Vec<Cell>), GridError> {
        let p = |q: &Point| Point3::new(q.x, q.y, q.z);
        let grid = Self::new(p(&msg.workspace_min), p(&msg.workspace_max), msg.dims)?;
        if msg.voxels.len() != grid.cell_count() {
            return Err(GridError::SizeMismatch {
                got: msg.voxels.len(),
                dims: msg.dims,
            });
        }
        let cells = msg
            .waypoints
            .iter()
            .map(|w| grid.cell_at(*w))
            .collect::<Result<_, _>>()?;
        Ok((grid, cells))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> VoxelGrid {
        VoxelGrid::new(
            Point3::new(0.2, -0.3, 0.0),
            Point3::new(0.8, 0.3, 0.6),
            [6, 6, 6],
        )
        .unwrap()
    }

    #[test]
    fn axes_and_ids_follow_the_convention() {
        let g = grid();
        // Near the robot, on its left, at the table: row 0, column 0, level 0 = "a1".
        let c = g.cell_of(&Point3::new(0.21, 0.29, 0.01)).unwrap();
        assert_eq!(c, Cell { i: 0, j: 0, k: 0 });
        assert_eq!(g.cell_id(c.i, c.j), "a1");
        // Far, on the right, high up: the opposite corner "f6", level 5.
        let c = g.cell_of(&Point3::new(0.79, -0.29, 0.59)).unwrap();
        assert_eq!((g.cell_id(c.i, c.j), c.k), ("f6".to_string(), 5));
        assert_eq!(g.parse_cell_id(" B3 ").unwrap(), (2, 1));
        for bad in ["", "3b", "g1", "a0", "a7", "ab"] {
            assert!(g.parse_cell_id(bad).is_err(), "{bad}");
        }
        assert_eq!(g.cell_of(&Point3::new(0.1, 0.0, 0.1)), None);
        assert_eq!(
            g.cell_of(&Point3::new(0.8, -0.3, 0.6)),
            Some(Cell { i: 5, j: 5, k: 5 }),
            "max faces belong to the box"
        );
    }

    #[test]
    fn cells_centres_indices_and_pixels_round_trip() {
        let g = grid();
        for flat in 0..216 {
            let c = g.cell_at(flat).unwrap();
            assert_eq!(g.flat_index(c).unwrap(), flat);
            let centre = g.center_of(c);
            assert_eq!(g.cell_of(&centre), Some(c));
            let (u, v) = g.pixel_of(&centre, 600, 600);
            // Columns left to right, rows bottom to top, 100 px per cell.
            assert!(
                (u - (f64::from(c.j) * 100.0 + 50.0)).abs() < 1e-9
                    && (v - (f64::from(5 - c.i) * 100.0 + 50.0)).abs() < 1e-9
            );
            let (x, y) = g.point_of_pixel(u, v, 600, 600);
            assert!((x - centre.x).abs() < 1e-12 && (y - centre.y).abs() < 1e-12);
        }
        assert!(g.cell_at(216).is_err());
        assert_eq!(g.flat_index(Cell { i: 2, j: 3, k: 5 }).unwrap(), 95);
    }

    #[test]
    fn paths_voxelise_to_entered_cells_and_messages() {
        let g = grid();
        let path: Vec<Point3<f64>> = (0..=20)
            .map(|s| Point3::new(0.25 + 0.02 * f64::from(s), 0.0, 0.55 - 0.02 * f64::from(s)))
            .collect();
        let cells = g.voxelise_path(&path);
        assert_eq!(cells.first(), Some(&g.cell_of(&path[0]).unwrap()));
        assert!(
            cells.windows(2).all(|w| w[0] != w[1]),
            "each newly entered cell once"
        );
        let msg = g.to_message(&cells).unwrap();
        assert_eq!(msg.voxels.iter().filter(|v| **v > 0).count(), cells.len());
        assert_eq!(msg.voxels[msg.waypoints[0] as usize], 1);
        let (back, back_cells) = VoxelGrid::from_message(&msg).unwrap();
        assert_eq!((back, back_cells), (g, cells));
        assert!(VoxelGrid::new(Point3::origin(), Point3::new(1.0, 1.0, 0.0), [6, 6, 6]).is_err());
        assert!(VoxelGrid::new(Point3::origin(), Point3::new(1.0, 1.0, 1.0), [6, 27, 6]).is_err());
    }

    #[test]
    fn a_path_resting_on_a_face_enters_one_cell() {
        let g = grid();
        // The FR3's start pose: y = 0 is a column face; the recorded TCP dithers by a
        // tenth of a millimetre across it, then the arm heads down in one column.
        let mut path: Vec<Point3<f64>> = [-1e-4, 2e-4, -3e-4, 1e-4]
            .iter()
            .map(|&y| Point3::new(0.31, y, 0.49))
            .collect();
        path.extend((1..=10).map(|s| Point3::new(0.31, -0.03, 0.49 - 0.04 * f64::from(s))));
        let cells = g.voxelise_path(&path);
        assert_eq!(cells[0], g.nearest_cell(&path[0]));
        assert!(
            cells.iter().all(|c| c.j == cells[0].j),
            "one column, no flicker: {cells:?}"
        );
        // A path that truly crosses a face enters the cell beyond, once it is a margin past.
        let edge = 0.6 / 6.0;
        let cross = |past: f64| {
            g.voxelise_path(&[
                Point3::new(0.31, 0.05, 0.45),
                Point3::new(0.31, -past, 0.45),
            ])
        };
        assert_eq!(cross(0.5 * ENTRY_MARGIN_OF_EDGE * edge).len(), 1);
        assert_eq!(cross(1.5 * ENTRY_MARGIN_OF_EDGE * edge).len(), 2);
    }

    #[test]
    fn a_polyline_enters_neighbouring_cells_only() {
        let g = grid();
        // Start pose high above the table, to above a block, down to it (the expert's
        // grasp waypoints): three cells as a point list, a connected path as a line.
        let waypoints = [
            Point3::new(0.31, 0.0, 0.49),
            Point3::new(0.55, 0.17, 0.12),
            Point3::new(0.55, 0.17, 0.015),
        ];
        assert_eq!(g.voxelise_path(&waypoints).len(), 3);
        let cells = g.voxelise_polyline(&waypoints);
        assert!(cells.len() >= 6, "{cells:?}");
        assert_eq!(cells[0], g.nearest_cell(&waypoints[0]));
        assert_eq!(*cells.last().unwrap(), g.nearest_cell(&waypoints[2]));
        for w in cells.windows(2) {
            let d = [
                w[0].i.abs_diff(w[1].i),
                w[0].j.abs_diff(w[1].j),
                w[0].k.abs_diff(w[1].k),
            ];
            assert!(
                d.iter().all(|v| *v <= 1) && d != [0, 0, 0],
                "{:?} -> {:?}",
                w[0],
                w[1]
            );
        }
        assert_eq!(
            g.voxelise_polyline(&waypoints[..1]),
            g.voxelise_path(&waypoints[..1])
        );
        assert!(g.voxelise_polyline(&[]).is_empty());
    }

    #[test]
    fn crafted_messages_are_refused_not_a_panic() {
        let g = grid();
        let good = g.to_message(&[Cell { i: 0, j: 0, k: 0 }]).unwrap();
        for dims in [
            [65536, 1, 65536],
            [u32::MAX, 2, 2],
            [65, 6, 6],
            [6, 6, 0],
            [6, 27, 6],
        ] {
            let mut m = good.clone();
            m.dims = dims;
            let err = VoxelGrid::from_message(&m).unwrap_err();
            assert!(
                matches!(err, GridError::BadDims(d) if d == dims),
                "{dims:?}: {err}"
            );
        }
        for bad in [f64::NAN, f64::INFINITY] {
            let mut m = good.clone();
            m.workspace_max.x = bad;
            assert!(matches!(
                VoxelGrid::from_message(&m),
                Err(GridError::EmptyBox { .. })
            ));
        }
        let mut m = good.clone();
        m.waypoints = vec![u32::MAX];
        assert!(VoxelGrid::from_message(&m).is_err());
        let mut m = good;
        m.voxels.pop();
        assert!(matches!(
            VoxelGrid::from_message(&m),
            Err(GridError::SizeMismatch { .. })
        ));
    }
}

/// The `workspace:` config section every node that uses the grid shares.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceConfig {
    /// Box corner nearest the robot, on its right, at the table surface [m, base frame].
    pub min_m: [f64; 3],
    /// Opposite corner [m, base frame].
    pub max_m: [f64; 3],
    /// Rows (along x), columns (along -y), levels (along z).
    pub dims: [u32; 3],
}

impl WorkspaceConfig {
    pub fn grid(&self) -> Result<VoxelGrid, GridError> {
        VoxelGrid::new(
            Point3::from(self.min_m),
            Point3::from(self.max_m),
            self.dims,
        )
    }
}
