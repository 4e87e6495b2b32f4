//! Detection files: KITTI label format with a score (object or tracking layout), the
//! AB3DMOT CSV, and the 2D-only CSV. The format is recognised from the first line.

use super::labels::{FrameIdx, Label, LabelFormat, ObjectClass, parse_label_02, parse_label_2};
use super::text::{Fields, lines};
use crate::error::{ParseKind, Result};
use crate::fsutil::read_text;
use crate::geometry::{Box3d, Dimensions, Rect, wrap_angle};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A detection with only a 2D box (an image detector's output).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection2d {
    /// Frame.
    pub frame: FrameIdx,
    /// Box in image 2, pixels.
    pub bbox: Rect,
    /// Score.
    pub score: f64,
}

/// The detection file formats the tool reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DetectionFormat {
    /// `label_2` lines with a score (one file per frame).
    KittiObject,
    /// `label_02` lines with a score (one file per sequence).
    KittiTracking,
    /// `frame,type,x1,y1,x2,y2,score,h,w,l,x,y,z,rot_y,alpha` (type 1 Pedestrian, 2 Car,
    /// 3 Cyclist), as AB3DMOT ships its detections.
    Ab3dmotCsv,
    /// `frame,x1,y1,x2,y2,score`: 2D boxes only.
    Csv2d,
}

/// The contents of one detection file.
#[derive(Debug, Clone, PartialEq)]
pub enum Detections {
    /// 3D boxes (any KITTI-format or AB3DMOT file).
    Boxes3d(Vec<Label>),
    /// 2D boxes only.
    Boxes2d(Vec<Detection2d>),
}

impl Detections {
    /// Number of detections.
    pub fn len(&self) -> usize {
        match self {
            Self::Boxes3d(v) => v.len(),
            Self::Boxes2d(v) => v.len(),
        }
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Recognises the format from the first non-blank line (`None` for an empty file).
pub fn sniff_format(text: &str) -> Option<DetectionFormat> {
    let (_, first) = lines(text).next()?;
    if first.contains(',') {
        let n = first.split(',').count();
        return Some(if n <= 6 {
            DetectionFormat::Csv2d
        } else {
            DetectionFormat::Ab3dmotCsv
        });
    }
    let mut it = first.split_whitespace();
    let a = it.next()?;
    let b = it.next().unwrap_or("");
    // A frame column: a whole number (a negative one is then reported as a bad frame, not
    // as the object format's class column).
    Some(if a.parse::<i64>().is_ok() && b.parse::<i64>().is_ok() {
        DetectionFormat::KittiTracking
    } else {
        DetectionFormat::KittiObject
    })
}

/// Reads a detection file of any supported format. An empty file is an empty set of 3D boxes.
pub fn read_detections(path: &Path) -> Result<(DetectionFormat, Detections)> {
    let text = read_text(path)?;
    parse_detections(path, &text)
}

/// Parses a detection file's text (see [`read_detections`]).
pub fn parse_detections(path: &Path, text: &str) -> Result<(DetectionFormat, Detections)> {
    let Some(format) = sniff_format(text) else {
        return Ok((
            DetectionFormat::KittiObject,
            Detections::Boxes3d(Vec::new()),
        ));
    };
    let dets = match format {
        DetectionFormat::KittiObject => Detections::Boxes3d(parse_label_2(path, text)?),
        DetectionFormat::KittiTracking => Detections::Boxes3d(parse_label_02(path, text, None)?),
        DetectionFormat::Ab3dmotCsv => Detections::Boxes3d(
            lines(text)
                .map(|(n, l)| parse_ab3dmot_line(path, n, l))
                .collect::<Result<_>>()?,
        ),
        DetectionFormat::Csv2d => Detections::Boxes2d(
            lines(text)
                .map(|(n, l)| parse_2d_line(path, n, l))
                .collect::<Result<_>>()?,
        ),
    };
    Ok((format, dets))
}

fn ab3dmot_class(code: i64) -> ObjectClass {
    match code {
        1 => ObjectClass::Pedestrian,
        2 => ObjectClass::Car,
        3 => ObjectClass::Cyclist,
        other => ObjectClass::Other(format!("type{other}")),
    }
}

/// Parses one AB3DMOT CSV line.
pub fn parse_ab3dmot_line(path: &Path, line: usize, text: &str) -> Result<Label> {
    let f = Fields::new(path, line, text, true);
    f.expect_columns(&[15], None)?;
    let frame = FrameIdx(f.frame(0)?);
    let class = ab3dmot_class(f.int_like(1)?);
    let bbox = Rect {
        x1: f.f64(2)?,
        y1: f.f64(3)?,
        x2: f.f64(4)?,
        y2: f.f64(5)?,
    };
    let score = f.f64(6)?;
    let dims = Dimensions {
        h: f.f64(7)?,
        w: f.f64(8)?,
        l: f.f64(9)?,
    };
    let location = Point3::new(f.f64(10)?, f.f64(11)?, f.f64(12)?);
    let rotation_y = wrap_angle(f.f64(13)?);
    let alpha = wrap_angle(f.f64(14)?);
    Ok(Label::new(
        Some(frame),
        None,
        class,
        -1.0,
        -1,
        alpha,
        bbox,
        Box3d {
            location,
            dims,
            rotation_y,
        },
        Some(score),
    ))
}

/// Parses one 2D-only CSV line.
pub fn parse_2d_line(path: &Path, line: usize, text: &str) -> Result<Detection2d> {
    let f = Fields::new(path, line, text, true);
    f.expect_columns(&[6], None)?;
    let bbox = Rect {
        x1: f.f64(1)?,
        y1: f.f64(2)?,
        x2: f.f64(3)?,
        y2: f.f64(4)?,
    };
    if bbox.x2 < bbox.x1 || bbox.y2 < bbox.y1 {
        return Err(f.err(ParseKind::OutOfRange {
            column: 2,
            what: "the box has x2 < x1 or y2 < y1".into(),
        }));
    }
    Ok(Detection2d {
        frame: FrameIdx(f.frame(0)?),
        bbox,
        score: f.f64(5)?,
    })
}

/// The label format a detection format's 3D boxes are written back in.
pub fn label_format(format: DetectionFormat) -> LabelFormat {
    match format {
        DetectionFormat::KittiObject => LabelFormat::Object,
        _ => LabelFormat::Tracking,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_are_recognised() {
        let p = Path::new("d.txt");
        let ab = "0,2,298.3125,165.1800,458.2292,293.4391,8.2981,1.9605,1.8137,4.7549,-4.5720,1.8435,13.5308,-2.1125,-1.7867\n";
        let (f, d) = parse_detections(p, ab).unwrap();
        assert_eq!(f, DetectionFormat::Ab3dmotCsv);
        let Detections::Boxes3d(v) = d else { panic!() };
        assert_eq!(v[0].class, ObjectClass::Car);
        assert_eq!(v[0].score, Some(8.2981));
        assert!((v[0].box3d.dims.l - 4.7549).abs() < 1e-12);
        let (f, d) = parse_detections(p, "0,296.02,160.17,452.29,288.37,0.529\n").unwrap();
        assert_eq!(f, DetectionFormat::Csv2d);
        assert_eq!(d.len(), 1);
        let (f, _) = parse_detections(p, "").unwrap();
        assert_eq!(f, DetectionFormat::KittiObject);
    }
}
