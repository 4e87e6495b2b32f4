//! The bird's-eye view: the frame's whole scan (wgpu), boxes of every layer, the selected
//! track's world trajectory (observed and smoothed); zoom, pan, follow-ego, click selects.

use super::bev_gpu::BevCallback;
use super::model::{Model, ViewEvent};
use super::style::{GT_COLOUR, SELECTED_COLOUR, state_colour};
use crate::ego::rigid_inverse;
use crate::geometry::Box3d;
use crate::kitti::labels::{ObjectClass, TrackId};
use egui::{Align2, Color32, FontId, Pos2, Sense, Shape, Stroke, Vec2};
use nalgebra::{Matrix4, Point3};

/// How points are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum PointColour {
    /// By height above the sensor.
    Height,
    /// By reflectance.
    Intensity,
}

/// The view's own state.
pub struct BevView {
    /// Pixels per metre.
    pub scale: f32,
    /// The view centre: in the current camera frame (x, z) when following the ego car,
    /// else in the world.
    pub center: [f64; 2],
    /// Follow the ego car.
    pub follow_ego: bool,
    /// Point colouring.
    pub colour: PointColour,
    /// Whether GPU drawing is available (a wgpu render state was given).
    pub gpu: bool,
}

impl Default for BevView {
    fn default() -> Self {
        Self {
            scale: 6.0,
            center: [0.0, 22.0],
            follow_ego: true,
            colour: PointColour::Height,
            gpu: false,
        }
    }
}

impl BevView {
    /// The current camera frame's view centre.
    fn center_cam(&self, cam_from_world: Option<&Matrix4<f64>>) -> [f64; 2] {
        match (self.follow_ego, cam_from_world) {
            (false, Some(t)) => {
                let p = t.transform_point(&Point3::new(self.center[0], 0.0, self.center[1]));
                [p.x, p.z]
            }
            _ => self.center,
        }
    }

    /// Draws the view; returns what the user asked for.
    pub fn ui(&mut self, ui: &mut egui::Ui, m: &Model) -> Option<ViewEvent> {
        ui.horizontal(|ui| {
            let mut follow = self.follow_ego;
            ui.checkbox(&mut follow, "follow ego")
                .on_hover_text("keep the ego car in view (F)");
            self.set_follow(follow, m);
            ui.selectable_value(&mut self.colour, PointColour::Height, "height");
            ui.selectable_value(&mut self.colour, PointColour::Intensity, "intensity");
            ui.label(format!("{:.0} px/m", self.scale));
        });
        let avail = ui.available_size().max(Vec2::new(50.0, 50.0));
        let (resp, painter) = ui.allocate_painter(avail, Sense::click_and_drag());
        let rect = resp.rect;
        painter.rect_filled(rect, 0.0, Color32::from_gray(12));
        let pose = m
            .source
            .poses
            .as_ref()
            .and_then(|p| p.cam0_from_cami.get(m.frame as usize).copied());
        let cam_from_world = pose.map(|t| rigid_inverse(&t));
        // Switching follow-ego keeps the picture where it is.
        let c = self.center_cam(cam_from_world.as_ref());
        let scale = self.scale;
        let to_screen = |x: f64, z: f64| {
            rect.center() + Vec2::new(((x - c[0]) as f32) * scale, -((z - c[1]) as f32) * scale)
        };
        // Interaction: drag pans, scroll zooms about the pointer.
        if resp.dragged() {
            let d = resp.drag_delta();
            let moved = [c[0] - f64::from(d.x / scale), c[1] + f64::from(d.y / scale)];
            self.set_center_cam(moved, pose.as_ref());
        }
        if resp.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                let f = (scroll / 200.0).exp();
                self.scale = (self.scale * f).clamp(0.5, 80.0);
            }
        }
        // The scan.
        if let Some(f) = m.current()
            && let Some(calib) = m.source.calib.as_ref()
        {
            if f.points.is_empty() {
                painter.text(
                    rect.left_top() + Vec2::new(8.0, 8.0),
                    Align2::LEFT_TOP,
                    "no lidar scan for this frame (velodyne missing)",
                    FontId::proportional(14.0),
                    Color32::GRAY,
                );
            } else if self.gpu {
                let t = calib.cam_from_velo;
                let mut u = [0f32; 24];
                for col in 0..4 {
                    for row in 0..4 {
                        u[col * 4 + row] = t[(row, col)] as f32;
                    }
                }
                let half = Vec2::new(rect.width() / 2.0, rect.height() / 2.0);
                u[16] = c[0] as f32;
                u[17] = c[1] as f32;
                u[18] = scale / half.x;
                u[19] = scale / half.y;
                u[20] = if self.colour == PointColour::Intensity {
                    1.0
                } else {
                    0.0
                };
                let px = (0.09 * scale).clamp(0.8, 3.0);
                u[21] = px / half.x;
                u[22] = px / half.y;
                painter.add(egui_wgpu::Callback::new_paint_callback(
                    rect,
                    BevCallback {
                        points: f.points.clone(),
                        key: u64::from(f.frame) ^ (std::sync::Arc::as_ptr(&f.points) as u64),
                        uniforms: u,
                    },
                ));
            } else {
                painter.text(
                    rect.center(),
                    Align2::CENTER_CENTER,
                    "lidar points need a wgpu renderer",
                    FontId::proportional(14.0),
                    Color32::GRAY,
                );
            }
        } else if m.current().is_none() {
            painter.text(
                rect.center(),
                Align2::CENTER_CENTER,
                "loading…",
                FontId::proportional(14.0),
                Color32::GRAY,
            );
        }
        // Range rings and the ego car.
        for r in [10.0, 20.0, 40.0, 80.0] {
            painter.circle_stroke(
                to_screen(0.0, 0.0),
                r as f32 * scale,
                Stroke::new(1.0, Color32::from_white_alpha(18)),
            );
        }
        let ego = [
            to_screen(-0.8, -2.5),
            to_screen(0.8, -2.5),
            to_screen(0.8, 1.5),
            to_screen(-0.8, 1.5),
        ];
        painter.add(Shape::convex_polygon(
            ego.to_vec(),
            Color32::from_rgb(220, 60, 90),
            Stroke::NONE,
        ));
        // Boxes.
        let mut polys: Vec<(TrackId, Vec<Pos2>)> = Vec::new();
        let footprint = |b: &Box3d| -> Vec<Pos2> {
            b.footprint().iter().map(|p| to_screen(p.x, p.y)).collect()
        };
        if m.layers.ground_truth {
            for g in m.source.ground_truth_at(m.frame) {
                if matches!(g.class, ObjectClass::Car | ObjectClass::Van) {
                    let mut fp = footprint(&g.box3d);
                    fp.push(fp[0]);
                    painter.add(Shape::line(fp, Stroke::new(1.0, GT_COLOUR)));
                }
            }
        }
        if m.layers.initial {
            for (i, d) in m.source.detections_at(m.frame) {
                if d.class != ObjectClass::Car {
                    continue;
                }
                let col = m
                    .det_track
                    .get(&i)
                    .map_or(Color32::from_gray(140), |t| state_colour(m.state_of(*t)));
                let mut fp = footprint(&d.box3d);
                fp.push(fp[0]);
                painter.add(Shape::dashed_line(&fp, Stroke::new(1.0, col), 4.0, 3.0));
            }
        }
        if m.layers.refined
            && let Some(boxes) = m.by_frame.get(&m.frame)
        {
            for fb in boxes {
                let fp = footprint(&fb.refined);
                let d = m.decision(fb.track);
                let mut col = state_colour(m.state_of(fb.track));
                if d.verdict == crate::review::Verdict::Rejected
                    || m.box_rejected(fb.track, m.frame)
                {
                    col = col.gamma_multiply(0.35);
                }
                let selected = m.selected == Some(fb.track);
                if d.is_touched() {
                    // Decided and overridden tracks carry their marks here too.
                    painter.text(
                        fp[0],
                        Align2::LEFT_BOTTOM,
                        format!(
                            "{}{}{}",
                            fb.track.0,
                            if d.state.is_some() { "*" } else { "" },
                            super::style::verdict_mark(d.verdict)
                        ),
                        FontId::proportional(10.0),
                        col,
                    );
                }
                painter.add(Shape::convex_polygon(
                    fp.clone(),
                    col.gamma_multiply(0.25),
                    Stroke::new(
                        if selected { 2.5 } else { 1.5 },
                        if selected { SELECTED_COLOUR } else { col },
                    ),
                ));
                // Heading: centre → front edge.
                let cs = fb.refined.corners();
                let front = to_screen((cs[0].x + cs[1].x) / 2.0, (cs[0].z + cs[1].z) / 2.0);
                let centre = to_screen(fb.refined.location.x, fb.refined.location.z);
                painter.line_segment([centre, front], Stroke::new(1.5, col));
                polys.push((fb.track, fp));
            }
        }
        // The selected track's trajectory: observed (dots) and smoothed (line).
        if let (Some(t), Some(w2c)) = (m.selected, cam_from_world.as_ref())
            && let Some(p) = m.profiles.get(&t)
        {
            let cam = |q: &[f64; 2]| {
                let c = w2c.transform_point(&Point3::new(q[0], 0.0, q[1]));
                to_screen(c.x, c.z)
            };
            let col = state_colour(m.state_of(t));
            let line: Vec<Pos2> = p.smoothed.iter().map(cam).collect();
            if line.len() > 1 {
                painter.add(Shape::line(line, Stroke::new(2.0, col)));
            }
            // The fitted segments (or static position), dashed under the smoothed line.
            let fitted: Vec<Pos2> = p.fitted.iter().map(cam).collect();
            if fitted.len() > 1 {
                painter.add(Shape::dashed_line(
                    &fitted,
                    Stroke::new(1.5, Color32::from_rgb(250, 220, 80)),
                    6.0,
                    4.0,
                ));
            } else if let Some(c) = fitted.first() {
                painter.circle_stroke(*c, 5.0, Stroke::new(1.5, Color32::from_rgb(250, 220, 80)));
            }
            for q in &p.observed {
                painter.circle_filled(cam(q), 2.5, Color32::from_white_alpha(200));
            }
        }
        painter.text(
            rect.left_bottom() + Vec2::new(6.0, -6.0),
            Align2::LEFT_BOTTOM,
            "drag: pan · scroll: zoom · click: select",
            FontId::proportional(11.0),
            Color32::from_gray(120),
        );
        if resp.clicked()
            && let Some(pos) = resp.interact_pointer_pos()
        {
            let hit = polys
                .iter()
                .find(|(_, fp)| point_in_polygon(pos, fp))
                .map(|(t, _)| *t);
            return Some(ViewEvent::Select(hit));
        }
        None
    }

    fn set_center_cam(&mut self, c: [f64; 2], pose: Option<&Matrix4<f64>>) {
        match (self.follow_ego, pose) {
            (false, Some(t)) => {
                let w = t.transform_point(&Point3::new(c[0], 0.0, c[1]));
                self.center = [w.x, w.z];
            }
            _ => self.center = c,
        }
    }

    /// Turns follow-ego on or off, keeping the picture in place.
    pub fn set_follow(&mut self, follow: bool, m: &Model) {
        if follow == self.follow_ego {
            return;
        }
        let pose = m
            .source
            .poses
            .as_ref()
            .and_then(|p| p.cam0_from_cami.get(m.frame as usize).copied());
        let w2c = pose.map(|t| rigid_inverse(&t));
        let c = self.center_cam(w2c.as_ref());
        self.follow_ego = follow;
        if follow {
            self.center = [0.0, 22.0];
        } else {
            self.set_center_cam(c, pose.as_ref());
        }
    }
}

/// Even–odd point-in-polygon test.
pub fn point_in_polygon(p: Pos2, poly: &[Pos2]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
    }
    inside
}
