use super::*;

fn small() -> (Scene, ShapeSpace) {
    let space = ShapeSpace::builtin().unwrap();
    let cfg = DemoConfig {
        seed: 7,
        frames: 40,
        parked: 16,
        moving: 8,
        ..DemoConfig::default()
    };
    (Scene::new(&cfg, &space).unwrap(), space)
}

/// Distance from a point to a triangle (closest point by clamped barycentrics).
fn point_triangle(p: &Point3<f64>, t: &[Point3<f64>; 3]) -> f64 {
    let (a, b, c) = (t[0], t[1], t[2]);
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let n = ab.cross(&ac);
    let nn = n.norm_squared();
    if nn < 1e-18 {
        return (p - a).norm();
    }
    // Projection inside the triangle?
    let q = p - n * (ap.dot(&n) / nn);
    let v0 = q - a;
    let (d00, d01, d11) = (ab.dot(&ab), ab.dot(&ac), ac.dot(&ac));
    let (d20, d21) = (v0.dot(&ab), v0.dot(&ac));
    let den = d00 * d11 - d01 * d01;
    let v = (d11 * d20 - d01 * d21) / den;
    let w = (d00 * d21 - d01 * d20) / den;
    if v >= 0.0 && w >= 0.0 && v + w <= 1.0 {
        return (p - q).norm();
    }
    let seg = |x: Point3<f64>, y: Point3<f64>| {
        let d = y - x;
        let t = ((p - x).dot(&d) / d.norm_squared().max(1e-18)).clamp(0.0, 1.0);
        (p - (x + d * t)).norm()
    };
    seg(a, b).min(seg(b, c)).min(seg(c, a))
}

#[test]
fn lidar_points_lie_on_surfaces_and_thin_out_with_distance() {
    let (scene, _) = small();
    let frame = 10;
    let out = scene.render(frame).unwrap();
    let tr = scene.calib.velo_from_imu.unwrap();
    let world_from_velo = scene.world_from_imu(frame) * tr.try_inverse().unwrap();
    let world = scene.world_tris(frame);
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    for (i, p) in out.points.iter().enumerate().step_by(97) {
        let _ = i;
        let pw = world_from_velo.transform_point(&Point3::new(p.x as f64, p.y as f64, p.z as f64));
        let ground = pw.z.abs();
        let mesh = world
            .iter()
            .filter(|t| {
                t.v.iter().any(|v| (v - pw).norm() < 8.0)
                    || (t.v[0] - t.v[1]).norm() > 4.0
                    || (t.v[0] - t.v[2]).norm() > 4.0
            })
            .map(|t| point_triangle(&pw, &t.v))
            .fold(f64::INFINITY, f64::min);
        worst = worst.max(ground.min(mesh));
        checked += 1;
    }
    // 2 cm range noise: every point within 4 σ of a surface.
    assert!(checked > 1000);
    assert!(worst < 0.08, "a point is {worst} m from every surface");
    // Points per car fall with distance.
    let velo_from_world = world_from_velo.try_inverse().unwrap();
    let mut per_car: Vec<(f64, usize)> = Vec::new();
    for a in &scene.actors {
        let (c, yaw) = scene.actor_pose(a, frame);
        let cv = velo_from_world.transform_point(&Point3::new(c.x, c.y, 0.8));
        let d = (cv.x * cv.x + cv.y * cv.y).sqrt();
        let (s, co) = yaw.sin_cos();
        let n = out
            .points
            .iter()
            .filter(|p| {
                let w = world_from_velo
                    .transform_point(&Point3::new(p.x as f64, p.y as f64, p.z as f64));
                let (dx, dy) = (w.x - c.x, w.y - c.y);
                let (lx, ly) = (co * dx + s * dy, -s * dx + co * dy);
                lx.abs() < a.truth.size[0] / 2.0 + 0.1
                    && ly.abs() < a.truth.size[1] / 2.0 + 0.1
                    && w.z > 0.1
                    && w.z < a.truth.size[2] + 0.1
            })
            .count();
        if n > 0 {
            per_car.push((d, n));
        }
    }
    per_car.sort_by(|a, b| a.0.total_cmp(&b.0));
    let near: Vec<usize> = per_car.iter().filter(|c| c.0 < 15.0).map(|c| c.1).collect();
    let far: Vec<usize> = per_car.iter().filter(|c| c.0 > 30.0).map(|c| c.1).collect();
    assert!(!near.is_empty() && !far.is_empty(), "{per_car:?}");
    let mean = |v: &[usize]| v.iter().sum::<usize>() as f64 / v.len() as f64;
    assert!(mean(&near) > 4.0 * mean(&far), "{per_car:?}");
}

#[test]
fn nobody_drives_into_the_ego_car() {
    let space = ShapeSpace::builtin().unwrap();
    for seed in 0..6 {
        let cfg = DemoConfig {
            seed,
            frames: 200,
            ..DemoConfig::default()
        };
        let scene = Scene::new(&cfg, &space).unwrap();
        for f in 0..cfg.frames {
            let (e, yaw) = scene.ego[f];
            let (s, c) = yaw.sin_cos();
            for a in &scene.actors {
                let (p, _) = scene.actor_pose(a, f);
                // In the ego frame; the ego car is 4.5 × 1.8 m, the other at most its
                // own length in any direction.
                let d = p - e;
                let (dx, dy) = (c * d.x + s * d.y, -s * d.x + c * d.y);
                let r = a.truth.size[0] / 2.0;
                let hit = dx.abs() < 2.25 + r
                    && dy.abs() < 0.9 + a.truth.size[1] / 2.0
                    && d.norm() < 2.25 + r;
                assert!(
                    !hit,
                    "seed {seed} frame {f}: car {} ({:?}) at {dx:.2}, {dy:.2} m",
                    a.id, a.truth.role
                );
            }
        }
    }
}

#[test]
fn demo_is_deterministic_per_seed() {
    let space = ShapeSpace::builtin().unwrap();
    let cfg = DemoConfig {
        seed: 3,
        frames: 3,
        parked: 6,
        moving: 4,
        ..DemoConfig::default()
    };
    let a = Scene::new(&cfg, &space).unwrap().render(2).unwrap();
    let b = Scene::new(&cfg, &space).unwrap().render(2).unwrap();
    assert_eq!(a.points, b.points);
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(a.labels, b.labels);
    let c = Scene::new(&DemoConfig { seed: 4, ..cfg }, &space)
        .unwrap()
        .render(2)
        .unwrap();
    assert_ne!(a.points, c.points);
}
