//! KITTI's poses-file format: one line per frame, the 12 numbers of a row-major 3×4 rigid
//! transform (camera of frame k → camera of frame 0).

use super::calib::homogeneous;
use super::text::{Fields, lines};
use crate::error::{Error, ParseKind, Result};
use crate::fsutil::read_text;
use nalgebra::Matrix4;
use std::path::Path;

/// Reads a poses file: one line per frame, 12 numbers (row-major 3×4, camera k → camera 0).
pub fn read_poses_file(path: &Path) -> Result<Vec<Matrix4<f64>>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (n, l) in lines(&text) {
        let f = Fields::new(path, n, l, false);
        f.expect_columns(&[12], None)?;
        let v = (0..12).map(|i| f.f64(i)).collect::<Result<Vec<_>>>()?;
        let m = homogeneous(&v);
        let det = m.fixed_view::<3, 3>(0, 0).determinant();
        if (det - 1.0).abs() > 0.05 {
            return Err(Error::parse(
                path,
                n,
                ParseKind::BadLine(format!(
                    "the rotation part has determinant {det:.4}, not 1: not a rigid pose"
                )),
            ));
        }
        out.push(m);
    }
    if out.is_empty() {
        return Err(Error::dataset(path, "the poses file has no poses"));
    }
    Ok(out)
}

/// Writes poses in the poses-file format (12 numbers per line).
pub fn format_poses_file(poses: &[Matrix4<f64>]) -> String {
    let mut s = String::new();
    for m in poses {
        let row: Vec<String> = (0..3)
            .flat_map(|r| (0..4).map(move |c| (r, c)))
            .map(|(r, c)| format!("{:.9e}", m[(r, c)]))
            .collect();
        s.push_str(&row.join(" "));
        s.push('\n');
    }
    s
}
