//! `ttl eval`.

use super::*;

pub(super) fn set_name(p: &std::path::Path) -> String {
    let comps: Vec<String> = p
        .components()
        .rev()
        .take(2)
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    comps.into_iter().rev().collect::<Vec<_>>().join("/")
}

pub(super) fn run_eval(args: EvalArgs) -> Result<ExitCode> {
    use time_to_label::eval::{self, input::LoadOptions};
    let opts = LoadOptions {
        sequences: args.seq.clone(),
        missing_as_empty: args.missing_as_empty,
    };
    let truth = if args.only.is_some() || args.motion.is_some() {
        Some(eval::tracking_truth(&args.gt, &args.seq)?)
    } else {
        None
    };
    let keep = args.only.map(|o| match o {
        OnlyArg::Static => eval::motion::MotionState::Static,
        OnlyArg::Moving => eval::motion::MotionState::Moving,
    });
    let mut rows = Vec::new();
    for det in &args.det {
        let r = match (keep, &truth) {
            (Some(k), Some(t)) => {
                eval::evaluate_dirs_stratified(&args.gt, det, &args.class, &opts, k, t)?
            }
            _ => eval::evaluate_dirs(&args.gt, det, &args.class, &opts)?,
        };
        rows.push((set_name(det), r));
    }
    if let Some(k) = keep {
        println!("AP over ground-truth {k:?} tracks only");
    }
    if rows.len() == 1 {
        print!("{}", rows[0].1.format_table());
    } else {
        let setting = args.table_setting;
        print!("{}", eval::format_sets_table(&rows, setting, true));
        println!();
        print!("{}", eval::format_sets_table(&rows, setting, false));
    }
    if args.tracks {
        let stats = eval::tracking_stats(&args.gt, &args.det[0], &args.class, &opts)?;
        println!();
        print!("{}", stats.format());
    }
    let motion = match (&args.motion, &truth) {
        (Some(p), Some(t)) => {
            let reports = eval::motion::read_reports(p)?;
            let scope = args.motion_gt;
            let table = eval::motion_table_scoped(&reports, t, &args.class, scope)?;
            println!();
            print!("{}", table.format());
            Some(table)
        }
        _ => None,
    };
    if let Some(out) = args.json {
        let one = |r: &eval::ClassResult| serde_json::json!({ r.class.clone(): r.to_json() });
        let mut doc = if rows.len() == 1 {
            one(&rows[0].1)
        } else {
            serde_json::Value::Object(rows.iter().map(|(n, r)| (n.clone(), one(r))).collect())
        };
        if let (Some(m), Some(obj)) = (&motion, doc.as_object_mut()) {
            obj.insert("motion".into(), serde_json::to_value(m).unwrap_or_default());
        }
        if let (Some(k), Some(obj)) = (keep, doc.as_object_mut()) {
            obj.insert("only".into(), serde_json::to_value(k).unwrap_or_default());
        }
        let text = serde_json::to_string_pretty(&doc)
            .map_err(|e| Error::Internal(format!("cannot serialise the results: {e}")))?;
        fsutil::write_atomic(&out, text.as_bytes())?;
    }
    Ok(ExitCode::SUCCESS)
}
