//! `ttl demo`: a synthetic KITTI tracking sequence where every truth is known.
//!
//! The world (x east, y north, z up, metres) holds the [`Road`], parked cars in the parking
//! strips with gaps, moving cars in both directions (one overtakes the ego car, one turns in
//! from the crossing road, one crosses, one stops and goes), poles and walls. The ego car
//! drives the right lane at 5–12 m/s and, on most seeds, stops before the crossing. Each
//! frame is ray cast for an HDL-64E-like lidar and rasterised for KITTI's camera 2; labels,
//! masks, oxts and detections (from the noise model) are written in the KITTI layout.

use super::noise::{NoiseModel, perturb};
use super::raster::{CameraTarget, LidarTarget, Tri};
use super::road::{Path, Road, Surface};
use crate::ego::{EARTH_RADIUS, mercator_scale, mercator_to_lat_lon};
use crate::error::{Error, Result};
use crate::fsutil::write_atomic;
use crate::geometry::{
    Box3d, Dimensions, ImageSize, project_box, project_box_unclipped, wrap_angle,
};
use crate::kitti::calib::Calib;
use crate::kitti::labels::{FrameIdx, Label, LabelFormat, ObjectClass, TrackId, format_labels};
use crate::kitti::velodyne::{VeloPoint, encode_velodyne};
use crate::shape::{CarParams, Mesh, ShapeSpace, builtin_models};
use nalgebra::{Matrix4, Point2, Point3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path as FsPath, PathBuf};

mod layout;
use layout::*;
mod traffic;
mod write;
pub use write::*;

/// What to generate.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    /// Random seed (the output is a pure function of the config).
    pub seed: u64,
    /// Number of frames (10 Hz).
    pub frames: usize,
    /// Parked cars (both sides together).
    pub parked: usize,
    /// Moving cars.
    pub moving: usize,
    /// Sequence name (`SSSS`).
    pub sequence: String,
    /// The detector noise model for `detections/`.
    pub noise: NoiseModel,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            frames: 200,
            parked: 24,
            moving: 8,
            sequence: "0000".into(),
            noise: NoiseModel::default(),
        }
    }
}

/// Time between frames, seconds.
pub const DT: f64 = 0.1;
/// KITTI's P2, used for the demo camera ([`crate::kitti::calib::KITTI_P2`]).
pub const P2: [f64; 12] = crate::kitti::calib::KITTI_P2;

/// The IMU's height above the ground, metres.
pub const IMU_HEIGHT: f64 = 0.93;

/// How an actor moves.
#[derive(Debug, Clone)]
enum Motion {
    Parked { at: Point2<f64>, yaw: f64 },
    Driving { path: Path, q: Vec<f64> },
}

/// A car of the scene.
#[derive(Debug, Clone)]
struct Actor {
    id: u32,
    mesh: Mesh,
    glass: Vec<bool>,
    colour: [u8; 3],
    motion: Motion,
    truth: ActorTruth,
}

/// What a demo car does (written to `demo.json` in kebab case, e.g. `stop-and-go`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CarRole {
    /// Parked at the kerb.
    Parked,
    /// Driving towards the ego car in the other lane.
    Oncoming,
    /// Overtaking the ego car.
    Overtaking,
    /// Turning at the junction.
    Turning,
    /// Driving, stopping, driving on.
    StopAndGo,
    /// Oncoming, fast.
    OncomingFast,
    /// Crossing the junction south to north.
    Crossing,
    /// Driving ahead of the ego car.
    Leading,
    /// Oncoming, appearing late.
    OncomingLate,
}

/// What the demo records about each car (written to `demo.json`).
#[derive(Debug, Clone, Serialize)]
pub struct ActorTruth {
    /// Track id in `label_02`.
    pub id: u32,
    /// Parked, or a driving role.
    pub role: CarRole,
    /// Whether it ever moves.
    pub moving: bool,
    /// Body style it was made from ("space" for a code drawn from the space).
    pub model: String,
    /// Whether its shape lies in the shape space.
    pub in_space: bool,
    /// Its code (the projection onto the space when it lies outside).
    pub code: Vec<f64>,
    /// Length, width, height.
    pub size: [f64; 3],
}

/// A static occluder (pole or wall) as an axis-aligned box turned by `yaw`.
#[derive(Debug, Clone)]
struct Occluder {
    centre: Point2<f64>,
    yaw: f64,
    size: Vector3<f64>,
    colour: [u8; 3],
}

/// The generated world.
pub struct Scene {
    config: DemoConfig,
    road: Road,
    ego: Vec<(Point2<f64>, f64)>,
    actors: Vec<Actor>,
    occluders: Vec<Occluder>,
    calib: Calib,
    space: ShapeSpace,
}

impl Scene {
    /// Lays out the world for a config (deterministic per seed): the ego car's drive,
    /// parked cars, moving cars by role, car following in shared lanes, occluders.
    pub fn new(config: &DemoConfig, space: &ShapeSpace) -> Result<Self> {
        if config.frames == 0 {
            return Err(Error::Usage("--frames must be at least 1".into()));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let road = Road::default();
        let calib = Calib::parse(
            FsPath::new("demo calib"),
            &crate::kitti::calib::demo_calib_text(),
        )?;
        let plan = EgoPlan::draw(&mut rng, &road, config.frames);
        let mut bodies = Bodies::new(space)?;
        let mut actors = place_parked(&mut rng, &road, config, &plan, &mut bodies);
        let drivers = place_moving(&mut rng, &road, config, &plan, &mut bodies, &mut actors);
        let leader = follow_in_lanes(&drivers, &mut actors, config.frames, plan.free[0]);
        let ego = plan.drive(&road, config.frames, leader.as_deref());
        let actors = actors.into_iter().map(Actor::new).collect();
        let occluders = place_occluders(&mut rng, &road, &plan);
        Ok(Self {
            config: config.clone(),
            road,
            ego,
            actors,
            occluders,
            calib,
            space: space.clone(),
        })
    }

    /// The IMU pose of the ego car at `frame` (world ← IMU).
    pub fn world_from_imu(&self, frame: usize) -> Matrix4<f64> {
        let (p, yaw) = self.ego[frame];
        let (s, c) = yaw.sin_cos();
        Matrix4::new(
            c, -s, 0.0, p.x, s, c, 0.0, p.y, 0.0, 0.0, 1.0, IMU_HEIGHT, 0.0, 0.0, 0.0, 1.0,
        )
    }

    /// World ← rectified camera at `frame`.
    pub fn world_from_cam(&self, frame: usize) -> Result<Matrix4<f64>> {
        let cam_from_imu = self
            .calib
            .cam_from_imu()
            .ok_or_else(|| Error::Internal("demo calibration lacks IMU".into()))?;
        let imu_from_cam = cam_from_imu
            .try_inverse()
            .ok_or_else(|| Error::Internal("singular demo calibration".into()))?;
        Ok(self.world_from_imu(frame) * imu_from_cam)
    }

    /// The true camera-to-first-camera poses `T_{i,0}`.
    pub fn true_camera_poses(&self) -> Result<Vec<Matrix4<f64>>> {
        let w0 = self.world_from_cam(0)?;
        let w0_inv = w0
            .try_inverse()
            .ok_or_else(|| Error::Internal("singular pose".into()))?;
        (0..self.config.frames)
            .map(|f| Ok(w0_inv * self.world_from_cam(f)?))
            .collect()
    }

    fn actor_pose(&self, a: &Actor, frame: usize) -> (Point2<f64>, f64) {
        match &a.motion {
            Motion::Parked { at, yaw } => (*at, *yaw),
            Motion::Driving { path, q } => path.at(q[frame]),
        }
    }

    /// The oxts lines of the sequence.
    pub fn oxts_lines(&self) -> Vec<String> {
        let (lat0, lon0) = (49.008_644, 8.398_766); // Karlsruhe
        let scale = mercator_scale(lat0);
        let mx0 = scale * EARTH_RADIUS * std::f64::consts::PI * lon0 / 180.0;
        let my0 = scale * EARTH_RADIUS * (std::f64::consts::PI * (90.0 + lat0) / 360.0).tan().ln();
        let n = self.ego.len();
        (0..n)
            .map(|f| {
                let (p, yaw) = self.ego[f];
                let (lat, lon) = mercator_to_lat_lon(mx0 + p.x, my0 + p.y, scale);
                let nxt = self.ego[(f + 1).min(n - 1)];
                let prv = self.ego[f.saturating_sub(1)];
                let span = ((f + 1).min(n - 1) - f.saturating_sub(1)).max(1) as f64 * DT;
                let v = (nxt.0 - prv.0).norm() / span;
                let wz = wrap_angle(nxt.1 - prv.1) / span;
                let vals = [
                    lat,
                    lon,
                    112.0,
                    0.0,
                    0.0,
                    yaw,
                    v * yaw.sin(),
                    v * yaw.cos(),
                    v,
                    0.0,
                    0.0,
                    0.0,
                    v * wz,
                    9.81,
                    0.0,
                    v * wz,
                    9.81,
                    0.0,
                    0.0,
                    wz,
                    0.0,
                    0.0,
                    wz,
                    0.05,
                    0.02,
                ];
                let mut s: Vec<String> = vals.iter().map(|v| format!("{v:.12}")).collect();
                s.extend(["4", "10", "4", "4", "0"].map(String::from));
                s.join(" ")
            })
            .collect()
    }

    fn world_tris(&self, frame: usize) -> Vec<Tri> {
        let mut tris = Vec::with_capacity(self.actors.len() * 2900 + self.occluders.len() * 12);
        let sun = Vector3::new(0.4, -0.3, 0.85).normalize();
        let shade = |rgb: [u8; 3], n: &Vector3<f64>| {
            let k = 0.45 + 0.55 * n.dot(&sun).max(0.0);
            rgb.map(|c| (c as f64 * k).min(255.0) as u8)
        };
        for a in &self.actors {
            let (p, yaw) = self.actor_pose(a, frame);
            let (s, c) = yaw.sin_cos();
            let world: Vec<Point3<f64>> = a
                .mesh
                .vertices
                .iter()
                .map(|v| Point3::new(p.x + c * v.x - s * v.y, p.y + s * v.x + c * v.y, v.z))
                .collect();
            let h = a.truth.size[2];
            for (k, t) in a.mesh.triangles.iter().enumerate() {
                let v = t.map(|i| world[i as usize]);
                let n = (v[1] - v[0])
                    .cross(&(v[2] - v[0]))
                    .try_normalize(1e-12)
                    .unwrap_or_else(Vector3::z);
                let zc = (v[0].z + v[1].z + v[2].z) / 3.0;
                let (base, refl) = if a.glass[k] {
                    ([40, 55, 70], 0.08)
                } else if zc < 0.22 * h {
                    ([25, 25, 28], 0.05)
                } else {
                    (
                        a.colour,
                        0.25 + 0.3 * (a.colour[0] as f32 + a.colour[1] as f32) / 510.0,
                    )
                };
                tris.push(Tri {
                    v,
                    instance: (a.id + 1) as u16,
                    rgb: shade(base, &n),
                    reflectance: refl,
                });
            }
        }
        for o in &self.occluders {
            let (s, c) = o.yaw.sin_cos();
            let hx = o.size.x / 2.0;
            let hy = o.size.y / 2.0;
            let corner = |x: f64, y: f64, z: f64| {
                Point3::new(o.centre.x + c * x - s * y, o.centre.y + s * x + c * y, z)
            };
            let b = [
                corner(-hx, -hy, 0.0),
                corner(hx, -hy, 0.0),
                corner(hx, hy, 0.0),
                corner(-hx, hy, 0.0),
                corner(-hx, -hy, o.size.z),
                corner(hx, -hy, o.size.z),
                corner(hx, hy, o.size.z),
                corner(-hx, hy, o.size.z),
            ];
            let faces = [
                [0, 1, 5, 4],
                [1, 2, 6, 5],
                [2, 3, 7, 6],
                [3, 0, 4, 7],
                [4, 5, 6, 7],
            ];
            for f in faces {
                let n = (b[f[1]] - b[f[0]])
                    .cross(&(b[f[2]] - b[f[0]]))
                    .try_normalize(1e-12)
                    .unwrap_or_else(Vector3::z);
                let rgb = shade(o.colour, &n);
                tris.push(Tri {
                    v: [b[f[0]], b[f[1]], b[f[2]]],
                    instance: 0,
                    rgb,
                    reflectance: 0.35,
                });
                tris.push(Tri {
                    v: [b[f[0]], b[f[2]], b[f[3]]],
                    instance: 0,
                    rgb,
                    reflectance: 0.35,
                });
            }
        }
        tris
    }

    fn transform(tris: &[Tri], m: &Matrix4<f64>, max_range: f64) -> Vec<Tri> {
        tris.iter()
            .filter_map(|t| {
                let v = t.v.map(|p| m.transform_point(&p));
                let near = v.iter().any(|p| p.coords.norm() < max_range);
                near.then_some(Tri { v, ..*t })
            })
            .collect()
    }

    fn surface_style(&self, p: Point2<f64>) -> ([u8; 3], f32) {
        match self.road.surface(p) {
            Surface::Asphalt => ([78, 80, 84], 0.12),
            Surface::Marking => ([225, 225, 215], 0.55),
            Surface::Parking => ([92, 92, 96], 0.14),
            Surface::Sidewalk => ([165, 162, 155], 0.3),
            Surface::Grass => ([88, 122, 62], 0.22),
        }
    }

    /// Renders one frame: the scan, the image, the mask and the labels.
    pub fn render(&self, frame: usize) -> Result<FrameOutput> {
        let world = self.world_tris(frame);
        let world_from_imu = self.world_from_imu(frame);
        let velo_from_imu = self
            .calib
            .velo_from_imu
            .ok_or_else(|| Error::Internal("demo calibration lacks IMU".into()))?;
        let world_from_velo = world_from_imu
            * velo_from_imu
                .try_inverse()
                .ok_or_else(|| Error::Internal("singular calibration".into()))?;
        let velo_from_world = world_from_velo
            .try_inverse()
            .ok_or_else(|| Error::Internal("singular pose".into()))?;
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.config
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(frame as u64),
        );

        // Lidar.
        let velo_tris = Self::transform(&world, &velo_from_world, 120.0);
        let mut lidar = LidarTarget::new(64, 2.0, -24.9, 2000);
        lidar.draw(&velo_tris);
        let h_velo = world_from_velo[(2, 3)];
        let noise = Normal::new(0.0, 0.02).map_err(|e| Error::Internal(e.to_string()))?;
        let mut points = Vec::with_capacity(lidar.range.len());
        for b in 0..lidar.elevations.len() {
            for s in 0..lidar.steps {
                let k = b * lidar.steps + s;
                let d = lidar.dir(b, s);
                let mut r = lidar.range[k];
                let mut refl = lidar.reflectance[k];
                if d.z < 0.0 {
                    let rg = h_velo / -d.z;
                    if rg < r {
                        r = rg;
                        let pw = world_from_velo.transform_point(&Point3::from(d * rg));
                        refl = self.surface_style(Point2::new(pw.x, pw.y)).1;
                    }
                }
                if !r.is_finite() || r > 120.0 || rng.random_bool(0.06) {
                    continue;
                }
                let r = r + noise.sample(&mut rng);
                let p = d * r;
                points.push(VeloPoint {
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    reflectance: refl.clamp(0.0, 1.0),
                });
            }
        }

        // Camera.
        let world_from_cam = self.world_from_cam(frame)?;
        let cam_from_world = world_from_cam
            .try_inverse()
            .ok_or_else(|| Error::Internal("singular pose".into()))?;
        let size = ImageSize::KITTI;
        let (w, h) = (size.width as usize, size.height as usize);
        let p2 = *self.calib.p2();
        let mut cam = CameraTarget::new(w, h, self.actors.len() + 2);
        // Background: sky and the ground, by casting each pixel's ray to z = 0.
        let k = p2.fixed_view::<3, 3>(0, 0).into_owned();
        let k_inv = k
            .try_inverse()
            .ok_or_else(|| Error::Internal("singular camera".into()))?;
        let centre_cam = -(k_inv * p2.column(3));
        let r_wc = world_from_cam.fixed_view::<3, 3>(0, 0).into_owned();
        let origin = world_from_cam.transform_point(&Point3::from(centre_cam));
        for y in 0..h {
            for x in 0..w {
                let dir = r_wc * (k_inv * Vector3::new(x as f64 + 0.5, y as f64 + 0.5, 1.0));
                let px = y * w + x;
                if dir.z < -1e-6 {
                    let t = -origin.z / dir.z;
                    let g = origin + dir * t;
                    if t < 400.0 {
                        let (rgb, _) = self.surface_style(Point2::new(g.x, g.y));
                        let fog = (t / 400.0).min(1.0) * 0.6;
                        cam.rgb[px] = rgb.map(|c| (c as f64 * (1.0 - fog) + 200.0 * fog) as u8);
                        continue;
                    }
                }
                let up = (dir.z / dir.norm()).clamp(-0.1, 1.0);
                let k = (up * 4.0).clamp(0.0, 1.0);
                cam.rgb[px] = [
                    (200.0 - 90.0 * k) as u8,
                    (215.0 - 60.0 * k) as u8,
                    (235.0 - 10.0 * k) as u8,
                ];
            }
        }
        let cam_tris = Self::transform(&world, &cam_from_world, 150.0);
        cam.draw(&p2, &cam_tris);
        let visible = cam.visible();

        // Labels: every car in front with enough visible pixels, up to 80 m.
        let (_, ego_yaw) = self.ego[frame];
        let mut labels = Vec::new();
        for a in &self.actors {
            let (p, yaw) = self.actor_pose(a, frame);
            let (lo, hi) = a.mesh.bounds();
            let (s, c) = yaw.sin_cos();
            let mid = Vector2::new((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0);
            let bottom_w = Point3::new(
                p.x + c * mid.x - s * mid.y,
                p.y + s * mid.x + c * mid.y,
                0.0,
            );
            let loc = cam_from_world.transform_point(&bottom_w);
            let dist = (loc.x * loc.x + loc.z * loc.z).sqrt();
            if loc.z < 0.5 || dist > 80.0 {
                continue;
            }
            let size = hi - lo;
            let ry = wrap_angle(-(yaw - ego_yaw) - std::f64::consts::FRAC_PI_2);
            let box3d = Box3d {
                location: loc,
                dims: Dimensions {
                    h: size.z,
                    w: size.y,
                    l: size.x,
                },
                rotation_y: ry,
            };
            let inst = (a.id + 1) as usize;
            let vis = visible.get(inst).copied().unwrap_or(0);
            if vis < 25 {
                continue;
            }
            let Some(bbox) = project_box(&p2, &box3d, ImageSize::KITTI) else {
                continue;
            };
            let full = project_box_unclipped(&p2, &box3d).map_or(bbox.area(), |r| r.area());
            let trunc_frac = if full > 0.0 {
                1.0 - bbox.area() / full
            } else {
                0.0
            };
            let truncated = if trunc_frac < 0.15 {
                0.0
            } else if trunc_frac < 0.5 {
                1.0
            } else {
                2.0
            };
            let covered = cam.covered.get(inst).copied().unwrap_or(0).max(1);
            let occ_frac = 1.0 - vis as f64 / covered as f64;
            let occluded = if occ_frac < 0.15 {
                0
            } else if occ_frac < 0.5 {
                1
            } else {
                2
            };
            let centre = Point3::new(loc.x, loc.y - size.z / 2.0, loc.z);
            let alpha = wrap_angle(ry - centre.x.atan2(centre.z));
            labels.push(Label::new(
                Some(FrameIdx(frame as u32)),
                Some(TrackId(a.id)),
                ObjectClass::Car,
                truncated,
                occluded,
                alpha,
                bbox,
                box3d,
                None,
            ));
        }
        let mask = cam.instance.clone();
        let rgb: Vec<u8> = cam.rgb.iter().flat_map(|p| *p).collect();
        Ok(FrameOutput {
            points,
            rgb,
            mask,
            labels,
            size,
        })
    }

    /// Per-actor truths.
    pub fn truths(&self) -> Vec<ActorTruth> {
        self.actors.iter().map(|a| a.truth.clone()).collect()
    }

    /// The shape space the cars came from.
    pub fn space(&self) -> &ShapeSpace {
        &self.space
    }

    /// The calibration.
    pub fn calib(&self) -> &Calib {
        &self.calib
    }
}

#[cfg(test)]
mod tests;
