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

/// A car driving across in front of a standing camera, missed in frames 10–17: the
/// moving track's gap is filled on its path (and not with interpolation off).
#[test]
fn a_moving_tracks_gap_is_filled_on_its_path() {
    let p2 = Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2);
    let truth = |f: u32| Box3d {
        location: Point3::new(-8.0 + 0.8 * f64::from(f), 1.65, 20.0),
        dims: Dimensions {
            h: 1.5,
            w: 1.7,
            l: 4.2,
        },
        rotation_y: 0.0,
    };
    let detections: Vec<Label> = (0..30)
        .filter(|f| !(10..18).contains(f))
        .map(|f| {
            let b = truth(f);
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
    let input = SequenceInput {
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
    };
    let cfg = RefineConfig::default();
    let r = refine_sequence(&input, &cfg).unwrap();
    assert_eq!(r.report.tracks.len(), 1);
    let t = &r.report.tracks[0];
    assert_eq!(t.state, MotionState::Moving);
    let filled: Vec<&ObservationReport> = t.observations.iter().filter(|o| o.propagated).collect();
    assert_eq!(
        filled.iter().map(|o| o.frame.0).collect::<Vec<_>>(),
        (10..18).collect::<Vec<_>>()
    );
    for o in filled {
        let want = truth(o.frame.0).location;
        assert!(
            (o.refined.location - want).norm() < 0.3,
            "frame {}: {:?}",
            o.frame.0,
            o.refined.location
        );
    }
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
