//! The camera view: the image with projected 3D boxes (initial, refined, ground truth),
//! optional lidar points and instance masks; hover shows a box, click selects its track.

use super::model::{Model, ViewEvent};
use super::style::{GT_COLOUR, SELECTED_COLOUR, state_colour, state_word, verdict_mark};
use crate::geometry::{Box3d, NEAR_PLANE, project};
use crate::kitti::labels::{ObjectClass, TrackId};
use egui::{Align2, Color32, FontId, Pos2, Rect, Sense, Shape, Stroke, TextureHandle, Vec2};
use nalgebra::{Matrix3x4, Point3};

/// The view's own state: uploaded textures.
#[derive(Default)]
pub struct CameraView {
    texture: Option<(u32, TextureHandle)>,
    mask: Option<(u32, TextureHandle)>,
    /// Where the image was drawn last, and its scale (screen points per pixel).
    pub placed: Option<(Rect, f32)>,
}

/// Projects a camera-frame segment, clipped to the near plane.
fn project_segment(p: &Matrix3x4<f64>, a: Point3<f64>, b: Point3<f64>) -> Option<(Pos2, Pos2)> {
    let (mut a, mut b) = (a, b);
    if a.z < NEAR_PLANE && b.z < NEAR_PLANE {
        return None;
    }
    if a.z < NEAR_PLANE {
        a = a + (b - a) * ((NEAR_PLANE - a.z) / (b.z - a.z));
    } else if b.z < NEAR_PLANE {
        b = b + (a - b) * ((NEAR_PLANE - b.z) / (a.z - b.z));
    }
    let (pa, pb) = (project(p, &a)?, project(p, &b)?);
    Some((
        Pos2::new(pa.x as f32, pa.y as f32),
        Pos2::new(pb.x as f32, pb.y as f32),
    ))
}

/// The box's edges in image pixels, plus its heading tick (bottom centre → front).
pub fn box_lines(p: &Matrix3x4<f64>, b: &Box3d) -> Vec<(Pos2, Pos2)> {
    let c = b.corners();
    let mut out: Vec<(Pos2, Pos2)> = Box3d::EDGES
        .iter()
        .filter_map(|&(i, j)| project_segment(p, c[i], c[j]))
        .collect();
    let front = Point3::from((c[0].coords + c[1].coords) / 2.0);
    if let Some(s) = project_segment(p, b.location, front) {
        out.push(s);
    }
    out
}

fn dashed(a: Pos2, b: Pos2, stroke: Stroke) -> Vec<Shape> {
    Shape::dashed_line(&[a, b], stroke, 5.0, 4.0)
}

struct Drawn {
    track: Option<TrackId>,
    extent: Rect,
    text: String,
}

impl CameraView {
    /// Draws the view; returns what the user asked for.
    pub fn ui(&mut self, ui: &mut egui::Ui, m: &Model) -> Option<ViewEvent> {
        let size = m
            .current()
            .and_then(|f| {
                f.image
                    .as_ref()
                    .map(|i| [i.size[0] as f32, i.size[1] as f32])
            })
            .unwrap_or([1242.0, 375.0]);
        let avail = ui.available_size();
        let scale = (avail.x / size[0]).min(avail.y / size[1]).max(0.05);
        let (resp, painter) =
            ui.allocate_painter(Vec2::new(size[0] * scale, size[1] * scale), Sense::click());
        let rect = resp.rect;
        self.placed = Some((rect, scale));
        painter.rect_filled(rect, 0.0, Color32::from_gray(18));
        let to_screen = |p: Pos2| rect.min + p.to_vec2() * scale;
        // The image and mask textures (uploaded once per frame).
        if let Some(f) = m.current() {
            if let Some(img) = &f.image {
                if self.texture.as_ref().is_none_or(|t| t.0 != f.frame) {
                    self.texture = Some((
                        f.frame,
                        ui.ctx()
                            .load_texture("camera", img.clone(), egui::TextureOptions::LINEAR),
                    ));
                }
            } else {
                self.texture = None;
            }
            if m.layers.masks
                && let Some(mask) = &f.mask
                && self.mask.as_ref().is_none_or(|t| t.0 != f.frame)
            {
                self.mask = Some((
                    f.frame,
                    ui.ctx()
                        .load_texture("mask", mask.clone(), egui::TextureOptions::NEAREST),
                ));
            }
        }
        let uv = Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0));
        match (&self.texture, m.current()) {
            (Some((fr, t)), _) if *fr == m.frame => {
                painter.image(t.id(), rect, uv, Color32::WHITE);
            }
            (_, Some(f)) if f.image.is_none() => {
                painter.text(
                    rect.left_top() + Vec2::new(8.0, 8.0),
                    Align2::LEFT_TOP,
                    "no camera image for this frame (image_02 missing)",
                    FontId::proportional(15.0),
                    Color32::GRAY,
                );
            }
            _ => {
                painter.text(
                    rect.center(),
                    Align2::CENTER_CENTER,
                    "loading…",
                    FontId::proportional(15.0),
                    Color32::GRAY,
                );
            }
        }
        if m.layers.masks
            && let Some((fr, t)) = &self.mask
            && *fr == m.frame
        {
            painter.image(t.id(), rect, uv, Color32::WHITE);
        }
        let Some(calib) = m.source.calib.as_ref() else {
            painter.text(
                rect.left_top() + Vec2::new(8.0, 8.0),
                Align2::LEFT_TOP,
                "no calibration: boxes cannot be projected",
                FontId::proportional(14.0),
                Color32::LIGHT_RED,
            );
            return None;
        };
        let p2 = *calib.p2();
        // Lidar points projected into the image, coloured by depth.
        if m.layers.lidar_in_camera
            && let Some(f) = m.current()
        {
            let t = calib.cam_from_velo;
            let step = (f.points.len() / 40_000).max(1);
            let mut shapes = Vec::new();
            for q in f.points.iter().step_by(step) {
                let c = t.transform_point(&Point3::new(
                    f64::from(q[0]),
                    f64::from(q[1]),
                    f64::from(q[2]),
                ));
                if c.z < 1.0 {
                    continue;
                }
                if let Some(px) = project(&p2, &c) {
                    let pos = to_screen(Pos2::new(px.x as f32, px.y as f32));
                    if rect.contains(pos) {
                        let d = ((c.z - 2.0) / 50.0).clamp(0.0, 1.0) as f32;
                        let col = Color32::from_rgb(
                            (255.0 * (1.0 - d)) as u8,
                            (80.0 + 150.0 * d) as u8,
                            (255.0 * d) as u8,
                        );
                        shapes.push(Shape::rect_filled(
                            Rect::from_center_size(pos, Vec2::splat(2.0)),
                            0.0,
                            col,
                        ));
                    }
                }
            }
            painter.extend(shapes);
        }
        let mut drawn: Vec<Drawn> = Vec::new();
        let mut draw_box =
            |b: &Box3d, stroke: Stroke, dashed_style: bool, label: Option<String>, track| {
                let lines = box_lines(&p2, b);
                if lines.is_empty() {
                    return;
                }
                let mut ext = Rect::NOTHING;
                for (a, c) in &lines {
                    let (a, c) = (to_screen(*a), to_screen(*c));
                    ext.extend_with(a);
                    ext.extend_with(c);
                    if dashed_style {
                        painter.extend(dashed(a, c, stroke));
                    } else {
                        painter.line_segment([a, c], stroke);
                    }
                }
                if let Some(l) = &label {
                    painter.text(
                        ext.left_top() + Vec2::new(0.0, -2.0),
                        Align2::LEFT_BOTTOM,
                        l,
                        FontId::proportional(12.0),
                        stroke.color,
                    );
                }
                drawn.push(Drawn {
                    track,
                    extent: ext.intersect(rect),
                    text: label.unwrap_or_default(),
                });
            };
        if m.layers.ground_truth {
            for g in m.source.ground_truth_at(m.frame) {
                if matches!(g.class, ObjectClass::Car | ObjectClass::Van) {
                    draw_box(&g.box3d, Stroke::new(1.0, GT_COLOUR), false, None, None);
                }
            }
        }
        if m.layers.initial {
            for (i, d) in m.source.detections_at(m.frame) {
                if d.class != ObjectClass::Car {
                    continue;
                }
                let track = m.det_track.get(&i).copied();
                let col = track.map_or(Color32::from_gray(140), |t| state_colour(m.state_of(t)));
                let w = if track.is_some() && track == m.selected {
                    2.0
                } else {
                    1.0
                };
                let label = if m.layers.refined {
                    None
                } else {
                    Some(track.map_or("untracked".into(), |t| format!("{}", t.0)))
                };
                draw_box(
                    &d.box3d,
                    Stroke::new(w, col.gamma_multiply(0.8)),
                    true,
                    label,
                    track,
                );
            }
        }
        if m.layers.refined
            && let Some(boxes) = m.by_frame.get(&m.frame)
        {
            // The selected track's box last, so that no other box is drawn over it.
            let mut order: Vec<_> = boxes.iter().collect();
            order.sort_by_key(|fb| m.selected == Some(fb.track));
            for fb in order {
                let st = m.state_of(fb.track);
                let d = m.decision(fb.track);
                let selected = m.selected == Some(fb.track);
                let rejected = m.box_rejected(fb.track, m.frame)
                    || d.verdict == crate::review::Verdict::Rejected;
                let mut col = state_colour(st);
                if rejected {
                    col = col.gamma_multiply(0.35);
                }
                let stroke = if selected {
                    Stroke::new(4.0, SELECTED_COLOUR)
                } else {
                    Stroke::new(2.0, col)
                };
                let label = format!(
                    "{}{}{}",
                    fb.track.0,
                    if d.state.is_some() { "*" } else { "" },
                    verdict_mark(d.verdict)
                );
                if selected {
                    // The state colour inside the white outline.
                    draw_box(&fb.refined, stroke, false, Some(label), Some(fb.track));
                    draw_box(
                        &fb.refined,
                        Stroke::new(1.0, col),
                        false,
                        None,
                        Some(fb.track),
                    );
                } else {
                    draw_box(
                        &fb.refined,
                        stroke,
                        fb.propagated,
                        Some(label),
                        Some(fb.track),
                    );
                }
            }
        }
        // Hover and click: the smallest box under the pointer.
        let pick = |pos: Pos2| {
            drawn
                .iter()
                .filter(|d| d.track.is_some() && d.extent.contains(pos))
                .min_by(|a, b| a.extent.area().total_cmp(&b.extent.area()))
        };
        let mut event = None;
        if let Some(pos) = resp.hover_pos()
            && let Some(d) = pick(pos)
            && let Some(t) = d.track
        {
            painter.rect_stroke(
                d.extent,
                2.0,
                Stroke::new(1.0, Color32::from_white_alpha(120)),
                egui::StrokeKind::Outside,
            );
            let info = self::track_tooltip(m, t, &d.text);
            resp.clone().on_hover_text_at_pointer(info);
        }
        if resp.clicked()
            && let Some(pos) = resp.interact_pointer_pos()
        {
            event = Some(ViewEvent::Select(pick(pos).and_then(|d| d.track)));
        }
        event
    }
}

/// The hover text of a track.
pub fn track_tooltip(m: &Model, t: TrackId, _label: &str) -> String {
    let Some(tr) = m.session.as_ref().and_then(|s| s.track(t)) else {
        return format!("track {}", t.0);
    };
    let ev = &tr.report.evidence;
    let obs = tr.report.observations.iter().find(|o| o.frame.0 == m.frame);
    let mut s = format!(
        "track {} · {} ({:?} rule{})\n{} observations · distance {:.1} m · zero crossings {:.0} %",
        t.0,
        state_word(m.state_of(t)),
        ev.rule,
        if m.decision(t).state.is_some() {
            ", overridden"
        } else {
            ""
        },
        tr.report.observations.len(),
        ev.distance,
        100.0 * ev.zero_crossing_rate
    );
    if let Some(o) = obs {
        let b = o.refined;
        s += &format!(
            "\nthis frame: {:.1} m away · {:.2}×{:.2}×{:.2} m · score {:.2} · {} lidar points{}",
            (b.location.x.powi(2) + b.location.z.powi(2)).sqrt(),
            b.dims.l,
            b.dims.w,
            b.dims.h,
            o.score,
            o.points,
            if o.propagated { " · propagated" } else { "" }
        );
    }
    s
}
