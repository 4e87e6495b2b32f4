//! The one guard every writer passes before it writes a file: nothing the user owns — a
//! dataset's ground truth and sensor folders, the inputs of the run, a folder the tool did
//! not make — is overwritten unless the user says so explicitly.
//!
//! A writer names its output folder, what it writes ([`OutputKind`]) and its inputs. The
//! guard resolves every path (symlinks included, so a link into a dataset counts as the
//! dataset) and refuses, in this order:
//! 1. an output that is an input, lies inside one, or holds one (a `--force` replace would
//!    delete it); inside a dataset root only a folder outside its dataset folders is allowed
//!    ([`Input::Dataset`]);
//! 2. an output that is or lies inside a dataset folder: one holding `label_02`, `label_2`,
//!    `calib`, `oxts`, `velodyne`, `image_02` or `image_2` that is not an output of this tool;
//! 3. an existing, non-empty folder without this tool's mark of the same kind.
//!
//! [`claim`] then writes the mark ([`MARK`]) before anything else, so a run that is cut
//! short leaves a folder the next run recognises as its own.

use crate::error::{Error, Result};
use crate::fsutil::{read_text, write_atomic};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The mark a writer leaves in the folders it makes: `OUT/.time-to-label.json`.
pub const MARK: &str = ".time-to-label.json";
/// The mark's schema name.
pub const MARK_SCHEMA: &str = "time-to-label/output";

/// The folders that make a folder a dataset (a split of it, or a raw drive).
pub const DATASET_FOLDERS: [&str; 7] = [
    "label_02", "label_2", "calib", "oxts", "velodyne", "image_02", "image_2",
];

/// What a writer makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputKind {
    /// `ttl refine`: `label_02/`, `label_2/`, `report/`, `run.json`.
    Refine,
    /// `ttl export`: `label_02/`, `label_2/`, `manifest.json`.
    Export,
    /// `ttl merge`: `label_02/`, `report/`, `merge.json`.
    Merge,
    /// `ttl demo`: a whole dataset.
    Demo,
    /// `ttl perturb` into a folder: `SSSS.txt` detection files.
    Perturb,
    /// A review session file (the app's autosave, `ttl decide`).
    Session,
}

impl OutputKind {
    /// The command that writes it, for messages.
    pub fn command(self) -> &'static str {
        match self {
            Self::Refine => "ttl refine",
            Self::Export => "ttl export",
            Self::Merge => "ttl merge",
            Self::Demo => "ttl demo",
            Self::Perturb => "ttl perturb",
            Self::Session => "the review session",
        }
    }

    /// The record file the folders of earlier versions carry (before [`MARK`]) and its
    /// schema, where there is one.
    fn legacy_record(self) -> Option<(&'static str, &'static str)> {
        match self {
            Self::Refine => Some(("run.json", "time-to-label/refine-run")),
            Self::Export => Some(("manifest.json", "time-to-label/export-manifest")),
            Self::Merge => Some(("merge.json", "time-to-label/refine-merge")),
            Self::Demo => Some(("demo.json", "")),
            Self::Perturb | Self::Session => None,
        }
    }

    const ALL: [OutputKind; 5] = [
        Self::Refine,
        Self::Export,
        Self::Merge,
        Self::Demo,
        Self::Perturb,
    ];
}

/// What the user explicitly allows beyond the guard's rules.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Allow {
    /// Write into an existing folder this tool did not make (rule 3).
    pub existing: bool,
    /// Write into a dataset's folders or over the run's inputs (rules 1 and 2).
    pub ground_truth: bool,
}

/// The mark's content.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Mark {
    schema: String,
    kind: OutputKind,
}

/// `p` made absolute with every symlink of its existing part resolved; the part that does
/// not exist yet is appended as written (`..` resolved against what exists).
pub fn resolve(p: &Path) -> PathBuf {
    use std::path::Component;
    let p = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_else(|_| p.to_path_buf())
    };
    // The missing tail, last component first (`None` for `..`).
    let mut rest: Vec<Option<std::ffi::OsString>> = Vec::new();
    let mut cur = p.clone();
    loop {
        if let Ok(mut out) = std::fs::canonicalize(&cur) {
            for r in rest.iter().rev() {
                match r {
                    Some(name) => out.push(name),
                    None => {
                        out.pop();
                    }
                }
            }
            return out;
        }
        match cur.components().next_back() {
            Some(Component::Normal(n)) => rest.push(Some(n.to_os_string())),
            Some(Component::ParentDir) => rest.push(None),
            Some(Component::CurDir) => {}
            _ => return p,
        }
        match cur.parent() {
            Some(parent) => cur = parent.to_path_buf(),
            None => return p,
        }
    }
}

/// The kind of this tool's output `dir` is, if it is one (by its [`MARK`], or by the
/// record file of an earlier version).
pub fn output_kind(dir: &Path) -> Option<OutputKind> {
    if let Some(m) = read_text(&dir.join(MARK))
        .ok()
        .and_then(|t| serde_json::from_str::<Mark>(&t).ok())
        .filter(|m| m.schema == MARK_SCHEMA)
    {
        return Some(m.kind);
    }
    OutputKind::ALL.into_iter().find(|k| {
        k.legacy_record().is_some_and(|(file, schema)| {
            let p = dir.join(file);
            if schema.is_empty() {
                return p.is_file();
            }
            read_text(&p)
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|v| v.get("schema")?.as_str().map(|s| s == schema))
                .unwrap_or(false)
        })
    })
}

/// Whether `dir` holds dataset folders ([`DATASET_FOLDERS`]) and is not this tool's output.
pub fn looks_like_dataset(dir: &Path) -> bool {
    DATASET_FOLDERS.iter().any(|d| dir.join(d).exists()) && output_kind(dir).is_none()
}

/// Whether `dir` is missing or an empty folder.
fn is_empty_or_missing(dir: &Path) -> bool {
    match std::fs::read_dir(dir) {
        Ok(mut r) => r.next().is_none(),
        Err(e) => e.kind() == std::io::ErrorKind::NotFound,
    }
}

/// What a writer reads, for the guard.
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    /// A file or folder it reads: never written at, inside or around (detections, the
    /// ground truth perturbed, a poses folder, a shard, a session's dataset).
    Read(&'a Path),
    /// A dataset root it reads: never written at or around, nor into its dataset folders
    /// (rule 2); a new folder of the writer's own inside the root (`ROOT/refined`) is
    /// allowed.
    Dataset(&'a Path),
}

impl Input<'_> {
    fn path(&self) -> &Path {
        match self {
            Input::Read(p) | Input::Dataset(p) => p,
        }
    }
}

/// Checks that `kind` may write into the folder `out`, given the run's `inputs`; see the
/// module docs for the rules.
pub fn check(out: &Path, kind: OutputKind, inputs: &[Input<'_>], allow: Allow) -> Result<()> {
    let abs = resolve(out);
    if !allow.ground_truth {
        for input in inputs {
            let inp = resolve(input.path());
            let inside = match input {
                Input::Read(_) => abs.starts_with(&inp),
                Input::Dataset(_) => abs == inp,
            };
            if inside {
                return Err(Error::dataset(
                    out,
                    format!(
                        "refusing to write into the input {} (its files must stay untouched); choose a folder outside it{}",
                        inp.display(),
                        flag_hint(kind, "--overwrite-inputs")
                    ),
                ));
            }
            if inp.starts_with(&abs) {
                return Err(Error::dataset(
                    out,
                    format!(
                        "refusing to write into {}: it holds the input {}; choose a folder beside it",
                        abs.display(),
                        inp.display()
                    ),
                ));
            }
        }
        if let Some(a) = dataset_at_or_above(&abs) {
            return Err(in_dataset(out, a, kind));
        }
        // A demo writes a whole split: `OUT/training` must not be a dataset's either.
        let split = abs.join("training");
        if kind == OutputKind::Demo && looks_like_dataset(&split) {
            return Err(in_dataset(out, &split, kind));
        }
    }
    if abs.exists() && !abs.is_dir() {
        return Err(Error::dataset(
            out,
            "is a file, not a folder; choose a folder for the output",
        ));
    }
    if !allow.existing && !is_empty_or_missing(&abs) {
        match output_kind(&abs) {
            Some(k) if k == kind => {}
            Some(k) => {
                return Err(Error::dataset(
                    out,
                    format!(
                        "the folder holds the output of {}, not of {}; refusing to write into it",
                        k.command(),
                        kind.command()
                    ),
                ));
            }
            None => {
                return Err(Error::dataset(
                    out,
                    format!(
                        "the folder exists and was not made by {}; refusing to write into it (choose a new folder{})",
                        kind.command(),
                        flag_hint(kind, "--allow-existing")
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// `dir` or the nearest of its ancestors that looks like a dataset ([`looks_like_dataset`]).
fn dataset_at_or_above(dir: &Path) -> Option<&Path> {
    dir.ancestors().find(|a| looks_like_dataset(a))
}

/// The refusal of an output `out` at or inside the dataset folder `dataset`.
fn in_dataset(out: &Path, dataset: &Path, kind: OutputKind) -> Error {
    Error::dataset(
        out,
        format!(
            "refusing to write into {}: it holds ground truth or dataset folders (label_02, label_2, calib, …){}",
            dataset.display(),
            flag_hint(kind, "--overwrite-inputs")
        ),
    )
}

/// The explicit flag that lifts a refusal, for the commands that have it.
fn flag_hint(kind: OutputKind, flag: &str) -> String {
    match kind {
        OutputKind::Refine | OutputKind::Perturb | OutputKind::Demo => {
            format!(", or pass {flag} if you mean it")
        }
        OutputKind::Export | OutputKind::Merge | OutputKind::Session => String::new(),
    }
}

/// [`check`], then marks `out` as `kind`'s output (creating the folder), before anything
/// else is written there.
pub fn claim(out: &Path, kind: OutputKind, inputs: &[Input<'_>], allow: Allow) -> Result<()> {
    check(out, kind, inputs, allow)?;
    mark(out, kind)
}

/// Writes `kind`'s mark into `dir` (for folders built elsewhere and renamed into place).
pub fn mark(dir: &Path, kind: OutputKind) -> Result<()> {
    let m = Mark {
        schema: MARK_SCHEMA.into(),
        kind,
    };
    let text = serde_json::to_string(&m).map_err(|e| Error::Json {
        path: dir.join(MARK),
        source: e,
    })?;
    write_atomic(&dir.join(MARK), text.as_bytes())
}

/// Checks that a single output file `file` may be written: its folder must not be (or lie
/// inside) an input or a dataset folder, and it must not be an input itself.
pub fn check_file(file: &Path, kind: OutputKind, inputs: &[&Path], allow: Allow) -> Result<()> {
    if allow.ground_truth {
        return Ok(());
    }
    let abs = resolve(file);
    for input in inputs {
        let inp = resolve(input);
        if abs == inp || abs.starts_with(&inp) {
            return Err(Error::dataset(
                file,
                format!(
                    "refusing to write over the input {}; choose another file{}",
                    inp.display(),
                    flag_hint(kind, "--overwrite-inputs")
                ),
            ));
        }
    }
    match abs.parent().and_then(dataset_at_or_above) {
        Some(a) => Err(in_dataset(file, a, kind)),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn dataset(root: &Path) {
        for d in ["label_02", "calib", "oxts"] {
            std::fs::create_dir_all(root.join("training").join(d)).unwrap();
        }
        std::fs::write(root.join("training/label_02/0000.txt"), "gt").unwrap();
    }

    #[test]
    fn a_dataset_and_its_folders_are_refused() {
        let t = tempfile::tempdir().unwrap();
        let ds = t.path().join("ds");
        dataset(&ds);
        let none = Allow::default();
        for out in ["ds/training", "ds/training/label_02", "ds", "."] {
            let e = check(
                &t.path().join(out),
                OutputKind::Refine,
                &[Input::Dataset(&ds)],
                none,
            );
            assert!(e.is_err(), "{out} was allowed");
        }
        // A folder of its own inside the dataset root: allowed for a dataset, not for a
        // folder read whole.
        let beside_split = ds.join("refined");
        check(
            &beside_split,
            OutputKind::Refine,
            &[Input::Dataset(&ds)],
            none,
        )
        .unwrap();
        assert!(check(&beside_split, OutputKind::Export, &[Input::Read(&ds)], none).is_err());
        // Not an input, but a dataset all the same: refused by its folders.
        let e = check(&ds.join("training"), OutputKind::Perturb, &[], none).unwrap_err();
        assert!(e.to_string().contains("holds ground truth"), "{e}");
        // A link to the ground truth is the ground truth.
        #[cfg(unix)]
        {
            let link = t.path().join("link");
            std::os::unix::fs::symlink(ds.join("training/label_02"), &link).unwrap();
            assert!(check(&link, OutputKind::Perturb, &[], none).is_err());
            assert!(check_file(&link.join("0000.txt"), OutputKind::Perturb, &[], none).is_err());
        }
        // A folder beside the dataset is fine; so is everything when the user says so.
        check(
            &t.path().join("out"),
            OutputKind::Refine,
            &[Input::Dataset(&ds)],
            none,
        )
        .unwrap();
        // A demo into a dataset's root would rewrite its split, even where existing
        // folders are allowed.
        let existing = Allow {
            existing: true,
            ..Allow::default()
        };
        let e = check(&ds, OutputKind::Demo, &[], existing).unwrap_err();
        assert!(e.to_string().contains("holds ground truth"), "{e}");
        let all = Allow {
            existing: true,
            ground_truth: true,
        };
        check(
            &ds.join("training"),
            OutputKind::Refine,
            &[Input::Dataset(&ds)],
            all,
        )
        .unwrap();
    }

    #[test]
    fn a_folder_the_tool_did_not_make_is_refused_until_claimed() {
        let t = tempfile::tempdir().unwrap();
        let out = t.path().join("out");
        std::fs::create_dir_all(&out).unwrap();
        // Empty: fine, and claimed.
        claim(&out, OutputKind::Refine, &[], Allow::default()).unwrap();
        assert_eq!(output_kind(&out), Some(OutputKind::Refine));
        std::fs::write(out.join("x.txt"), "x").unwrap();
        check(&out, OutputKind::Refine, &[], Allow::default()).unwrap();
        // Another command's output, or a user's folder: refused.
        let e = check(&out, OutputKind::Perturb, &[], Allow::default()).unwrap_err();
        assert!(e.to_string().contains("output of ttl refine"), "{e}");
        let mine = t.path().join("mine");
        std::fs::create_dir_all(&mine).unwrap();
        std::fs::write(mine.join("notes.txt"), "mine").unwrap();
        let e = check(&mine, OutputKind::Demo, &[], Allow::default()).unwrap_err();
        assert!(e.to_string().contains("not made by ttl demo"), "{e}");
        let existing = Allow {
            existing: true,
            ..Allow::default()
        };
        check(&mine, OutputKind::Demo, &[], existing).unwrap();
    }

    #[test]
    fn an_output_holding_an_input_is_refused() {
        let t = tempfile::tempdir().unwrap();
        let gt = t.path().join("a/gt");
        std::fs::create_dir_all(&gt).unwrap();
        let e = check(
            &t.path().join("a"),
            OutputKind::Merge,
            &[Input::Read(&gt)],
            Allow::default(),
        );
        assert!(e.unwrap_err().to_string().contains("holds the input"));
        let e = check_file(
            &gt.join("../gt/x.txt"),
            OutputKind::Perturb,
            &[&gt],
            Allow::default(),
        );
        assert!(e.is_err());
    }

    #[test]
    fn resolve_handles_parents_of_missing_parts() {
        let t = tempfile::tempdir().unwrap();
        let base = std::fs::canonicalize(t.path()).unwrap();
        assert_eq!(resolve(&t.path().join("x/../y")), base.join("y"));
        assert_eq!(resolve(&t.path().join("x/./y")), base.join("x/y"));
    }
}
