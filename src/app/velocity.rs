//! The velocity profile of the selected track: per-axis signed velocity over time with its
//! zero-crossings, the distance traversed against the 3 m threshold, the decided state and
//! the rule that decided it, the current frame marked.

use super::model::{Model, ViewEvent};
use super::style::{state_colour, state_word};
use crate::review::queue::DISTANCE_THRESHOLD_M;
use egui::Color32;
use egui_plot::{HLine, Legend, Line, MarkerShape, Plot, PlotPoints, Points, VLine};

/// The view (stateless beyond egui_plot's own memory).
#[derive(Default)]
pub struct VelocityView;

impl VelocityView {
    /// Draws the view; a click in a plot moves the cursor to that time.
    pub fn ui(&mut self, ui: &mut egui::Ui, m: &Model) -> Option<ViewEvent> {
        let Some(t) = m.selected else {
            ui.centered_and_justified(|ui| {
                ui.label("select a track (click a box, or J/K) to see its velocity profile");
            });
            return None;
        };
        if m.source.poses.is_none() {
            ui.label("no ego poses: the velocity profile needs oxts or a poses file");
            return None;
        }
        let (Some(tr), Some(p)) = (
            m.session.as_ref().and_then(|s| s.track(t)),
            m.profiles.get(&t),
        ) else {
            return None;
        };
        let ev = &tr.report.evidence;
        let d = m.decision(t);
        let st = m.state_of(t);
        ui.horizontal_wrapped(|ui| {
            ui.colored_label(
                state_colour(st),
                format!("track {} · {}", t.0, state_word(st)),
            );
            if d.state.is_some() {
                ui.label(format!(
                    "(reviewer; classifier said {})",
                    state_word(ev.state)
                ));
            } else {
                ui.label(format!("({:?} rule)", ev.rule).to_lowercase());
            }
            ui.label(format!(
                "· distance {:.2} m · zero crossings {:.0} % · speed {:.2} ± {:.2} m/s",
                ev.distance,
                100.0 * ev.zero_crossing_rate,
                ev.speed,
                ev.speed_sigma
            ));
            if ev.strayed {
                ui.label("· stood only part of the time");
            }
            if let Some(ds) = tr.report.depth_scale {
                ui.label(format!(
                    "· depth scale {:+.1} % undone (the poses' {:+.1} % kept)",
                    100.0 * ds.own,
                    100.0 * ds.common
                ));
            }
        });
        let now = f64::from(m.frame) * m.config.frame_dt;
        // The plots span the track's time; the cursor is marked only when inside it.
        let (t0, t1) = tr
            .report
            .observations
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), o| {
                let t = f64::from(o.frame.0) * m.config.frame_dt;
                (a.min(t), b.max(t))
            });
        let inside = now >= t0 && now <= t1;
        if !inside {
            ui.label(format!(
                "frame {} is outside the track ({:.1}–{:.1} s)",
                m.frame, t0, t1
            ));
        }
        let h = (ui.available_height() - 8.0).max(80.0) / 2.0;
        let link = egui::Id::unique("velocity-link");
        let mut event = None;
        let vel = Plot::new("velocity")
            .height(h)
            .legend(Legend::default())
            .link_axis(link, [true, false])
            .y_axis_label("m/s")
            .include_x(t0 - 0.2)
            .include_x(t1 + 0.2)
            .allow_scroll(false)
            .show(ui, |pu| {
                let vx: PlotPoints = p.velocity.iter().map(|v| [v.0, v.1]).collect();
                let vz: PlotPoints = p.velocity.iter().map(|v| [v.0, v.2]).collect();
                pu.line(Line::new("vx", vx).color(Color32::from_rgb(240, 90, 90)));
                pu.line(Line::new("vz", vz).color(Color32::from_rgb(90, 150, 250)));
                let [dx, dz] = p.direction;
                let along: PlotPoints = p
                    .velocity
                    .iter()
                    .map(|v| [v.0, v.1 * dx + v.2 * dz])
                    .collect();
                pu.line(
                    Line::new("v along the path", along)
                        .color(Color32::from_rgb(230, 230, 230))
                        .width(1.5),
                );
                let zc: PlotPoints = p.zero_crossings.iter().map(|&t| [t, 0.0]).collect();
                pu.points(
                    Points::new("zero crossings", zc)
                        .shape(MarkerShape::Diamond)
                        .radius(3.5)
                        .color(Color32::from_rgb(250, 220, 80)),
                );
                pu.hline(HLine::new("", 0.0).color(Color32::from_gray(90)));
                if inside {
                    pu.vline(VLine::new("frame", now).color(Color32::WHITE));
                }
            });
        if vel.response.clicked()
            && let Some(pt) = vel.response.interact_pointer_pos()
        {
            let x = vel.transform.value_from_position(pt).x;
            event = Some(ViewEvent::Frame(
                (x / m.config.frame_dt).round().max(0.0) as u32
            ));
        }
        let dist = Plot::new("distance")
            .height(h)
            .legend(Legend::default())
            .link_axis(link, [true, false])
            .x_axis_label("time (s)")
            .y_axis_label("m")
            .include_x(t0 - 0.2)
            .include_x(t1 + 0.2)
            .include_y(0.0)
            .include_y(3.5)
            .allow_scroll(false)
            .show(ui, |pu| {
                let pts: PlotPoints = p.traversed.iter().map(|v| [v.0, v.1]).collect();
                pu.line(Line::new("distance traversed", pts).color(state_colour(st)));
                pu.hline(
                    HLine::new("3 m threshold", DISTANCE_THRESHOLD_M)
                        .color(Color32::from_rgb(200, 200, 90)),
                );
                if inside {
                    pu.vline(VLine::new("frame", now).color(Color32::WHITE));
                }
            });
        if dist.response.clicked()
            && let Some(pt) = dist.response.interact_pointer_pos()
        {
            let x = dist.transform.value_from_position(pt).x;
            event = Some(ViewEvent::Frame(
                (x / m.config.frame_dt).round().max(0.0) as u32
            ));
        }
        event
    }
}
