//! The steps of [`super::Scene::new`], each drawing from the one seeded generator in a
//! fixed order (so a seed always lays out the same world): the ego car's drive, car
//! bodies, parked cars, moving cars by role, car following, occluders.

use super::traffic::{Drive, colour_for, ego_profile, odd_params, speed_profile};
use super::{Actor, ActorTruth, CarRole, DT, DemoConfig, Motion, Occluder};
use crate::error::{Error, Result};
use crate::scene::road::{PARKING_CENTRE, Path, Road, SIDEWALK_OUTER};
use crate::shape::{Mesh, ShapeSpace, build_model};
use nalgebra::{Point2, Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The lane the ego car drives: the right lane of the eastbound side (offset, metres).
pub(super) const EGO_LANE_D: f64 = -5.25;

/// A car on its way into the scene: body, truth, motion.
pub(super) type Placed = (Mesh, ActorTruth, Motion);

/// The ego car's drive as drawn: speeds before and after the crossing, whether it stops.
pub(super) struct EgoPlan {
    v0: f64,
    v1: f64,
    stops: bool,
    stop_q: f64,
    /// Its arc length per frame with no car ahead.
    pub(super) free: Vec<f64>,
    /// The stretch of road the scene fills: from behind the ego car's start to ahead of
    /// its end.
    begin: f64,
    end: f64,
}

impl EgoPlan {
    /// Draws the ego car's speeds and stop.
    pub(super) fn draw(rng: &mut ChaCha8Rng, road: &Road, frames: usize) -> Self {
        let v0 = rng.random_range(6.0..9.0);
        let v1 = rng.random_range(8.0..12.0);
        let stops = rng.random_bool(0.75);
        let stop_q = road.crossing_s - 12.0;
        let free = ego_profile(frames, 35.0, v0, v1, stop_q, stops, None);
        let (begin, end) = (free[0] - 15.0, free[free.len() - 1] + 60.0);
        Self {
            v0,
            v1,
            stops,
            stop_q,
            free,
            begin,
            end,
        }
    }

    /// The ego car's pose per frame, following `leader` (its lane's car ahead) if any.
    pub(super) fn drive(
        &self,
        road: &Road,
        frames: usize,
        leader: Option<&[f64]>,
    ) -> Vec<(Point2<f64>, f64)> {
        let q = ego_profile(
            frames,
            35.0,
            self.v0,
            self.v1,
            self.stop_q,
            self.stops,
            leader,
        );
        let path = road.lane(EGO_LANE_D);
        q.iter().map(|&q| path.at(q)).collect()
    }
}

/// Car bodies: 12 % from outside the shape space (odd proportions), the rest decoded from
/// a code drawn around the space's mean; ids in the order drawn.
pub(super) struct Bodies<'a> {
    space: &'a ShapeSpace,
    code: Normal<f64>,
    next_id: u32,
}

impl<'a> Bodies<'a> {
    pub(super) fn new(space: &'a ShapeSpace) -> Result<Self> {
        Ok(Self {
            space,
            code: Normal::new(0.0, 0.8).map_err(|e| Error::Internal(e.to_string()))?,
            next_id: 0,
        })
    }

    /// The next body and its truth (role and motion still to be set).
    fn draw(&mut self, rng: &mut ChaCha8Rng) -> (Mesh, ActorTruth) {
        let id = self.next_id;
        self.next_id += 1;
        let space = self.space;
        let odd = rng.random_bool(0.12);
        let (mesh, model, code) = if odd {
            let p = odd_params(rng);
            let mesh = Mesh {
                vertices: build_model(&p),
                triangles: space.triangles.clone(),
            };
            let code = space.encode(&mesh.vertices);
            (mesh, "outside".to_string(), code)
        } else {
            let code: Vec<f64> = (0..space.k())
                .map(|_| {
                    let c: f64 = self.code.sample(rng);
                    c.clamp(-2.0, 2.0)
                })
                .collect();
            (space.decode(&code), "space".to_string(), code)
        };
        let s = mesh.size();
        let truth = ActorTruth {
            id,
            role: CarRole::Parked,
            moving: false,
            model,
            in_space: !odd,
            code,
            size: [s.x, s.y, s.z],
        };
        (mesh, truth)
    }
}

/// Parked cars in both parking strips, bumper to bumper with gaps, none in the junction.
pub(super) fn place_parked(
    rng: &mut ChaCha8Rng,
    road: &Road,
    config: &DemoConfig,
    plan: &EgoPlan,
    bodies: &mut Bodies,
) -> Vec<Placed> {
    let mut actors = Vec::new();
    let junction = (road.crossing_s - 14.0, road.crossing_s + 14.0);
    for side in [-1.0f64, 1.0] {
        let mut s = plan.begin + rng.random_range(0.0..6.0);
        let mut placed = 0;
        let want = config.parked / 2 + if side > 0.0 { config.parked % 2 } else { 0 };
        while placed < want && s < plan.end {
            if s > junction.0 && s < junction.1 {
                s = junction.1 + 1.0;
                continue;
            }
            let (mesh, mut truth) = bodies.draw(rng);
            let len = truth.size[0];
            let (c, h) = road.centre(s + len / 2.0);
            let d = side * (PARKING_CENTRE + rng.random_range(-0.15..0.15));
            let at = c + Vector2::new(-h.sin(), h.cos()) * d;
            let yaw = if side < 0.0 {
                h
            } else {
                h + std::f64::consts::PI
            } + rng.random_range(-0.05..0.05);
            truth.role = CarRole::Parked;
            actors.push((mesh, truth, Motion::Parked { at, yaw }));
            placed += 1;
            s += len + rng.random_range(0.6..1.6);
            if rng.random_bool(0.2) {
                s += rng.random_range(5.0..12.0);
            }
        }
    }
    actors
}

/// A moving car's place in `actors`, its lane offset (NaN off the main road) and drive.
pub(super) type Driver = (usize, f64, Drive);

/// The moving cars, their roles in turn (a second round of roles starts 25 m further
/// on); each is appended to `actors` driving at its own speed (car following is
/// [`follow_in_lanes`]).
pub(super) fn place_moving(
    rng: &mut ChaCha8Rng,
    road: &Road,
    config: &DemoConfig,
    plan: &EgoPlan,
    bodies: &mut Bodies,
    actors: &mut Vec<Placed>,
) -> Vec<Driver> {
    const ROLES: [CarRole; 8] = [
        CarRole::Oncoming,
        CarRole::Overtaking,
        CarRole::Turning,
        CarRole::StopAndGo,
        CarRole::OncomingFast,
        CarRole::Crossing,
        CarRole::Leading,
        CarRole::OncomingLate,
    ];
    let mut drivers = Vec::new();
    for k in 0..config.moving {
        let role = ROLES[k % ROLES.len()];
        let round = (k / ROLES.len()) as f64;
        let (mesh, mut truth) = bodies.draw(rng);
        let jitter = rng.random_range(-5.0..5.0) + round * 25.0;
        let (lane_d, path, drive) = role_drive(rng, road, plan, role, round, jitter);
        let q = speed_profile(config.frames, drive, None);
        drivers.push((actors.len(), lane_d, drive));
        truth.role = role;
        truth.moving = true;
        actors.push((mesh, truth, Motion::Driving { path, q }));
    }
    drivers
}

/// Where a car of `role` drives and how: main-road lanes are keyed by their offset
/// (followers keep their distance), other paths by NaN.
fn role_drive(
    rng: &mut ChaCha8Rng,
    road: &Road,
    plan: &EgoPlan,
    role: CarRole,
    round: f64,
    jitter: f64,
) -> (f64, Path, Drive) {
    let ego_q = &plan.free;
    let ego_v = plan.v0.max(plan.v1);
    let cx = road.crossing_x();
    match role {
        CarRole::Oncoming | CarRole::OncomingFast | CarRole::OncomingLate => {
            let v = if role == CarRole::OncomingFast {
                rng.random_range(11.0..14.0)
            } else {
                rng.random_range(7.0..11.0)
            };
            let s_start = if role == CarRole::OncomingLate {
                plan.end + 90.0
            } else {
                plan.end - 10.0
            } + jitter;
            (
                1.75,
                road.lane(1.75),
                Drive {
                    q0: road.length() - s_start,
                    v,
                    stop: None,
                },
            )
        }
        CarRole::Overtaking => {
            let v = ego_v + rng.random_range(3.0..5.0);
            (
                -1.75,
                road.lane(-1.75),
                Drive {
                    q0: ego_q[0] - 25.0 + jitter.min(0.0),
                    v,
                    stop: None,
                },
            )
        }
        CarRole::Leading => (
            -1.75,
            road.lane(-1.75),
            Drive {
                q0: ego_q[0] + 30.0 + jitter,
                v: rng.random_range(9.0..12.0),
                stop: None,
            },
        ),
        CarRole::StopAndGo => {
            let t0 = rng.random_range(3.0..6.0) + round * 3.0;
            let v = rng.random_range(6.5..8.0);
            (
                EGO_LANE_D,
                road.lane(EGO_LANE_D),
                Drive {
                    q0: ego_q[0] + 28.0 + jitter.abs(),
                    v,
                    stop: Some((t0, 3.0)),
                },
            )
        }
        CarRole::Turning => {
            // From the north on the crossing road, turning right into the westbound
            // outer lane.
            let a = Point2::new(cx - 5.25, 12.0);
            let c = Point2::new(cx - 5.25, 5.25);
            let b = Point2::new(cx - 12.0, 5.25);
            let path = Path::bezier(a, c, b, Vector2::new(0.0, -60.0), Vector2::new(-220.0, 0.0));
            let v = rng.random_range(6.0..8.0);
            // Reach the junction roughly when the ego car is 30–50 m before it.
            let t_ego = ego_time_at(ego_q, road.crossing_s - 45.0);
            off_main_road(path, 60.0 - v * t_ego + jitter, v)
        }
        CarRole::Crossing | CarRole::Parked => {
            // Crossing: south to north straight through the junction.
            let x = cx + 1.75;
            let path = Path::new(vec![Point2::new(x, -250.0), Point2::new(x, 250.0)]);
            let v = rng.random_range(7.0..10.0);
            let t_ego = ego_time_at(ego_q, road.crossing_s - 30.0);
            off_main_road(path, 250.0 - v * t_ego + jitter, v)
        }
    }
}

/// A drive off the main road's lanes (lane key NaN: no car following), never stopping.
fn off_main_road(path: Path, q0: f64, v: f64) -> (f64, Path, Drive) {
    (f64::NAN, path, Drive { q0, v, stop: None })
}

/// When the ego car (arc length per frame `ego_q`) first passes arc length `s`, seconds.
fn ego_time_at(ego_q: &[f64], s: f64) -> f64 {
    ego_q.iter().position(|&q| q > s).unwrap_or(0) as f64 * DT
}

/// Car following on shared lanes, front to back: each driver's speed profile is redone
/// behind the car ahead of it. Returns the profile of the car the ego car follows (the
/// nearest ahead of `ego_q0` in its lane), if any.
pub(super) fn follow_in_lanes(
    drivers: &[Driver],
    actors: &mut [Placed],
    frames: usize,
    ego_q0: f64,
) -> Option<Vec<f64>> {
    let mut lanes: Vec<f64> = drivers
        .iter()
        .map(|d| d.1)
        .filter(|d| !d.is_nan())
        .collect();
    lanes.sort_by(f64::total_cmp);
    lanes.dedup();
    let mut ego_leader: Option<Vec<f64>> = None;
    for lane in lanes {
        let mut group: Vec<(usize, Drive)> = drivers
            .iter()
            .filter(|d| d.1 == lane)
            .map(|d| (d.0, d.2))
            .collect();
        group.sort_by(|a, b| b.1.q0.total_cmp(&a.1.q0));
        let mut leader: Option<Vec<f64>> = None;
        for (idx, drive) in group {
            if lane == EGO_LANE_D && ego_leader.is_none() && drive.q0 < ego_q0 {
                ego_leader = leader.clone();
            }
            let q = speed_profile(frames, drive, leader.as_deref());
            if let Motion::Driving { q: slot, .. } = &mut actors[idx].2 {
                *slot = q.clone();
            }
            leader = Some(q);
        }
        if lane == EGO_LANE_D && ego_leader.is_none() {
            ego_leader = leader;
        }
    }
    ego_leader
}

impl Actor {
    /// A placed car, its upper side faces marked as glass (drawn darker), its colour from
    /// its id.
    pub(super) fn new((mesh, truth, motion): Placed) -> Self {
        let h = truth.size[2];
        let glass = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
                let n = (b - a).cross(&(c - a)).normalize();
                let z = (a.z + b.z + c.z) / 3.0;
                z > 0.64 * h && n.z.abs() < 0.9
            })
            .collect();
        Actor {
            id: truth.id,
            colour: colour_for(truth.id),
            mesh,
            glass,
            motion,
            truth,
        }
    }
}

/// Occluders: poles on both sidewalks, walls behind them, a few kiosks; none in the
/// junction.
pub(super) fn place_occluders(rng: &mut ChaCha8Rng, road: &Road, plan: &EgoPlan) -> Vec<Occluder> {
    let cx = road.crossing_x();
    let mut occluders = Vec::new();
    let mut s = plan.begin;
    while s < plan.end + 40.0 {
        for side in [-1.0f64, 1.0] {
            let (c, h) = road.centre(s + side * 4.0);
            let d = side * (SIDEWALK_OUTER - 1.2);
            let p = c + Vector2::new(-h.sin(), h.cos()) * d;
            if (p.x - cx).abs() > 12.0 {
                occluders.push(Occluder {
                    centre: p,
                    yaw: h,
                    size: Vector3::new(0.22, 0.22, 4.5),
                    colour: [120, 120, 125],
                });
            }
        }
        s += rng.random_range(18.0..30.0);
    }
    let mut s = plan.begin;
    while s < plan.end + 60.0 {
        let len = rng.random_range(10.0..30.0);
        for side in [-1.0f64, 1.0] {
            if rng.random_bool(0.7) {
                let (c, h) = road.centre(s + len / 2.0);
                let d = side * (SIDEWALK_OUTER + 1.5);
                let p = c + Vector2::new(-h.sin(), h.cos()) * d;
                if (p.x - cx).abs() > len / 2.0 + 12.0 {
                    let height = rng.random_range(2.0..3.5);
                    occluders.push(Occluder {
                        centre: p,
                        yaw: h,
                        size: Vector3::new(len, 0.4, height),
                        colour: [170, 150, 130],
                    });
                }
            }
        }
        s += len + rng.random_range(4.0..15.0);
    }
    for _ in 0..3 {
        let s = rng.random_range(plan.begin + 20.0..plan.end);
        let side = if rng.random_bool(0.5) { -1.0 } else { 1.0 };
        let (c, h) = road.centre(s);
        let p = c + Vector2::new(-h.sin(), h.cos()) * side * (SIDEWALK_OUTER - 2.2);
        if (p.x - cx).abs() > 14.0 {
            occluders.push(Occluder {
                centre: p,
                yaw: h,
                size: Vector3::new(2.0, 1.2, 1.8),
                colour: [90, 110, 140],
            });
        }
    }
    occluders
}
