//! `ttl refine`.

use super::*;

pub(super) fn run_refine(a: RefineArgs) -> Result<ExitCode> {
    use time_to_label::pipeline::batch::{PosesChoice, refine_dataset, select_sequences};
    let mut cfg = refine_settings(
        a.preset,
        a.config.as_deref(),
        a.shape_space.as_deref(),
        a.ignore_codes,
    )?;
    if let Some(m) = a.mode {
        cfg.mode = m;
    }
    if let Some(r) = a.motion_rule {
        cfg.motion_rule = r;
    }
    if let Some(m) = a.motion_model {
        cfg.motion_model = m;
    }
    let poses: PosesChoice = match a.poses.parse() {
        Ok(p) => p,
        Err(never) => match never {},
    };
    use time_to_label::guard as fsguard;
    for (what, p) in [
        ("dataset", &a.root),
        ("--detections", &a.detections),
        ("--out", &a.out),
    ] {
        if p.to_str().is_none() {
            return Err(Error::dataset(
                p,
                format!(
                    "the {what} path is not UTF-8 text, so the run record (JSON) cannot name it; rename the folder"
                ),
            ));
        }
    }
    let ds = Dataset::open(&a.root)?;
    let mut inputs = vec![
        fsguard::Input::Dataset(&a.root),
        fsguard::Input::Read(&a.detections),
    ];
    if let PosesChoice::Dir(d) = &poses {
        inputs.push(fsguard::Input::Read(d));
    }
    fsguard::claim(
        &a.out,
        fsguard::OutputKind::Refine,
        &inputs,
        a.output.allow(),
    )?;
    if ds.layout == time_to_label::kitti::Layout::Object {
        let t0 = std::time::Instant::now();
        let s =
            time_to_label::pipeline::batch::refine_object_layout(&ds, &a.detections, &cfg, &a.out)?;
        println!(
            "{} samples, {} detections: {} refined by the Chamfer term, {} with too few points; {:.2} s → {}",
            s.frames,
            s.detections,
            s.refined,
            s.too_few_points,
            t0.elapsed().as_secs_f64(),
            a.out.join("label_2").display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    use time_to_label::pipeline::batch::{
        RUN_SCHEMA, RunRecord, check_detections_for, fingerprints, parse_shard, plan_resume, shard,
        write_run_record,
    };
    let (si, sn) = match &a.shard {
        Some(s) => parse_shard(s)?,
        None => (0, 1),
    };
    let mut all = select_sequences(&ds, &a.seq)?;
    if a.seq == "all" && !a.detections.is_file() {
        let (with, without) = time_to_label::pipeline::batch::with_detections(all, &a.detections)?;
        if !without.is_empty() {
            println!(
                "{} sequences have no detections file in {} and are left out: {}",
                without.len(),
                a.detections.display(),
                without.join(", ")
            );
        }
        all = with;
    }
    // The detector's per-car depth-scale spread and the scale the static cars of each kind
    // of poses share, measured over every sequence asked for: recorded in the
    // configuration (so in the inputs' fingerprints and each report).
    let asked = cfg.clone();
    let cfg = time_to_label::pipeline::batch::with_run_depth_scales(
        &ds,
        &all,
        &a.detections,
        &poses,
        &cfg,
    )?;
    if let (None, Some(s)) = (
        asked.static_depth_scale_spread,
        cfg.static_depth_scale_spread,
    ) {
        println!(
            "the detector's per-car depth scales spread by σ = {:.1} %, measured over the {} sequences asked for (the median of theirs; each report's configuration records it)",
            100.0 * s,
            all.len()
        );
    }
    for (kind, c) in &cfg.static_depth_scale_common {
        if !asked.static_depth_scale_common.contains_key(kind) {
            println!(
                "the static cars of the sequences with {kind} poses share a depth scale of {:+.1} % (the poses' scale error; the median of the sequences', recorded in each report's configuration)",
                100.0 * c
            );
        }
    }
    let assigned = shard(&all, si, sn);
    check_detections_for(&a.detections, &assigned)?;
    let inputs = fingerprints(&ds, &assigned, &a.detections, &poses, &cfg)?;
    let plan = plan_resume(&a.out, &assigned, &inputs, a.force)?;
    if !plan.skip.is_empty() {
        println!(
            "{} sequences already finished in {} from the same inputs (skipped; --force redoes them): {}",
            plan.skip.len(),
            a.out.display(),
            plan.skip.join(", ")
        );
    }
    // The record first, so that a run cut short still says what it was.
    write_run_record(
        &a.out,
        &RunRecord {
            schema: RUN_SCHEMA.into(),
            shard: (si, sn),
            sequences: assigned,
            dataset: std::fs::canonicalize(&a.root).unwrap_or_else(|_| a.root.clone()),
            config: cfg.clone(),
            detections: a.detections.clone(),
            poses: a.poses.clone(),
            version: env!("CARGO_PKG_VERSION").into(),
            inputs: inputs.clone(),
        },
    )?;
    let t0 = std::time::Instant::now();
    let done = refine_dataset(
        &ds,
        &plan.refine,
        &a.detections,
        &poses,
        &cfg,
        &a.out,
        true,
        Some(&inputs),
    )?;
    for s in &done {
        println!(
            "{}: {} detections → {} boxes; tracks {} static, {} moving, {} undecided (poses: {})",
            s.sequence,
            s.detections,
            s.boxes,
            s.tracks_per_state[0],
            s.tracks_per_state[1],
            s.tracks_per_state[2],
            s.poses
        );
        if let Some(w) = s.left_out.describe() {
            println!("{}: {w}", s.sequence);
        }
    }
    println!(
        "{} sequences refined in {:.2} s → {}",
        done.len(),
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
