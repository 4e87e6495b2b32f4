//! The PCA car shape space: a template mesh of fixed topology, car models made from it by
//! parameters, PCA over their vertices, and `D_PCA(code)` (the paper's shape decoder).
//!
//! Object frame: x forward, y left, z up, origin at the bottom centre (ground contact).
//! A code is in units of standard deviations: `D_PCA(s) = mean + Σ_k s_k σ_k e_k` where
//! `e_k` are the unit principal directions and `σ_k` the models' standard deviation along
//! them.

use crate::error::{Error, Result};
use nalgebra::{DMatrix, Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Stations along the car (front to rear).
pub const STATIONS: usize = 36;
/// Points around each station's cross-section.
pub const RING: usize = 40;
/// Vertices of the template: the rings plus a front and a rear cap centre.
pub const VERTICES: usize = STATIONS * RING + 2;

/// The parameters a car model is made from (metres and fractions of the length).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CarParams {
    /// Overall length.
    pub length: f64,
    /// Overall width.
    pub width: f64,
    /// Roof height.
    pub height: f64,
    /// Hood length as a fraction of the length.
    pub hood: f64,
    /// Roof length as a fraction of the length.
    pub roof: f64,
    /// Windshield run (horizontal) as a fraction of the length.
    pub windshield: f64,
    /// Rear window run as a fraction of the length (0 for a vertical tailgate).
    pub rear_window: f64,
    /// Hood (belt) height as a fraction of the roof height.
    pub belt: f64,
    /// Trunk deck height as a fraction of the roof height (1 for a van or wagon roof).
    pub deck: f64,
    /// Nose height as a fraction of the roof height.
    pub nose: f64,
    /// Ground clearance.
    pub clearance: f64,
    /// Wheel radius.
    pub wheel: f64,
    /// Greenhouse narrowing at the roof (tumblehome), fraction of the width.
    pub tumblehome: f64,
}

/// The built-in models (at least 12 body styles).
pub fn builtin_models() -> Vec<(&'static str, CarParams)> {
    let p = |length,
             width,
             height,
             hood,
             roof,
             windshield,
             rear_window,
             belt,
             deck,
             nose,
             clearance,
             wheel,
             tumblehome| CarParams {
        length,
        width,
        height,
        hood,
        roof,
        windshield,
        rear_window,
        belt,
        deck,
        nose,
        clearance,
        wheel,
        tumblehome,
    };
    vec![
        (
            "sedan",
            p(
                4.70, 1.82, 1.45, 0.26, 0.28, 0.14, 0.12, 0.62, 0.70, 0.45, 0.14, 0.32, 0.18,
            ),
        ),
        (
            "hatchback",
            p(
                4.25, 1.78, 1.48, 0.22, 0.36, 0.15, 0.06, 0.63, 0.95, 0.46, 0.14, 0.31, 0.16,
            ),
        ),
        (
            "wagon",
            p(
                4.80, 1.82, 1.50, 0.24, 0.48, 0.14, 0.03, 0.62, 0.97, 0.45, 0.15, 0.32, 0.15,
            ),
        ),
        (
            "suv",
            p(
                4.75, 1.93, 1.78, 0.22, 0.48, 0.12, 0.04, 0.62, 0.97, 0.55, 0.21, 0.38, 0.12,
            ),
        ),
        (
            "van",
            p(
                5.00, 1.95, 1.95, 0.12, 0.68, 0.10, 0.02, 0.52, 0.99, 0.45, 0.17, 0.33, 0.06,
            ),
        ),
        (
            "pickup",
            p(
                5.30, 1.95, 1.82, 0.24, 0.20, 0.10, 0.02, 0.58, 0.58, 0.55, 0.23, 0.40, 0.10,
            ),
        ),
        (
            "compact",
            p(
                3.70, 1.68, 1.50, 0.18, 0.36, 0.16, 0.08, 0.62, 0.90, 0.47, 0.14, 0.29, 0.17,
            ),
        ),
        (
            "coupe",
            p(
                4.50, 1.85, 1.32, 0.30, 0.18, 0.18, 0.22, 0.64, 0.72, 0.42, 0.12, 0.33, 0.20,
            ),
        ),
        (
            "sports",
            p(
                4.40, 1.90, 1.22, 0.33, 0.14, 0.20, 0.22, 0.66, 0.75, 0.38, 0.11, 0.34, 0.22,
            ),
        ),
        (
            "crossover",
            p(
                4.45, 1.84, 1.62, 0.22, 0.40, 0.14, 0.08, 0.61, 0.92, 0.52, 0.18, 0.35, 0.14,
            ),
        ),
        (
            "limousine",
            p(
                5.20, 1.90, 1.47, 0.25, 0.34, 0.13, 0.12, 0.62, 0.70, 0.46, 0.14, 0.34, 0.17,
            ),
        ),
        (
            "microcar",
            p(
                2.70, 1.56, 1.55, 0.10, 0.50, 0.20, 0.04, 0.55, 0.92, 0.48, 0.14, 0.26, 0.14,
            ),
        ),
        (
            "mpv",
            p(
                4.60, 1.83, 1.68, 0.17, 0.52, 0.16, 0.04, 0.58, 0.97, 0.48, 0.16, 0.32, 0.10,
            ),
        ),
        (
            "fastback",
            p(
                4.65, 1.86, 1.40, 0.27, 0.22, 0.15, 0.24, 0.63, 0.78, 0.43, 0.13, 0.33, 0.19,
            ),
        ),
    ]
}

/// The template's triangles (fixed topology, counter-clockwise seen from outside).
pub fn template_triangles() -> Vec<[u32; 3]> {
    let v = |s: usize, j: usize| (s * RING + (j % RING)) as u32;
    let mut t = Vec::with_capacity((STATIONS - 1) * RING * 2 + 2 * RING);
    for s in 0..STATIONS - 1 {
        for j in 0..RING {
            t.push([v(s, j), v(s + 1, j), v(s + 1, j + 1)]);
            t.push([v(s, j), v(s + 1, j + 1), v(s, j + 1)]);
        }
    }
    let (front, rear) = ((STATIONS * RING) as u32, (STATIONS * RING + 1) as u32);
    for j in 0..RING {
        t.push([front, v(0, j), v(0, j + 1)]);
        t.push([rear, v(STATIONS - 1, j + 1), v(STATIONS - 1, j)]);
    }
    t
}

fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t.clamp(0.0, 1.0)
}

/// Top (roof line) height at `u` ∈ [0, 1] from the front bumper to the rear.
fn top_profile(p: &CarParams, u: f64) -> f64 {
    let h = p.height;
    let hood_end = p.hood;
    let ws_end = hood_end + p.windshield;
    let roof_end = (ws_end + p.roof).min(0.99);
    let rw_end = (roof_end + p.rear_window).min(0.995);
    let (nose, belt, deck) = (p.nose * h, p.belt * h, p.deck * h);
    if u < 0.04 {
        lerp(nose, belt * 0.97, u / 0.04)
    } else if u < hood_end {
        lerp(belt * 0.97, belt, (u - 0.04) / (hood_end - 0.04).max(1e-6))
    } else if u < ws_end {
        lerp(belt, h, (u - hood_end) / p.windshield.max(1e-6))
    } else if u < roof_end {
        h
    } else if u < rw_end {
        lerp(h, deck, (u - roof_end) / (rw_end - roof_end).max(1e-6))
    } else {
        lerp(deck, deck * 0.92, (u - rw_end) / (1.0 - rw_end).max(1e-6))
    }
}

/// Builds a model's vertices on the template.
pub fn build_model(p: &CarParams) -> Vec<Point3<f64>> {
    let mut out = Vec::with_capacity(VERTICES);
    let axle_f = p.length / 2.0 - (0.16 * p.length).max(p.wheel * 1.9);
    let axle_r = -p.length / 2.0 + (0.17 * p.length).max(p.wheel * 2.0);
    for s in 0..STATIONS {
        let u = s as f64 / (STATIONS - 1) as f64;
        let x = p.length / 2.0 - u * p.length;
        // Plan view: rounded front and rear corners.
        let end = (u.min(1.0 - u) / 0.08).min(1.0);
        let half_w = p.width / 2.0 * (0.82 + 0.18 * (1.0 - (1.0 - end).powi(2)));
        let top = top_profile(p, u);
        // Bottom: the clearance, rising towards the bumpers.
        let bumper = (1.0 - end) * 0.12;
        let bottom = (p.clearance + bumper).min(top * 0.6);
        // Wheels: within a wheel radius of an axle the outer lower corners reach down to
        // the wheel's outline (the ground under the axle).
        let wheel_bottom = [axle_f, axle_r]
            .iter()
            .map(|&a| (x - a).abs())
            .filter(|&dx| dx < p.wheel)
            .map(|dx| p.wheel - (p.wheel * p.wheel - dx * dx).sqrt())
            .fold(f64::INFINITY, f64::min);
        let belt = (p.belt * p.height).min(top);
        let (zm, hz) = ((top + bottom) / 2.0, (top - bottom) / 2.0);
        for j in 0..RING {
            let th = 2.0 * std::f64::consts::PI * j as f64 / RING as f64;
            let (c, sn) = (th.cos(), th.sin());
            // Superellipse of exponent 4: a rounded box section.
            let mut y = half_w * c.signum() * c.abs().sqrt();
            let mut z = zm + hz * sn.signum() * sn.abs().sqrt();
            if z > belt && top > belt + 0.05 {
                y *= 1.0 - p.tumblehome * (z - belt) / (top - belt);
            }
            if sn < 0.0 && c.abs() > 0.6 && wheel_bottom.is_finite() {
                z = z.min(wheel_bottom.max(0.0));
            }
            out.push(Point3::new(x, y, z.max(0.0)));
        }
    }
    let centre = |s: usize| {
        let ring = &out[s * RING..(s + 1) * RING];
        let c: Vector3<f64> = ring.iter().map(|q| q.coords).sum::<Vector3<f64>>() / RING as f64;
        Point3::from(c)
    };
    let (f, r) = (centre(0), centre(STATIONS - 1));
    out.push(f);
    out.push(r);
    out
}

/// The stored PCA shape space (`assets/shape_space.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeSpace {
    /// Always `"time-to-label/shape-space"`.
    pub schema: String,
    /// Schema version (1).
    pub version: u32,
    /// Number of template vertices.
    pub vertices: usize,
    /// Template triangles (vertex indices).
    pub triangles: Vec<[u32; 3]>,
    /// Mean shape, `3·vertices` numbers (x y z per vertex), object frame, metres.
    pub mean: Vec<f64>,
    /// Unit principal directions, `k` rows of `3·vertices`.
    pub components: Vec<Vec<f64>>,
    /// Standard deviation of the models along each direction, metres.
    pub stddev: Vec<f64>,
    /// Fraction of the total variance each component explains.
    pub explained_variance: Vec<f64>,
    /// The models the space was built from, with their codes.
    pub models: Vec<ShapeModel>,
}

/// One model of the space.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeModel {
    /// Body style.
    pub name: String,
    /// Its code in the space.
    pub code: Vec<f64>,
}

/// The schema name in the JSON.
pub const SCHEMA: &str = "time-to-label/shape-space";
/// The schema version this build writes and reads.
pub const SCHEMA_VERSION: u32 = 1;

/// A triangle mesh in the object frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// Vertices.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Axis-aligned extent: (min, max).
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for v in &self.vertices {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        (lo, hi)
    }

    /// Length, width, height of the extent.
    pub fn size(&self) -> Vector3<f64> {
        let (lo, hi) = self.bounds();
        hi - lo
    }

    /// `n` points sampled uniformly on the surface (area-weighted), with outward normals.
    pub fn sample_surface(&self, n: usize, rng: &mut impl Rng) -> Vec<(Point3<f64>, Vector3<f64>)> {
        let tri = |t: &[u32; 3]| {
            let [a, b, c] = t.map(|i| self.vertices[i as usize]);
            (a, b, c)
        };
        let areas: Vec<f64> = self
            .triangles
            .iter()
            .map(|t| {
                let (a, b, c) = tri(t);
                (b - a).cross(&(c - a)).norm() / 2.0
            })
            .collect();
        let total: f64 = areas.iter().sum();
        let mut cdf = Vec::with_capacity(areas.len());
        let mut acc = 0.0;
        for a in &areas {
            acc += a / total.max(1e-12);
            cdf.push(acc);
        }
        (0..n)
            .map(|_| {
                let r: f64 = rng.random();
                let k = cdf
                    .partition_point(|&c| c < r)
                    .min(self.triangles.len() - 1);
                let (a, b, c) = tri(&self.triangles[k]);
                let (mut u, mut v): (f64, f64) = (rng.random(), rng.random());
                if u + v > 1.0 {
                    u = 1.0 - u;
                    v = 1.0 - v;
                }
                let p = a + (b - a) * u + (c - a) * v;
                let nrm = (b - a)
                    .cross(&(c - a))
                    .try_normalize(1e-12)
                    .unwrap_or_else(Vector3::z);
                (p, nrm)
            })
            .collect()
    }
}

fn flatten(v: &[Point3<f64>]) -> Vec<f64> {
    v.iter().flat_map(|p| [p.x, p.y, p.z]).collect()
}

impl ShapeSpace {
    /// Builds the space from the built-in models with `k` components.
    pub fn build(k: usize) -> Result<Self> {
        let models = builtin_models();
        Self::build_from(
            &models
                .iter()
                .map(|(n, p)| (n.to_string(), build_model(p)))
                .collect::<Vec<_>>(),
            k,
        )
    }

    /// Builds a space from any models on the template topology (PCA by SVD).
    pub fn build_from(models: &[(String, Vec<Point3<f64>>)], k: usize) -> Result<Self> {
        let m = models.len();
        if m < 2 {
            return Err(Error::Usage("a shape space needs at least 2 models".into()));
        }
        if let Some((name, _)) = models.iter().find(|(_, v)| v.len() != VERTICES) {
            return Err(Error::Usage(format!(
                "model {name} does not have the template's {VERTICES} vertices"
            )));
        }
        let dim = 3 * VERTICES;
        let rows: Vec<Vec<f64>> = models.iter().map(|(_, v)| flatten(v)).collect();
        let mean: Vec<f64> = (0..dim)
            .map(|c| rows.iter().map(|r| r[c]).sum::<f64>() / m as f64)
            .collect();
        let x = DMatrix::from_fn(m, dim, |i, j| rows[i][j] - mean[j]);
        let svd = x.svd(false, true);
        let v_t = svd.v_t.ok_or_else(|| {
            Error::Internal("the SVD of the shape models did not converge".into())
        })?;
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        let total: f64 = svd.singular_values.iter().map(|s| s * s).sum();
        let k = k.min(m - 1);
        let mut components = Vec::new();
        let mut stddev = Vec::new();
        let mut explained = Vec::new();
        for &i in order.iter().take(k) {
            let s = svd.singular_values[i];
            components.push(v_t.row(i).iter().copied().collect::<Vec<f64>>());
            stddev.push(s / ((m - 1) as f64).sqrt());
            explained.push(s * s / total);
        }
        let mut space = Self {
            schema: SCHEMA.into(),
            version: SCHEMA_VERSION,
            vertices: VERTICES,
            triangles: template_triangles(),
            mean,
            components,
            stddev,
            explained_variance: explained,
            models: Vec::new(),
        };
        space.models = models
            .iter()
            .map(|(n, v)| ShapeModel {
                name: n.clone(),
                code: space.encode(v),
            })
            .collect();
        Ok(space)
    }

    /// Number of components (the code length).
    pub fn k(&self) -> usize {
        self.components.len()
    }

    /// `D_PCA(code)`: the mean plus the components weighted by the code (missing entries
    /// are 0, extra entries ignored).
    pub fn decode(&self, code: &[f64]) -> Mesh {
        let mut flat = self.mean.clone();
        for ((c, comp), sd) in code.iter().zip(&self.components).zip(&self.stddev) {
            for (f, e) in flat.iter_mut().zip(comp) {
                *f += c * sd * e;
            }
        }
        Mesh {
            vertices: flat
                .chunks_exact(3)
                .map(|p| Point3::new(p[0], p[1], p[2]))
                .collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// The code of a mesh on the template (least squares: projection on the components).
    pub fn encode(&self, vertices: &[Point3<f64>]) -> Vec<f64> {
        let flat = flatten(vertices);
        self.components
            .iter()
            .zip(&self.stddev)
            .map(|(comp, sd)| {
                comp.iter()
                    .zip(&flat)
                    .zip(&self.mean)
                    .map(|((e, x), m)| e * (x - m))
                    .sum::<f64>()
                    / sd.max(1e-12)
            })
            .collect()
    }

    /// The mean shape scaled to a box of size (l, w, h) (for detections without a code).
    pub fn mean_scaled(&self, l: f64, w: f64, h: f64) -> Mesh {
        let mut mesh = self.decode(&[]);
        let size = mesh.size();
        for v in &mut mesh.vertices {
            v.x *= l / size.x;
            v.y *= w / size.y;
            v.z *= h / size.z;
        }
        mesh
    }

    /// Checks the schema, version and sizes.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad = |what: String| Err(Error::dataset(path, what));
        if self.schema != SCHEMA {
            return bad(format!("schema is {:?}, expected {SCHEMA:?}", self.schema));
        }
        if self.version > SCHEMA_VERSION {
            return bad(format!(
                "shape space version {} is newer than this build reads ({SCHEMA_VERSION})",
                self.version
            ));
        }
        let dim = 3 * self.vertices;
        if self.mean.len() != dim {
            return bad(format!(
                "mean has {} numbers, expected 3 × {} vertices",
                self.mean.len(),
                self.vertices
            ));
        }
        if let Some(i) = self.components.iter().position(|c| c.len() != dim) {
            return bad(format!(
                "component {i} has {} numbers, expected {dim}",
                self.components[i].len()
            ));
        }
        if self.stddev.len() != self.components.len() {
            return bad("stddev must have one entry per component".into());
        }
        if let Some(t) = self
            .triangles
            .iter()
            .find(|t| t.iter().any(|&i| i as usize >= self.vertices))
        {
            return bad(format!(
                "triangle {t:?} refers to a vertex past {}",
                self.vertices
            ));
        }
        if self
            .mean
            .iter()
            .chain(self.components.iter().flatten())
            .chain(&self.stddev)
            .any(|v| !v.is_finite())
        {
            return bad("the space holds a non-finite number".into());
        }
        Ok(())
    }

    /// Reads and validates a space.
    pub fn read(path: &Path) -> Result<Self> {
        let text = crate::fsutil::read_text(path)?;
        let s: Self = serde_json::from_str(&text).map_err(|e| Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        s.validate(path)?;
        Ok(s)
    }

    /// The built-in space (`assets/shape_space.json`, compiled in).
    pub fn builtin() -> Result<Self> {
        let path = Path::new("assets/shape_space.json");
        let s: Self = serde_json::from_str(BUILTIN).map_err(|e| Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        s.validate(path)?;
        Ok(s)
    }

    /// The JSON text (numbers rounded to 0.1 mm / 1e-6, enough for metres and unit vectors).
    pub fn to_json(&self) -> String {
        let mut s = self.clone();
        let r = |v: &mut f64, d: f64| *v = (*v * d).round() / d;
        s.mean.iter_mut().for_each(|v| r(v, 1e5));
        s.components.iter_mut().flatten().for_each(|v| r(v, 1e7));
        s.models
            .iter_mut()
            .flat_map(|m| m.code.iter_mut())
            .for_each(|v| r(v, 1e5));
        serde_json::to_string(&s).unwrap_or_default()
    }
}

const BUILTIN: &str = include_str!("../assets/shape_space.json");

/// The number of components the built-in space keeps.
pub const DEFAULT_COMPONENTS: usize = 6;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn models_share_the_topology_and_have_their_sizes() {
        for (name, p) in builtin_models() {
            let v = build_model(&p);
            assert_eq!(v.len(), VERTICES, "{name}");
            let mesh = Mesh {
                vertices: v,
                triangles: template_triangles(),
            };
            let s = mesh.size();
            assert!((s.x - p.length).abs() < 1e-9, "{name} length {}", s.x);
            assert!((s.y - p.width).abs() < 0.01, "{name} width {}", s.y);
            assert!((s.z - p.height).abs() < 0.02, "{name} height {}", s.z);
        }
        assert!(builtin_models().len() >= 12);
    }

    #[test]
    fn pca_reconstructs_models_and_decodes_the_mean() {
        let space = ShapeSpace::build(13).unwrap();
        // With all components, every model is reproduced exactly.
        let (name, p) = builtin_models()[3];
        let v = build_model(&p);
        let back = space.decode(&space.encode(&v));
        let err = v
            .iter()
            .zip(&back.vertices)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        assert!(err < 1e-9, "{name}: {err}");
        let ev: f64 = space.explained_variance.iter().sum();
        assert!((ev - 1.0).abs() < 1e-9);
        // The code of the mean is zero.
        let mean = space.decode(&[]);
        assert!(space.encode(&mean.vertices).iter().all(|c| c.abs() < 1e-9));
    }

    #[test]
    fn builtin_space_is_current_and_valid() {
        let b = ShapeSpace::builtin().unwrap();
        assert_eq!(b.k(), DEFAULT_COMPONENTS);
        let fresh = ShapeSpace::build(DEFAULT_COMPONENTS).unwrap();
        for (a, c) in b.mean.iter().zip(&fresh.mean) {
            assert!(
                (a - c).abs() < 1e-4,
                "assets/shape_space.json is stale: run `ttl shape-space build`"
            );
        }
        let ev: f64 = b.explained_variance.iter().sum();
        assert!(ev > 0.9, "explained {ev}");
    }

    #[test]
    fn surface_samples_lie_on_the_mesh() {
        let space = ShapeSpace::build(4).unwrap();
        let mesh = space.decode(&[1.0, -0.5]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let pts = mesh.sample_surface(500, &mut rng);
        let (lo, hi) = mesh.bounds();
        assert!(pts.iter().all(|(p, n)| p.x >= lo.x - 1e-9
            && p.x <= hi.x + 1e-9
            && p.z >= -1e-9
            && (n.norm() - 1.0).abs() < 1e-9));
        // Normals point outwards: away from the centre on average.
        let c = Point3::new(0.0, 0.0, (lo.z + hi.z) / 2.0);
        let out = pts.iter().filter(|(p, n)| (p - c).dot(n) > 0.0).count();
        assert!(out > 450, "{out}");
    }

    #[test]
    fn damaged_space_is_refused() {
        let mut b = ShapeSpace::builtin().unwrap();
        b.version = 99;
        assert!(
            b.validate(Path::new("s.json"))
                .unwrap_err()
                .to_string()
                .contains("newer")
        );
        let mut b = ShapeSpace::builtin().unwrap();
        b.mean.pop();
        assert!(b.validate(Path::new("s.json")).is_err());
    }
}
