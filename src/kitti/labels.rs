//! `label_2` (object, one file per frame) and `label_02` (tracking, one file per sequence)
//! reading and writing, with detections' `score` and extra columns.
//!
//! Writers round-trip: a field that was not edited since it was read is written back with
//! the exact token that was read.

use super::text::{Fields, lines};
use crate::error::{ParseKind, Result};
use crate::fsutil::{read_text, write_atomic};
use crate::geometry::{Box3d, Dimensions, Rect, wrap_angle};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// A frame index within a sequence (or a sample id in the object layout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct FrameIdx(pub u32);

/// A track id in a `label_02` file (`-1` in the file is "no track" and is `None` instead).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct TrackId(pub u32);

impl fmt::Display for FrameIdx {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}
impl fmt::Display for TrackId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// KITTI object classes (`Person` is the tracking benchmark's name for a sitting person).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum ObjectClass {
    /// Car.
    Car,
    /// Van (a neighbouring class of Car in evaluation).
    Van,
    /// Truck.
    Truck,
    /// Pedestrian.
    Pedestrian,
    /// Person_sitting (object) / Person (tracking).
    PersonSitting,
    /// Cyclist.
    Cyclist,
    /// Tram.
    Tram,
    /// Misc.
    Misc,
    /// A region not to evaluate.
    DontCare,
    /// Any other name, kept as written.
    Other(String),
}

impl ObjectClass {
    /// Parses a class name case-insensitively.
    pub fn parse(s: &str) -> Self {
        match s.to_ascii_lowercase().as_str() {
            "car" => Self::Car,
            "van" => Self::Van,
            "truck" => Self::Truck,
            "pedestrian" => Self::Pedestrian,
            "person_sitting" | "person" => Self::PersonSitting,
            "cyclist" => Self::Cyclist,
            "tram" => Self::Tram,
            "misc" => Self::Misc,
            "dontcare" => Self::DontCare,
            _ => Self::Other(s.to_string()),
        }
    }

    /// The canonical KITTI name.
    pub fn as_str(&self) -> &str {
        match self {
            Self::Car => "Car",
            Self::Van => "Van",
            Self::Truck => "Truck",
            Self::Pedestrian => "Pedestrian",
            Self::PersonSitting => "Person_sitting",
            Self::Cyclist => "Cyclist",
            Self::Tram => "Tram",
            Self::Misc => "Misc",
            Self::DontCare => "DontCare",
            Self::Other(s) => s,
        }
    }
}

impl fmt::Display for ObjectClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One object (ground truth or detection) in KITTI label format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Label {
    /// Frame (tracking files; `None` in per-frame object files).
    pub frame: Option<FrameIdx>,
    /// Track id (tracking files; `None` for `-1` and in object files).
    pub track_id: Option<TrackId>,
    /// Class.
    pub class: ObjectClass,
    /// Truncation: 0..1 float (object) or 0/1/2 (tracking); −1 for DontCare.
    pub truncated: f64,
    /// Occlusion level 0..3; −1 for DontCare or unknown.
    pub occluded: i32,
    /// Observation angle, radians (−10 = not set).
    pub alpha: f64,
    /// 2D box in image 2, pixels.
    pub bbox: Rect,
    /// 3D box in the camera frame.
    pub box3d: Box3d,
    /// Detection score (absent in ground truth).
    pub score: Option<f64>,
    /// Columns after the score (e.g. a shape code).
    pub extra: Vec<f64>,
    /// The tokens as read, to write unedited fields back unchanged.
    #[serde(skip)]
    source: Option<Vec<String>>,
}

/// Which file layout a label line uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LabelFormat {
    /// `label_2`: `type trunc occ alpha x1 y1 x2 y2 h w l x y z ry [score [extra…]]`.
    Object,
    /// `label_02`: `frame track_id` then the object columns.
    Tracking,
}

impl LabelFormat {
    fn offset(self) -> usize {
        match self {
            Self::Object => 0,
            Self::Tracking => 2,
        }
    }
}

/// The KITTI "not set" angle.
pub const ANGLE_UNSET: f64 = -10.0;

fn wrap_unless_unset(a: f64) -> f64 {
    if a == ANGLE_UNSET { a } else { wrap_angle(a) }
}

impl Label {
    /// Makes a label with no source tokens (everything is written fresh).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        frame: Option<FrameIdx>,
        track_id: Option<TrackId>,
        class: ObjectClass,
        truncated: f64,
        occluded: i32,
        alpha: f64,
        bbox: Rect,
        box3d: Box3d,
        score: Option<f64>,
    ) -> Self {
        Self {
            frame,
            track_id,
            class,
            truncated,
            occluded,
            alpha,
            bbox,
            box3d,
            score,
            extra: Vec::new(),
            source: None,
        }
    }

    /// Parses one line. Angles outside [−π, π] (other than −10, "not set") are wrapped.
    pub fn parse_line(path: &Path, line: usize, text: &str, format: LabelFormat) -> Result<Self> {
        let f = Fields::new(path, line, text, false);
        let o = format.offset();
        f.expect_columns(&[15 + o, 16 + o], Some(17 + o))?;
        let (frame, track_id) = match format {
            LabelFormat::Object => (None, None),
            LabelFormat::Tracking => {
                let frame = FrameIdx(f.frame(0)?);
                let id = f.i64(1)?;
                let track = match id {
                    -1 => None,
                    v if v >= 0 && v <= i64::from(u32::MAX) => Some(TrackId(v as u32)),
                    v => {
                        return Err(f.err(ParseKind::OutOfRange {
                            column: 2,
                            what: format!("track id {v} must be −1 or a non-negative integer"),
                        }));
                    }
                };
                (Some(frame), track)
            }
        };
        let num = |i: usize| f.f64(o + i);
        let truncated = num(1)?;
        if !(-1.0..=2.0).contains(&truncated) {
            return Err(f.err(ParseKind::OutOfRange {
                column: o + 2,
                what: format!("truncation {truncated} is outside −1…2"),
            }));
        }
        let occluded = f.int_like(o + 2)?;
        if !(-1..=3).contains(&occluded) {
            return Err(f.err(ParseKind::OutOfRange {
                column: o + 3,
                what: format!("occlusion {occluded} is outside −1…3"),
            }));
        }
        let bbox = Rect {
            x1: num(4)?,
            y1: num(5)?,
            x2: num(6)?,
            y2: num(7)?,
        };
        let dims = Dimensions {
            h: num(8)?,
            w: num(9)?,
            l: num(10)?,
        };
        // KITTI marks "no 3D box" with three equal negative dimensions (−1 in label_2,
        // −1000 in label_02's DontCare rows); any other negative dimension is an error.
        let class = ObjectClass::parse(f.str(o));
        let unset = dims.h < 0.0 && dims.h == dims.w && dims.w == dims.l;
        for (k, v) in [(8, dims.h), (9, dims.w), (10, dims.l)] {
            if v < 0.0 && !unset && class != ObjectClass::DontCare {
                return Err(f.err(ParseKind::OutOfRange {
                    column: o + k + 1,
                    what: format!(
                        "box dimension {v} is negative (only the \"no 3D box\" marker −1 −1 −1 may be)"
                    ),
                }));
            }
        }
        let location = Point3::new(num(11)?, num(12)?, num(13)?);
        let score = if f.tokens.len() > 15 + o {
            Some(num(15)?)
        } else {
            None
        };
        let extra = (16 + o..f.tokens.len())
            .map(|i| f.f64(i))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            frame,
            track_id,
            class,
            truncated,
            occluded: occluded as i32,
            alpha: wrap_unless_unset(num(3)?),
            bbox,
            box3d: Box3d {
                location,
                dims,
                rotation_y: wrap_unless_unset(num(14)?),
            },
            score,
            extra,
            source: Some(f.tokens.iter().map(|s| s.to_string()).collect()),
        })
    }

    /// The line for `format` (no newline). Unedited fields keep the token they were read with.
    pub fn to_line(&self, format: LabelFormat) -> String {
        let src = self.source.as_deref();
        // The source tokens are only reused when they were read in the same layout.
        let src_offset = src.map(|s| {
            if s.len() >= 17 && s[0].parse::<u32>().is_ok() && s[1].parse::<i64>().is_ok() {
                2
            } else {
                0
            }
        });
        let src = src.zip(src_offset);
        let token = |i: usize| src.and_then(|(s, off)| s.get(off + i).map(String::as_str));
        let float = |i: usize, v: f64, decimals: usize| -> String {
            if let Some(t) = token(i)
                && let Ok(parsed) = t.parse::<f64>()
            {
                let same = parsed == v
                    || ((i == 3 || i == 14) && parsed != ANGLE_UNSET && wrap_angle(parsed) == v);
                if same {
                    return t.to_string();
                }
            }
            format!("{v:.decimals$}")
        };
        let mut out: Vec<String> = Vec::with_capacity(18 + self.extra.len());
        if format == LabelFormat::Tracking {
            let frame = self.frame.map_or(0, |f| f.0);
            out.push(match src {
                Some((s, 2)) if s[0].parse::<u32>() == Ok(frame) => s[0].clone(),
                _ => frame.to_string(),
            });
            let id = self.track_id.map_or(-1, |t| i64::from(t.0));
            out.push(match src {
                Some((s, 2)) if s[1].parse::<i64>() == Ok(id) => s[1].clone(),
                _ => id.to_string(),
            });
        }
        out.push(match token(0) {
            Some(t) if ObjectClass::parse(t) == self.class => t.to_string(),
            _ => self.class.as_str().to_string(),
        });
        let (trunc_decimals, dec) = match format {
            LabelFormat::Object => (2, 2),
            LabelFormat::Tracking => (0, 6),
        };
        out.push(float(1, self.truncated, trunc_decimals));
        out.push(match token(2) {
            Some(t) if t.parse::<f64>().ok() == Some(f64::from(self.occluded)) => t.to_string(),
            _ => self.occluded.to_string(),
        });
        out.push(float(3, self.alpha, dec));
        let b = self.box3d;
        let vals = [
            self.bbox.x1,
            self.bbox.y1,
            self.bbox.x2,
            self.bbox.y2,
            b.dims.h,
            b.dims.w,
            b.dims.l,
            b.location.x,
            b.location.y,
            b.location.z,
            b.rotation_y,
        ];
        for (k, v) in vals.into_iter().enumerate() {
            out.push(float(4 + k, v, dec));
        }
        if let Some(s) = self.score {
            out.push(float(15, s, 6));
        }
        for (k, v) in self.extra.iter().enumerate() {
            out.push(float(16 + k, *v, 6));
        }
        out.join(" ")
    }

    /// Whether this is a DontCare region.
    pub fn is_dont_care(&self) -> bool {
        self.class == ObjectClass::DontCare
    }
}

/// Reads a per-frame `label_2` file (ground truth or detections).
pub fn read_label_2(path: &Path) -> Result<Vec<Label>> {
    let text = read_text(path)?;
    parse_label_2(path, &text)
}

/// Parses a per-frame `label_2` file's text.
pub fn parse_label_2(path: &Path, text: &str) -> Result<Vec<Label>> {
    lines(text)
        .map(|(n, l)| Label::parse_line(path, n, l, LabelFormat::Object))
        .collect()
}

/// Reads a per-sequence `label_02` file. Frames must not decrease; when `frames` is known, a
/// frame at or past it is an error.
pub fn read_label_02(path: &Path, frames: Option<u32>) -> Result<Vec<Label>> {
    let text = read_text(path)?;
    parse_label_02(path, &text, frames)
}

/// Parses a per-sequence `label_02` file's text (see [`read_label_02`]).
pub fn parse_label_02(path: &Path, text: &str, frames: Option<u32>) -> Result<Vec<Label>> {
    let mut out = Vec::new();
    let mut previous: Option<u32> = None;
    for (n, l) in lines(text) {
        let label = Label::parse_line(path, n, l, LabelFormat::Tracking)?;
        let frame = label.frame.map_or(0, |f| f.0);
        if let Some(p) = previous
            && frame < p
        {
            return Err(crate::error::Error::parse(
                path,
                n,
                ParseKind::FramesOutOfOrder {
                    previous: p,
                    found: frame,
                },
            ));
        }
        if let Some(total) = frames
            && frame >= total
        {
            return Err(crate::error::Error::parse(
                path,
                n,
                ParseKind::FrameOutOfRange {
                    frame,
                    frames: total,
                },
            ));
        }
        previous = Some(frame);
        out.push(label);
    }
    Ok(out)
}

/// The text of a label file in `format`, one line per label, each ending in a newline.
pub fn format_labels(labels: &[Label], format: LabelFormat) -> String {
    let mut s = String::new();
    for l in labels {
        s.push_str(&l.to_line(format));
        s.push('\n');
    }
    s
}

/// Writes a `label_2` file atomically.
pub fn write_label_2(path: &Path, labels: &[Label]) -> Result<()> {
    write_atomic(path, format_labels(labels, LabelFormat::Object).as_bytes())
}

/// Writes a `label_02` file atomically.
pub fn write_label_02(path: &Path, labels: &[Label]) -> Result<()> {
    write_atomic(
        path,
        format_labels(labels, LabelFormat::Tracking).as_bytes(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Error;

    const GT: &str = "0 0 Van 0 0 -1.793451 296.744956 161.752147 455.226042 292.372804 2.000000 1.823255 4.433886 -4.552284 1.858523 13.410495 -2.115488";

    #[test]
    fn tracking_line_round_trips_and_edits_rewrite_one_field() {
        let p = Path::new("x.txt");
        let mut l = Label::parse_line(p, 1, GT, LabelFormat::Tracking).unwrap();
        assert_eq!(l.to_line(LabelFormat::Tracking), GT);
        assert_eq!(l.class, ObjectClass::Van);
        assert_eq!(l.track_id, Some(TrackId(0)));
        l.box3d.location.z = 14.0;
        let out = l.to_line(LabelFormat::Tracking);
        assert!(out.contains(" 1.858523 14.000000 -2.115488"), "{out}");
    }

    #[test]
    fn unwrapped_angles_are_wrapped_on_read() {
        let line = "0 -1 Car -1 -1 -8.0728 299.5648 166.8018 457.8472 299.3745 2.0278 1.8372 4.4899 -4.5203 1.9349 13.4348 -8.3923 6.8229";
        let l = Label::parse_line(Path::new("d.txt"), 1, line, LabelFormat::Tracking).unwrap();
        assert!((l.box3d.rotation_y - (-8.3923 + 2.0 * std::f64::consts::PI)).abs() < 1e-12);
        assert_eq!(l.score, Some(6.8229));
        assert_eq!(l.track_id, None);
        // Unedited: the original token is written back.
        assert_eq!(l.to_line(LabelFormat::Tracking), line);
    }

    #[test]
    fn errors_name_line_and_column() {
        let p = Path::new("l.txt");
        let text = format!("{GT}\n{}", GT.replace("13.410495", "nan"));
        match parse_label_02(p, &text, None) {
            Err(Error::Parse {
                line: 2,
                kind: ParseKind::NotFinite { column: 16, .. },
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        let text = format!("{}\n{GT}", GT.replacen("0 0 Van", "3 0 Van", 1));
        match parse_label_02(p, &text, None) {
            Err(Error::Parse {
                line: 2,
                kind:
                    ParseKind::FramesOutOfOrder {
                        previous: 3,
                        found: 0,
                    },
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        match parse_label_02(p, GT, Some(0)) {
            Err(Error::Parse {
                line: 1,
                kind:
                    ParseKind::FrameOutOfRange {
                        frame: 0,
                        frames: 0,
                    },
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        match parse_label_2(p, "Car 0.00 0 -0.20 712.40 143.00 810.73") {
            Err(Error::Parse {
                line: 1,
                kind: ParseKind::ColumnCount { found: 7, .. },
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
    }
}
