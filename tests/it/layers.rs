//! ARCHITECTURE.md's layering, checked: every `crate::` path in a top-level module's
//! non-test code names a module that module may import. The table below is the one in
//! ARCHITECTURE.md ("Layers"); a change to either changes both.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Each top-level module of `src/` and the modules it may import, bottom layer first.
const MAY_IMPORT: &[(&str, &[&str])] = &[
    // Foundation.
    ("error", &[]),
    ("state", &[]),
    ("geometry", &[]),
    ("cpu", &[]),
    ("fsutil", &["error"]),
    ("guard", &["error", "fsutil"]),
    // Data.
    ("kitti", &["error", "fsutil", "geometry"]),
    // Models.
    ("shape", &["error", "fsutil", "geometry"]),
    ("ego", &["error", "fsutil", "geometry", "kitti"]),
    // Work.
    (
        "eval",
        &["error", "fsutil", "geometry", "state", "kitti", "ego"],
    ),
    (
        "pipeline",
        &[
            "error", "fsutil", "geometry", "state", "guard", "kitti", "shape", "ego",
        ],
    ),
    (
        "scene",
        &[
            "error", "fsutil", "geometry", "guard", "kitti", "shape", "ego", "eval",
        ],
    ),
    // Workflows.
    (
        "review",
        &[
            "error", "fsutil", "geometry", "state", "guard", "kitti", "ego", "eval", "pipeline",
        ],
    ),
    ("info", &["error", "fsutil", "kitti", "ego"]),
    ("bench", &["error", "fsutil", "geometry", "cpu", "pipeline"]),
    // Front ends: the review app (the CLI is the binary, outside the library).
    (
        "app",
        &[
            "error", "fsutil", "geometry", "state", "guard", "kitti", "shape", "ego", "eval",
            "pipeline", "scene", "review",
        ],
    ),
];

/// The `.rs` files of a module: `src/NAME.rs` and everything under `src/NAME/`.
fn files_of(src: &Path, name: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let file = src.join(format!("{name}.rs"));
    if file.is_file() {
        out.push(file);
    }
    let mut stack = vec![src.join(name)];
    while let Some(dir) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in rd {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    out
}

/// The top-level modules a file's non-test code names through `crate::`. A file's test
/// module (a `#[cfg(test)]` followed by `mod`) and everything after it is left out, as are
/// files named `tests.rs` and comment lines.
fn imports_of(path: &Path) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    if path.file_name().is_some_and(|n| n == "tests.rs") {
        return out;
    }
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        if t.starts_with("#[cfg(test)]")
            && lines
                .get(i + 1)
                .is_some_and(|n| n.trim_start().starts_with("mod "))
        {
            break;
        }
        if t.starts_with("//") {
            continue;
        }
        let mut rest = t;
        while let Some(k) = rest.find("crate::") {
            rest = &rest[k + "crate::".len()..];
            // `crate::{a::X, b}` names each item of the group.
            let group = match rest.strip_prefix('{') {
                Some(g) => g.split('}').next().unwrap_or(""),
                None => rest,
            };
            for item in group.split(',') {
                let name: String = item
                    .trim()
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                // `crate::Error`, `crate::Result`, `crate::ParseKind`: the root's
                // re-exports of `error`.
                let upper = name.chars().next().is_some_and(|c| c.is_ascii_uppercase());
                if !name.is_empty() {
                    out.insert(if upper { "error".to_string() } else { name });
                }
                if !rest.starts_with('{') {
                    break;
                }
            }
        }
    }
    out
}

#[test]
fn every_module_imports_only_the_layers_below_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let known: BTreeSet<&str> = MAY_IMPORT.iter().map(|(m, _)| *m).collect();
    // Every top-level module of the library is in the table.
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    for line in lib.lines() {
        if let Some(m) = line
            .trim()
            .strip_prefix("pub mod ")
            .or_else(|| line.trim().strip_prefix("mod "))
        {
            let m = m.trim_end_matches(';');
            assert!(
                known.contains(m),
                "src/lib.rs declares `{m}`, which the layer table lacks"
            );
        }
    }
    let mut wrong = Vec::new();
    for (module, allowed) in MAY_IMPORT {
        let files = files_of(&src, module);
        assert!(!files.is_empty(), "no files for module {module}");
        for f in files {
            for used in imports_of(&f) {
                if used != *module && !allowed.contains(&used.as_str()) {
                    wrong.push(format!("{} imports crate::{used}", f.display()));
                }
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports against ARCHITECTURE.md's layers:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_import_scan_sees_a_crate_path_and_skips_tests() {
    let t = tempfile::tempdir().unwrap();
    let f = t.path().join("m.rs");
    std::fs::write(
        &f,
        "use crate::kitti::Label;\nuse crate::{Error, Result};\n// crate::app in a comment\nfn f() { crate::ego::x(); }\n#[cfg(test)]\nmod tests {\n use crate::scene;\n}\n",
    )
    .unwrap();
    let got: Vec<String> = imports_of(&f).into_iter().collect();
    assert_eq!(got, ["ego", "error", "kitti"]);
}
