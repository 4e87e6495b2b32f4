//! Runs a parsed command: the small ones inline, the others in their module.

use super::*;
use super::{bench_app::*, decide::*, eval::*, refine::*, shape::*};

pub(crate) fn run(cli: Cli) -> Result<ExitCode> {
    let Some(command) = cli.command else {
        #[cfg(feature = "app")]
        {
            time_to_label::app::run(Default::default())?;
            return Ok(ExitCode::SUCCESS);
        }
        #[cfg(not(feature = "app"))]
        return Err(no_app());
    };
    match command {
        #[cfg(feature = "app")]
        Command::Review(v) => {
            time_to_label::app::run(v.launch()?)?;
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(not(feature = "app"))]
        Command::Review(_) | Command::Render { .. } | Command::BenchApp { .. } => Err(no_app()),
        #[cfg(feature = "app")]
        Command::Render {
            view,
            out,
            size,
            timeout,
        } => {
            let (w, h) = size
                .split_once('x')
                .and_then(|(w, h)| Some((w.parse::<f32>().ok()?, h.parse::<f32>().ok()?)))
                .filter(|(w, h)| *w >= 200.0 && *h >= 200.0 && *w <= 8192.0 && *h <= 8192.0)
                .ok_or_else(|| {
                    Error::Usage(format!(
                        "--size {size}: expected WxH, e.g. 1600x1000 (200–8192)"
                    ))
                })?;
            time_to_label::app::render::render_png(
                view.launch()?,
                [w, h],
                &out,
                std::time::Duration::from_secs(timeout),
            )?;
            println!("{}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Sessions { dir } => {
            use time_to_label::review::session::{format_time, list_sessions, sessions_dir};
            let dir = dir.unwrap_or_else(sessions_dir);
            let list = list_sessions(&dir)?;
            if list.is_empty() {
                println!("no sessions in {}", dir.display());
            }
            for s in list {
                match s.error {
                    None => println!(
                        "{}\t{}\t{}\t{}/{} tracks decided\t{}",
                        s.path.display(),
                        s.dataset.display(),
                        s.sequence,
                        s.decided,
                        s.tracks,
                        format_time(s.modified_ms)
                    ),
                    Some(e) => println!("{}\tunreadable: {e}", s.path.display()),
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Export {
            session,
            out,
            force,
            iteration,
        } => {
            use time_to_label::review::Session;
            use time_to_label::review::export::export_session;
            let s = Session::load(&session)?;
            let r = export_session(&s, &session, &out, force, iteration)?;
            println!(
                "{} accepted tracks, {} boxes, {} label_2 files → {}",
                r.tracks,
                r.boxes,
                r.frames,
                r.out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Decide {
            session,
            actions,
            repeat,
        } => run_decide(&session, &actions, repeat),
        Command::Merge { shards, out, force } => {
            let m = time_to_label::pipeline::batch::merge_shards(&shards, &out, force)?;
            println!(
                "{} shards, {} sequences merged → {}",
                m.shards,
                m.sequences.len(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        #[cfg(feature = "app")]
        Command::BenchApp { view, frames, json } => run_bench_app(&view, frames, json.as_deref()),
        Command::Info { root, json } => {
            let ds = Dataset::open(&root)?;
            let report = info::inspect(&ds);
            print!("{}", info::format_report(&report));
            if let Some(out) = json {
                let text = serde_json::to_string_pretty(&report)
                    .map_err(|e| Error::Internal(format!("cannot serialise the report: {e}")))?;
                fsutil::write_atomic(&out, text.as_bytes())?;
            }
            Ok(if report.problems().next().is_some() {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
        Command::Poses {
            root,
            seq,
            source,
            json,
            against,
            detections,
        } => {
            let ds = Dataset::open(&root)?;
            let s = ds.sequence(&seq).ok_or_else(|| {
                Error::Usage(format!(
                    "no sequence {seq} in {}; there are: {}",
                    root.display(),
                    ds.sequence_names().join(", ")
                ))
            })?;
            let t0 = std::time::Instant::now();
            let poses = match (&detections, source) {
                (Some(d), PoseSource::Lidar) => {
                    let file = if d.is_dir() {
                        d.join(format!("{}.txt", s.name))
                    } else {
                        d.clone()
                    };
                    let boxes = match time_to_label::kitti::detections::read_detections(&file)?.1 {
                        time_to_label::kitti::detections::Detections::Boxes3d(v) => v,
                        time_to_label::kitti::detections::Detections::Boxes2d(_) => {
                            return Err(Error::dataset(
                                &file,
                                "2D detections have no boxes to leave out",
                            ));
                        }
                    };
                    time_to_label::ego::icp::sequence_odometry(s, &Default::default(), &boxes)?
                        .poses
                }
                (Some(_), _) => {
                    return Err(Error::Usage("--detections goes with --source lidar".into()));
                }
                (None, _) => time_to_label::ego::sequence_poses(s, source, None)?,
            };
            let took = t0.elapsed().as_secs_f64();
            let end = s.frame_end()? as usize;
            if poses.cam0_from_cami.len() < end {
                println!(
                    "frame {} has no velodyne scan: the lidar poses stop at frame {} of {end}",
                    poses.cam0_from_cami.len(),
                    poses.cam0_from_cami.len().saturating_sub(1)
                );
            }
            let frames: Vec<serde_json::Value> = poses
                .cam0_from_cami
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    let flat: Vec<f64> = (0..4)
                        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
                        .collect();
                    serde_json::json!({"frame": i, "T_cam0_cami": flat})
                })
                .collect();
            let doc = serde_json::json!({"source": source, "frames": frames});
            let text = serde_json::to_string_pretty(&doc)
                .map_err(|e| Error::Internal(format!("cannot serialise the poses: {e}")))?;
            fsutil::write_atomic(&json, text.as_bytes())?;
            println!(
                "{} poses of {} ({:?}, {took:.2} s) written to {}, ego path {:.1} m",
                poses.cam0_from_cami.len(),
                s.qualified_name(),
                source,
                json.display(),
                poses.path_length()
            );
            if let Some(other) = against {
                let reference = time_to_label::ego::sequence_poses(s, other, None)?;
                let d =
                    time_to_label::ego::icp::drift(&poses, &reference, 100.0).ok_or_else(|| {
                        Error::Inputs("fewer than two frames: no drift to measure".into())
                    })?;
                println!(
                    "against {:?} ({:.1} m path, {} segments of {:.0} m): drift {:.2} m per 100 m ({:.2} %), {:.3}° per 100 m; last frame {:.2} m off",
                    other,
                    d.path_m,
                    d.segments,
                    d.segment_m,
                    d.translation_pct,
                    d.translation_pct,
                    d.rotation_deg_per_100m,
                    d.final_error_m
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval(args) => run_eval(args),
        Command::ShapeSpace(cmd) => run_shape(cmd),
        Command::Refine(args) => run_refine(args),
        Command::Bench(BenchCommand::Chamfer {
            workload,
            method,
            variant,
            threads,
            runs,
            json,
        }) => {
            use time_to_label::bench::chamfer_workload;
            let r = chamfer_workload(&workload, method, variant, threads, runs as usize)?;
            println!(
                "{} observations, {:?} {:?}, {} thread(s), {} build: {:.1} obs/s ({:.2} ms/obs); median error {:.3} m / {:.2}° → {:.3} m / {:.2}°; median final loss {:.2}",
                r.observations,
                method,
                variant,
                r.threads,
                r.simd,
                r.obs_per_s,
                1000.0 / r.obs_per_s,
                r.initial_t_error,
                r.initial_yaw_error_deg,
                r.t_error,
                r.yaw_error_deg,
                r.final_loss
            );
            if r.run_seconds.len() > 1 {
                let obs = r.observations as f64;
                let rates: Vec<String> = r
                    .run_seconds
                    .iter()
                    .map(|s| format!("{:.1}", obs / s.max(1e-9)))
                    .collect();
                println!(
                    "the median of {} runs; each run, obs/s: {}",
                    rates.len(),
                    rates.join(" ")
                );
            }
            println!(
                "per observation: {:.1} loss evaluations ({:.1} coarse steps), {:.0} KD-tree queries, {:.0} nearest neighbours reused ({:.0} of them held), {:.0} correspondences carried over unlooked",
                r.linearisations_per_obs,
                r.coarse_steps_per_obs,
                r.queries_per_obs,
                r.reused_per_obs,
                r.held_per_obs,
                r.carried_per_obs
            );
            if let Some(out) = json {
                let text = serde_json::to_string_pretty(&r).map_err(|e| Error::Json {
                    path: out.clone(),
                    source: e,
                })?;
                time_to_label::fsutil::write_atomic(&out, text.as_bytes())?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Demo {
            out,
            seed,
            frames,
            parked,
            moving,
            seq,
            noise,
            output,
        } => {
            use time_to_label::scene::{DemoConfig, write_demo};
            time_to_label::guard::claim(
                &out,
                time_to_label::guard::OutputKind::Demo,
                &[],
                output.allow(),
            )?;
            let noise = noise.model()?;
            let config = DemoConfig {
                seed,
                frames,
                parked,
                moving,
                sequence: seq,
                noise,
            };
            let space = time_to_label::shape::ShapeSpace::builtin()?;
            let t0 = std::time::Instant::now();
            let s = write_demo(&out, &config, &space)?;
            println!(
                "demo sequence written to {} in {:.1} s: {} frames, {} cars, {} ground-truth boxes, {} detections, {} lidar points per scan",
                out.display(),
                t0.elapsed().as_secs_f64(),
                s.frames,
                s.cars,
                s.boxes,
                s.detections,
                s.mean_points
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Perturb {
            gt,
            out,
            seed,
            noise,
            output,
        } => {
            let noise = noise.model()?;
            for (p, n) in
                time_to_label::scene::noise::perturb_path(&gt, &out, seed, &noise, output.allow())?
            {
                println!("{}: {n} detections", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
