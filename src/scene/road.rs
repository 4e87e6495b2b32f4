//! The demo world's road network: a main road with two lanes each way that runs straight,
//! bends left and runs straight again, a crossing road, parking strips, sidewalks; and
//! paths (polylines with arc length) that cars follow.

use nalgebra::{Point2, Vector2};

/// Lane width, metres.
pub const LANE: f64 = 3.5;
/// Half the carriageway (two lanes each way).
pub const HALF_ROAD: f64 = 2.0 * LANE;
/// Outer edge of the parking strips.
pub const PARKING_OUTER: f64 = HALF_ROAD + 2.2;
/// Outer edge of the sidewalks.
pub const SIDEWALK_OUTER: f64 = PARKING_OUTER + 3.0;
/// Centre of the parking strips (lateral offset).
pub const PARKING_CENTRE: f64 = HALF_ROAD + 1.1;

/// What the ground is made of at a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    /// Road surface.
    Asphalt,
    /// A painted line.
    Marking,
    /// A parking strip.
    Parking,
    /// A sidewalk.
    Sidewalk,
    /// Grass and soil.
    Grass,
}

/// A polyline with cumulative arc length: where cars drive.
#[derive(Debug, Clone)]
pub struct Path {
    pts: Vec<Point2<f64>>,
    cum: Vec<f64>,
}

impl Path {
    /// A path through `pts` (at least two).
    pub fn new(pts: Vec<Point2<f64>>) -> Self {
        let mut cum = vec![0.0];
        for w in pts.windows(2) {
            let last = cum.last().copied().unwrap_or(0.0);
            cum.push(last + (w[1] - w[0]).norm());
        }
        Self { pts, cum }
    }

    /// Total length.
    pub fn length(&self) -> f64 {
        self.cum.last().copied().unwrap_or(0.0)
    }

    /// Position and heading (radians, 0 = +x, counter-clockwise) at arc length `q`
    /// (clamped to the path; extrapolated linearly past its ends).
    pub fn at(&self, q: f64) -> (Point2<f64>, f64) {
        let n = self.pts.len();
        let k = self.cum.partition_point(|&c| c <= q).clamp(1, n - 1);
        let (a, b) = (self.pts[k - 1], self.pts[k]);
        let seg = (self.cum[k] - self.cum[k - 1]).max(1e-9);
        let t = (q - self.cum[k - 1]) / seg;
        let d = b - a;
        (a + d * t, d.y.atan2(d.x))
    }

    /// The path reversed.
    pub fn reversed(&self) -> Self {
        Self::new(self.pts.iter().rev().copied().collect())
    }

    /// A quadratic Bézier from `a` via control `c` to `b`, then straight on to `b + ext`.
    pub fn bezier(
        a: Point2<f64>,
        c: Point2<f64>,
        b: Point2<f64>,
        lead: Vector2<f64>,
        ext: Vector2<f64>,
    ) -> Self {
        let mut pts = vec![a - lead];
        for i in 0..=40 {
            let t = i as f64 / 40.0;
            let p =
                a.coords * (1.0 - t).powi(2) + c.coords * 2.0 * t * (1.0 - t) + b.coords * t * t;
            pts.push(Point2::from(p));
        }
        pts.push(b + ext);
        Self::new(pts)
    }
}

/// The road network.
#[derive(Debug, Clone)]
pub struct Road {
    /// Length of the first straight.
    pub straight1: f64,
    /// Radius of the left bend.
    pub radius: f64,
    /// Angle of the bend, radians.
    pub bend: f64,
    /// Length of the second straight.
    pub straight2: f64,
    /// Arc length (on the first straight) of the crossing road's centre.
    pub crossing_s: f64,
}

impl Default for Road {
    fn default() -> Self {
        Self {
            straight1: 140.0,
            radius: 90.0,
            bend: 50f64.to_radians(),
            straight2: 200.0,
            crossing_s: 75.0,
        }
    }
}

impl Road {
    /// Total centreline length (starting 30 m behind the origin).
    pub fn length(&self) -> f64 {
        30.0 + self.straight1 + self.radius * self.bend + self.straight2
    }

    /// Centreline point and heading at arc length `s` (s = 0 at x = −30).
    pub fn centre(&self, s: f64) -> (Point2<f64>, f64) {
        let s = s - 30.0;
        if s <= self.straight1 {
            return (Point2::new(s, 0.0), 0.0);
        }
        let arc = self.radius * self.bend;
        if s <= self.straight1 + arc {
            let phi = (s - self.straight1) / self.radius;
            let c = Point2::new(self.straight1, self.radius);
            return (c + Vector2::new(phi.sin(), -phi.cos()) * self.radius, phi);
        }
        let end = Point2::new(self.straight1, self.radius)
            + Vector2::new(self.bend.sin(), -self.bend.cos()) * self.radius;
        let d = s - self.straight1 - arc;
        (
            end + Vector2::new(self.bend.cos(), self.bend.sin()) * d,
            self.bend,
        )
    }

    /// (arc length, signed lateral offset, left positive) of a point w.r.t. the centreline.
    pub fn frenet(&self, p: Point2<f64>) -> (f64, f64) {
        let mut best = (0.0, f64::INFINITY);
        // First straight (x from −30 to straight1, y = 0).
        let x = p.x.clamp(-30.0, self.straight1);
        let d1 = ((p.x - x).powi(2) + p.y.powi(2)).sqrt();
        if d1 < best.1.abs() {
            best = (
                x + 30.0,
                if p.x - x == 0.0 {
                    p.y
                } else {
                    d1 * p.y.signum()
                },
            );
        }
        // Bend: centre (straight1, radius).
        let c = Point2::new(self.straight1, self.radius);
        let v = p - c;
        let phi = v.x.atan2(-v.y).clamp(0.0, self.bend);
        let on = c + Vector2::new(phi.sin(), -phi.cos()) * self.radius;
        let d2 = (p - on).norm();
        if d2 < best.1.abs() {
            let inside = v.norm() < self.radius;
            best = (
                30.0 + self.straight1 + phi * self.radius,
                if inside { d2 } else { -d2 },
            );
        }
        // Second straight.
        let (start, h) = self.centre(30.0 + self.straight1 + self.radius * self.bend);
        let dir = Vector2::new(h.cos(), h.sin());
        let along = (p - start).dot(&dir).max(0.0);
        let foot = start + dir * along;
        let d3 = (p - foot).norm();
        if d3 < best.1.abs() {
            let left = dir.perp(&(p - foot)) >= 0.0;
            best = (
                30.0 + self.straight1 + self.radius * self.bend + along,
                if left { d3 } else { -d3 },
            );
        }
        best
    }

    /// The crossing road's centre x (it runs north–south).
    pub fn crossing_x(&self) -> f64 {
        self.crossing_s - 30.0
    }

    /// The ground's material at a point.
    pub fn surface(&self, p: Point2<f64>) -> Surface {
        let (s, d) = self.frenet(p);
        let dx = p.x - self.crossing_x();
        let in_cross = dx.abs() < HALF_ROAD && p.y.abs() < 250.0;
        let ad = d.abs();
        if in_cross && ad < SIDEWALK_OUTER {
            // The junction box: plain asphalt with stop lines.
            if ad > HALF_ROAD + 0.5 && ad < HALF_ROAD + 0.9 && dx.abs() < HALF_ROAD - 0.3 {
                return Surface::Marking;
            }
            return Surface::Asphalt;
        }
        if in_cross {
            let m = dx.abs();
            if m < 0.12
                || ((m - LANE).abs() < 0.08 && (p.y.rem_euclid(9.0)) < 3.0)
                || (m - HALF_ROAD + 0.15).abs() < 0.1
            {
                return Surface::Marking;
            }
            return Surface::Asphalt;
        }
        if dx.abs() < SIDEWALK_OUTER && ad > HALF_ROAD && p.y.abs() > HALF_ROAD {
            return Surface::Sidewalk;
        }
        if ad < HALF_ROAD {
            let centre = ad < 0.12;
            let lane = (ad - LANE).abs() < 0.08 && s.rem_euclid(9.0) < 3.0;
            let edge = (ad - HALF_ROAD + 0.15).abs() < 0.1;
            return if centre || lane || edge {
                Surface::Marking
            } else {
                Surface::Asphalt
            };
        }
        if ad < PARKING_OUTER {
            return Surface::Parking;
        }
        if ad < SIDEWALK_OUTER {
            return Surface::Sidewalk;
        }
        Surface::Grass
    }

    /// A lane of the main road as a path: `d` is the lateral offset (negative = right of
    /// the centreline, the eastbound side); lanes with positive `d` run the other way.
    pub fn lane(&self, d: f64) -> Path {
        let n = (self.length() / 0.5) as usize;
        let pts: Vec<Point2<f64>> = (0..=n)
            .map(|i| {
                let (c, h) = self.centre(i as f64 * 0.5);
                c + Vector2::new(-h.sin(), h.cos()) * d
            })
            .collect();
        let p = Path::new(pts);
        if d > 0.0 { p.reversed() } else { p }
    }

    /// Arc length along a main-road lane path of a centreline arc length.
    pub fn lane_q(&self, lane: &Path, d: f64, s: f64) -> f64 {
        let _ = lane;
        if d > 0.0 { self.length() - s } else { s }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frenet_inverts_the_centreline() {
        let r = Road::default();
        for s in [5.0, 100.0, 190.0, 230.0, 350.0] {
            let (c, h) = r.centre(s);
            for d in [-5.25, 0.0, 8.1] {
                let p = c + Vector2::new(-h.sin(), h.cos()) * d;
                let (s2, d2) = r.frenet(p);
                assert!(
                    (s2 - s).abs() < 1e-6 && (d2 - d).abs() < 1e-6,
                    "s {s} d {d}: {s2} {d2}"
                );
            }
        }
        assert_eq!(r.surface(Point2::new(10.0, -8.1)), Surface::Parking);
        assert_eq!(r.surface(Point2::new(10.0, -1.75)), Surface::Asphalt);
        assert_eq!(r.surface(Point2::new(10.0, -30.0)), Surface::Grass);
    }

    #[test]
    fn paths_interpolate() {
        let p = Path::new(vec![
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 0.0),
            Point2::new(10.0, 10.0),
        ]);
        assert_eq!(p.length(), 20.0);
        let (q, h) = p.at(15.0);
        assert!(
            (q - Point2::new(10.0, 5.0)).norm() < 1e-12
                && (h - std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
    }
}
