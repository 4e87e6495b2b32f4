//! `ttl decide`.

use super::*;

/// One `ttl decide` action, parsed strictly: `undo`, `redo`, `accept:ID`, `reject:ID`,
/// `static:ID`, `moving:ID`, `undecided:ID`, `reject-box:ID:FRAME`, `restore-box:ID:FRAME`.
#[derive(Debug, Clone)]
enum DecideStep {
    Undo,
    Redo,
    Act(time_to_label::review::Action),
    /// Accept every pending track whose automatic state is at least this sure, as one step.
    AcceptConfident(f64),
}

fn parse_action(a: &str) -> Result<DecideStep> {
    use time_to_label::kitti::{FrameIdx, TrackId};
    use time_to_label::pipeline::motion::MotionState;
    use time_to_label::review::Action;
    let parts: Vec<&str> = a.split(':').collect();
    let arity = |n: usize, form: &str| -> Result<()> {
        if parts.len() == n {
            Ok(())
        } else {
            Err(Error::Usage(format!(
                "action {a:?}: expected {form} ({} part{}, found {})",
                n,
                if n == 1 { "" } else { "s" },
                parts.len()
            )))
        }
    };
    let num = |i: usize| -> Result<u32> {
        let p = parts.get(i).copied().unwrap_or("");
        p.parse().map_err(|_| {
            Error::Usage(format!(
                "action {a:?}: part {} ({p:?}) is not a track id or frame (a whole number ≥ 0)",
                i + 1
            ))
        })
    };
    let track = |form: &str| -> Result<TrackId> {
        arity(2, form)?;
        Ok(TrackId(num(1)?))
    };
    let boxed = |form: &str| -> Result<(TrackId, FrameIdx)> {
        arity(3, form)?;
        Ok((TrackId(num(1)?), FrameIdx(num(2)?)))
    };
    Ok(match parts[0] {
        "undo" => {
            arity(1, "undo")?;
            DecideStep::Undo
        }
        "redo" => {
            arity(1, "redo")?;
            DecideStep::Redo
        }
        "accept" => DecideStep::Act(Action::Accept {
            track: track("accept:ID")?,
        }),
        "reject" => DecideStep::Act(Action::Reject {
            track: track("reject:ID")?,
        }),
        "static" | "moving" | "undecided" => DecideStep::Act(Action::SetState {
            track: track("STATE:ID")?,
            state: match parts[0] {
                "static" => MotionState::Static,
                "moving" => MotionState::Moving,
                _ => MotionState::Undecided,
            },
        }),
        "accept-confident" => {
            arity(2, "accept-confident:P")?;
            let p = parts[1];
            match p.parse::<f64>() {
                Ok(v) if (0.0..=1.0).contains(&v) => DecideStep::AcceptConfident(v),
                _ => {
                    return Err(Error::Usage(format!(
                        "action {a:?}: {p:?} is not a confidence between 0 and 1 (e.g. accept-confident:0.95)"
                    )));
                }
            }
        }
        "reject-box" => {
            let (track, frame) = boxed("reject-box:ID:FRAME")?;
            DecideStep::Act(Action::RejectBox { track, frame })
        }
        "restore-box" => {
            let (track, frame) = boxed("restore-box:ID:FRAME")?;
            DecideStep::Act(Action::RestoreBox { track, frame })
        }
        other => {
            return Err(Error::Usage(format!(
                "unknown action {other:?}: accept, reject, static, moving, undecided, reject-box, restore-box, accept-confident, undo, redo"
            )));
        }
    })
}

pub(super) fn run_decide(
    path: &std::path::Path,
    actions: &[String],
    repeat: usize,
) -> Result<ExitCode> {
    use time_to_label::review::decision::now_ms;
    use time_to_label::review::session::SessionLock;
    use time_to_label::review::{Action, Session};
    let parsed: Vec<(String, DecideStep)> = actions
        .iter()
        .map(|a| Ok((a.clone(), parse_action(a)?)))
        .collect::<Result<_>>()?;
    // One writer at a time: the lock is held until every action is saved.
    let lock = SessionLock::acquire(path, "ttl decide")?;
    let mut s = Session::load(path)?;
    for (name, step) in &parsed {
        let DecideStep::Act(a) = step else { continue };
        let Some(t) = s.track(a.track()) else {
            return Err(Error::Usage(format!(
                "{}: {name}: no track {} in this session",
                path.display(),
                a.track().0
            )));
        };
        if let Action::RejectBox { frame, .. } | Action::RestoreBox { frame, .. } = a {
            let boxes = t.parsed_labels(path)?;
            if !boxes.iter().any(|l| l.frame == Some(*frame)) {
                return Err(Error::Usage(format!(
                    "{}: {name}: track {} has no box on frame {} (its boxes are on frames {}–{})",
                    path.display(),
                    a.track().0,
                    frame.0,
                    boxes
                        .iter()
                        .filter_map(|l| l.frame)
                        .min()
                        .map_or(0, |f| f.0),
                    boxes
                        .iter()
                        .filter_map(|l| l.frame)
                        .max()
                        .map_or(0, |f| f.0),
                )));
            }
        }
    }
    let mut applied = 0usize;
    for _ in 0..repeat {
        for (name, step) in &parsed {
            let t = now_ms();
            let changed = match step {
                DecideStep::Act(a) => s.decisions.apply(a.clone(), t),
                DecideStep::Undo => s.decisions.undo(t).is_some(),
                DecideStep::Redo => s.decisions.redo(t).is_some(),
                DecideStep::AcceptConfident(p) => {
                    let n = s.accept_confident(*p, t);
                    if n > 0 {
                        println!("accepted {n} tracks whose state is at least {p} sure");
                    }
                    n > 0
                }
            };
            if changed {
                s.modified_ms = t;
                s.save(path, &lock)?;
                applied += 1;
                // Printed only once the save is complete (renamed into place and read back).
                println!("saved {applied}: {name}");
            }
        }
    }
    println!(
        "{applied} changes saved; {}/{} tracks decided",
        s.decided(),
        s.tracks.len()
    );
    Ok(ExitCode::SUCCESS)
}
