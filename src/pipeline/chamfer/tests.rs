use super::*;

/// A box surface sampled on a grid.
fn box_cloud() -> ShapeCloud {
    let mut pts = Vec::new();
    let mut nrm = Vec::new();
    for i in 0..=20 {
        for j in 0..=10 {
            let (u, v) = (i as f64 / 20.0, j as f64 / 10.0);
            for (p, n) in [
                ([-2.0 + 4.0 * u, 0.9, 1.5 * v], [0.0, 1.0, 0.0]),
                ([-2.0 + 4.0 * u, -0.9, 1.5 * v], [0.0, -1.0, 0.0]),
                ([2.0, -0.9 + 1.8 * v, 1.5 * u], [1.0, 0.0, 0.0]),
                ([-2.0, -0.9 + 1.8 * v, 1.5 * u], [-1.0, 0.0, 0.0]),
                ([-2.0 + 4.0 * u, -0.9 + 1.8 * v, 1.5], [0.0, 0.0, 1.0]),
            ] {
                pts.push(p);
                nrm.push(Vector3::from(n));
            }
        }
    }
    ShapeCloud::new(pts, nrm).unwrap()
}

#[test]
fn morton_order_is_a_permutation_that_follows_space() {
    // Points 10 cm apart along x, listed shuffled: Morton order lists them along x.
    let xs: Vec<f64> = (0..50).map(|i| ((i * 17) % 50) as f64 * 0.1).collect();
    let pts: Vec<[f64; 3]> = xs.iter().map(|&x| [x, 1.0, 0.5]).collect();
    let order = morton_order(&pts);
    let mut seen = order.clone();
    seen.sort_unstable();
    assert_eq!(seen, (0..50).collect::<Vec<u32>>());
    assert!(
        order
            .windows(2)
            .all(|w| xs[w[0] as usize] < xs[w[1] as usize])
    );
}

#[test]
fn buckets_follow_sigma_and_a_higher_bucket_exceeds_any_sigma_below() {
    // σ from 1e-9 m to 10 m in steps of 1 %, plus the edge cases.
    let sigmas: Vec<f64> = (0..2100).map(|k| 1e-9 * 1.01f64.powi(k)).collect();
    for w in sigmas.windows(2) {
        assert!(bucket(w[0]) <= bucket(w[1]), "{} {}", w[0], w[1]);
    }
    for &beta in &sigmas {
        let b = bucket(beta);
        for &s in &sigmas {
            if bucket(s) > b {
                assert!(
                    s > beta,
                    "σ {s} in bucket {} above β {beta}'s {b}",
                    bucket(s)
                );
            }
        }
    }
    assert_eq!(bucket(f64::NAN), 0);
    assert_eq!(bucket(0.0), 0);
    assert_eq!(bucket(-1.0), 0);
    assert_eq!(bucket(f64::INFINITY), BUCKETS - 1);
    assert!(bucket(FROZEN_MIN_M) == 1 && bucket(FROZEN_MIN_M * 0.999) == 0);
}

#[test]
fn anderson_finds_the_fixed_point_of_a_uniform_contraction() {
    // g(x) = 0.9 x + c: its fixed point is 10 c; two plain steps suffice for depth 1.
    let c = Vector4::new(0.1, -0.2, 0.05, 0.3);
    let g = |x: Vector4<f64>| x * 0.9 + c;
    let x0 = Vector4::zeros();
    let (g0, g1) = (g(x0), g(g(x0)));
    let x = anderson(g1, g1 - g0, g0, g0 - x0).unwrap();
    assert!((x - c * 10.0).norm() < 1e-12, "{x}");
    assert!(anderson(g0, g0 - x0, g0, g0 - x0).is_none());
}

#[test]
fn gradient_matches_finite_differences() {
    let shape = box_cloud();
    let truth = Pose {
        t: Vector3::new(10.0, 3.0, 0.0),
        yaw: 0.4,
    };
    let lidar: Vec<[f64; 3]> = shape
        .points
        .iter()
        .step_by(3)
        .map(|s| {
            let p = rot(truth.yaw) * Vector3::new(s[0], s[1], s[2]) + truth.t;
            [p.x + 0.01, p.y - 0.02, p.z]
        })
        .collect();
    let prob = ChamferProblem::new(
        &shape,
        &lidar,
        Point3::new(0.0, 0.0, 1.73),
        ChamferVariant::Symmetric,
        Reduction::Mean,
    )
    .unwrap()
    .with_reference(truth, 0.25, 2.0);
    let at = Pose {
        t: Vector3::new(10.05, 2.98, 0.01),
        yaw: 0.41,
    };
    let lin = prob.linearise(&at);
    let f = |p: &Pose| {
        let l = prob.linearise(p);
        l.chamfer + l.temporal
    };
    let h = 1e-6;
    for i in 0..4 {
        let mut a = at;
        let mut b = at;
        if i < 3 {
            a.t[i] += h;
            b.t[i] -= h;
        } else {
            a.yaw += h;
            b.yaw -= h;
        }
        let fd = (f(&a) - f(&b)) / (2.0 * h);
        assert!(
            (fd - lin.gradient[i]).abs() < 1e-3 * (1.0 + fd.abs()),
            "axis {i}: {fd} vs {}",
            lin.gradient[i]
        );
    }
}

/// Σ_lidar min_model ‖x − y‖² + Σ_model min_lidar ‖x − y‖², by brute force, with the
/// model at `pose` (Eq. cd with sums).
fn brute_force_chamfer(model: &[[f64; 3]], lidar: &[[f64; 3]], pose: &Pose) -> f64 {
    let r = rot(pose.yaw);
    let placed: Vec<Vector3<f64>> = model
        .iter()
        .map(|s| r * Vector3::from(*s) + pose.t)
        .collect();
    let lidar: Vec<Vector3<f64>> = lidar.iter().map(|x| Vector3::from(*x)).collect();
    let nearest = |q: &Vector3<f64>, set: &[Vector3<f64>]| {
        set.iter()
            .map(|p| (p - q).norm_squared())
            .fold(f64::INFINITY, f64::min)
    };
    lidar.iter().map(|x| nearest(x, &placed)).sum::<f64>()
        + placed.iter().map(|y| nearest(y, &lidar)).sum::<f64>()
}

#[test]
fn reused_neighbours_are_the_nearest() {
    // A pose walking in steps of up to 6 cm, 2.5 cm, 2.5 mm and 0.25 mm (fast moves,
    // kept lists, held winners) and 0–1 mrad: the linearisation that reuses candidate
    // lists equals the one from fresh queries at every pose.
    let shape = box_cloud();
    let truth = Pose {
        t: Vector3::new(9.0, 2.0, 0.0),
        yaw: 0.3,
    };
    let lidar: Vec<[f64; 3]> = shape
        .points
        .iter()
        .step_by(2)
        .enumerate()
        .map(|(i, s)| {
            let p = rot(truth.yaw) * Vector3::new(s[0], s[1], s[2]) + truth.t;
            let n = ((i * 7919) % 13) as f64 * 0.002;
            [p.x + n, p.y - n, p.z]
        })
        .collect();
    let prob = ChamferProblem::new(
        &shape,
        &lidar,
        Point3::new(0.0, 0.0, 1.73),
        ChamferVariant::Symmetric,
        Reduction::Sum,
    )
    .unwrap();
    let mut ws = Workspace::new(&prob, 1, 1);
    let mut pose = Pose {
        t: truth.t + Vector3::new(0.3, -0.2, 0.05),
        yaw: truth.yaw + 0.05,
    };
    for k in 0..120 {
        let f = k as f64;
        let scale = [0.06, 0.025, 0.0025, 0.00025][k % 4];
        pose.t += Vector3::new((f * 0.7).sin(), (f * 1.3).cos(), 0.2 * (f * 0.4).sin()) * scale;
        pose.yaw -= scale / 25.0 * (f * 0.9).cos();
        let reused = prob.linearise_in(&pose, &mut ws);
        let fresh = prob.linearise(&pose);
        // An oracle independent of the trees: every pair, both halves summed.
        let brute = brute_force_chamfer(&shape.points, &lidar, &pose);
        assert!(
            (fresh.chamfer - brute).abs() <= 1e-9 * brute,
            "step {k}: tree {} vs brute force {brute}",
            fresh.chamfer
        );
        assert!(
            (reused.chamfer - fresh.chamfer).abs() <= 1e-9 * fresh.chamfer,
            "step {k}: {} vs {}",
            reused.chamfer,
            fresh.chamfer
        );
        assert!((reused.gradient - fresh.gradient).norm() <= 1e-9 * (1.0 + fresh.gradient.norm()));
    }
    assert!(
        ws.reused() > ws.queries(),
        "{} reused, {} queries",
        ws.reused(),
        ws.queries()
    );
    let holds = ws.holds();
    assert!(holds > 0 && holds < ws.reused(), "{holds} held");
    // Some evaluations carried correspondences over from a proof at an earlier pose.
    assert!(ws.carried() > 0);
}

#[test]
fn the_gauss_newton_matrix_takes_curvature_along_the_normal() {
    // One correspondence: model point s = (1, 0, 0), normal x̂, at yaw 0 (so a = (0, 1, 0))
    // and at yaw 90° (Rs = ŷ, a = (−1, 0, 0), normal ŷ).
    let (s, n) = ([1.0, 0.0, 0.0], Vector3::x());
    let e = Vector3::new(0.1, 0.2, -0.3);
    // The lidar point x = R s − e, so that the residual R s + t − x is e at t = 0.
    let matrix = |alpha: f64, yaw: f64| {
        let x = rot(yaw) * Vector3::from(s) - e;
        let mut m = Moments::ZERO;
        m.add(
            &model_block(&s, &n),
            &[x.x, x.y, x.z, x.norm_squared()],
            2.0,
        );
        let pose = Pose {
            t: Vector3::zeros(),
            yaw,
        };
        m.linearise(&pose, &Vector3::zeros(), alpha)
    };
    // Σ w Jᵀ (α I + (1 − α) n nᵀ) J with J = [I | a], w = 2.
    let (loss, g, h) = matrix(0.5, 0.0);
    let expected = Matrix4::new(
        2.0, 0.0, 0.0, 0.0, //
        0.0, 1.0, 0.0, 1.0, //
        0.0, 0.0, 1.0, 0.0, //
        0.0, 1.0, 0.0, 1.0,
    );
    assert!((h - expected).norm() < 1e-12, "{h}");
    // Turned a quarter: the normal is ŷ and a = (−1, 0, 0).
    let (_, _, h90) = matrix(0.5, std::f64::consts::FRAC_PI_2);
    let expected90 = Matrix4::new(
        1.0, 0.0, 0.0, -1.0, //
        0.0, 2.0, 0.0, 0.0, //
        0.0, 0.0, 1.0, 0.0, //
        -1.0, 0.0, 0.0, 1.0,
    );
    assert!((h90 - expected90).norm() < 1e-12, "{h90}");
    // The loss and gradient do not depend on the curvature model.
    let (loss1, g1, h1) = matrix(1.0, 0.0);
    assert_eq!((loss, g), (loss1, g1));
    assert!(
        (g - Vector4::new(0.4, 0.8, -1.2, 0.8)).norm() < 1e-12,
        "{g}"
    );
    // α = 1 is the plain point-to-point JᵀJ.
    let plain = Matrix4::new(
        2.0, 0.0, 0.0, 0.0, //
        0.0, 2.0, 0.0, 2.0, //
        0.0, 0.0, 2.0, 0.0, //
        0.0, 2.0, 0.0, 2.0,
    );
    assert!((h1 - plain).norm() < 1e-12, "{h1}");
}

#[test]
fn gauss_newton_reduces_the_loss_on_a_full_view() {
    let shape = box_cloud();
    let truth = Pose {
        t: Vector3::new(12.0, -4.0, 0.0),
        yaw: -0.7,
    };
    let lidar: Vec<[f64; 3]> = shape
        .points
        .iter()
        .map(|s| {
            let p = rot(truth.yaw) * Vector3::new(s[0], s[1], s[2]) + truth.t;
            [p.x, p.y, p.z]
        })
        .collect();
    let prob = ChamferProblem::new(
        &shape,
        &lidar,
        Point3::new(0.0, 0.0, 1.73),
        ChamferVariant::Symmetric,
        Reduction::Mean,
    )
    .unwrap();
    let init = Pose {
        t: truth.t + Vector3::new(0.4, -0.3, 0.0),
        yaw: truth.yaw + 0.1,
    };
    let (p, hist) = prob.refine_gn(init, 100);
    let l = |q: &Pose| prob.linearise(q).chamfer;
    // Point-to-point correspondences on a grid-sampled box stall in a shallow local
    // minimum (the points slide along the faces): the loss falls by over 90 % and the
    // pose error by half.
    assert!(l(&p) < 0.1 * l(&init), "{} vs {}", l(&p), l(&init));
    assert!(
        (p.t - truth.t).norm() < 0.5 * (init.t - truth.t).norm(),
        "{p:?}"
    );
    assert!(
        angle_diff(p.yaw, truth.yaw).abs() < angle_diff(init.yaw, truth.yaw).abs(),
        "{p:?}"
    );
    assert!(hist.windows(2).all(|w| w[1] <= w[0] + 1e-12));
}

#[test]
fn the_visible_term_leaves_out_model_points_beyond_the_image_border() {
    // A car cut by the image border: the lidar points stop at x = 10.4 m, where a
    // "camera" whose pixel u is the lidar x (image 0 ≤ u < 10.4) ends. Without the view
    // the model→lidar half drags the model's cut-off end onto the seen part.
    let shape = box_cloud();
    let truth = Pose {
        t: Vector3::new(10.0, 3.0, 0.0),
        yaw: 0.3,
    };
    let sensor = Point3::new(0.0, 0.0, 1.73);
    let s_obj = rot(-truth.yaw) * (sensor.coords - truth.t);
    let lidar: Vec<[f64; 3]> = shape
        .points
        .iter()
        .zip(&shape.normals)
        .filter(|(s, n)| (s_obj - Vector3::from(**s)).dot(n) > 0.0)
        .map(|(s, _)| rot(truth.yaw) * Vector3::from(*s) + truth.t)
        .filter(|p| p.x < 10.4)
        .map(|p| [p.x, p.y, p.z])
        .collect();
    // Pixels 1 cm wide along x: u = 100 x, v = 1, an image 1040 × 10.
    #[rustfmt::skip]
    let m = nalgebra::Matrix3x4::new(
        100.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 1.0,
        0.0, 0.0, 0.0, 1.0,
    );
    let prob = |view: bool| {
        let p = ChamferProblem::new(
            &shape,
            &lidar,
            sensor,
            ChamferVariant::Visible,
            Reduction::Mean,
        )
        .unwrap();
        if view { p.with_view(m, 1040, 10) } else { p }
    };
    assert!(prob(true).in_view(&Vector3::new(10.3, 5.0, 1.0)));
    assert!(!prob(true).in_view(&Vector3::new(10.5, 5.0, 1.0)));
    assert!(prob(false).in_view(&Vector3::new(10.5, 5.0, 1.0)));
    let init = Pose {
        t: truth.t + Vector3::new(0.25, 0.15, 0.0),
        yaw: truth.yaw + 0.05,
    };
    let err = |p: &ChamferProblem| (p.refine_gn(init, 100).0.t - truth.t).norm();
    let (e_view, e_plain) = (err(&prob(true)), err(&prob(false)));
    assert!(e_view < 0.05, "with the view: {e_view} m");
    assert!(
        e_view < 0.5 * e_plain,
        "{e_view} m vs {e_plain} m without the view"
    );
}
