//! The workcell's two views of the robot base frame onto SVG (top: x
//! right, y up; side: x right, z up), to scale.

use nalgebra::{Point3, Vector3};
use tandem_shared::flow::cell::Region;

/// A view of the base frame onto an SVG: which two axes, and their extent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Axis indices (0 = x, 1 = y, 2 = z) drawn right and up.
    pub right: usize,
    pub up: usize,
    /// Visible ranges (m).
    pub right_range: (f64, f64),
    pub up_range: (f64, f64),
}

/// SVG units per metre.
pub const PX_PER_M: f64 = 400.0;

/// Half the side of the square drawn for a region without a box (m).
pub const POINT_REGION_HALF_M: f64 = 0.05;

/// A rectangle in SVG units: its top-left corner and its size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
}

impl Projection {
    pub const TOP: Projection = Projection { right: 0, up: 1, right_range: (-0.3, 1.0), up_range: (-0.7, 0.7) };
    pub const SIDE: Projection = Projection { right: 0, up: 2, right_range: (-0.3, 1.0), up_range: (-0.1, 1.0) };

    /// Where `p` is drawn (SVG y grows downwards).
    pub fn point(&self, p: &Point3<f64>) -> (f64, f64) {
        ((p[self.right] - self.right_range.0) * PX_PER_M, (self.up_range.1 - p[self.up]) * PX_PER_M)
    }

    pub fn view_box(&self) -> String {
        let w = (self.right_range.1 - self.right_range.0) * PX_PER_M;
        let h = (self.up_range.1 - self.up_range.0) * PX_PER_M;
        format!("0 0 {w:.0} {h:.0}")
    }

    /// An SVG `points` attribute through `points`.
    pub fn polyline<'a>(&self, points: impl Iterator<Item = &'a Point3<f64>>) -> String {
        points.map(|p| self.point(p)).map(|(x, y)| format!("{x:.1},{y:.1}")).collect::<Vec<_>>().join(" ")
    }

    /// The rectangle that draws `region`: its box, or a small square
    /// around its centre when it has none.
    pub fn rect(&self, region: &Region) -> Rect {
        let half = region.half_size.unwrap_or_else(|| Vector3::repeat(POINT_REGION_HALF_M));
        // The corner at the low end of "right" and the high end of "up".
        let (x, y) = self.point(&(region.center + Vector3::new(-half.x, half.y, half.z)));
        Rect { x, y, width: 2.0 * half[self.right] * PX_PER_M, height: 2.0 * half[self.up] * PX_PER_M }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_top_view_puts_x_right_and_y_up_to_scale() {
        let top = Projection::TOP;
        assert_eq!(top.view_box(), "0 0 520 560");
        // The corner at the low end of x and the high end of y is the origin.
        assert_eq!(top.point(&Point3::new(-0.3, 0.7, 5.0)), (0.0, 0.0));
        let (x, y) = top.point(&Point3::new(0.2, -0.2, 0.0));
        assert!((x - 200.0).abs() < 1e-9 && (y - 360.0).abs() < 1e-9, "({x}, {y})");
        assert_eq!(
            top.polyline([Point3::new(-0.3, 0.7, 0.0), Point3::new(0.2, -0.2, 0.0)].iter()),
            "0.0,0.0 200.0,360.0"
        );
    }

    #[test]
    fn the_side_view_draws_height_up_and_a_region_as_its_box() {
        let side = Projection::SIDE;
        let (_, floor) = side.point(&Point3::new(0.0, 0.0, 0.0));
        let (_, higher) = side.point(&Point3::new(0.0, 0.0, 0.5));
        assert!(higher < floor, "z is up: SVG y grows downwards");
        let region =
            Region { half_size: Some(Vector3::new(0.06, 0.06, 0.02)), ..Region::new("0", Point3::new(0.5, 0.0, 0.1)) };
        let r = side.rect(&region);
        assert!((r.x - 0.74 * PX_PER_M).abs() < 1e-9 && (r.y - 0.88 * PX_PER_M).abs() < 1e-9, "{r:?}");
        assert!((r.width - 0.12 * PX_PER_M).abs() < 1e-9 && (r.height - 0.04 * PX_PER_M).abs() < 1e-9, "{r:?}");
        let point = Region { half_size: None, ..region };
        let r = Projection::TOP.rect(&point);
        assert_eq!((r.width, r.height), (2.0 * POINT_REGION_HALF_M * PX_PER_M, 2.0 * POINT_REGION_HALF_M * PX_PER_M));
    }
}
