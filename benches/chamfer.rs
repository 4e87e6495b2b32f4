//! Criterion benchmark of the Chamfer pose refinement on the shared perf workload
//! (`../shared/perf/workload.json`, 200 observations), Gauss–Newton and Adam, one thread.
//! The same figures, with accuracy: `ttl bench chamfer`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use std::path::Path;
use time_to_label::bench::{ChamferWorkload, Method, run_workload};
use time_to_label::pipeline::chamfer::ChamferVariant;

fn chamfer(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/perf/workload.json");
    if !path.is_file() {
        eprintln!(
            "skipping the chamfer benchmark: {} is absent",
            path.display()
        );
        return;
    }
    let w = ChamferWorkload::read(&path).unwrap();
    let mut g = c.benchmark_group(format!("chamfer workload ({} observations)", w.len()));
    g.sample_size(10);
    g.measurement_time(std::time::Duration::from_secs(30));
    for (name, method) in [("gauss-newton", Method::Gn), ("adam-100", Method::Adam)] {
        g.bench_function(name, |b| {
            b.iter(|| run_workload(&w, method, ChamferVariant::Symmetric, 1).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, chamfer);
criterion_main!(benches);
