//! KITTI raw tracklets (`tracklet_labels.xml`): the ground truth of a raw drive.
//!
//! The raw devkit writes them with boost's XML archive: a `<tracklets>` list of `<item>`s,
//! each an object (`objectType`, `h w l`, `first_frame`) with one `<poses>` `<item>` per
//! frame from `first_frame` on (`tx ty tz` the bottom centre and `rx ry rz` the rotation in
//! the velodyne frame, plus the `occlusion` and `truncation` levels). [`to_labels`] turns
//! them into camera-frame KITTI tracking labels (a `label_02` file's content) with a 2D box
//! projected into image 2, so every command that reads ground truth reads a raw drive too.

use crate::error::{Error, ParseKind, Result};
use crate::geometry::{
    Box3d, Dimensions, ImageSize, Rect, project_box, project_box_unclipped, wrap_angle,
};
use crate::kitti::Calib;
use crate::kitti::labels::{FrameIdx, Label, ObjectClass, TrackId};
use nalgebra::{Point3, Vector3, Vector4};
use quick_xml::events::Event;
use quick_xml::reader::Reader;
use std::path::Path;

/// The file name of a raw drive's tracklets.
pub const TRACKLETS_FILE: &str = "tracklet_labels.xml";

/// One frame of a tracklet, velodyne frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackletPose {
    /// Bottom centre, metres.
    pub t: Vector3<f64>,
    /// Rotation (only `rz`, the yaw about the velodyne z axis, is used by KITTI).
    pub r: Vector3<f64>,
    /// The devkit's occlusion level: −1 unknown, 0 visible, 1 partly, 2 largely occluded.
    pub occlusion: i32,
    /// The devkit's truncation: 0 in the image, 1 truncated, 2 out of the image, 99 ignore.
    pub truncation: i32,
}

/// One object of a drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracklet {
    /// `objectType` (Car, Van, Cyclist, Tram, …).
    pub object_type: String,
    /// Height, width, length, metres.
    pub dims: Dimensions,
    /// The frame of the first pose.
    pub first_frame: u32,
    /// One pose per frame from `first_frame` on.
    pub poses: Vec<TrackletPose>,
}

/// An element of the file: its name, text, children and the line it starts on.
#[derive(Debug, Default)]
struct Node {
    name: String,
    text: String,
    line: usize,
    children: Vec<Node>,
}

impl Node {
    fn child(&self, path: &Path, name: &str) -> Result<&Node> {
        self.children
            .iter()
            .find(|c| c.name == name)
            .ok_or_else(|| {
                bad(
                    path,
                    self.line,
                    format!("<{}> has no <{name}> element", self.name),
                )
            })
    }

    fn items(&self) -> impl Iterator<Item = &Node> {
        self.children.iter().filter(|c| c.name == "item")
    }

    fn number(&self, path: &Path, name: &str) -> Result<f64> {
        let c = self.child(path, name)?;
        let t = c.text.trim();
        let v: f64 = t
            .parse()
            .map_err(|_| bad(path, c.line, format!("<{name}>: {t:?} is not a number")))?;
        if !v.is_finite() || v.abs() > crate::kitti::text::MAX_MAGNITUDE {
            return Err(bad(
                path,
                c.line,
                format!("<{name}>: {t:?} is not a finite number of sensible size"),
            ));
        }
        Ok(v)
    }

    fn integer(&self, path: &Path, name: &str) -> Result<i64> {
        let c = self.child(path, name)?;
        let t = c.text.trim();
        t.parse()
            .map_err(|_| bad(path, c.line, format!("<{name}>: {t:?} is not an integer")))
    }
}

fn bad(path: &Path, line: usize, what: String) -> Error {
    Error::parse(path, line, ParseKind::BadLine(what))
}

fn line_of(text: &str, offset: u64) -> usize {
    let end = (offset as usize).min(text.len());
    text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Parses the XML into a tree of elements (attributes are not used by the format).
fn parse_tree(path: &Path, text: &str) -> Result<Node> {
    let mut reader = Reader::from_str(text);
    reader.config_mut().check_end_names = true;
    let mut stack: Vec<Node> = vec![Node::default()];
    loop {
        let at = reader.buffer_position();
        let ev = reader.read_event().map_err(|e| {
            bad(
                path,
                line_of(text, reader.error_position()),
                format!("not well-formed XML: {e}"),
            )
        })?;
        match ev {
            Event::Start(e) => stack.push(Node {
                name: String::from_utf8_lossy(e.name().as_ref()).into_owned(),
                line: line_of(text, at),
                ..Node::default()
            }),
            Event::Empty(e) => {
                let node = Node {
                    name: String::from_utf8_lossy(e.name().as_ref()).into_owned(),
                    line: line_of(text, at),
                    ..Node::default()
                };
                if let Some(top) = stack.last_mut() {
                    top.children.push(node);
                }
            }
            Event::Text(t) => {
                let s = t
                    .decode()
                    .map_err(|e| bad(path, line_of(text, at), format!("bad text: {e}")))?;
                if let Some(top) = stack.last_mut() {
                    top.text.push_str(&s);
                }
            }
            Event::End(_) => {
                let node = stack
                    .pop()
                    .filter(|_| !stack.is_empty())
                    .ok_or_else(|| bad(path, line_of(text, at), "unbalanced closing tag".into()))?;
                if let Some(top) = stack.last_mut() {
                    top.children.push(node);
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
    if stack.len() != 1 {
        let open = stack
            .last()
            .map(|n| (n.name.clone(), n.line))
            .unwrap_or_default();
        return Err(bad(
            path,
            line_of(text, text.len() as u64),
            format!(
                "the file ends inside <{}> opened on line {}",
                open.0, open.1
            ),
        ));
    }
    Ok(stack.pop().unwrap_or_default())
}

/// Parses a tracklets file's text (`path` names it in errors).
pub fn parse_tracklets(path: &Path, text: &str) -> Result<Vec<Tracklet>> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let root = parse_tree(path, text)?;
    let boost = root.child(path, "boost_serialization").map_err(|_| {
        bad(
            path,
            1,
            "not a KITTI tracklets file: no <boost_serialization> element".into(),
        )
    })?;
    let list = boost.child(path, "tracklets")?;
    let count = list.integer(path, "count")?;
    let mut out = Vec::new();
    for item in list.items() {
        let poses_node = item.child(path, "poses")?;
        let n_poses = poses_node.integer(path, "count")?;
        let mut poses = Vec::new();
        for p in poses_node.items() {
            let pose = TrackletPose {
                t: Vector3::new(
                    p.number(path, "tx")?,
                    p.number(path, "ty")?,
                    p.number(path, "tz")?,
                ),
                r: Vector3::new(
                    p.number(path, "rx")?,
                    p.number(path, "ry")?,
                    p.number(path, "rz")?,
                ),
                occlusion: level(path, p, "occlusion")?,
                truncation: level(path, p, "truncation")?,
            };
            poses.push(pose);
        }
        if poses.len() as i64 != n_poses {
            return Err(bad(
                path,
                poses_node.line,
                format!("<poses> says {n_poses} poses but holds {}", poses.len()),
            ));
        }
        let dims = Dimensions {
            h: item.number(path, "h")?,
            w: item.number(path, "w")?,
            l: item.number(path, "l")?,
        };
        if !(dims.h > 0.0 && dims.w > 0.0 && dims.l > 0.0) {
            return Err(bad(
                path,
                item.line,
                format!(
                    "object size h {} w {} l {} must be positive",
                    dims.h, dims.w, dims.l
                ),
            ));
        }
        let first = item.integer(path, "first_frame")?;
        let first_frame = u32::try_from(first)
            .ok()
            .filter(|f| *f < 1_000_000)
            .ok_or_else(|| {
                bad(
                    path,
                    item.child(path, "first_frame")
                        .map_or(item.line, |c| c.line),
                    format!("<first_frame> {first} is not a frame number (0 to 999999)"),
                )
            })?;
        out.push(Tracklet {
            object_type: item.child(path, "objectType")?.text.trim().to_string(),
            dims,
            first_frame,
            poses,
        });
    }
    if out.len() as i64 != count {
        return Err(bad(
            path,
            list.line,
            format!("<tracklets> says {count} objects but holds {}", out.len()),
        ));
    }
    Ok(out)
}

fn level(path: &Path, p: &Node, name: &str) -> Result<i32> {
    let v = p.integer(path, name)?;
    i32::try_from(v)
        .ok()
        .filter(|v| (-1..=99).contains(v))
        .ok_or_else(|| {
            bad(
                path,
                p.line,
                format!("<{name}> {v} is not a level (−1 to 99)"),
            )
        })
}

/// Reads a tracklets file.
pub fn read_tracklets(path: &Path) -> Result<Vec<Tracklet>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_tracklets(path, &text)
}

/// The truncation level of a box from the share of its projection the image cuts off
/// (0: under 15 %, 1: under 50 %, 2: more), never below the devkit's own flag.
fn truncation_level(calib: &Calib, b: &Box3d, clipped: &Rect, flag: i32) -> i32 {
    let area = |r: &Rect| (r.x2 - r.x1).max(0.0) * (r.y2 - r.y1).max(0.0);
    let cut = match project_box_unclipped(calib.p2(), b) {
        Some(full) if area(&full) > 0.0 => 1.0 - area(clipped) / area(&full),
        _ => 1.0,
    };
    let measured = if cut < 0.15 {
        0
    } else if cut < 0.5 {
        1
    } else {
        2
    };
    measured.max(flag.clamp(0, 2))
}

/// The camera-frame labels of a drive's tracklets (tracking-style: a frame, the tracklet's
/// index as track id, truncation and occlusion levels): one per pose that projects into an
/// image of `size`; poses out of the image (devkit truncation 2, or no visible part) are
/// left out, as in KITTI's tracking labels. Sorted by frame, then track.
pub fn to_labels(tracklets: &[Tracklet], calib: &Calib, size: ImageSize) -> Vec<Label> {
    let mut out = Vec::new();
    for (id, t) in tracklets.iter().enumerate() {
        for (k, p) in t.poses.iter().enumerate() {
            if p.truncation == 2 || p.truncation == 99 {
                continue;
            }
            let c = calib.cam_from_velo * Vector4::new(p.t.x, p.t.y, p.t.z, 1.0);
            // Heading: the velodyne x axis turned by rz, carried into the camera frame.
            let (s, co) = p.r.z.sin_cos();
            let d = calib.cam_from_velo.fixed_view::<3, 3>(0, 0) * Vector3::new(co, s, 0.0);
            let ry = wrap_angle((-d.z).atan2(d.x));
            let b = Box3d {
                location: Point3::new(c.x, c.y, c.z),
                dims: t.dims,
                rotation_y: ry,
            };
            let Some(rect) = project_box(calib.p2(), &b, size) else {
                continue;
            };
            if b.location.z <= 0.0 {
                continue;
            }
            let occluded = if p.occlusion < 0 {
                3
            } else {
                p.occlusion.min(3)
            };
            let alpha = wrap_angle(ry - b.location.x.atan2(b.location.z));
            out.push(Label::new(
                Some(FrameIdx(t.first_frame + k as u32)),
                Some(TrackId(id as u32)),
                ObjectClass::parse(&t.object_type),
                f64::from(truncation_level(calib, &b, &rect, p.truncation)),
                occluded,
                alpha,
                rect,
                b,
                None,
            ));
        }
    }
    out.sort_by_key(|l| (l.frame, l.track_id));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE: &str = r#"<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>
<!DOCTYPE boost_serialization>
<boost_serialization signature="serialization::archive" version="9">
<tracklets class_id="0" tracking_level="0" version="0">
	<count>1</count>
	<item_version>1</item_version>
	<item class_id="1" tracking_level="0" version="1">
		<objectType>Car</objectType>
		<h>1.5</h>
		<w>1.6</w>
		<l>4.0</l>
		<first_frame>3</first_frame>
		<poses class_id="2" tracking_level="0" version="0">
			<count>2</count>
			<item_version>2</item_version>
			<item class_id="3" tracking_level="0" version="2">
				<tx>20.0</tx><ty>1.0</ty><tz>-1.7</tz>
				<rx>0</rx><ry>0</ry><rz>0</rz>
				<state>2</state><occlusion>0</occlusion><occlusion_kf>1</occlusion_kf>
				<truncation>0</truncation>
			</item>
			<item>
				<tx>21.0</tx><ty>1.0</ty><tz>-1.7</tz>
				<rx>0</rx><ry>0</ry><rz>1.5707963</rz>
				<state>1</state><occlusion>-1</occlusion><occlusion_kf>0</occlusion_kf>
				<truncation>2</truncation>
			</item>
		</poses>
		<finished>1</finished>
	</item>
</tracklets>
</boost_serialization>
"#;

    fn calib() -> Calib {
        Calib::parse(
            Path::new("demo calib"),
            &crate::kitti::calib::demo_calib_text(),
        )
        .unwrap()
    }

    #[test]
    fn reads_the_boost_archive() {
        let t = parse_tracklets(Path::new("t.xml"), ONE).unwrap();
        assert_eq!(t.len(), 1);
        assert_eq!(t[0].object_type, "Car");
        assert_eq!(t[0].first_frame, 3);
        assert_eq!(t[0].poses.len(), 2);
        assert_eq!(t[0].poses[1].t, Vector3::new(21.0, 1.0, -1.7));
        assert_eq!(t[0].poses[1].occlusion, -1);
        assert_eq!(t[0].poses[1].truncation, 2);
    }

    #[test]
    fn labels_are_camera_frame_bottom_centres_with_the_heading_turned() {
        let t = parse_tracklets(Path::new("t.xml"), ONE).unwrap();
        let c = calib();
        let labels = to_labels(&t, &c, ImageSize::KITTI);
        // The second pose is out of the image (truncation 2): left out.
        assert_eq!(labels.len(), 1);
        let l = &labels[0];
        assert_eq!(l.frame, Some(FrameIdx(3)));
        assert_eq!(l.track_id, Some(TrackId(0)));
        let back = c.velo_from_cam
            * Vector4::new(
                l.box3d.location.x,
                l.box3d.location.y,
                l.box3d.location.z,
                1.0,
            );
        assert!((back.xyz() - Vector3::new(20.0, 1.0, -1.7)).norm() < 1e-9);
        // Facing the velodyne x axis (forward) is facing the camera's +z: ry = −π/2.
        assert!((l.box3d.rotation_y + std::f64::consts::FRAC_PI_2).abs() < 0.05);
        assert!(l.bbox.x2 > l.bbox.x1 && l.bbox.y2 > l.bbox.y1);
    }

    #[test]
    fn bad_xml_names_the_line() {
        let broken = ONE.replace("<h>1.5</h>", "<h>tall</h>");
        let e = parse_tracklets(Path::new("t.xml"), &broken)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("t.xml:9:") && e.contains("\"tall\""), "{e}");
        let cut = &ONE[..ONE.find("<finished>").unwrap()];
        let e = parse_tracklets(Path::new("t.xml"), cut)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ends inside <item>"), "{e}");
        let wrong = ONE.replace("<count>2</count>", "<count>3</count>");
        let e = parse_tracklets(Path::new("t.xml"), &wrong)
            .unwrap_err()
            .to_string();
        assert!(e.contains("says 3 poses but holds 2"), "{e}");
        let mismatched = ONE.replace("</poses>", "</pose>");
        let e = parse_tracklets(Path::new("t.xml"), &mismatched)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not well-formed XML"), "{e}");
        let e = parse_tracklets(Path::new("t.xml"), "<a></a>")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a KITTI tracklets file"), "{e}");
    }
}
