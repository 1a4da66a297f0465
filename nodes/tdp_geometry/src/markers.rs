//! RViz/Foxglove markers for paths in the robot base frame: the voxel trajectory (the
//! planner's and the policy's view of it) and polylines such as a predicted TCP path.

use nalgebra::Point3;
use tdp_msgs::geometry_msgs::msg::{Point, Pose, Quaternion, Vector3};
use tdp_msgs::std_msgs::msg::{ColorRGBA, Header};
use tdp_msgs::visualization_msgs::msg::{Marker, MarkerArray};

use crate::{Cell, VoxelGrid};

/// The identity pose (markers whose points are already in the header's frame).
pub fn identity_pose() -> Pose {
    Pose {
        position: Point::default(),
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    }
}

fn point(p: &Point3<f64>) -> Point {
    Point {
        x: p.x,
        y: p.y,
        z: p.z,
    }
}

/// Blue at the start of a path to red at its end.
fn along(s: usize, count: usize, a: f32) -> ColorRGBA {
    let t = s as f32 / (count.max(2) - 1) as f32;
    ColorRGBA {
        r: t,
        g: 0.3,
        b: 1.0 - t,
        a,
    }
}

/// A voxel path: a translucent cube per voxel and a line through the cell centres, both
/// coloured along the path. DELETEALL first, so it replaces what `ns` showed before.
pub fn voxel_path(grid: &VoxelGrid, cells: &[Cell], header: &Header, ns: &str) -> MarkerArray {
    let centres: Vec<Point> = cells.iter().map(|c| point(&grid.center_of(*c))).collect();
    let extent = grid.max_in_base() - grid.min_in_base();
    let [m, n, k] = grid.dims();
    let base = Marker {
        header: header.clone(),
        ns: ns.into(),
        action: Marker::ADD,
        pose: identity_pose(),
        ..Marker::default()
    };
    let clear = Marker {
        action: Marker::DELETEALL,
        ..base.clone()
    };
    let cubes = Marker {
        id: 0,
        r#type: Marker::CUBE_LIST,
        scale: Vector3 {
            x: extent.x / f64::from(m) * 0.9,
            y: extent.y / f64::from(n) * 0.9,
            z: extent.z / f64::from(k) * 0.9,
        },
        color: along(0, cells.len(), 0.4),
        points: centres.clone(),
        colors: (0..cells.len())
            .map(|s| along(s, cells.len(), 0.4))
            .collect(),
        ..base.clone()
    };
    let line = Marker {
        id: 1,
        r#type: Marker::LINE_STRIP,
        scale: Vector3 {
            x: 0.01,
            ..Vector3::default()
        },
        color: along(0, cells.len(), 1.0),
        points: centres,
        colors: (0..cells.len())
            .map(|s| along(s, cells.len(), 1.0))
            .collect(),
        ..base
    };
    MarkerArray {
        markers: vec![clear, cubes, line],
    }
}

/// A polyline with a sphere at each point, in one colour: `id` and `id + 1` in `ns`.
pub fn polyline(
    points: &[Point3<f64>],
    header: &Header,
    ns: &str,
    id: i32,
    color: ColorRGBA,
) -> [Marker; 2] {
    let pts: Vec<Point> = points.iter().map(point).collect();
    let line = Marker {
        header: header.clone(),
        ns: ns.into(),
        id,
        r#type: Marker::LINE_STRIP,
        action: Marker::ADD,
        pose: identity_pose(),
        scale: Vector3 {
            x: 0.005,
            ..Vector3::default()
        },
        color: color.clone(),
        points: pts.clone(),
        ..Marker::default()
    };
    let spheres = Marker {
        id: id + 1,
        r#type: Marker::SPHERE_LIST,
        scale: Vector3 {
            x: 0.015,
            y: 0.015,
            z: 0.015,
        },
        points: pts,
        ..line.clone()
    };
    [line, spheres]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_voxel_path_replaces_what_was_shown_and_has_a_cube_per_cell() {
        let grid = VoxelGrid::new(
            Point3::new(0.2, -0.3, 0.0),
            Point3::new(0.8, 0.3, 0.5),
            [6, 6, 6],
        )
        .unwrap();
        let cells = [Cell { i: 0, j: 0, k: 5 }, Cell { i: 1, j: 0, k: 4 }];
        let m = voxel_path(&grid, &cells, &Header::default(), "x");
        assert_eq!(m.markers[0].action, Marker::DELETEALL);
        assert_eq!(m.markers[1].points.len(), 2);
        let c = grid.center_of(cells[1]);
        assert_eq!(
            (m.markers[2].points[1].x, m.markers[2].points[1].z),
            (c.x, c.z)
        );
        assert!(m.markers[1].colors[0].b > m.markers[1].colors[1].b);
    }
}
