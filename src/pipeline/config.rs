//! `RefineConfig`: every setting of the refinement, the measured-best defaults and the
//! paper's preset (`Preset::Paper`). Shown in the app, written into every report and export,
//! loadable from JSON (missing fields take the defaults, unknown fields are an error).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What the refinement does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Pass the initial estimates through (tracked, with track ids).
    None,
    /// The temporal term (plus the Chamfer term where lidar is used).
    Temporal,
    /// The Chamfer term alone (the paper's baseline).
    Chamfer,
}

/// The motion-state rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MotionRule {
    /// The paper's: traversed distance and zero-crossing rate.
    Paper,
    /// A whole-track constant-velocity fit that holds on noisy monocular positions.
    Robust,
}

/// The motion model of moving tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MotionModel {
    /// Segments of `segment_frames`, a RANSAC line each (the paper's default).
    Pwlinear,
    /// One RANSAC line for the whole track.
    Linear,
    /// A polynomial in time per ground axis, degree chosen by held-out MSE.
    Spline,
}

/// A named starting point for every setting: a config file's fields (and the command
/// line's flags) are applied on top.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The measured best: the robust motion rule, the visibility-aware Chamfer term with a
    /// prior on the detector's pose, yaw fusion, size smoothing, shape codes in
    /// association, tracks that survive 5 missed frames, the detector's position noise
    /// estimated from its own tracks.
    #[default]
    Default,
    /// Every setting as the paper and AB3DMOT have it, to reproduce the paper and compare:
    /// the paper's motion rule, the symmetric Chamfer term without a detector prior, no yaw
    /// fusion, no size smoothing, no lidar pre-pass, no shape codes in association, one
    /// static pose without a depth-scale fit, AB3DMOT's birth and death counts (3 hits, 2
    /// missed frames, for a track not yet born too), the tracker's fixed position noise.
    Paper,
}

/// Tracker settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// Matched detections before a track is confirmed (AB3DMOT: 3).
    pub min_hits: u32,
    /// Frames a track survives without a match (AB3DMOT: 2; monocular input misses more).
    pub max_age: u32,
    /// Frames a track not yet confirmed (fewer than `min_hits` matches) survives without a
    /// match, at most `max_age` (SORT: 0, a tentative track needs its hits in a row;
    /// AB3DMOT: `max_age`). Stray false positives then cannot gather into a track.
    pub tentative_max_age: u32,
    /// Estimate the three σ below from the detections' own frame-to-frame scatter
    /// ([`super::noise`]: a lidar detector's is centimetres, a monocular one's metres);
    /// false: as set.
    pub estimate_noise: bool,
    /// Position σ along the viewing ray as a fraction of the depth.
    pub sigma_ray_frac: f64,
    /// Position σ along the viewing ray, constant part (m).
    pub sigma_ray_min: f64,
    /// Position σ across the viewing ray (m).
    pub sigma_lateral: f64,
    /// Association gate: squared Mahalanobis distance in the ground plane (χ², 2 dof).
    pub gate_chi2: f64,
    /// The association cost is the Gaussian negative log-likelihood: the squared
    /// Mahalanobis distance plus ln det S − ln det R, how much wider the track's
    /// prediction makes the innovation than the detection's own noise (false: the distance
    /// alone, as AB3DMOT); not for positions the lidar pre-pass fitted. Without it a track
    /// just born from a stray detection, whose prediction is wide, takes a car's detection
    /// from the car's own confirmed track.
    pub association_log_det: bool,
    /// Acceleration σ of the constant-velocity model (m/s²).
    pub accel_sigma: f64,
    /// Detections below this score are not tracked (`null` in JSON: no minimum).
    #[serde(with = "score_floor")]
    pub min_score: f64,
    /// Position σ of a detection the lidar pre-pass fitted (m, isotropic in the ground
    /// plane): such positions do not carry the monocular depth error, and a tight gate
    /// keeps a track from hopping along a row of parked cars.
    pub lidar_sigma: f64,
    /// σ of a detection's shape code around its car's, per component: a number, `"auto"`
    /// (default: estimated from the data) or `null` (shape codes take no part in
    /// association). See [`CodeSigma`].
    #[serde(with = "code_sigma_json")]
    pub code_sigma: CodeSigma,
    /// Offline fragment linking ([`super::link`]): the longest gap bridged, frames
    /// (0: off, as AB3DMOT).
    pub link_gap_frames: u32,
    /// The linking gate: the two extrapolations' mean squared Mahalanobis distance (χ², 2
    /// dof).
    pub link_gate_chi2: f64,
    /// Linked fragments' median length, width and height differ by at most this share.
    pub link_size_ratio: f64,
    /// Acceleration σ across a linking gap (m/s²): how far a car may stray from its
    /// fragment's line while unseen.
    pub link_accel_sigma: f64,
    /// Link fragments in sequences whose positions the lidar fitted too (default: only in
    /// sequences without lidar; on the demo's dev seeds 21–25 linking there called
    /// neighbouring parked cars one moving car: moving precision 90–98 % against
    /// 98–100 % without).
    pub link_with_lidar: bool,
    /// σ of a 2D box edge, pixels: the 2D boxes' ranges ([`super::track::WorldDet::range_2d`])
    /// take part in fragment linking with this σ (0: not used). With `estimate_noise`, the
    /// 2D boxes' noise estimated from the detections ([`super::noise::estimate_box2d`])
    /// takes its place.
    pub box2d_sigma_px: f64,
    /// Whether the 2D boxes take part in association too: the range a detection's 2D box
    /// gives against the range the track's prediction gives it, added to the cost, and
    /// gated.
    pub box2d_in_association: bool,
    /// Splitting a track that hops between two cars ([`super::split`]): the fewest
    /// switches back and forth between its two places (0: off, as AB3DMOT).
    pub split_min_switches: u32,
    /// The split's gate: each position's squared Mahalanobis distance from the other place
    /// (χ², 2 dof; all but a tenth of the positions must clear it).
    pub split_gate_chi2: f64,
    /// The split's two places stand at least this far apart (metres): a car.
    pub split_min_distance: f64,
}

/// How the detectors' shape codes take part in association. Where both a detection and a
/// track carry codes, a detection whose code lies beyond the 99.9 % χ² gate of the track's
/// mean code is another car; within it, the codes' Mahalanobis distance adds to the
/// association cost. It keeps monocular tracks from hopping along a row of parked cars,
/// where positions alone have a depth σ of metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CodeSigma {
    /// Codes are not used.
    Off,
    /// σ estimated from the data: the robust spread of the codes within the tracks that
    /// positions alone give (1.4826 × the median absolute deviation from each track's mean
    /// code). A fixed σ below the detector's own split tracks; one well above it gates
    /// nothing; the estimate follows the detector (docs/method.md, the tracker).
    Auto,
    /// This σ per component.
    Fixed(f64),
}

/// [`CodeSigma`] in JSON: `null`, `"auto"` or a number.
mod code_sigma_json {
    use super::CodeSigma;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &CodeSigma, s: S) -> Result<S::Ok, S::Error> {
        match v {
            CodeSigma::Off => s.serialize_none(),
            CodeSigma::Auto => s.serialize_str("auto"),
            CodeSigma::Fixed(x) => s.serialize_f64(*x),
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Json {
        Number(f64),
        Word(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<CodeSigma, D::Error> {
        match Option::<Json>::deserialize(d)? {
            None => Ok(CodeSigma::Off),
            Some(Json::Number(x)) => Ok(CodeSigma::Fixed(x)),
            Some(Json::Word(w)) if w == "auto" => Ok(CodeSigma::Auto),
            Some(Json::Word(w)) => Err(serde::de::Error::custom(format!(
                "code_sigma is a number, \"auto\" or null, not \"{w}\""
            ))),
        }
    }
}

/// A score floor in JSON: a number, or `null` for none (−∞, which JSON cannot write).
mod score_floor {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NEG_INFINITY))
    }
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            min_hits: 3,
            max_age: 5,
            tentative_max_age: 2,
            estimate_noise: true,
            sigma_ray_frac: 0.05,
            sigma_ray_min: 0.3,
            sigma_lateral: 0.3,
            gate_chi2: 11.8,
            association_log_det: true,
            accel_sigma: 3.0,
            min_score: f64::NEG_INFINITY,
            lidar_sigma: 0.3,
            code_sigma: CodeSigma::Auto,
            link_gap_frames: 20,
            link_gate_chi2: 13.8,
            link_size_ratio: 0.25,
            link_accel_sigma: 0.5,
            link_with_lidar: false,
            box2d_sigma_px: 3.0,
            box2d_in_association: false,
            split_min_switches: 0,
            split_gate_chi2: 13.8,
            split_min_distance: 3.0,
        }
    }
}

/// A prior on the detector's own pose in Chamfer-only fits (`--mode chamfer`, the lidar
/// pre-pass, detections in no track): `weight × [(t − t₀)ᵀ Σ⁻¹ (t − t₀) + (yaw − yaw₀)²/σ_yaw²]`
/// with Σ aligned with the viewing ray (σ along it growing with the depth, as a monocular
/// detector's error does), so the points move the box where they constrain it and leave
/// the rest where the detector put it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChamferPrior {
    /// The prior's weight against the (mean-reduced) Chamfer term…
    pub weight: f64,
    /// …for a scan of at most this many points; a scan of N more points has the weight
    /// × this / N (the mean-reduced term does not grow with the points, their evidence
    /// does). 0: the weight as it is.
    pub full_weight_points: f64,
    /// σ along the viewing ray as a fraction of the depth.
    pub sigma_ray_frac: f64,
    /// σ along the viewing ray, constant part (m).
    pub sigma_ray_min: f64,
    /// σ across the ray, on the ground (m).
    pub sigma_lateral: f64,
    /// σ of the height (m).
    pub sigma_height: f64,
    /// σ of the yaw (rad).
    pub sigma_yaw: f64,
}

impl Default for ChamferPrior {
    fn default() -> Self {
        Self {
            weight: 0.3,
            full_weight_points: 100.0,
            sigma_ray_frac: 0.05,
            sigma_ray_min: 0.3,
            sigma_lateral: 0.3,
            sigma_height: 0.2,
            sigma_yaw: 0.15,
        }
    }
}

/// Settings of the `robust` motion rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobustRuleConfig {
    /// A car faster than this (m/s), with confidence, is moving.
    pub moving_speed: f64,
    /// A car whose speed is surely below this (m/s) is static.
    pub static_speed: f64,
    /// The largest relative depth bias of the detector: a static car seen by a moving ego
    /// car appears to move by up to this fraction of the ego motion.
    pub depth_bias: f64,
    /// How many σ of the fitted speed count as "surely".
    pub confidence_sigmas: f64,
    /// A moving car must cover at least this far over the track (m).
    pub min_displacement: f64,
    /// A track that passes neither confident test is still static when P(static) is at
    /// least this and P(moving) under ½ (above 1: never; such tracks stay undecided).
    pub static_lean: f64,
    /// The gate (χ², 2 dof) of the test that a moving track moves only across its gaps
    /// ([`super::motion::moves_between_runs`]): its velocity within its runs of
    /// consecutive frames is within this of zero, and its whole-track velocity beyond
    /// this of the within-run one. Such a track hops along a row of parked cars, taking
    /// the next car's detection when its own is missed; it is undecided, not moving
    /// (0: off, as the paper).
    pub hop_chi2: f64,
}

impl Default for RobustRuleConfig {
    fn default() -> Self {
        Self {
            moving_speed: 1.5,
            static_speed: 0.3,
            depth_bias: 0.10,
            confidence_sigmas: 2.0,
            min_displacement: 3.0,
            static_lean: 0.6,
            hop_chi2: 9.2,
        }
    }
}

/// Every setting of the refinement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    /// What to do.
    pub mode: Mode,
    /// The motion-state rule.
    pub motion_rule: MotionRule,
    /// The motion model of moving tracks.
    pub motion_model: MotionModel,
    /// λ_t, weight of the translation term.
    pub lambda_t: f64,
    /// λ_r, weight of the rotation term.
    pub lambda_r: f64,
    /// Optimisation steps.
    pub steps: u32,
    /// Tracks with fewer observations are undecided (paper: 6).
    pub min_frames: usize,
    /// Paper rule: below this traversed distance a track is static (m).
    pub static_distance: f64,
    /// Paper rule: at least this share of zero-crossings makes a track static.
    pub zero_crossing_rate: f64,
    /// Frames per segment of the piecewise-linear model (paper: 10).
    pub segment_frames: u32,
    /// Bins of the static yaw histogram (paper: 32).
    pub yaw_bins: usize,
    /// RANSAC iterations per line.
    pub ransac_iterations: usize,
    /// RANSAC inlier distance (m).
    pub ransac_threshold: f64,
    /// Propagate static poses to frames where the car was missed.
    pub propagate: bool,
    /// Propagate at most this many frames away from the track's observations.
    pub propagate_frames: u32,
    /// Propagate only while the car is nearer than this (m).
    pub propagate_max_distance: f64,
    /// With `propagate`, also fill a moving track's gaps (up to `propagate_frames`) with
    /// boxes on its path between the targets either side (beyond the paper).
    pub interpolate_moving: bool,
    /// With `propagate`, also extend a moving track this many frames past each end along
    /// its path (its end targets' velocity), where the car was not detected yet or any
    /// more (beyond the paper; 0: off, as the paper).
    pub extrapolate_moving: u32,
    /// A static car's pose may drift with the ego poses' error by this σ per √frame
    /// (metres): its targets follow a smoothed random walk instead of one median pose
    /// (beyond the paper; 0: one pose, as the paper).
    pub static_drift: f64,
    /// A monocular detector misjudges a car's distance by one factor (1 + b) in every
    /// frame; seen from a moving camera, a static car then slides by −b times the ego's
    /// travel. Each static car's b is fitted, with the prior N(0, τ²), τ how far the
    /// sequence's static cars' scales spread (measured, at most this), and its detections
    /// rescaled about their cameras; the slide all static cars share (the ego poses' own
    /// scale error) is kept, so each box stays where its camera saw the car (beyond the
    /// paper; 0: off, as the paper).
    pub static_depth_scale_sigma: f64,
    /// τ itself, the σ of the detector's per-car depth scales: a property of the detector,
    /// not of a sequence. Absent: measured — over every sequence of a `ttl refine` run
    /// without lidar scans (a sequence whose static cars are mostly slow traffic would
    /// otherwise measure its queue's slides as the detector's spread; the app measures it
    /// over the sequences of the reviewed one's split with detections beside its file), on
    /// the sequence alone where fewer than three sequences can be measured; a run writes
    /// the value it measured into each report's configuration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub static_depth_scale_spread: Option<f64>,
    /// The depth scale all static cars share (the ego poses' scale error and the
    /// detector's overall depth bias: properties of the run's sources, not of a sequence's
    /// cars), keyed by the kind of ego poses (`oxts`, `lidar odometry`, a poses folder's
    /// name; `*`: any kind not named). Absent (empty): measured — over every sequence of a
    /// `ttl refine` run (or, in the app, of the reviewed sequence's split with detections)
    /// with each kind of poses (the median of the sequences' own, so that one
    /// sequence whose "static" cars are mostly slow traffic cannot drag its parked cars by
    /// the queue's slide), on the sequence alone for a kind not named (fewer than three of
    /// its sequences with enough static cars); a run writes what it measured into each
    /// report's configuration.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub static_depth_scale_common: BTreeMap<String, f64>,
    /// Time between frames (s).
    pub frame_dt: f64,
    /// Fuse the motion direction of moving tracks with the detected yaws, each weighted
    /// by its uncertainty (beyond the paper, whose `yaw_line` is the direction alone: on
    /// noisy monocular positions a short stretch's direction is worse than the detector's
    /// yaw).
    pub fuse_detected_yaw: bool,
    /// The detector's yaw σ assumed by that fusion (rad).
    pub detected_yaw_sigma: f64,
    /// Give every box of a static or moving track the track's median size (beyond the
    /// paper, which refines the pose only).
    pub smooth_size: bool,
    /// Use the lidar where the dataset has scans (the Chamfer term).
    pub use_lidar: bool,
    /// Choose each car's lidar points by its instance mask where the dataset has masks;
    /// `false`: always by the 2D box's frustum, depth gate, ground removal and clustering.
    pub use_masks: bool,
    /// Temporal mode with lidar: fit each detection by the Chamfer term first (with the
    /// detector prior), then track, classify and build the temporal targets on those poses.
    /// On by default (measured best on the demo's dev seeds and on the real raw drive);
    /// the paper's single optimisation with `--preset paper`.
    pub lidar_prepass: bool,
    /// Fewer lidar points than this: no Chamfer term for the observation (flagged).
    pub chamfer_min_points: usize,
    /// Which Chamfer term: `visible` by default (the paper's `symmetric` pulls a partly
    /// seen car onto its seen side; `--preset paper` takes it).
    pub chamfer_variant: super::chamfer::ChamferVariant,
    /// The PCA shape space the detections' codes are in (a `ttl shape-space build` JSON;
    /// `null`: the built-in one).
    pub shape_space: Option<std::path::PathBuf>,
    /// Take no shape codes from the detections (no code in association, the mean shape
    /// scaled to the box as each car's model) — for detections whose extra columns are not
    /// codes of the shape space. Without it, a code of the wrong length is an error.
    pub ignore_codes: bool,
    /// The prior on the detector's pose in Chamfer-only fits (`null`: none, the paper's).
    pub chamfer_prior: Option<ChamferPrior>,
    /// Give every box of a static or moving track the track's mean score.
    pub track_score: bool,
    /// In `--mode temporal`, the factor on the detector's score of each Car box that no
    /// static or moving track placed (an undecided track's, a detection in no track):
    /// such a box keeps the detector's pose, which a decided track's temporal target
    /// corrects, so it ranks below a placed box of the same detector score (1: every box
    /// keeps the detector's score, as the paper).
    pub unplaced_score_factor: f64,
    /// The score of a box filled where the car was not detected (a static pose
    /// propagated, a moving gap interpolated, a moving track extended): this factor of
    /// the track's mean detector score. The detector never saw the car there, so such a
    /// box ranks below the track's detected ones (the paper gives filled boxes no score).
    pub filled_score_factor: f64,
    /// In `--mode temporal`, write the Car detections in no confirmed track to the label
    /// files too (scored `unplaced_score_factor` × the detector's). Off: they are left
    /// out, as AB3DMOT reports tracks alone: no track supports them, and no review can
    /// accept them (an export holds accepted tracks only). Other classes, and the modes
    /// without temporal targets, keep every detection. The report counts them either way.
    pub keep_untracked: bool,
    /// The depth of a car no static depth-scale fit placed (a moving or undecided track's)
    /// from its 2D boxes too ([`super::temporal::box2d_shrinkage`]): its boxes move along
    /// their rays by exp(k (ln s − m̄)), its 2D boxes' log scale against the sequence's,
    /// shrunk by how much of the tracks' spread in it the static cars' measured depth bias
    /// explains. Such a car's per-car depth bias is otherwise left in its boxes: no motion
    /// tells it. The motion rule judges every car at the depth its 2D boxes tell (a parked
    /// car whose bias is beyond the allowance slides like a slow car otherwise), before the
    /// static fits place the static ones (false: as the paper).
    pub box2d_depth_scale: bool,
    /// The tracker.
    pub tracker: TrackerConfig,
    /// The robust motion rule.
    pub robust: RobustRuleConfig,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Temporal,
            motion_rule: MotionRule::Robust,
            motion_model: MotionModel::Pwlinear,
            lambda_t: 0.25,
            lambda_r: 2.0,
            steps: 100,
            min_frames: 6,
            static_distance: 3.0,
            zero_crossing_rate: 0.4,
            segment_frames: 10,
            yaw_bins: 32,
            ransac_iterations: 60,
            ransac_threshold: 2.0,
            propagate: true,
            propagate_frames: 20,
            propagate_max_distance: 70.0,
            interpolate_moving: true,
            extrapolate_moving: 6,
            static_drift: 0.03,
            static_depth_scale_sigma: 0.1,
            static_depth_scale_spread: None,
            static_depth_scale_common: BTreeMap::new(),
            frame_dt: 0.1,
            fuse_detected_yaw: true,
            detected_yaw_sigma: 0.15,
            smooth_size: true,
            track_score: false,
            unplaced_score_factor: 0.5,
            filled_score_factor: 0.5,
            keep_untracked: false,
            box2d_depth_scale: true,
            use_lidar: true,
            use_masks: true,
            lidar_prepass: true,
            chamfer_min_points: 10,
            chamfer_variant: super::chamfer::ChamferVariant::Visible,
            chamfer_prior: Some(ChamferPrior::default()),
            shape_space: None,
            ignore_codes: false,
            tracker: TrackerConfig::default(),
            robust: RobustRuleConfig::default(),
        }
    }
}

impl RefineConfig {
    /// The shape space the configuration names (the built-in one by default).
    pub fn load_shape_space(&self) -> crate::Result<crate::shape::ShapeSpace> {
        match &self.shape_space {
            Some(p) => crate::shape::ShapeSpace::read(p),
            None => crate::shape::ShapeSpace::builtin(),
        }
    }

    /// The settings of a preset.
    pub fn preset(p: Preset) -> Self {
        match p {
            Preset::Default => Self::default(),
            Preset::Paper => {
                let d = Self::default();
                Self {
                    motion_rule: MotionRule::Paper,
                    chamfer_variant: super::chamfer::ChamferVariant::Symmetric,
                    chamfer_prior: None,
                    fuse_detected_yaw: false,
                    smooth_size: false,
                    lidar_prepass: false,
                    interpolate_moving: false,
                    extrapolate_moving: 0,
                    static_drift: 0.0,
                    static_depth_scale_sigma: 0.0,
                    track_score: false,
                    unplaced_score_factor: 1.0,
                    box2d_depth_scale: false,
                    tracker: TrackerConfig {
                        min_hits: 3,
                        max_age: 2,
                        tentative_max_age: 2,
                        estimate_noise: false,
                        code_sigma: CodeSigma::Off,
                        link_gap_frames: 0,
                        box2d_sigma_px: 0.0,
                        box2d_in_association: false,
                        split_min_switches: 0,
                        association_log_det: false,
                        ..d.tracker.clone()
                    },
                    ..d
                }
            }
        }
    }

    /// Reads a config JSON (missing fields from the default preset, or from the file's
    /// `"preset"`).
    pub fn read(path: &std::path::Path) -> crate::Result<Self> {
        Self::read_over(path, Preset::Default)
    }

    /// Reads a config JSON over `base`: the file's fields replace the preset's; a
    /// `"preset": "paper"` in the file names its own base.
    pub fn read_over(path: &std::path::Path, base: Preset) -> crate::Result<Self> {
        let text = crate::fsutil::read_text(path)?;
        let json = |e| crate::Error::Json {
            path: path.to_path_buf(),
            source: e,
        };
        let value: serde_json::Value = serde_json::from_str(&text).map_err(json)?;
        let named = value.get("preset").cloned();
        let c: Self = match (named, base) {
            // The plain case reads the text itself, so errors name line and column.
            (None, Preset::Default) => serde_json::from_str(&text).map_err(json)?,
            (named, base) => {
                let base = match named {
                    Some(n) => serde_json::from_value(n).map_err(json)?,
                    None => base,
                };
                let mut merged = serde_json::to_value(Self::preset(base)).map_err(json)?;
                let mut fields = value;
                if let Some(o) = fields.as_object_mut() {
                    o.remove("preset");
                }
                overlay(&mut merged, fields);
                serde_json::from_value(merged).map_err(json)?
            }
        };
        c.validate()
            .map_err(|what| crate::Error::dataset(path, what))?;
        Ok(c)
    }

    /// Whether the refinement fits static cars' depth scales (temporal mode,
    /// `static_depth_scale_sigma` above 0) and these settings leave the spread or the common
    /// scale to be measured over the sequences refined together.
    pub fn measures_depth_scales(&self) -> bool {
        self.mode == Mode::Temporal
            && self.static_depth_scale_sigma > 0.0
            && (self.static_depth_scale_spread.is_none()
                || self.static_depth_scale_common.is_empty())
    }

    /// These settings with what they leave to be measured (the detector's depth-scale
    /// spread, the poses' common scales) taken from `run`'s, the settings a refinement
    /// recorded with what it measured: a reviewer re-refining part of a run's output
    /// refines it against what the run measured over all its sequences.
    pub fn with_measured_of(&self, run: &RefineConfig) -> RefineConfig {
        let mut c = self.clone();
        if c.static_depth_scale_spread.is_none() {
            c.static_depth_scale_spread = run.static_depth_scale_spread;
        }
        if c.static_depth_scale_common.is_empty() {
            c.static_depth_scale_common = run.static_depth_scale_common.clone();
        }
        c
    }

    /// Checks the values make sense.
    pub fn validate(&self) -> Result<(), String> {
        let pos = [
            ("lambda_t", self.lambda_t),
            ("lambda_r", self.lambda_r),
            ("frame_dt", self.frame_dt),
            ("ransac_threshold", self.ransac_threshold),
            ("static_distance", self.static_distance),
            ("tracker.lidar_sigma", self.tracker.lidar_sigma),
        ];
        for (k, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{k} must be a positive number, not {v}"));
            }
        }
        for (k, v) in [
            ("static_drift", self.static_drift),
            ("static_depth_scale_sigma", self.static_depth_scale_sigma),
            (
                "static_depth_scale_spread",
                self.static_depth_scale_spread.unwrap_or(0.0),
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{k} must be 0 or a positive number, not {v}"));
            }
        }
        for (k, v) in &self.static_depth_scale_common {
            if !(v.is_finite() && v.abs() < 0.5) {
                return Err(format!(
                    "static_depth_scale_common.{k} must be a number between -0.5 and 0.5, not {v}"
                ));
            }
        }
        if let CodeSigma::Fixed(v) = self.tracker.code_sigma
            && !(v.is_finite() && v > 0.0)
        {
            return Err(format!(
                "tracker.code_sigma must be a positive number or null, not {v}"
            ));
        }
        if self.segment_frames < 2 || self.yaw_bins < 1 || self.min_frames < 2 {
            return Err("segment_frames ≥ 2, yaw_bins ≥ 1 and min_frames ≥ 2 are needed".into());
        }
        if !(0.0..=1.0).contains(&self.zero_crossing_rate) {
            return Err("zero_crossing_rate must lie in 0…1".into());
        }
        for (k, v) in [
            ("unplaced_score_factor", self.unplaced_score_factor),
            ("filled_score_factor", self.filled_score_factor),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(format!("{k} must lie in (0, 1], not {v}"));
            }
        }
        Ok(())
    }
}

/// Writes `top`'s fields over `base`'s, objects field by field (a nested `tracker` or
/// `robust` object replaces only the fields it names); anything else replaces whole.
fn overlay(base: &mut serde_json::Value, top: serde_json::Value) {
    match (base, top) {
        (serde_json::Value::Object(b), serde_json::Value::Object(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() && v.is_object() => overlay(slot, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, t) => *b = t,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_preset_and_a_file_over_it() {
        let p = RefineConfig::preset(Preset::Paper);
        assert_eq!(p.motion_rule, MotionRule::Paper);
        assert!(!p.fuse_detected_yaw && !p.smooth_size && !p.lidar_prepass);
        assert_eq!((p.tracker.min_hits, p.tracker.max_age), (3, 2));
        assert_eq!(p.tracker.code_sigma, CodeSigma::Off);
        assert_eq!(
            p.chamfer_variant,
            super::super::chamfer::ChamferVariant::Symmetric
        );
        assert!(p.chamfer_prior.is_none());
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("c.json");
        std::fs::write(
            &f,
            r#"{"preset": "paper", "lambda_t": 0.5, "tracker": {"max_age": 4}}"#,
        )
        .unwrap();
        let c = RefineConfig::read(&f).unwrap();
        assert_eq!(c.motion_rule, MotionRule::Paper);
        assert_eq!(c.lambda_t, 0.5);
        assert_eq!(c.tracker.max_age, 4);
        assert_eq!(
            c.tracker.code_sigma,
            CodeSigma::Off,
            "the preset's, not the default's"
        );
        // Without a preset key, a base preset from the command line.
        std::fs::write(&f, r#"{"lambda_t": 0.5}"#).unwrap();
        let c = RefineConfig::read_over(&f, Preset::Paper).unwrap();
        assert_eq!((c.motion_rule, c.lambda_t), (MotionRule::Paper, 0.5));
        // Unknown fields and presets are still errors.
        std::fs::write(&f, r#"{"preset": "paper", "lamda_t": 0.5}"#).unwrap();
        let e = RefineConfig::read(&f).unwrap_err().to_string();
        assert!(e.contains("unknown field `lamda_t`"), "{e}");
        std::fs::write(&f, r#"{"preset": "fast"}"#).unwrap();
        let e = RefineConfig::read(&f).unwrap_err().to_string();
        assert!(e.contains("unknown variant `fast`"), "{e}");
    }

    #[test]
    fn default_config_round_trips_through_json() {
        let c = RefineConfig::default();
        let text = serde_json::to_string(&c).unwrap();
        let back: RefineConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.tracker.min_score, f64::NEG_INFINITY);
        assert_eq!(back.tracker.code_sigma, CodeSigma::Auto);
    }

    #[test]
    fn code_sigma_is_a_number_auto_or_null() {
        let read = |v: &str| {
            serde_json::from_str::<RefineConfig>(&format!(r#"{{"tracker":{{"code_sigma":{v}}}}}"#))
                .map(|c| c.tracker.code_sigma)
        };
        assert_eq!(read("0.4").unwrap(), CodeSigma::Fixed(0.4));
        assert_eq!(read(r#""auto""#).unwrap(), CodeSigma::Auto);
        assert_eq!(read("null").unwrap(), CodeSigma::Off);
        let e = read(r#""fast""#).unwrap_err().to_string();
        assert!(e.contains(r#"not "fast""#), "{e}");
        let c = RefineConfig {
            tracker: TrackerConfig {
                code_sigma: CodeSigma::Fixed(-1.0),
                ..TrackerConfig::default()
            },
            ..RefineConfig::default()
        };
        assert!(c.validate().unwrap_err().contains("code_sigma"));
    }

    #[test]
    fn the_score_factors_lie_in_0_to_1() {
        for (f, ok) in [
            (0.5, true),
            (1.0, true),
            (0.0, false),
            (1.5, false),
            (f64::NAN, false),
        ] {
            let unplaced = RefineConfig {
                unplaced_score_factor: f,
                ..RefineConfig::default()
            };
            assert_eq!(unplaced.validate().is_ok(), ok, "{f}");
            let filled = RefineConfig {
                filled_score_factor: f,
                ..RefineConfig::default()
            };
            let e = filled.validate();
            assert_eq!(e.is_ok(), ok, "{f}");
            assert!(e.is_ok() || e.unwrap_err().contains("filled_score_factor"));
        }
    }
}
