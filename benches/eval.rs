//! The whole KITTI evaluation (all metrics, difficulties and the three overlap settings) on
//! a generated set the size of the KITTI val split: 3769 frames, about 4 ground-truth and
//! 10 detected Cars per frame. Run with `cargo bench --bench eval`.
#![allow(missing_docs, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Point3;
use time_to_label::eval::{EvalFrame, evaluate_class};
use time_to_label::geometry::{Box3d, Dimensions, Rect};
use time_to_label::kitti::labels::{Label, ObjectClass};

/// SplitMix64: a small deterministic generator for the benchmark's data.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

fn car(rng: &mut Rng, x: f64, z: f64, ry: f64, score: Option<f64>) -> Label {
    let (f, cx, cy) = (721.5, 609.6, 172.9);
    let (h, w, l) = (1.5, 1.7, 4.0);
    let u = f * x / z + cx;
    let v = f * 1.65 / z + cy;
    let half_w = f * (l / 2.0) / z;
    let height = f * h / z;
    let mut lbl = Label::new(
        None,
        None,
        ObjectClass::Car,
        (rng.next() * 0.6).min(0.5),
        (rng.next() * 3.0) as i32,
        ry - x.atan2(z),
        Rect {
            x1: u - half_w,
            y1: v - height,
            x2: u + half_w,
            y2: v,
        },
        Box3d {
            location: Point3::new(x, 1.65, z),
            dims: Dimensions { h, w, l },
            rotation_y: ry,
        },
        score,
    );
    if score.is_some() {
        lbl.truncated = -1.0;
        lbl.occluded = -1;
    }
    lbl
}

fn val_sized_set() -> Vec<EvalFrame> {
    let mut rng = Rng(2024);
    (0..3769)
        .map(|_| {
            let n_gt = 2 + (rng.next() * 5.0) as usize; // 2..6, mean 4
            let gt: Vec<Label> = (0..n_gt)
                .map(|_| {
                    let (x, z, ry) = (
                        rng.range(-12.0, 12.0),
                        rng.range(5.0, 60.0),
                        rng.range(-3.1, 3.1),
                    );
                    car(&mut rng, x, z, ry, None)
                })
                .collect();
            let mut dt: Vec<Label> = gt
                .iter()
                .map(|g| {
                    let p = g.box3d.location;
                    let e = 0.03 * p.z;
                    let (x, z) = (p.x + rng.range(-e, e) * 0.3, p.z + rng.range(-e, e));
                    let ry = g.box3d.rotation_y + rng.range(-0.2, 0.2);
                    let s = rng.next();
                    car(&mut rng, x, z, ry, Some(s))
                })
                .collect();
            while dt.len() < 10 {
                let (x, z, ry) = (
                    rng.range(-15.0, 15.0),
                    rng.range(5.0, 70.0),
                    rng.range(-3.1, 3.1),
                );
                let s = rng.next() * 0.6;
                dt.push(car(&mut rng, x, z, ry, Some(s)));
            }
            let gt_ignored = vec![false; gt.len()];
            EvalFrame { gt, dt, gt_ignored }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let frames = val_sized_set();
    let r = evaluate_class(&frames, "Car");
    eprintln!(
        "val-sized set: AP BEV@0.5 R40 Moderate {:.2}",
        r.settings[1].1.bev.r40[1]
    );
    let mut g = c.benchmark_group("eval");
    g.sample_size(10);
    g.bench_function("kitti_val_3769_frames_all_settings", |b| {
        b.iter(|| evaluate_class(&frames, "Car"))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
