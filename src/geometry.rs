//! Boxes, angles, overlaps and projections in KITTI's frames.
//!
//! Camera frame (rectified reference camera): x right, y down, z forward. A KITTI box's
//! `location` is its **bottom** centre, `rotation_y` the yaw about the camera y axis
//! (0 = facing camera x), and its ground footprint lies in the x–z plane.

use nalgebra::{Matrix3, Matrix3x4, Point2, Point3, Vector3, Vector4};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut r = a.rem_euclid(2.0 * PI); // [0, 2π)
    if r > PI {
        r -= 2.0 * PI;
    }
    r
}

/// The difference `a − b` wrapped to (−π, π] (method.md: angle differences are wrapped).
pub fn angle_diff(a: f64, b: f64) -> f64 {
    wrap_angle(a - b)
}

/// An axis-aligned image rectangle in pixels (`x1 ≤ x2`, `y1 ≤ y2` for a valid box).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    /// Left.
    pub x1: f64,
    /// Top.
    pub y1: f64,
    /// Right.
    pub x2: f64,
    /// Bottom.
    pub y2: f64,
}

impl Rect {
    /// Width in pixels (0 when inverted).
    pub fn width(&self) -> f64 {
        (self.x2 - self.x1).max(0.0)
    }
    /// Height in pixels (0 when inverted).
    pub fn height(&self) -> f64 {
        (self.y2 - self.y1).max(0.0)
    }
    /// Area in square pixels (no +1 pixel, as the KITTI evaluator).
    pub fn area(&self) -> f64 {
        self.width() * self.height()
    }
    /// Area of the intersection with `other`.
    pub fn intersection_area(&self, other: &Rect) -> f64 {
        let w = self.x2.min(other.x2) - self.x1.max(other.x1);
        let h = self.y2.min(other.y2) - self.y1.max(other.y1);
        if w <= 0.0 || h <= 0.0 { 0.0 } else { w * h }
    }
    /// Whether pixel `(x, y)` lies inside, edges included (never for NaN).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= self.x1 && x <= self.x2 && y >= self.y1 && y <= self.y2
    }
    /// The smallest rectangle holding both.
    pub fn hull(&self, other: &Rect) -> Rect {
        Rect {
            x1: self.x1.min(other.x1),
            y1: self.y1.min(other.y1),
            x2: self.x2.max(other.x2),
            y2: self.y2.max(other.y2),
        }
    }
    /// Intersection over union with `other` (0 when both are empty).
    pub fn iou(&self, other: &Rect) -> f64 {
        let inter = self.intersection_area(other);
        let union = self.area() + other.area() - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }
    /// The rectangle clipped to an image of `size`; `None` when nothing is left.
    pub fn clip_to(&self, size: ImageSize) -> Option<Rect> {
        let r = Rect {
            x1: self.x1.max(0.0),
            y1: self.y1.max(0.0),
            x2: self.x2.min(size.width as f64),
            y2: self.y2.min(size.height as f64),
        };
        (r.x2 > r.x1 && r.y2 > r.y1).then_some(r)
    }
}

/// An image size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageSize {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

impl ImageSize {
    /// KITTI's usual left colour image size (1242×375).
    pub const KITTI: ImageSize = ImageSize {
        width: 1242,
        height: 375,
    };
}

/// Box size in metres, KITTI order h w l.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Dimensions {
    /// Height (along camera −y).
    pub h: f64,
    /// Width (along the object's lateral axis).
    pub w: f64,
    /// Length (along the heading).
    pub l: f64,
}

/// A KITTI 3D box in the rectified camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Box3d {
    /// Bottom centre, camera frame, metres.
    pub location: Point3<f64>,
    /// Size.
    pub dims: Dimensions,
    /// Yaw about the camera y axis, radians.
    pub rotation_y: f64,
}

/// Rotation about the camera y axis by `ry` (KITTI's `roty`).
pub fn roty(ry: f64) -> Matrix3<f64> {
    let (s, c) = ry.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

impl Box3d {
    /// The 8 corners in the camera frame: 0–3 on the ground, 4–7 on top, in the devkit's
    /// order (`x = ±l/2`, `y ∈ {0, −h}`, `z = ±w/2`, rotated by `roty(rotation_y)`).
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let Dimensions { h, w, l } = self.dims;
        let xs = [l / 2.0, l / 2.0, -l / 2.0, -l / 2.0];
        let zs = [w / 2.0, -w / 2.0, -w / 2.0, w / 2.0];
        let r = roty(self.rotation_y);
        let mut out = [Point3::origin(); 8];
        for (i, c) in out.iter_mut().enumerate() {
            let y = if i < 4 { 0.0 } else { -h };
            *c = self.location + r * Vector3::new(xs[i % 4], y, zs[i % 4]);
        }
        out
    }

    /// The ground footprint as (x, z) points, counter-clockwise in the x–z plane.
    pub fn footprint(&self) -> [Point2<f64>; 4] {
        let c = self.corners();
        let mut fp = [
            Point2::new(c[0].x, c[0].z),
            Point2::new(c[1].x, c[1].z),
            Point2::new(c[2].x, c[2].z),
            Point2::new(c[3].x, c[3].z),
        ];
        if signed_area(&fp) < 0.0 {
            fp.reverse();
        }
        fp
    }

    /// Volume in m³.
    pub fn volume(&self) -> f64 {
        self.dims.h * self.dims.w * self.dims.l
    }

    /// Area of the intersection of the two footprints (exact, f64).
    pub fn bev_intersection(&self, other: &Box3d) -> f64 {
        convex_intersection_area(&self.footprint(), &other.footprint())
    }

    /// Rotated bird's-eye-view IoU in the x–z plane.
    pub fn bev_iou(&self, other: &Box3d) -> f64 {
        let inter = self.bev_intersection(other);
        let union = self.dims.l * self.dims.w + other.dims.l * other.dims.w - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }

    /// Overlap of the two boxes along the camera y axis (y is the bottom, pointing down).
    pub fn height_overlap(&self, other: &Box3d) -> f64 {
        let bottom = self.location.y.min(other.location.y);
        let top = (self.location.y - self.dims.h).max(other.location.y - other.dims.h);
        (bottom - top).max(0.0)
    }

    /// 3D IoU: BEV intersection × height overlap over `v1 + v2 − intersection`.
    pub fn iou_3d(&self, other: &Box3d) -> f64 {
        let inter = self.bev_intersection(other) * self.height_overlap(other);
        let union = self.volume() + other.volume() - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }

    /// Whether a camera-frame point lies inside the box (boundary included).
    pub fn contains(&self, p_cam: &Point3<f64>) -> bool {
        let local = roty(self.rotation_y).transpose() * (p_cam - self.location);
        local.x.abs() <= self.dims.l / 2.0
            && local.z.abs() <= self.dims.w / 2.0
            && local.y <= 0.0
            && local.y >= -self.dims.h
    }

    /// The 12 edges as corner index pairs.
    pub const EDGES: [(usize, usize); 12] = [
        (0, 1),
        (1, 2),
        (2, 3),
        (3, 0),
        (4, 5),
        (5, 6),
        (6, 7),
        (7, 4),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];
}

/// Signed area of a polygon (positive when counter-clockwise), shoelace formula.
pub fn signed_area(poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum::<f64>()
        / 2.0
}

fn cross(o: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> f64 {
    (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
}

/// Area of the intersection of two convex counter-clockwise polygons, by Sutherland–Hodgman
/// clipping in f64. Points on a clip edge count as inside, so identical and edge-sharing
/// polygons are exact.
pub fn convex_intersection_area(subject: &[Point2<f64>], clip: &[Point2<f64>]) -> f64 {
    let mut out: Vec<Point2<f64>> = subject.to_vec();
    let n = clip.len();
    for i in 0..n {
        if out.is_empty() {
            return 0.0;
        }
        let (a, b) = (clip[i], clip[(i + 1) % n]);
        let input = std::mem::take(&mut out);
        let m = input.len();
        for j in 0..m {
            let (p, q) = (input[j], input[(j + 1) % m]);
            let (cp, cq) = (cross(a, b, p), cross(a, b, q));
            let (p_in, q_in) = (cp >= 0.0, cq >= 0.0);
            if p_in {
                out.push(p);
            }
            if p_in != q_in {
                let t = cp / (cp - cq);
                out.push(p + (q - p) * t);
            }
        }
    }
    if out.len() < 3 {
        0.0
    } else {
        signed_area(&out).abs()
    }
}

/// Projects a camera-frame point with a 3×4 projection matrix; `None` when it is not in
/// front of the camera (`z ≤ 1 mm`).
pub fn project(p: &Matrix3x4<f64>, x_cam: &Point3<f64>) -> Option<Point2<f64>> {
    let h = p * Vector4::new(x_cam.x, x_cam.y, x_cam.z, 1.0);
    (h.z > 1e-3).then(|| Point2::new(h.x / h.z, h.y / h.z))
}

/// The near plane (metres in front of the camera) box edges are clipped against.
pub const NEAR_PLANE: f64 = 0.1;

/// The 2D extent in the image of a 3D box: its edges are clipped against the near plane
/// (so a box partly behind the camera projects correctly), projected with `p`, and the
/// extent is clipped to the image. `None` when nothing of the box is visible.
pub fn project_box(p: &Matrix3x4<f64>, b: &Box3d, size: ImageSize) -> Option<Rect> {
    let c = b.corners();
    let mut pts: Vec<Point3<f64>> = c.iter().filter(|q| q.z >= NEAR_PLANE).copied().collect();
    for (i, j) in Box3d::EDGES {
        let (a, bb) = (c[i], c[j]);
        if (a.z < NEAR_PLANE) != (bb.z < NEAR_PLANE) {
            let t = (NEAR_PLANE - a.z) / (bb.z - a.z);
            pts.push(a + (bb - a) * t);
        }
    }
    let projected: Vec<Point2<f64>> = pts.iter().filter_map(|q| project(p, q)).collect();
    if projected.is_empty() {
        return None;
    }
    let fold = |f: fn(f64, f64) -> f64, init: f64, g: fn(&Point2<f64>) -> f64| {
        projected.iter().map(g).fold(init, f)
    };
    Rect {
        x1: fold(f64::min, f64::INFINITY, |q| q.x),
        y1: fold(f64::min, f64::INFINITY, |q| q.y),
        x2: fold(f64::max, f64::NEG_INFINITY, |q| q.x),
        y2: fold(f64::max, f64::NEG_INFINITY, |q| q.y),
    }
    .clip_to(size)
}

/// The unclipped 2D extent of a box whose 8 corners are all in front of the camera.
pub fn project_box_unclipped(p: &Matrix3x4<f64>, b: &Box3d) -> Option<Rect> {
    let pts: Option<Vec<Point2<f64>>> = b.corners().iter().map(|q| project(p, q)).collect();
    let pts = pts?;
    Some(Rect {
        x1: pts.iter().map(|q| q.x).fold(f64::INFINITY, f64::min),
        y1: pts.iter().map(|q| q.y).fold(f64::INFINITY, f64::min),
        x2: pts.iter().map(|q| q.x).fold(f64::NEG_INFINITY, f64::max),
        y2: pts.iter().map(|q| q.y).fold(f64::NEG_INFINITY, f64::max),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(x: f64, z: f64, l: f64, w: f64, ry: f64) -> Box3d {
        Box3d {
            location: Point3::new(x, 1.0, z),
            dims: Dimensions { h: 1.5, w, l },
            rotation_y: ry,
        }
    }

    #[test]
    fn wrap_angle_range() {
        assert!((wrap_angle(-8.3923) - (-8.3923 + 2.0 * PI)).abs() < 1e-12);
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((angle_diff(3.1, -3.1) - (6.2 - 2.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn identical_boxes_have_iou_one() {
        for ry in [0.0, 0.3, PI / 2.0, -2.11, PI] {
            let a = bx(2.0, 10.0, 4.0, 1.8, ry);
            assert!((a.bev_iou(&a) - 1.0).abs() < 1e-12, "ry {ry}");
            assert!((a.iou_3d(&a) - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn edge_sharing_and_half_overlap_by_hand() {
        // Two 4×2 boxes side by side along x share an edge: intersection 0.
        let a = bx(0.0, 10.0, 4.0, 2.0, 0.0);
        let b = bx(4.0, 10.0, 4.0, 2.0, 0.0);
        assert_eq!(a.bev_iou(&b), 0.0);
        // Shifted by 2 m: intersection 2×2 = 4, union 8+8−4 = 12.
        let c = bx(2.0, 10.0, 4.0, 2.0, 0.0);
        assert!((a.bev_iou(&c) - 4.0 / 12.0).abs() < 1e-12);
        // A 2×2 square and the same square turned 45°: intersection is a regular octagon
        // of area 8(√2−1), union 8 − that.
        let s = bx(0.0, 0.0, 2.0, 2.0, 0.0);
        let r = bx(0.0, 0.0, 2.0, 2.0, PI / 4.0);
        let oct = 8.0 * (2f64.sqrt() - 1.0);
        assert!((s.bev_iou(&r) - oct / (8.0 - oct)).abs() < 1e-12);
    }

    #[test]
    fn iou_3d_uses_height_overlap() {
        let a = bx(0.0, 10.0, 4.0, 2.0, 0.0);
        let mut b = a;
        b.location.y -= 0.75; // half the height up
        // inter = 8 * 0.75 = 6, union = 12 + 12 - 6 = 18
        assert!((a.iou_3d(&b) - 6.0 / 18.0).abs() < 1e-12);
        assert!((a.height_overlap(&b) - 0.75).abs() < 1e-12);
    }

    #[test]
    fn rect_hull_holds_both_and_contains_its_edges() {
        let r = |x1, y1, x2, y2| Rect { x1, y1, x2, y2 };
        let (a, b) = (r(0.0, 0.0, 10.0, 5.0), r(20.0, -3.0, 30.0, 4.0));
        let h = a.hull(&b);
        assert_eq!(h, r(0.0, -3.0, 30.0, 5.0));
        assert!(a.contains(0.0, 5.0) && a.contains(10.0, 0.0));
        assert!(!a.contains(10.5, 1.0) && !a.contains(f64::NAN, 1.0));
        assert!(h.contains(15.0, -2.0) && !b.contains(15.0, -2.0));
    }

    #[test]
    fn rect_iou_has_no_plus_one() {
        let a = Rect {
            x1: 0.0,
            y1: 0.0,
            x2: 10.0,
            y2: 10.0,
        };
        let b = Rect {
            x1: 5.0,
            y1: 0.0,
            x2: 15.0,
            y2: 10.0,
        };
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-12);
    }

    #[test]
    fn corners_and_footprint() {
        let a = bx(1.0, 10.0, 4.0, 2.0, PI / 2.0);
        let fp = a.footprint();
        assert!(signed_area(&fp) > 0.0);
        assert!((signed_area(&fp) - 8.0).abs() < 1e-9);
        // Turned 90°: length runs along z.
        let zs: Vec<f64> = fp.iter().map(|p| p.y).collect();
        let span = zs.iter().cloned().fold(f64::MIN, f64::max)
            - zs.iter().cloned().fold(f64::MAX, f64::min);
        assert!((span - 4.0).abs() < 1e-9);
        assert!(a.contains(&Point3::new(1.0, 0.5, 11.5)));
        assert!(!a.contains(&Point3::new(2.5, 0.5, 10.0)));
    }

    #[test]
    fn projection_handles_points_behind_camera() {
        let p = Matrix3x4::new(
            700.0, 0.0, 600.0, 0.0, 0.0, 700.0, 180.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        );
        // A car beside the ego car, straddling the image plane: half behind the camera.
        let b = bx(3.0, 0.5, 4.5, 1.8, PI / 2.0);
        let r = project_box(&p, &b, ImageSize::KITTI).expect("visible part");
        assert!(r.x2 <= 1242.0 && r.x1 >= 0.0 && r.y1 >= 0.0 && r.y2 <= 375.0);
        assert!(project_box_unclipped(&p, &b).is_none());
        // Entirely behind: nothing.
        let behind = bx(0.0, -10.0, 4.0, 1.8, 0.0);
        assert!(project_box(&p, &behind, ImageSize::KITTI).is_none());
    }
}
