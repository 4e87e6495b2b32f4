//! Camera and sensor calibration: object, tracking (both key styles) and raw layouts.
//!
//! One place converts between KITTI's frames: velodyne → camera is
//! `R_rect · Tr_velo_cam` (R_rect padded to 4×4), IMU → velodyne is `Tr_imu_velo`, and
//! the image projection is `P2 · x_cam`.

use super::text::parse_f64;
use crate::error::{Error, Result};
use crate::fsutil::read_text;
use crate::geometry::{self, Box3d, ImageSize, Rect};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Point2, Point3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The calibration of one camera rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// Where it was read from (for messages).
    pub source: PathBuf,
    /// Rectified projection matrices P0…P3 (P2 is the left colour camera). Missing ones are
    /// `None` (only P2 is required).
    pub p: [Option<Matrix3x4<f64>>; 4],
    /// Rectifying rotation of the reference camera.
    pub r_rect: Matrix3<f64>,
    /// Velodyne → unrectified reference camera.
    pub ref_from_velo: Matrix4<f64>,
    /// IMU → velodyne, when the file has it.
    pub velo_from_imu: Option<Matrix4<f64>>,
    /// Velodyne → rectified camera (`R_rect · Tr_velo_cam`).
    pub cam_from_velo: Matrix4<f64>,
    /// Rectified camera → velodyne.
    pub velo_from_cam: Matrix4<f64>,
}

/// A typical KITTI left colour camera's projection P2 (row-major 3×4; tracking sequence
/// 0000's): the demo's camera, and the projection of a detector's noise model when a
/// sequence has no calibration of its own.
pub const KITTI_P2: [f64; 12] = [
    721.5377,
    0.0,
    609.5593,
    44.85728,
    0.0,
    721.5377,
    172.854,
    0.2163791,
    0.0,
    0.0,
    1.0,
    0.002745884,
];

/// The demo's calibration file (tracking key style): [`KITTI_P2`] for the colour camera, the
/// velodyne 1.73 m above the ground, the camera 0.27 m ahead and 0.08 m below it, the IMU
/// 0.81 m behind, 0.32 m right and 0.80 m below it.
pub fn demo_calib_text() -> String {
    let p = |name: &str, tx: f64| {
        format!(
            "{name}: 7.215377e+02 0.000000e+00 6.095593e+02 {tx:e} 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
        )
    };
    let p2: Vec<String> = KITTI_P2.iter().map(|v| format!("{v:e}")).collect();
    format!(
        "{}{}P2: {}\n{}R_rect 1 0 0 0 1 0 0 0 1\nTr_velo_cam 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\nTr_imu_velo 1 0 0 -0.81 0 1 0 0.32 0 0 1 -0.80\n",
        p("P0", 0.0),
        p("P1", -3.875744e2),
        p2.join(" "),
        p("P3", -3.395242e2)
    )
}

/// Key spellings accepted for each calibration entry (object style first).
const P_KEYS: [&[&str]; 4] = [&["P0"], &["P1"], &["P2"], &["P3"]];
const R_RECT_KEYS: &[&str] = &["R0_rect", "R_rect", "R_rect_00"];
const VELO_KEYS: &[&str] = &["Tr_velo_to_cam", "Tr_velo_cam"];
const IMU_KEYS: &[&str] = &["Tr_imu_to_velo", "Tr_imu_velo"];

/// A `KEY: v v v` / `KEY v v v` file, values parsed on demand.
struct KeyValues<'a> {
    path: &'a Path,
    entries: HashMap<&'a str, (usize, Vec<&'a str>)>,
}

impl<'a> KeyValues<'a> {
    fn parse(path: &'a Path, text: &'a str) -> Self {
        let mut entries = HashMap::new();
        for (line, l) in super::text::lines(text) {
            let mut it = l.split_whitespace();
            let Some(key) = it.next() else { continue };
            let (key, rest) = match key.strip_suffix(':') {
                Some(k) => (k, it.collect::<Vec<_>>()),
                None => match key.split_once(':') {
                    // `KEY:1.0 2.0` (no space after the colon)
                    Some((k, first)) if !first.is_empty() => {
                        let mut v = vec![first];
                        v.extend(it);
                        (k, v)
                    }
                    _ => (key, it.collect()),
                },
            };
            entries.entry(key).or_insert((line, rest));
        }
        Self { path, entries }
    }

    /// The first of `keys` present, parsed as exactly `n` finite numbers.
    fn get(&self, keys: &[&'static str], n: usize) -> Result<Option<Vec<f64>>> {
        for k in keys {
            if let Some((line, vals)) = self.entries.get(k) {
                if vals.len() != n {
                    return Err(Error::parse(
                        self.path,
                        *line,
                        crate::error::ParseKind::ColumnCount {
                            expected: format!("{k} with {n} values, so {}", n + 1),
                            found: vals.len() + 1,
                        },
                    ));
                }
                let v = vals
                    .iter()
                    .enumerate()
                    .map(|(i, t)| parse_f64(self.path, *line, i + 2, t))
                    .collect::<Result<Vec<_>>>()?;
                return Ok(Some(v));
            }
        }
        Ok(None)
    }

    fn require(&self, keys: &[&'static str], n: usize) -> Result<Vec<f64>> {
        self.get(keys, n)?.ok_or_else(|| Error::MissingKey {
            path: self.path.to_path_buf(),
            key: keys[0],
            tried: keys.join(", "),
        })
    }
}

fn mat3x4(v: &[f64]) -> Matrix3x4<f64> {
    Matrix3x4::from_row_slice(v)
}

/// A 3×4 `[R|t]` row-major slice as a 4×4 homogeneous matrix.
pub fn homogeneous(v: &[f64]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 4>(0, 0).copy_from(&mat3x4(v));
    m
}

/// `R` (9 values) and `T` (3 values) as a 4×4 homogeneous matrix.
fn rt(r: &[f64], t: &[f64]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::from_row_slice(r));
    m[(0, 3)] = t[0];
    m[(1, 3)] = t[1];
    m[(2, 3)] = t[2];
    m
}

impl Calib {
    /// Reads an object- or tracking-style calibration file (either key style).
    pub fn read(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        Self::parse(path, &text)
    }

    /// Parses an object- or tracking-style calibration file's text.
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let kv = KeyValues::parse(path, text);
        let mut p = [None; 4];
        for (i, keys) in P_KEYS.iter().enumerate() {
            p[i] = kv.get(keys, 12)?.map(|v| mat3x4(&v));
        }
        if p[2].is_none() {
            kv.require(P_KEYS[2], 12)?;
        }
        let r_rect = Matrix3::from_row_slice(&kv.require(R_RECT_KEYS, 9)?);
        let ref_from_velo = homogeneous(&kv.require(VELO_KEYS, 12)?);
        let velo_from_imu = kv.get(IMU_KEYS, 12)?.map(|v| homogeneous(&v));
        Self::assemble(path, p, r_rect, ref_from_velo, velo_from_imu)
    }

    /// Reads the raw layout's three files of one recording day
    /// (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`, `calib_imu_to_velo.txt`).
    pub fn read_raw(day_dir: &Path) -> Result<Self> {
        let c2c_path = day_dir.join("calib_cam_to_cam.txt");
        let v2c_path = day_dir.join("calib_velo_to_cam.txt");
        let i2v_path = day_dir.join("calib_imu_to_velo.txt");
        let c2c_text = read_text(&c2c_path)?;
        let c2c = KeyValues::parse(&c2c_path, &c2c_text);
        let mut p = [None; 4];
        for (i, key) in ["P_rect_00", "P_rect_01", "P_rect_02", "P_rect_03"]
            .into_iter()
            .enumerate()
        {
            p[i] = c2c.get(&[key], 12)?.map(|v| mat3x4(&v));
        }
        if p[2].is_none() {
            c2c.require(&["P_rect_02"], 12)?;
        }
        let r_rect = Matrix3::from_row_slice(&c2c.require(&["R_rect_00"], 9)?);
        let v2c_text = read_text(&v2c_path)?;
        let v2c = KeyValues::parse(&v2c_path, &v2c_text);
        let ref_from_velo = rt(&v2c.require(&["R"], 9)?, &v2c.require(&["T"], 3)?);
        let velo_from_imu = if i2v_path.exists() {
            let i2v_text = read_text(&i2v_path)?;
            let i2v = KeyValues::parse(&i2v_path, &i2v_text);
            Some(rt(&i2v.require(&["R"], 9)?, &i2v.require(&["T"], 3)?))
        } else {
            None
        };
        Self::assemble(&c2c_path, p, r_rect, ref_from_velo, velo_from_imu)
    }

    fn assemble(
        path: &Path,
        p: [Option<Matrix3x4<f64>>; 4],
        r_rect: Matrix3<f64>,
        ref_from_velo: Matrix4<f64>,
        velo_from_imu: Option<Matrix4<f64>>,
    ) -> Result<Self> {
        let mut r4 = Matrix4::identity();
        r4.fixed_view_mut::<3, 3>(0, 0).copy_from(&r_rect);
        let cam_from_velo = r4 * ref_from_velo;
        let velo_from_cam = invert(path, &cam_from_velo, "R_rect · Tr_velo_cam")?;
        if let Some(m) = &velo_from_imu {
            invert(path, m, "Tr_imu_velo")?;
        }
        // A camera that cannot project (P2 of zeros, a singular camera matrix) would give no
        // lidar point a pixel: an error here, not an empty selection later.
        if let Some(p2) = &p[2] {
            let k = p2.fixed_view::<3, 3>(0, 0).into_owned();
            let det = k.determinant();
            if !det.is_finite() || det.abs() < 1e-9 {
                return Err(Error::NotInvertible {
                    path: path.to_path_buf(),
                    what: "P2 (its left 3×3, the camera matrix; the camera cannot project)",
                });
            }
        }
        Ok(Self {
            source: path.to_path_buf(),
            p,
            r_rect,
            ref_from_velo,
            velo_from_imu,
            cam_from_velo,
            velo_from_cam,
        })
    }

    /// P2, the left colour camera's projection (always present).
    pub fn p2(&self) -> &Matrix3x4<f64> {
        // `parse` and `read_raw` refuse a calibration without P2.
        self.p[2].as_ref().unwrap_or(&ZERO_P)
    }

    /// Velodyne point → rectified camera frame.
    pub fn velo_to_cam(&self, p_velo: &Point3<f64>) -> Point3<f64> {
        self.cam_from_velo.transform_point(p_velo)
    }

    /// Rectified camera point → velodyne frame.
    pub fn cam_to_velo(&self, p_cam: &Point3<f64>) -> Point3<f64> {
        self.velo_from_cam.transform_point(p_cam)
    }

    /// IMU → rectified camera (`R_rect · Tr_velo_cam · Tr_imu_velo`), when the file has IMU.
    pub fn cam_from_imu(&self) -> Option<Matrix4<f64>> {
        self.velo_from_imu.map(|m| self.cam_from_velo * m)
    }

    /// Projects a camera point into image 2; `None` behind the camera.
    pub fn project_cam(&self, p_cam: &Point3<f64>) -> Option<Point2<f64>> {
        geometry::project(self.p2(), p_cam)
    }

    /// Projects a velodyne point into image 2; `None` behind the camera.
    pub fn project_velo(&self, p_velo: &Point3<f64>) -> Option<Point2<f64>> {
        self.project_cam(&self.velo_to_cam(p_velo))
    }

    /// The image extent of a box (near-plane clipped, clipped to the image).
    pub fn project_box(&self, b: &Box3d, size: ImageSize) -> Option<Rect> {
        geometry::project_box(self.p2(), b, size)
    }
}

static ZERO_P: Matrix3x4<f64> =
    Matrix3x4::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);

fn invert(path: &Path, m: &Matrix4<f64>, what: &'static str) -> Result<Matrix4<f64>> {
    let det = m.determinant();
    if !det.is_finite() || det.abs() < 1e-9 {
        return Err(Error::NotInvertible {
            path: path.to_path_buf(),
            what,
        });
    }
    m.try_inverse().ok_or_else(|| Error::NotInvertible {
        path: path.to_path_buf(),
        what,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ParseKind;

    const OBJ: &str = "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 0\n\
P2: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\nP3: 1 0 0 0 0 1 0 0 0 0 1 0\n\
R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n\
Tr_imu_to_velo: 1 0 0 -0.8 0 1 0 0.3 0 0 1 -0.8\n";

    #[test]
    fn both_key_styles_give_the_same_calibration() {
        let orig = OBJ
            .replace("R0_rect:", "R_rect")
            .replace("Tr_velo_to_cam:", "Tr_velo_cam")
            .replace("Tr_imu_to_velo:", "Tr_imu_velo");
        let a = Calib::parse(Path::new("a.txt"), OBJ).unwrap();
        let b = Calib::parse(Path::new("b.txt"), &orig).unwrap();
        assert_eq!(a.cam_from_velo, b.cam_from_velo);
        assert_eq!(a.velo_from_imu, b.velo_from_imu);
        // velodyne x forward = camera z forward
        let p = a.velo_to_cam(&Point3::new(10.0, 0.0, 0.0));
        assert!((p.z - 9.73).abs() < 1e-12 && (p.y + 0.08).abs() < 1e-12);
        let back = a.cam_to_velo(&p);
        assert!((back - Point3::new(10.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn missing_key_is_named() {
        let text = OBJ.replace("Tr_velo_to_cam", "Tr_other");
        match Calib::parse(Path::new("c.txt"), &text) {
            Err(Error::MissingKey { key, path, .. }) => {
                assert_eq!(key, "Tr_velo_to_cam");
                assert_eq!(path, Path::new("c.txt"));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn short_line_and_bad_number_are_located() {
        let text = OBJ.replace("R0_rect: 1 0 0 0 1 0 0 0 1", "R0_rect: 1 0 0 0 1 0 0 0");
        match Calib::parse(Path::new("c.txt"), &text) {
            Err(Error::Parse {
                line: 5,
                kind: ParseKind::ColumnCount { found: 9, .. },
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        let text = OBJ.replace("P2: 700", "P2: seven");
        match Calib::parse(Path::new("c.txt"), &text) {
            Err(Error::Parse {
                line: 3,
                kind: ParseKind::NotANumber { column: 2, .. },
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn singular_calibration_is_refused() {
        let text = OBJ.replace("R0_rect: 1 0 0 0 1 0 0 0 1", "R0_rect: 1 0 0 0 0 0 0 0 1");
        assert!(matches!(
            Calib::parse(Path::new("c.txt"), &text),
            Err(Error::NotInvertible { .. })
        ));
    }
}
