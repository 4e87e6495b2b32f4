//! Sharding a run across machines: the shard split, the finished-sequence test, run records
//! and `ttl merge`.

use super::*;

/// Parses a shard spec `I/N` (0 ≤ I < N).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || {
        Error::Usage(format!(
            "--shard {s}: expected I/N with 0 ≤ I < N, e.g. 0/4 (I is 0-based, as JOB_COMPLETION_INDEX)"
        ))
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (
        i.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Shard `i` of `n`: the sequences whose position in name order is `i` modulo `n` — a
/// deterministic split that every machine of a job array computes alike.
pub fn shard(sequences: &[String], i: usize, n: usize) -> Vec<String> {
    let mut sorted = sequences.to_vec();
    sorted.sort();
    sorted.dedup();
    sorted
        .into_iter()
        .enumerate()
        .filter(|(k, _)| k % n == i)
        .map(|(_, s)| s)
        .collect()
}

/// Whether a sequence's output under `out` is complete: its report (written last) reads
/// back and its `label_02` file exists. An interrupted sequence has no report and is redone.
pub fn is_finished(out: &Path, name: &str) -> bool {
    finished_inputs(out, name).is_some()
}

/// `None` when sequence `name` is not finished in `out` ([`is_finished`]), else the inputs
/// its report records (`None` inside for a report of an older version).
pub fn finished_inputs(out: &Path, name: &str) -> Option<Option<InputFingerprint>> {
    let report = out.join("report").join(format!("{name}.json"));
    let labels = out.join("label_02").join(format!("{name}.txt"));
    if !labels.is_file() {
        return None;
    }
    crate::fsutil::read_text(&report)
        .ok()
        .and_then(|t| serde_json::from_str::<super::super::refine::RefineReport>(&t).ok())
        .filter(|r| r.sequence == name)
        .map(|r| r.inputs)
}

/// The run record of one `ttl refine` output folder (`OUT/run.json`), for `ttl merge`.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct RunRecord {
    /// `time-to-label/refine-run`.
    pub schema: String,
    /// The shard, `(i, n)` (`(0, 1)` for an unsharded run).
    pub shard: (usize, usize),
    /// The sequences this run was assigned.
    pub sequences: Vec<String>,
    /// The dataset root.
    pub dataset: PathBuf,
    /// The configuration.
    pub config: RefineConfig,
    /// The detections (a folder or one file), as given.
    #[serde(default)]
    pub detections: PathBuf,
    /// The poses option, as given (`auto`, `oxts`, `lidar` or a folder).
    #[serde(default)]
    pub poses: String,
    /// The version of time-to-label that made the run.
    #[serde(default)]
    pub version: String,
    /// Each assigned sequence's input fingerprint (empty in records of older versions).
    #[serde(default)]
    pub inputs: BTreeMap<String, InputFingerprint>,
}

/// The run record schema name.
pub const RUN_SCHEMA: &str = "time-to-label/refine-run";

/// Writes `OUT/run.json`.
pub fn write_run_record(out: &Path, rec: &RunRecord) -> Result<()> {
    let text = serde_json::to_string_pretty(rec)
        .map_err(|e| Error::Internal(format!("cannot serialise the run record: {e}")))?;
    write_atomic(&out.join("run.json"), text.as_bytes())
}

/// Reads and checks a run record (`OUT/run.json`): its schema, a shard `I/N` with
/// 0 ≤ I < N, plain sequence names.
pub fn read_run_record(p: &Path) -> Result<RunRecord> {
    let rec: RunRecord =
        serde_json::from_str(&crate::fsutil::read_text(p)?).map_err(|e| Error::Json {
            path: p.to_path_buf(),
            source: e,
        })?;
    if rec.schema != RUN_SCHEMA {
        return Err(Error::dataset(p, "not a ttl refine run record"));
    }
    let (i, n) = rec.shard;
    if n == 0 || i >= n {
        return Err(Error::dataset(
            p,
            format!("shard [{i}, {n}] is not a shard I/N with 0 ≤ I < N"),
        ));
    }
    if let Some(bad) = rec
        .sequences
        .iter()
        .chain(rec.inputs.keys())
        .find(|s| !crate::kitti::is_plain_sequence_name(s))
    {
        return Err(Error::dataset(p, format!("{bad:?} is not a sequence name")));
    }
    Ok(rec)
}

/// What `ttl merge` did.
#[derive(Debug, Clone, Serialize)]
pub struct MergeSummary {
    /// Shards merged.
    pub shards: usize,
    /// Sequences, each with the shard folder it came from.
    pub sequences: Vec<(String, PathBuf)>,
}

/// Merges the output folders of all shards of one run into `out` (atomically: a temporary
/// folder renamed at the end), checking that every shard 0..N is there once, that every
/// sequence each was assigned is finished, and that no sequence comes from two shards.
pub fn merge_shards(shards: &[PathBuf], out: &Path, force: bool) -> Result<MergeSummary> {
    let mut records = Vec::new();
    for d in shards {
        records.push((d.clone(), read_run_record(&d.join("run.json"))?));
    }
    let Some((_, first)) = records.first() else {
        return Err(Error::Usage("ttl merge: no shard folders given".into()));
    };
    let n = first.shard.1;
    let mut seen = vec![None::<PathBuf>; n];
    for (d, r) in &records {
        let mut differ = Vec::new();
        if r.shard.1 != n {
            differ.push("shard count");
        }
        if r.dataset != first.dataset {
            differ.push("dataset");
        }
        if r.config != first.config {
            differ.push("configuration");
        }
        if r.detections != first.detections {
            differ.push("detections");
        }
        if r.poses != first.poses {
            differ.push("poses");
        }
        if r.version != first.version {
            differ.push("version");
        }
        if !differ.is_empty() {
            return Err(Error::dataset(
                d,
                format!(
                    "shard {}/{} is from a different run ({} differ from {})",
                    r.shard.0,
                    r.shard.1,
                    differ.join(", "),
                    records[0].0.display()
                ),
            ));
        }
        if let Some(prev) = &seen[r.shard.0] {
            return Err(Error::dataset(
                d,
                format!(
                    "shard {}/{n} is given twice (also {})",
                    r.shard.0,
                    prev.display()
                ),
            ));
        }
        seen[r.shard.0] = Some(d.clone());
    }
    let missing: Vec<String> = seen
        .iter()
        .enumerate()
        .filter(|(_, s)| s.is_none())
        .map(|(i, _)| format!("{i}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(Error::Usage(format!(
            "ttl merge: shards missing: {}",
            missing.join(", ")
        )));
    }
    let mut from: BTreeMap<String, PathBuf> = BTreeMap::new();
    for (d, r) in &records {
        for s in &r.sequences {
            let Some(done) = finished_inputs(d, s) else {
                return Err(Error::dataset(
                    d,
                    format!(
                        "sequence {s} of shard {}/{n} is not finished: rerun that shard",
                        r.shard.0
                    ),
                ));
            };
            if done.as_ref() != r.inputs.get(s) {
                return Err(Error::dataset(
                    d,
                    format!(
                        "sequence {s} of shard {}/{n} was refined from other inputs than its run record says: rerun that shard with --force",
                        r.shard.0
                    ),
                ));
            }
            if let Some(prev) = from.insert(s.clone(), d.clone()) {
                return Err(Error::dataset(
                    d,
                    format!("sequence {s} is in two shards (also {})", prev.display()),
                ));
            }
        }
    }
    let inputs: Vec<crate::guard::Input<'_>> = shards
        .iter()
        .map(|p| crate::guard::Input::Read(p))
        .collect();
    crate::guard::check(
        out,
        crate::guard::OutputKind::Merge,
        &inputs,
        crate::guard::Allow::default(),
    )?;
    let abs = crate::guard::resolve(out);
    if abs.exists() {
        let empty = std::fs::read_dir(&abs)
            .map(|mut r| r.next().is_none())
            .unwrap_or(false);
        if !empty && !force {
            return Err(Error::dataset(
                out,
                "a merge is already there; pass --force to replace it",
            ));
        }
    }
    let parent = abs
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
    let name = abs
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = parent.join(format!(".{name}.merge-tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let summary = MergeSummary {
        shards: n,
        sequences: from.clone().into_iter().collect(),
    };
    let built = (|| -> Result<()> {
        let copy = |src: PathBuf, dst: PathBuf| -> Result<()> {
            let bytes = std::fs::read(&src).map_err(|e| Error::io(&src, e))?;
            write_atomic(&dst, &bytes)
        };
        for (s, d) in &from {
            copy(
                d.join("label_02").join(format!("{s}.txt")),
                tmp.join("label_02").join(format!("{s}.txt")),
            )?;
            copy(
                d.join("report").join(format!("{s}.json")),
                tmp.join("report").join(format!("{s}.json")),
            )?;
        }
        let rec = serde_json::json!({
            "schema": "time-to-label/refine-merge",
            "dataset": first.dataset,
            "config": first.config,
            "detections": first.detections,
            "poses": first.poses,
            "version": first.version,
            "shards": n,
            "sequences": summary.sequences.iter().map(|(s, d)| (s.clone(), d.display().to_string())).collect::<BTreeMap<_, _>>(),
        });
        crate::guard::mark(&tmp, crate::guard::OutputKind::Merge)?;
        write_atomic(&tmp.join("merge.json"), rec.to_string().as_bytes())?;
        if abs.exists() {
            std::fs::remove_dir_all(&abs).map_err(|e| Error::io(&abs, e))?;
        }
        std::fs::rename(&tmp, &abs).map_err(|e| Error::io(&abs, e))
    })();
    if built.is_err() {
        // No half-built folder is left behind, whatever failed.
        let _ = std::fs::remove_dir_all(&tmp);
    }
    built?;
    Ok(summary)
}
