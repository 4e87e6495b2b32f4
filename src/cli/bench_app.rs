//! `ttl bench-app`, and the refusal of the app commands in a build without the app.

use super::*;

/// The refusal of the app commands in a build without the `app` feature.
#[cfg(not(feature = "app"))]
pub(super) fn no_app() -> Error {
    Error::Usage(
        "this ttl was built without the `app` feature (the review app); rebuild with \
         `cargo build --release` (default features)"
            .into(),
    )
}

#[cfg(feature = "app")]
pub(super) fn run_bench_app(
    view: &ViewArgs,
    frames: Option<u32>,
    json: Option<&std::path::Path>,
) -> Result<ExitCode> {
    use time_to_label::app::{demo_root, ensure_demo, worker::prepare_frame};
    use time_to_label::review::session::{open_session, sessions_dir};
    use time_to_label::review::source::ReviewSource;
    let root = match &view.root {
        Some(r) => r.clone(),
        None => {
            let r = demo_root();
            ensure_demo(&r)?;
            r
        }
    };
    let t0 = std::time::Instant::now();
    let source = ReviewSource::open(
        &root,
        view.seq.as_deref(),
        view.detections.as_deref(),
        &view.poses,
    )?;
    let opened = open_session(&sessions_dir().join(source.key().file_name()))?;
    let first = prepare_frame(&source, 0);
    let startup = t0.elapsed().as_secs_f64();
    let n = frames.unwrap_or(source.frames).min(source.frames);
    let mut ms = Vec::new();
    let mut points = 0usize;
    for f in 0..n {
        let p = prepare_frame(&source, f);
        points = points.max(p.points.len());
        ms.push(p.prepare_ms);
    }
    // Live re-refinement: one track with a forced state, as after an override in the app.
    let cfg = time_to_label::pipeline::RefineConfig::default();
    let input = source.refine_input(&cfg)?;
    let t_full = std::time::Instant::now();
    let full = time_to_label::pipeline::refine::refine_sequence(&input, &cfg)?;
    let full_s = t_full.elapsed().as_secs_f64();
    let mut one = Vec::new();
    for t in full.report.tracks.iter().take(8) {
        use time_to_label::pipeline::motion::MotionState;
        let flipped = match t.state {
            MotionState::Static => MotionState::Moving,
            _ => MotionState::Static,
        };
        let o = time_to_label::pipeline::refine::Overrides {
            states: [(t.id, flipped)].into_iter().collect(),
            only: Some([t.id].into_iter().collect()),
        };
        let t0 = std::time::Instant::now();
        time_to_label::pipeline::refine::refine_sequence_with(&input, &cfg, &o)?;
        one.push(t0.elapsed().as_secs_f64() * 1000.0);
    }
    one.sort_by(f64::total_cmp);
    let rerefine_ms = one.get(one.len() / 2).copied().unwrap_or(0.0);
    ms.sort_by(f64::total_cmp);
    let q = |x: f64| {
        ms.get(((ms.len() as f64 - 1.0) * x).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    let peak = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0);
    let report = serde_json::json!({
        "root": root,
        "sequence": source.sequence,
        "frames": n,
        "max_points": points,
        "startup_s": startup,
        "session": matches!(opened, time_to_label::review::Opened::Restored(_)),
        "frame_ms_median": q(0.5),
        "frame_ms_p95": q(0.95),
        "frame_ms_max": q(1.0),
        "peak_rss_mb": peak,
        "first_frame_ms": first.prepare_ms,
        "refine_all_s": full_s,
        "rerefine_one_track_ms_median": rerefine_ms,
    });
    println!(
        "{}: {} frames, up to {} points; start-up {:.3} s; step (load + prepare) median {:.1} ms, p95 {:.1} ms, max {:.1} ms; refinement {:.2} s, one track re-refined in {:.0} ms (median of {}); peak RSS {:.0} MB",
        source.sequence,
        n,
        points,
        startup,
        q(0.5),
        q(0.95),
        q(1.0),
        full_s,
        rerefine_ms,
        one.len(),
        peak
    );
    if let Some(p) = json {
        fsutil::write_atomic(p, report.to_string().as_bytes())?;
    }
    Ok(ExitCode::SUCCESS)
}
