//! GPS/IMU packets (`oxts/SSSS.txt` in tracking, `oxts/data/*.txt` in raw).

use super::text::{Fields, lines};
use crate::error::{Error, ParseKind, Result};
use crate::fsutil::read_text;
use std::path::Path;

/// One oxts packet: the 30 values of a line, in the documented order
/// (lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu
/// posacc velacc navstat numsats posmode velmode orimode).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OxtsPacket(pub [f64; 30]);

impl OxtsPacket {
    /// Latitude, degrees.
    pub fn lat(&self) -> f64 {
        self.0[0]
    }
    /// Longitude, degrees.
    pub fn lon(&self) -> f64 {
        self.0[1]
    }
    /// Altitude, metres.
    pub fn alt(&self) -> f64 {
        self.0[2]
    }
    /// Roll, radians.
    pub fn roll(&self) -> f64 {
        self.0[3]
    }
    /// Pitch, radians.
    pub fn pitch(&self) -> f64 {
        self.0[4]
    }
    /// Heading (0 = east, positive counter-clockwise), radians.
    pub fn yaw(&self) -> f64 {
        self.0[5]
    }
    /// Forward velocity, m/s.
    pub fn vf(&self) -> f64 {
        self.0[8]
    }

    /// Parses one line of 30 numbers.
    pub fn parse_line(path: &Path, line: usize, text: &str) -> Result<Self> {
        let f = Fields::new(path, line, text, false);
        f.expect_columns(&[30], None)?;
        let mut v = [0.0; 30];
        for (i, slot) in v.iter_mut().enumerate() {
            *slot = f.f64(i)?;
        }
        if !(-90.0..=90.0).contains(&v[0]) {
            return Err(f.err(ParseKind::OutOfRange {
                column: 1,
                what: format!("latitude {} is outside −90…90°", v[0]),
            }));
        }
        if !(-180.0..=180.0).contains(&v[1]) {
            return Err(f.err(ParseKind::OutOfRange {
                column: 2,
                what: format!("longitude {} is outside −180…180°", v[1]),
            }));
        }
        Ok(Self(v))
    }

    /// The line as KITTI writes it (space separated, no trailing newline).
    pub fn to_line(&self) -> String {
        self.0
            .iter()
            .enumerate()
            .map(|(i, v)| {
                if i >= 25 {
                    format!("{}", v.round() as i64)
                } else {
                    format!("{v}")
                }
            })
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// Reads a tracking `oxts/SSSS.txt` (one packet per line, per frame).
pub fn read_oxts_file(path: &Path) -> Result<Vec<OxtsPacket>> {
    let text = read_text(path)?;
    let packets = lines(&text)
        .map(|(n, l)| OxtsPacket::parse_line(path, n, l))
        .collect::<Result<Vec<_>>>()?;
    if packets.is_empty() {
        return Err(Error::dataset(path, "the oxts file has no packets"));
    }
    Ok(packets)
}

/// Reads a raw-layout `oxts/data` folder (one file of one line per frame, sorted by name).
pub fn read_oxts_dir(dir: &Path) -> Result<Vec<OxtsPacket>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "txt"))
        .collect();
    files.sort();
    files
        .iter()
        .map(|p| {
            let text = read_text(p)?;
            let mut it = lines(&text);
            let (n, l) = it
                .next()
                .ok_or_else(|| Error::dataset(p, "the oxts file is empty"))?;
            OxtsPacket::parse_line(p, n, l)
        })
        .collect()
}
