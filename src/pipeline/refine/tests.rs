//! Unit tests of the refinement steps.
use super::*;
use crate::geometry::{Dimensions, ImageSize, Rect, project_box};

#[test]
fn the_2d_box_gives_the_range_without_the_depth_bias() {
    let p2 = Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2);
    let truth = Box3d {
        location: Point3::new(3.0, 1.65, 25.0),
        dims: Dimensions {
            h: 1.5,
            w: 1.7,
            l: 4.2,
        },
        rotation_y: 0.4,
    };
    let bbox: Rect = project_box(&p2, &truth, ImageSize::KITTI).unwrap();
    // The detector's 3D box 10 % too far along the ray, its 2D box right.
    let mut biased = truth;
    biased.location = truth.location * 1.1;
    let d = Label::new(
        Some(FrameIdx(0)),
        None,
        ObjectClass::Car,
        0.0,
        0,
        0.0,
        bbox,
        biased,
        Some(0.9),
    );
    let (s, sigma) = range_from_box2d(&p2, &d, ImageSize::KITTI, 3.0).unwrap();
    assert!((s * 1.1 - 1.0).abs() < 1e-3, "s = {s}");
    // 2D edges of σ 3 px on a box of h px: σ_s / s = √2·3 / h.
    assert!((sigma / s - std::f64::consts::SQRT_2 * 3.0 / bbox.height()).abs() < 1e-9);
    // Off, or a box cut by the image's bottom edge: none.
    assert!(range_from_box2d(&p2, &d, ImageSize::KITTI, 0.0).is_none());
    let mut cut = d.clone();
    cut.bbox.y2 = 375.0;
    assert!(range_from_box2d(&p2, &cut, ImageSize::KITTI, 3.0).is_none());
}

/// A car driving across in front of a standing camera at 8 m/s, 20 m away: its box in
/// frame `f`.
fn crossing(f: u32) -> Box3d {
    Box3d {
        location: Point3::new(-8.0 + 0.8 * f64::from(f), 1.65, 20.0),
        dims: Dimensions {
            h: 1.5,
            w: 1.7,
            l: 4.2,
        },
        rotation_y: 0.0,
    }
}

/// 30 frames of [`crossing`], detected (exactly) in the frames `seen` keeps.
fn crossing_input(seen: impl Fn(u32) -> bool) -> SequenceInput {
    let p2 = Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2);
    let detections: Vec<Label> = (0..30)
        .filter(|f| seen(*f))
        .map(|f| {
            let b = crossing(f);
            Label::new(
                Some(FrameIdx(f)),
                None,
                ObjectClass::Car,
                0.0,
                0,
                0.0,
                project_box(&p2, &b, ImageSize::KITTI).unwrap(),
                b,
                Some(0.9),
            )
        })
        .collect();
    SequenceInput {
        left_out: Default::default(),
        name: "0000".into(),
        detections,
        poses: EgoPoses {
            source: crate::ego::PoseSource::Poses,
            cam0_from_cami: vec![Matrix4::identity(); 30],
        },
        poses_source: "test".into(),
        p2: Some(p2),
        calib: None,
        lidar: Vec::new(),
        shape_space: None,
        image_size: ImageSize::KITTI,
    }
}

/// The frames of a track's boxes the refinement added, each checked against the truth.
fn filled_frames(r: &RefinedSequence) -> Vec<u32> {
    assert_eq!(r.report.tracks.len(), 1);
    let t = &r.report.tracks[0];
    assert_eq!(t.state, MotionState::Moving);
    let filled: Vec<&ObservationReport> = t.observations.iter().filter(|o| o.propagated).collect();
    for o in &filled {
        let want = crossing(o.frame.0).location;
        assert!(
            (o.refined.location - want).norm() < 0.3,
            "frame {}: {:?}",
            o.frame.0,
            o.refined.location
        );
    }
    filled.iter().map(|o| o.frame.0).collect()
}

/// The car missed in frames 10–17: the moving track's gap is filled on its path (and not
/// with interpolation off).
#[test]
fn a_moving_tracks_gap_is_filled_on_its_path() {
    let input = crossing_input(|f| !(10..18).contains(&f));
    let r = refine_sequence(&input, &RefineConfig::default()).unwrap();
    assert_eq!(filled_frames(&r), (10..18).collect::<Vec<_>>());
    let off = RefineConfig {
        interpolate_moving: false,
        ..RefineConfig::default()
    };
    let r = refine_sequence(&input, &off).unwrap();
    assert!(
        r.report.tracks[0]
            .observations
            .iter()
            .all(|o| !o.propagated)
    );
}

/// The car detected in frames 5–24 only: with `extrapolate_moving` 3 its track goes on
/// along its path for 3 frames past each end (and not by default).
#[test]
fn a_moving_track_is_extended_past_its_ends_on_request() {
    let input = crossing_input(|f| (5..25).contains(&f));
    let r = refine_sequence(&input, &RefineConfig::default()).unwrap();
    assert_eq!(filled_frames(&r), Vec::<u32>::new());
    let on = RefineConfig {
        extrapolate_moving: 3,
        ..RefineConfig::default()
    };
    let r = refine_sequence(&input, &on).unwrap();
    assert_eq!(filled_frames(&r), vec![2, 3, 4, 25, 26, 27]);
}
