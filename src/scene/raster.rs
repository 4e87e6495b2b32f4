//! Software rendering of the demo scene: a z-buffered camera rasteriser (colours and
//! instance ids) and a lidar "range-image rasteriser" that finds, per beam and azimuth
//! step, the nearest triangle by exact ray–triangle intersection.

use nalgebra::{Matrix3x4, Point3, Vector3};

/// One triangle in the sensor's frame, with what it belongs to.
#[derive(Debug, Clone, Copy)]
pub struct Tri {
    /// Corners.
    pub v: [Point3<f64>; 3],
    /// Instance id (0 = none, else track id + 1).
    pub instance: u16,
    /// Flat-shaded colour.
    pub rgb: [u8; 3],
    /// Lidar reflectance.
    pub reflectance: f32,
}

/// A camera frame being drawn.
pub struct CameraTarget {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB, row-major.
    pub rgb: Vec<[u8; 3]>,
    /// Depth per pixel (camera z), infinity where nothing is drawn.
    pub depth: Vec<f64>,
    /// Instance id per pixel.
    pub instance: Vec<u16>,
    /// Per instance: pixels any of its triangles cover, whatever is in front (for the
    /// occlusion level).
    pub covered: Vec<u32>,
    stamp: Vec<u32>,
}

impl CameraTarget {
    /// A target of `width × height` with room for instance ids below `instances`.
    pub fn new(width: usize, height: usize, instances: usize) -> Self {
        Self {
            width,
            height,
            rgb: vec![[0, 0, 0]; width * height],
            depth: vec![f64::INFINITY; width * height],
            instance: vec![0; width * height],
            covered: vec![0; instances],
            stamp: vec![u32::MAX; width * height],
        }
    }

    /// Draws triangles given in the camera frame (x right, y down, z forward), projected
    /// with `p`; each instance's triangles must come together (coverage is per instance).
    pub fn draw(&mut self, p: &Matrix3x4<f64>, tris: &[Tri]) {
        const NEAR: f64 = 0.2;
        for t in tris {
            // Clip against the near plane (z ≥ NEAR): up to 4 vertices.
            let mut poly: Vec<Point3<f64>> = Vec::with_capacity(4);
            for i in 0..3 {
                let (a, b) = (t.v[i], t.v[(i + 1) % 3]);
                if a.z >= NEAR {
                    poly.push(a);
                }
                if (a.z >= NEAR) != (b.z >= NEAR) {
                    let s = (NEAR - a.z) / (b.z - a.z);
                    poly.push(a + (b - a) * s);
                }
            }
            if poly.len() < 3 {
                continue;
            }
            let proj: Vec<(f64, f64, f64)> = poly
                .iter()
                .map(|q| {
                    let h = p * q.to_homogeneous();
                    (h.x / h.z, h.y / h.z, h.z)
                })
                .collect();
            for k in 1..proj.len() - 1 {
                self.fill(proj[0], proj[k], proj[k + 1], t);
            }
        }
    }

    fn fill(&mut self, a: (f64, f64, f64), b: (f64, f64, f64), c: (f64, f64, f64), t: &Tri) {
        let area = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        if area.abs() < 1e-12 {
            return;
        }
        let x0 = a.0.min(b.0).min(c.0).floor().max(0.0) as i64;
        let x1 = a.0.max(b.0).max(c.0).ceil().min(self.width as f64 - 1.0) as i64;
        let y0 = a.1.min(b.1).min(c.1).floor().max(0.0) as i64;
        let y1 = a.1.max(b.1).max(c.1).ceil().min(self.height as f64 - 1.0) as i64;
        if x0 > x1 || y0 > y1 {
            return;
        }
        let (ia, ib, ic) = (1.0 / a.2, 1.0 / b.2, 1.0 / c.2);
        let inst = t.instance as usize;
        for y in y0..=y1 {
            let py = y as f64 + 0.5;
            for x in x0..=x1 {
                let px = x as f64 + 0.5;
                let w0 = ((b.0 - px) * (c.1 - py) - (b.1 - py) * (c.0 - px)) / area;
                let w1 = ((c.0 - px) * (a.1 - py) - (c.1 - py) * (a.0 - px)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let depth = 1.0 / (w0 * ia + w1 * ib + w2 * ic);
                let k = y as usize * self.width + x as usize;
                if inst > 0 && inst < self.covered.len() && self.stamp[k] != inst as u32 {
                    self.stamp[k] = inst as u32;
                    self.covered[inst] += 1;
                }
                if depth < self.depth[k] {
                    self.depth[k] = depth;
                    self.rgb[k] = t.rgb;
                    self.instance[k] = t.instance;
                }
            }
        }
    }

    /// Visible pixels per instance.
    pub fn visible(&self) -> Vec<u32> {
        let mut v = vec![0u32; self.covered.len()];
        for &i in &self.instance {
            if (i as usize) < v.len() {
                v[i as usize] += 1;
            }
        }
        v
    }
}

/// A lidar with `beams` elevation angles and `steps` azimuth steps over 360°.
pub struct LidarTarget {
    /// Elevation of each beam, radians (top first).
    pub elevations: Vec<f64>,
    /// Azimuth steps.
    pub steps: usize,
    /// Nearest range per (beam, step), infinity for none.
    pub range: Vec<f64>,
    /// Reflectance of what was hit.
    pub reflectance: Vec<f32>,
    /// Instance of what was hit.
    pub instance: Vec<u16>,
}

impl LidarTarget {
    /// An HDL-64E-like scanner: beams evenly from `top` to `bottom` degrees.
    pub fn new(beams: usize, top_deg: f64, bottom_deg: f64, steps: usize) -> Self {
        let elevations = (0..beams)
            .map(|b| {
                (top_deg + (bottom_deg - top_deg) * b as f64 / (beams - 1) as f64).to_radians()
            })
            .collect();
        let n = beams * steps;
        Self {
            elevations,
            steps,
            range: vec![f64::INFINITY; n],
            reflectance: vec![0.0; n],
            instance: vec![0; n],
        }
    }

    /// Unit direction of (beam, step) in the sensor frame (x forward, y left, z up).
    pub fn dir(&self, beam: usize, step: usize) -> Vector3<f64> {
        let az = -std::f64::consts::PI
            + (step as f64 + 0.5) * 2.0 * std::f64::consts::PI / self.steps as f64;
        let el = self.elevations[beam];
        Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
    }

    /// Casts every ray of the triangles' (azimuth, elevation) extent against them.
    pub fn draw(&mut self, tris: &[Tri]) {
        let tau = 2.0 * std::f64::consts::PI;
        let step_w = tau / self.steps as f64;
        let el_top = self.elevations[0];
        let el_step = (self.elevations[self.elevations.len() - 1] - el_top)
            / (self.elevations.len() - 1) as f64;
        for t in tris {
            let mut az = [0.0; 3];
            let mut el = [0.0; 3];
            for i in 0..3 {
                let v = t.v[i].coords;
                az[i] = v.y.atan2(v.x);
                el[i] = v.z.atan2((v.x * v.x + v.y * v.y).sqrt());
            }
            // Unwrap across the ±π seam.
            let (amin, amax) = (
                az.iter().copied().fold(f64::INFINITY, f64::min),
                az.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            );
            if amax - amin > std::f64::consts::PI {
                for a in &mut az {
                    if *a < 0.0 {
                        *a += tau;
                    }
                }
            }
            let amin = az.iter().copied().fold(f64::INFINITY, f64::min);
            let amax = az.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let emin = el.iter().copied().fold(f64::INFINITY, f64::min);
            let emax = el.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let s0 = ((amin + std::f64::consts::PI) / step_w - 0.5).floor() as i64;
            let s1 = ((amax + std::f64::consts::PI) / step_w - 0.5).ceil() as i64;
            // beams: el = el_top + b·el_step (el_step < 0)
            let b0 = ((emax - el_top) / el_step).floor().max(0.0) as i64;
            let b1 =
                (((emin - el_top) / el_step).ceil() as i64).min(self.elevations.len() as i64 - 1);
            if b0 > b1 || s1 - s0 > self.steps as i64 / 2 {
                continue;
            }
            for b in b0..=b1 {
                for s in s0..=s1 {
                    let step = s.rem_euclid(self.steps as i64) as usize;
                    let d = self.dir(b as usize, step);
                    if let Some(r) = ray_triangle(&d, &t.v) {
                        let k = b as usize * self.steps + step;
                        if r < self.range[k] {
                            self.range[k] = r;
                            self.reflectance[k] = t.reflectance;
                            self.instance[k] = t.instance;
                        }
                    }
                }
            }
        }
    }
}

/// Möller–Trumbore from the origin along `d`; the distance when it hits.
pub fn ray_triangle(d: &Vector3<f64>, v: &[Point3<f64>; 3]) -> Option<f64> {
    let e1 = v[1] - v[0];
    let e2 = v[2] - v[0];
    let p = d.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = -v[0].coords;
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let w = d.dot(&q) * inv;
    if w < 0.0 || u + w > 1.0 {
        return None;
    }
    let t = e2.dot(&q) * inv;
    (t > 1e-6).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_a_triangle_in_front() {
        let v = [
            Point3::new(5.0, -1.0, -1.0),
            Point3::new(5.0, 1.0, -1.0),
            Point3::new(5.0, 0.0, 1.0),
        ];
        assert!((ray_triangle(&Vector3::x(), &v).unwrap() - 5.0).abs() < 1e-12);
        assert!(ray_triangle(&-Vector3::x(), &v).is_none());
    }

    #[test]
    fn lidar_sees_a_wall_across_the_seam() {
        // A wall behind the sensor (x = −5) spanning the ±π azimuth seam.
        let w = |y: f64, z: f64| Point3::new(-5.0, y, z);
        let tris = [
            Tri {
                v: [w(-2.0, -1.0), w(2.0, -1.0), w(2.0, 1.0)],
                instance: 1,
                rgb: [0; 3],
                reflectance: 0.5,
            },
            Tri {
                v: [w(-2.0, -1.0), w(2.0, 1.0), w(-2.0, 1.0)],
                instance: 1,
                rgb: [0; 3],
                reflectance: 0.5,
            },
        ];
        let mut l = LidarTarget::new(64, 2.0, -24.9, 2000);
        l.draw(&tris);
        let hits: Vec<f64> = l.range.iter().copied().filter(|r| r.is_finite()).collect();
        assert!(hits.len() > 100);
        assert!(hits.iter().all(|&r| (5.0 - 1e-9..6.0).contains(&r)));
    }
}
