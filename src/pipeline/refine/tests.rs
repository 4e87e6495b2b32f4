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

/// A Car detection of box `b` in frame `f`, its 2D box the projection, score 0.9.
fn car_label(f: u32, b: Box3d) -> Label {
    let p2 = Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2);
    car_with_box2d(f, b, project_box(&p2, &b, ImageSize::KITTI).unwrap())
}

/// A Car detection of box `b` and 2D box `bbox` in frame `f`, score 0.9.
fn car_with_box2d(f: u32, b: Box3d, bbox: Rect) -> Label {
    Label::new(
        Some(FrameIdx(f)),
        None,
        ObjectClass::Car,
        0.0,
        0,
        0.0,
        bbox,
        b,
        Some(0.9),
    )
}

/// 30 frames of [`crossing`], detected (exactly) in the frames `seen` keeps.
fn crossing_input(seen: impl Fn(u32) -> bool) -> SequenceInput {
    let detections: Vec<Label> = (0..30)
        .filter(|f| seen(*f))
        .map(|f| car_label(f, crossing(f)))
        .collect();
    monocular_input(detections, vec![Matrix4::identity(); 30])
}

/// Sequence 0000 of `detections` with these camera poses, the KITTI camera, no lidar.
fn monocular_input(detections: Vec<Label>, poses: Vec<Matrix4<f64>>) -> SequenceInput {
    SequenceInput {
        left_out: Default::default(),
        name: "0000".into(),
        detections,
        poses: EgoPoses {
            source: crate::ego::PoseSource::Poses,
            cam0_from_cami: poses,
        },
        poses_source: "test".into(),
        p2: Some(Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2)),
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
    // The filled boxes score `filled_score_factor` (½) × the track's mean, 0.9.
    for l in &r.labels {
        let filled = (10..18).contains(&l.frame.map_or(0, |f| f.0));
        let want = if filled { 0.45 } else { 0.9 };
        assert!((l.score.unwrap() - want).abs() < 1e-9, "{l:?}");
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

/// The car detected in frames 5–24 only: with `extrapolate_moving` 3 its track goes on
/// along its path for 3 frames past each end (and not with 0).
#[test]
fn a_moving_track_is_extended_past_its_ends() {
    let input = crossing_input(|f| (5..25).contains(&f));
    let off = RefineConfig {
        extrapolate_moving: 0,
        ..RefineConfig::default()
    };
    let r = refine_sequence(&input, &off).unwrap();
    assert_eq!(filled_frames(&r), Vec::<u32>::new());
    let on = RefineConfig {
        extrapolate_moving: 3,
        ..RefineConfig::default()
    };
    let r = refine_sequence(&input, &on).unwrap();
    assert_eq!(filled_frames(&r), vec![2, 3, 4, 25, 26, 27]);
}

/// Nine parked cars beside a road, the camera driving 1 m per frame for 40 frames; the
/// detector puts each car at its own wrong distance (depth scale −6 … +6 %, three at 0) and
/// the ego poses travel 3 % too far. The refinement measures each car's scale and the
/// poses' common one, records both, and its boxes are nearer the truth in every camera
/// than the detections.
#[test]
fn parked_cars_depth_scales_are_measured_and_undone() {
    let p2 = Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2);
    let cars = [
        (-5.0, 26.0, 0.06),
        (5.0, 32.0, -0.06),
        (-5.5, 38.0, 0.0),
        (5.5, 44.0, 0.05),
        (-6.0, 50.0, -0.05),
        (6.0, 56.0, 0.0),
        (-6.5, 62.0, 0.04),
        (6.5, 68.0, -0.04),
        (-7.0, 74.0, 0.0),
    ];
    // The true box of car `c` in camera `f` (the camera at z = f).
    let truth = |c: usize, f: u32| Box3d {
        location: nalgebra::Point3::new(cars[c].0, 1.6, cars[c].1 - f64::from(f)),
        dims: Dimensions {
            h: 1.5,
            w: 1.7,
            l: 4.0,
        },
        rotation_y: 0.0,
    };
    let mut detections = Vec::new();
    for f in 0..40u32 {
        for (c, car) in cars.iter().enumerate() {
            let mut b = truth(c, f);
            b.location.x *= 1.0 + car.2;
            b.location.z *= 1.0 + car.2;
            if b.location.z < 4.0 {
                continue;
            }
            if let Some(r) = project_box(&p2, &b, ImageSize::KITTI) {
                detections.push(car_with_box2d(f, b, r));
            }
        }
    }
    let poses: Vec<Matrix4<f64>> = (0..40)
        .map(|f| {
            let mut t = Matrix4::identity();
            t[(2, 3)] = 1.03 * f64::from(f);
            t
        })
        .collect();
    let input = monocular_input(detections, poses);
    // The survey a `ttl refine` run pools: each car's own scale, the poses' taken out.
    let survey = depth_scale_survey(&input, &RefineConfig::default()).unwrap();
    assert_eq!(survey.fits.len(), survey.own.len());
    let mut own: Vec<f64> = survey.own.iter().map(|f| f.0).collect();
    own.sort_by(f64::total_cmp);
    let mut want: Vec<f64> = cars.iter().map(|c| c.2).collect();
    want.sort_by(f64::total_cmp);
    assert_eq!(own.len(), 9);
    for (o, w) in own.iter().zip(&want) {
        assert!((o - w).abs() < 0.02, "surveyed {own:?}, made {want:?}");
    }
    // A spread given (a detector known to have none): no car's own scale is undone.
    let none = RefineConfig {
        static_depth_scale_spread: Some(0.0),
        ..RefineConfig::default()
    };
    let r = refine_sequence(&input, &none).unwrap();
    for t in &r.report.tracks {
        let ds = t.depth_scale.expect("a fitted depth scale");
        assert!(ds.own.abs() < 0.01, "{ds:?}");
    }
    // A common scale given (the run's, for these poses or any): every car is measured
    // against it, not against the sequence's own.
    for key in [poses_kind(&input.poses_source), ANY_POSES.to_string()] {
        let given = RefineConfig {
            static_depth_scale_common: [(key, -0.01)].into(),
            ..RefineConfig::default()
        };
        let r = refine_sequence(&input, &given).unwrap();
        for t in &r.report.tracks {
            let ds = t.depth_scale.expect("a fitted depth scale");
            assert_eq!(ds.common, -0.01);
        }
    }
    let other = RefineConfig {
        static_depth_scale_common: [("oxts".to_string(), -0.01)].into(),
        ..RefineConfig::default()
    };
    let r = refine_sequence(&input, &other).unwrap();
    let ds = r.report.tracks[0]
        .depth_scale
        .expect("a fitted depth scale");
    assert!((ds.common + 0.03).abs() < 0.012, "{ds:?}");
    let r = refine_sequence(&input, &RefineConfig::default()).unwrap();
    assert_eq!(r.report.tracks.len(), 9, "{:?}", r.report.tracks_per_state);
    let (mut before, mut after) = (0.0, 0.0);
    for t in &r.report.tracks {
        assert_eq!(t.state, MotionState::Static);
        let o = &t.observations[0];
        let init = o.initial.expect("a detection");
        // Which car: the nearest truth in that frame.
        let c = (0..cars.len())
            .min_by(|&a, &b| {
                let d = |c| (truth(c, o.frame.0).location - init.location).norm();
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let ds = t.depth_scale.expect("a fitted depth scale");
        assert!((ds.common + 0.03).abs() < 0.012, "car {c}: {ds:?}");
        assert!((ds.own - cars[c].2).abs() < 0.02, "car {c}: {ds:?}");
        for o in t.observations.iter().filter(|o| !o.propagated) {
            let want = truth(c, o.frame.0).location;
            before += (o.initial.unwrap().location - want).norm();
            after += (o.refined.location - want).norm();
        }
    }
    assert!(after < 0.25 * before, "{after:.1} against {before:.1} m");
    // A report written before the field existed still reads.
    let mut json = serde_json::to_value(&r.report.tracks[0]).unwrap();
    json.as_object_mut().unwrap().remove("depth_scale");
    let old: TrackReport = serde_json::from_value(json).unwrap();
    assert_eq!(old.depth_scale, None);
}

/// One sequence's survey of fits `(b, 0.005)`, their own scales those less `common`.
fn survey(poses: &str, common: f64, b: impl Iterator<Item = f64>) -> ScaleSurvey {
    let fits: Vec<(f64, f64)> = b.map(|b| (b, 0.005)).collect();
    ScaleSurvey {
        poses: poses.into(),
        own: fits.iter().map(|&(b, s)| (b - common, s)).collect(),
        fits,
    }
}

/// The detector's spread is the median of the sequences' own: a sequence whose "static"
/// cars are a queue of slow traffic (slides of ±10 %), with more cars than all the others
/// together, does not set it; fewer than three measured sequences leave each its own.
#[test]
fn one_queue_of_slow_traffic_does_not_set_the_detectors_spread() {
    // Deviations of ±1 % (σ 0.005 each) in three sequences of six parked cars.
    let parked = |k: u32| {
        survey(
            "p",
            0.0,
            (0..6).map(move |i| 0.01 * (f64::from(i * 7 + k) * 1.7).sin()),
        )
    };
    let queue = survey("p", 0.0, (0..40).map(|i| 0.1 * (f64::from(i) * 0.9).sin()));
    let surveys = vec![parked(0), parked(1), parked(2), queue.clone()];
    let pooled = pooled_scale_spread(&surveys).expect("three measured sequences");
    assert!(pooled < 0.015, "{pooled}");
    let all: Vec<(f64, f64)> = surveys.iter().flat_map(|s| s.own.clone()).collect();
    let by_fits = crate::pipeline::temporal::own_scale_spread(&all, &vec![0.0; all.len()]);
    assert!(
        by_fits > 0.04,
        "pooling the fits would take the queue's: {by_fits}"
    );
    assert_eq!(pooled_scale_spread(&[parked(0), queue]), None);
    // A sequence with too few measured cars has no vote.
    let one = survey("p", 0.0, std::iter::once(0.0));
    assert_eq!(pooled_scale_spread(&[parked(0), parked(1), one]), None);
}

/// The scale the static cars of a run's sequences share (their poses' scale error) is the
/// median of the sequences' own, per kind of poses: a sequence whose "static" cars are
/// mostly a queue sliding at −6 … −30 % does not drag it, a sequence of another kind of
/// poses keeps its own, and a kind with fewer than three voting sequences has none.
#[test]
fn the_common_depth_scale_is_the_runs_per_kind_of_poses() {
    // Parked cars at −3 % ± 1 % under the SLAM poses, at +1 % under oxts.
    let parked = |poses: &str, c: f64, k: u32| {
        survey(
            poses,
            c,
            (0..6).map(move |i| c + 0.01 * (f64::from(i * 7 + k) * 1.7).sin()),
        )
    };
    let queue = survey(
        "slam",
        -0.1,
        (0..30).map(|i| -0.06 - 0.24 * f64::from(i % 10) / 9.0),
    );
    let alone = crate::pipeline::temporal::common_depth_scale(&queue.fits, 0.1);
    assert!(alone < -0.1, "the queue alone would set {alone}");
    let surveys = vec![
        parked("slam", -0.03, 0),
        parked("slam", -0.03, 1),
        parked("slam", -0.03, 2),
        queue,
        parked("oxts", 0.01, 0),
        parked("oxts", 0.01, 1),
    ];
    let c = pooled_common_scales(&surveys, 0.1);
    assert_eq!(c.len(), 1, "{c:?}");
    assert!((c["slam"] + 0.03).abs() < 0.006, "{c:?}");
    let mut more = surveys.clone();
    more.push(parked("oxts", 0.01, 2));
    let c = pooled_common_scales(&more, 0.1);
    assert!((c["oxts"] - 0.01).abs() < 0.006, "{c:?}");
    assert!((c["slam"] + 0.03).abs() < 0.006, "{c:?}");
    // The kinds of poses a report names.
    assert_eq!(poses_kind("oxts"), "oxts");
    assert_eq!(
        poses_kind("data/tracking/training/ego_poses_orbslam3_stereo/0005.txt"),
        "ego_poses_orbslam3_stereo"
    );
    assert_eq!(
        poses_kind("lidar odometry, as it has no oxts and no poses file (detected cars left out)"),
        "lidar odometry"
    );
}

/// A car drives up (track 0, frames 0–18, 1 m per frame) and stops (track 1 from frame 20,
/// 1.5 m on): the moving track may fill frame 19, the gap's middle, and nothing after it,
/// the parked one nothing before frame 20; a parked car elsewhere (track 2), a track that
/// ends 30 frames before another starts beside it (3 and 4) and two parked fragments of
/// one car (5 and 6: each fills the other's frames as one static pose) are not bounded.
#[test]
fn a_car_handed_from_one_track_to_the_next_is_filled_by_neither_past_the_handover() {
    use crate::pipeline::track::tests::det;
    let mut world: Vec<WorldDet> = Vec::new();
    let mut track =
        |id: u32, frames: std::ops::RangeInclusive<u32>, at: &dyn Fn(u32) -> (f64, f64)| {
            let dets = frames
                .map(|f| {
                    let (x, z) = at(f);
                    world.push(det(f, x, z, 0.0));
                    world.len() - 1
                })
                .collect();
            TrackOut { id, dets }
        };
    let tracks = vec![
        track(0, 0..=18, &|f| (0.0, 10.0 + f64::from(f))),
        track(1, 20..=79, &|_| (0.0, 29.5)),
        track(2, 30..=40, &|_| (10.0, 50.0)),
        track(3, 0..=10, &|_| (-8.0, 40.0)),
        track(4, 41..=60, &|_| (-8.0, 40.5)),
        track(5, 0..=10, &|_| (8.0, 60.0)),
        track(6, 15..=30, &|_| (8.0, 60.5)),
    ];
    let states: BTreeMap<u32, MotionState> = [0, 1, 2, 3, 4, 5, 6]
        .into_iter()
        .map(|id| {
            (
                id,
                if id == 0 {
                    MotionState::Moving
                } else {
                    MotionState::Static
                },
            )
        })
        .collect();
    let b = handover_bounds(&tracks, &world, &states, 20);
    assert_eq!(b[&0], (0, 19));
    assert_eq!(b[&1], (20, u32::MAX));
    assert_eq!(b[&2], (0, u32::MAX));
    assert_eq!(b[&3], (0, u32::MAX));
    assert_eq!(b[&4], (0, u32::MAX));
    assert_eq!((b[&5], b[&6]), ((0, u32::MAX), (0, u32::MAX)));
}

/// A car crossing in all 30 frames (a moving track), a parked car seen in frames 0–4 only
/// (a track too short for a state: undecided) and one stray detection (in no track): in
/// `--mode temporal` the boxes no decided track placed keep half the detector's score, the
/// moving track's keep theirs; in `--mode none` and under the paper's preset every box
/// keeps the detector's score.
#[test]
fn boxes_no_decided_track_placed_rank_below_the_placed_ones() {
    let mut input = crossing_input(|_| true);
    let label = |f: u32, location: Point3<f64>| {
        car_label(
            f,
            Box3d {
                location,
                ..crossing(0)
            },
        )
    };
    input
        .detections
        .extend((0..5).map(|f| label(f, Point3::new(6.0, 1.65, 35.0))));
    input
        .detections
        .push(label(15, Point3::new(-6.0, 1.65, 45.0)));
    let scores = |cfg: &RefineConfig| {
        let r = refine_sequence(&input, cfg).unwrap();
        let states: BTreeMap<TrackId, MotionState> = r
            .report
            .tracks
            .iter()
            .map(|t| (TrackId(t.id), t.state))
            .collect();
        let mut by: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
        for l in &r.labels {
            let kind = match l.track_id.and_then(|id| states.get(&id)) {
                Some(MotionState::Moving) => "moving",
                Some(MotionState::Undecided) => "undecided",
                Some(MotionState::Static) => "static",
                None => "untracked",
            };
            by.entry(kind).or_default().push(l.score.unwrap());
        }
        by
    };
    let all = |v: &[f64], s: f64| v.iter().all(|x| (x - s).abs() < 1e-9);
    let t = scores(&RefineConfig {
        keep_untracked: true,
        ..RefineConfig::default()
    });
    assert_eq!(
        t.keys().copied().collect::<Vec<_>>(),
        ["moving", "undecided", "untracked"]
    );
    assert!(all(&t["moving"], 0.9), "{t:?}");
    assert!(
        all(&t["undecided"], 0.45) && t["undecided"].len() == 5,
        "{t:?}"
    );
    assert!(
        all(&t["untracked"], 0.45) && t["untracked"].len() == 1,
        "{t:?}"
    );
    for cfg in [
        RefineConfig {
            mode: Mode::None,
            ..RefineConfig::default()
        },
        RefineConfig::preset(crate::pipeline::Preset::Paper),
    ] {
        let s = scores(&cfg);
        assert!(s.values().all(|v| all(v, 0.9)), "{s:?}");
    }
}

/// In `--mode temporal` a Car detection in no track is left out of the label files unless
/// `keep_untracked` says otherwise (the report counts it either way); another class's
/// detection, and every detection in the modes without temporal targets, stays.
#[test]
fn car_detections_in_no_track_are_left_out_unless_kept() {
    let mut input = crossing_input(|_| true);
    let lone = car_label(
        15,
        Box3d {
            location: Point3::new(-6.0, 1.65, 45.0),
            ..crossing(0)
        },
    );
    let mut walker = lone.clone();
    walker.class = ObjectClass::Pedestrian;
    walker.box3d.location = Point3::new(4.0, 1.65, 20.0);
    input.detections.push(lone);
    input.detections.push(walker);
    let untracked = |cfg: &RefineConfig| {
        let r = refine_sequence(&input, cfg).unwrap();
        let classes: Vec<ObjectClass> = r
            .labels
            .iter()
            .filter(|l| l.track_id.is_none())
            .map(|l| l.class.clone())
            .collect();
        (classes, r.report.untracked_detections)
    };
    assert_eq!(
        untracked(&RefineConfig::default()),
        (vec![ObjectClass::Pedestrian], 2)
    );
    let kept = RefineConfig {
        keep_untracked: true,
        ..RefineConfig::default()
    };
    for cfg in [
        kept,
        RefineConfig {
            mode: Mode::None,
            ..RefineConfig::default()
        },
    ] {
        let (mut classes, n) = untracked(&cfg);
        classes.sort_by_key(|c| format!("{c:?}"));
        assert_eq!(
            (classes, n),
            (vec![ObjectClass::Car, ObjectClass::Pedestrian], 2)
        );
    }
}

/// A car of [`biased_scene`]: x, z at frame 0, speed in m per frame (along z), depth bias.
type SceneCar = (f64, f64, f64, f64);

/// The true box of `car` in frame `f`.
fn scene_truth(car: &SceneCar, f: u32) -> Box3d {
    Box3d {
        location: Point3::new(car.0, 1.6, car.1 + car.2 * f64::from(f)),
        dims: Dimensions {
            h: 1.5,
            w: 1.7,
            l: 4.0,
        },
        rotation_y: 0.0,
    }
}

/// 40 frames of `cars` seen from a camera driving along z at 10 m/s, every car detected
/// in every frame it is ≥ 5 m ahead, its 3D box moved along its ray by 1 + its bias and
/// its 2D box the true box's projection.
fn biased_scene(cars: &[SceneCar]) -> SequenceInput {
    let p2 = Matrix3x4::from_row_slice(&crate::kitti::calib::KITTI_P2);
    let mut detections = Vec::new();
    for f in 0..40u32 {
        for car in cars {
            let t = scene_truth(car, f);
            if t.location.z < 5.0 {
                continue;
            }
            let mut b = t;
            b.location.x *= 1.0 + car.3;
            b.location.z *= 1.0 + car.3;
            if let Some(r) = project_box(&p2, &t, ImageSize::KITTI) {
                detections.push(car_with_box2d(f, b, r));
            }
        }
    }
    let poses: Vec<Matrix4<f64>> = (0..40)
        .map(|f| {
            let mut t = Matrix4::identity();
            t[(2, 3)] = f64::from(f);
            t
        })
        .collect();
    monocular_input(detections, poses)
}

/// Ten parked cars along both kerbs, each with its own depth bias of at most 6 %.
fn parked_kerbs() -> Vec<SceneCar> {
    (0..10)
        .map(|i| {
            let side = if i % 2 == 0 { -5.5 } else { 5.5 };
            let b = [0.06, -0.05, 0.0, 0.04, -0.06, 0.03, -0.03, 0.05, -0.04, 0.0][i];
            (side, 24.0 + 6.0 * i as f64, -1.0, b)
        })
        .collect()
}

/// [`parked_kerbs`] and three cars driving ahead in the next lanes, every one with its own
/// depth bias: the parked cars measure the bias's spread, and the driving cars' 2D boxes
/// then tell each one's.
#[test]
fn a_moving_cars_depth_bias_is_taken_out_by_its_2d_boxes() {
    let mut cars = parked_kerbs();
    cars.extend([
        (-3.0, 18.0, 0.4, 0.07),
        (3.2, 25.0, 0.3, -0.07),
        (-3.4, 30.0, 0.2, 0.05),
    ]);
    let truth = |c: usize, f: u32| scene_truth(&cars[c], f);
    let input = biased_scene(&cars);
    // The mean distance from the truth of the moving tracks' detected and refined boxes.
    let errors = |cfg: &RefineConfig| {
        let r = refine_sequence(&input, cfg).unwrap();
        let (mut before, mut after, mut n) = (0.0, 0.0, 0);
        for t in r
            .report
            .tracks
            .iter()
            .filter(|t| t.state == MotionState::Moving)
        {
            assert_eq!(t.box2d_scale.is_some(), cfg.box2d_depth_scale, "{t:?}");
            for o in t.observations.iter().filter(|o| !o.propagated) {
                let init = o.initial.unwrap().location;
                let c = (10..cars.len())
                    .min_by(|&a, &b| {
                        let d = |c| (truth(c, o.frame.0).location - init).norm();
                        d(a).total_cmp(&d(b))
                    })
                    .unwrap();
                let want = truth(c, o.frame.0).location;
                before += (init - want).norm();
                after += (o.refined.location - want).norm();
                n += 1;
            }
        }
        assert!(n > 60, "{n} moving boxes");
        (before / f64::from(n), after / f64::from(n))
    };
    let (before, on) = errors(&RefineConfig::default());
    let off = RefineConfig {
        box2d_depth_scale: false,
        ..RefineConfig::default()
    };
    let (_, without) = errors(&off);
    assert!(before > 1.0, "{before}");
    assert!(without > 0.7 * before, "{without} against {before}");
    assert!(on < 0.5 * without, "{on} against {without} m");
}

/// A parked car whose depth bias (18 %) lies beyond the allowance slides at 1.8 m/s behind
/// the camera's 10 m/s and is called moving; judged at the depth its 2D boxes tell, it is
/// static and placed where it stands.
#[test]
fn a_parked_car_biased_beyond_the_allowance_is_judged_at_its_2d_boxes_depth() {
    let mut cars = parked_kerbs();
    let far = (-3.0, 45.0, -1.0, 0.18);
    cars.push(far);
    let input = biased_scene(&cars);
    // The far car's track: the one whose first box lies nearest its detection in frame 0.
    let far_track = |cfg: &RefineConfig| {
        let r = refine_sequence(&input, cfg).unwrap();
        let at = scene_truth(&far, 0).location * (1.0 + far.3);
        let t = r
            .report
            .tracks
            .iter()
            .min_by(|a, b| {
                let d = |t: &TrackReport| (t.observations[0].initial.unwrap().location - at).norm();
                d(a).total_cmp(&d(b))
            })
            .unwrap()
            .clone();
        assert!(t.observations.len() >= 30, "{t:?}");
        t
    };
    let off = RefineConfig {
        box2d_depth_scale: false,
        ..RefineConfig::default()
    };
    let without = far_track(&off);
    assert_eq!(without.state, MotionState::Moving, "{:?}", without.evidence);
    let with = far_track(&RefineConfig::default());
    assert_eq!(with.state, MotionState::Static, "{:?}", with.evidence);
    for o in with.observations.iter().filter(|o| !o.propagated) {
        let want = scene_truth(&far, o.frame.0).location;
        assert!(
            (o.refined.location - want).norm() < 0.5,
            "frame {}: {:?} against {want:?}",
            o.frame.0,
            o.refined.location
        );
    }
}
