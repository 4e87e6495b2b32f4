//! Ego-motion: the transform `T_{i,0}` from the camera of frame i to the camera of frame 0,
//! from oxts (the devkit's convention), from a poses file, or from the lidar ([`icp`]).

pub mod icp;

use crate::error::{Error, Result};
use crate::kitti::calib::Calib;
use crate::kitti::oxts::OxtsPacket;
use crate::kitti::{FrameIdx, Sequence};
use nalgebra::{Matrix3, Matrix4, Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// Earth radius of the devkit's Mercator projection, metres.
pub const EARTH_RADIUS: f64 = 6_378_137.0;

/// Where a sequence's ego poses come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PoseSource {
    /// GPS/IMU packets.
    Oxts,
    /// A poses file (12 numbers per line, camera of frame k → camera of frame 0).
    Poses,
    /// Lidar odometry (scan-to-scan point-to-plane ICP, [`icp`]).
    Lidar,
}

/// Camera-to-first-camera poses of a sequence, one per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct EgoPoses {
    /// Where they came from.
    pub source: PoseSource,
    /// `T_cam0_cami[i]`: rectified camera of frame i → rectified camera of frame 0.
    pub cam0_from_cami: Vec<Matrix4<f64>>,
}

impl EgoPoses {
    /// Camera point of frame `i` → frame 0's camera (`t_glob = T_{i,0} t_i`).
    pub fn to_world(&self, i: usize, p_cam: &Point3<f64>) -> Option<Point3<f64>> {
        self.cam0_from_cami.get(i).map(|t| t.transform_point(p_cam))
    }

    /// The camera centre of frame `i` in frame 0's camera.
    pub fn position(&self, i: usize) -> Option<Point3<f64>> {
        self.to_world(i, &Point3::origin())
    }

    /// Length of the ego path, metres.
    pub fn path_length(&self) -> f64 {
        (1..self.cam0_from_cami.len())
            .filter_map(|i| Some((self.position(i)? - self.position(i - 1)?).norm()))
            .fold(0.0, |a, b| a + b)
    }
}

/// Mercator scale of the devkit: `s = cos(lat_0 · π/180)`.
pub fn mercator_scale(lat0_deg: f64) -> f64 {
    (lat0_deg * PI / 180.0).cos()
}

/// The devkit's `latlonToMercator`: `tx = s·r·π·lon/180`, `ty = s·r·ln(tan(π(90+lat)/360))`.
pub fn lat_lon_to_mercator(lat: f64, lon: f64, scale: f64) -> (f64, f64) {
    let mx = scale * EARTH_RADIUS * PI * lon / 180.0;
    let my = scale * EARTH_RADIUS * (PI * (90.0 + lat) / 360.0).tan().ln();
    (mx, my)
}

/// The inverse of [`lat_lon_to_mercator`].
pub fn mercator_to_lat_lon(mx: f64, my: f64, scale: f64) -> (f64, f64) {
    let lon = mx * 180.0 / (PI * EARTH_RADIUS * scale);
    let lat = 360.0 * (my / (EARTH_RADIUS * scale)).exp().atan() / PI - 90.0;
    (lat, lon)
}

/// `R = Rz(yaw) · Ry(pitch) · Rx(roll)`.
pub fn rotation_rpy(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let rx = Matrix3::new(
        1.0,
        0.0,
        0.0,
        0.0,
        roll.cos(),
        -roll.sin(),
        0.0,
        roll.sin(),
        roll.cos(),
    );
    let ry = Matrix3::new(
        pitch.cos(),
        0.0,
        pitch.sin(),
        0.0,
        1.0,
        0.0,
        -pitch.sin(),
        0.0,
        pitch.cos(),
    );
    let rz = Matrix3::new(
        yaw.cos(),
        -yaw.sin(),
        0.0,
        yaw.sin(),
        yaw.cos(),
        0.0,
        0.0,
        0.0,
        1.0,
    );
    rz * ry * rx
}

/// IMU poses relative to the first frame, `T_0⁻¹ · T_k` (the devkit's `convertOxtsToPose`).
pub fn oxts_to_imu_poses(packets: &[OxtsPacket]) -> Vec<Matrix4<f64>> {
    let Some(first) = packets.first() else {
        return Vec::new();
    };
    let scale = mercator_scale(first.lat());
    let absolute: Vec<Matrix4<f64>> = packets
        .iter()
        .map(|p| {
            let (tx, ty) = lat_lon_to_mercator(p.lat(), p.lon(), scale);
            let mut t = Matrix4::identity();
            t.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&rotation_rpy(p.roll(), p.pitch(), p.yaw()));
            t.fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&Vector3::new(tx, ty, p.alt()));
            t
        })
        .collect();
    let t0_inv = rigid_inverse(&absolute[0]);
    absolute.iter().map(|t| t0_inv * t).collect()
}

/// Inverse of a rigid transform `[R t; 0 1]` as `[Rᵀ −Rᵀt; 0 1]`.
pub fn rigid_inverse(t: &Matrix4<f64>) -> Matrix4<f64> {
    let r = t.fixed_view::<3, 3>(0, 0).transpose();
    let tr = -(r * t.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&tr);
    out
}

/// Camera poses from oxts: `T_{i,0} = T_cam_imu · P_i · T_cam_imu⁻¹`.
pub fn poses_from_oxts(packets: &[OxtsPacket], calib: &Calib) -> Result<EgoPoses> {
    let cam_from_imu = calib.cam_from_imu().ok_or_else(|| Error::MissingKey {
        path: calib.source.clone(),
        key: "Tr_imu_to_velo",
        tried: "Tr_imu_to_velo, Tr_imu_velo (needed to use oxts)".into(),
    })?;
    let imu_from_cam = cam_from_imu
        .try_inverse()
        .ok_or_else(|| Error::NotInvertible {
            path: calib.source.clone(),
            what: "R_rect · Tr_velo_cam · Tr_imu_velo",
        })?;
    Ok(EgoPoses {
        source: PoseSource::Oxts,
        cam0_from_cami: oxts_to_imu_poses(packets)
            .iter()
            .map(|p| cam_from_imu * p * imu_from_cam)
            .collect(),
    })
}

/// Reads a poses file ([`crate::kitti::poses::read_poses_file`]) as ego poses.
pub fn read_poses_file(path: &Path) -> Result<EgoPoses> {
    Ok(EgoPoses {
        source: PoseSource::Poses,
        cam0_from_cami: crate::kitti::poses::read_poses_file(path)?,
    })
}

/// Ego poses of `seq` from `source` (`Poses` uses the sequence's first poses file, or the
/// one named `poses_name`; `Lidar` runs [`icp::sequence_odometry`] with nothing excluded).
pub fn sequence_poses(
    seq: &Sequence,
    source: PoseSource,
    poses_name: Option<&str>,
) -> Result<EgoPoses> {
    let hint = || PathBuf::from(seq.qualified_name());
    match source {
        PoseSource::Oxts => {
            let oxts = seq.oxts()?.ok_or_else(|| {
                Error::dataset(
                    hint(),
                    format!("sequence {} has no oxts", seq.qualified_name()),
                )
            })?;
            poses_from_oxts(&oxts, &*seq.calib(FrameIdx(0))?)
        }
        PoseSource::Lidar => {
            Ok(icp::sequence_odometry(seq, &icp::IcpConfig::default(), &[])?.poses)
        }
        PoseSource::Poses => {
            let file = match poses_name {
                Some(n) => seq.poses_files.iter().find(|p| p.name == n),
                None => seq.poses_files.first(),
            }
            .ok_or_else(|| {
                Error::dataset(
                    hint(),
                    format!("sequence {} has no poses file", seq.qualified_name()),
                )
            })?;
            read_poses_file(&file.path)
        }
    }
}

pub use crate::kitti::poses::format_poses_file;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mercator_round_trip() {
        let s = mercator_scale(49.0);
        let (x, y) = lat_lon_to_mercator(49.011212804408, 8.4228850417969, s);
        let (lat, lon) = mercator_to_lat_lon(x, y, s);
        assert!((lat - 49.011212804408).abs() < 1e-10 && (lon - 8.4228850417969).abs() < 1e-10);
    }

    #[test]
    fn a_packet_one_metre_north_moves_one_metre() {
        let mut a = [0.0; 30];
        a[0] = 49.0;
        a[1] = 8.4;
        let mut b = a;
        // one metre north in Mercator at the reference latitude
        let s = mercator_scale(49.0);
        let (mx, my) = lat_lon_to_mercator(49.0, 8.4, s);
        let (lat, lon) = mercator_to_lat_lon(mx, my + 1.0, s);
        b[0] = lat;
        b[1] = lon;
        let poses = oxts_to_imu_poses(&[OxtsPacket(a), OxtsPacket(b)]);
        assert!((poses[1][(1, 3)] - 1.0).abs() < 1e-6 && poses[1][(0, 3)].abs() < 1e-6);
    }

    #[test]
    fn rigid_inverse_is_inverse() {
        let mut t = Matrix4::identity();
        t.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&rotation_rpy(0.1, -0.2, 1.3));
        t[(0, 3)] = 3.0;
        t[(2, 3)] = -1.0;
        assert!((rigid_inverse(&t) * t - Matrix4::identity()).norm() < 1e-12);
    }
}
