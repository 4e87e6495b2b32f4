//! The track table: id, observations, state, how sure the automatic state is, distance,
//! zero-crossing rate, the depth scale undone (where a car has one), loss before and after,
//! verdict; sortable, filterable; a click selects the track everywhere and jumps to
//! its nearest frame.

use super::model::{Model, ViewEvent};
use super::style::{state_colour, state_word, verdict_mark};
use crate::kitti::labels::TrackId;
use crate::pipeline::motion::MotionState;
use egui::RichText;

/// Sort columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SortBy {
    /// Review-queue order (what needs a look first).
    Queue,
    /// Track id.
    Id,
    /// Observations.
    Observations,
    /// Traversed distance.
    Distance,
    /// Zero-crossing rate.
    ZeroCrossings,
    /// How sure the automatic state is.
    Confidence,
    /// The size of the depth scale undone (tracks without one last).
    DepthScale,
    /// Loss after refinement.
    LossAfter,
}

/// One row.
#[derive(Debug, Clone)]
pub struct Row {
    /// Track.
    pub track: TrackId,
    /// Observations.
    pub observations: usize,
    /// Current state.
    pub state: MotionState,
    /// Overridden by the reviewer.
    pub overridden: bool,
    /// How sure the automatic state is (0 for undecided).
    pub confidence: f64,
    /// Distance traversed, m.
    pub distance: f64,
    /// Zero-crossing rate.
    pub zcr: f64,
    /// The car's own depth scale the refinement undid, if any: a static monocular track's
    /// fitted one, or the one a moving or undecided track's 2D boxes gave (1 / factor − 1).
    pub depth_scale: Option<f64>,
    /// Mean loss before.
    pub loss_before: f64,
    /// Mean loss after.
    pub loss_after: f64,
    /// Verdict mark.
    pub mark: &'static str,
    /// Position in the review queue.
    pub queue_pos: usize,
}

/// The table's own state.
pub struct TableView {
    /// Sort column.
    pub sort: SortBy,
    /// Ascending.
    pub ascending: bool,
    /// Id filter (substring).
    pub filter: String,
    /// State filter.
    pub state: Option<MotionState>,
    /// The selection the table last scrolled to.
    scrolled_to: Option<TrackId>,
}

impl Default for TableView {
    fn default() -> Self {
        Self {
            sort: SortBy::Queue,
            ascending: true,
            filter: String::new(),
            state: None,
            scrolled_to: None,
        }
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { 0.0 } else { s / n as f64 }
}

/// The rows of the model, filtered and sorted.
pub fn rows(m: &Model, view: &TableView) -> Vec<Row> {
    let Some(s) = &m.session else {
        return Vec::new();
    };
    let mut rows: Vec<Row> = s
        .tracks
        .iter()
        .map(|t| {
            let id = t.id();
            let ev = &t.report.evidence;
            let loss = |after: bool| {
                mean(t.report.observations.iter().map(|o| {
                    let l = if after { o.loss_after } else { o.loss_before };
                    l.temporal + l.chamfer.unwrap_or(0.0)
                }))
            };
            Row {
                track: id,
                observations: t.report.observations.len(),
                state: m.state_of(id),
                overridden: m.decision(id).state.is_some(),
                confidence: ev.confidence(),
                distance: ev.distance,
                zcr: ev.zero_crossing_rate,
                depth_scale: t
                    .report
                    .depth_scale
                    .map(|d| d.own)
                    .or(t.report.box2d_scale.map(|f| 1.0 / f - 1.0)),
                loss_before: loss(false),
                loss_after: loss(true),
                mark: verdict_mark(m.verdict(id)),
                queue_pos: m
                    .queue
                    .iter()
                    .position(|e| e.track == id)
                    .unwrap_or(usize::MAX),
            }
        })
        .filter(|r| view.state.is_none_or(|s| s == r.state))
        .filter(|r| view.filter.is_empty() || r.track.0.to_string().contains(view.filter.trim()))
        .collect();
    rows.sort_by(|a, b| {
        let o = match view.sort {
            SortBy::Queue => a.queue_pos.cmp(&b.queue_pos),
            SortBy::Id => a.track.cmp(&b.track),
            SortBy::Observations => a.observations.cmp(&b.observations),
            SortBy::Distance => a.distance.total_cmp(&b.distance),
            SortBy::ZeroCrossings => a.zcr.total_cmp(&b.zcr),
            SortBy::Confidence => a.confidence.total_cmp(&b.confidence),
            SortBy::DepthScale => {
                let size = |r: &Row| r.depth_scale.map_or(-1.0, f64::abs);
                size(a).total_cmp(&size(b))
            }
            SortBy::LossAfter => a.loss_after.total_cmp(&b.loss_after),
        };
        let o = o.then(a.track.cmp(&b.track));
        if view.ascending { o } else { o.reverse() }
    });
    rows
}

impl TableView {
    fn header(&mut self, ui: &mut egui::Ui, label: &str, by: SortBy) {
        let arrow = if self.sort == by {
            if self.ascending { " ▲" } else { " ▼" }
        } else {
            ""
        };
        if ui
            .selectable_label(self.sort == by, format!("{label}{arrow}"))
            .clicked()
        {
            if self.sort == by {
                self.ascending = !self.ascending;
            } else {
                self.sort = by;
                self.ascending = true;
            }
        }
    }

    /// Draws the table; returns what the user asked for.
    pub fn ui(&mut self, ui: &mut egui::Ui, m: &Model) -> Option<ViewEvent> {
        ui.horizontal(|ui| {
            ui.label("filter");
            ui.add(
                egui::TextEdit::singleline(&mut self.filter)
                    .desired_width(50.0)
                    .hint_text("id"),
            );
            let combo = egui::ComboBox::from_id_salt("state-filter")
                .selected_text(self.state.map_or("all states", state_word))
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut self.state, None, "all states");
                    for s in [
                        MotionState::Static,
                        MotionState::Moving,
                        MotionState::Undecided,
                    ] {
                        ui.selectable_value(&mut self.state, Some(s), state_word(s));
                    }
                });
            // Its accessible name (screen readers, egui_kittest's queries and check).
            combo.response.widget_info(|| {
                egui::WidgetInfo::labeled(egui::Role::ComboBox, true, "state filter")
            });
        });
        let rows = rows(m, self);
        // The depth-scale column only where a car has one (monocular static tracks).
        let scales = rows.iter().any(|r| r.depth_scale.is_some());
        let mut event = None;
        egui::ScrollArea::vertical()
            .id_salt("track-table")
            .auto_shrink([false, false])
            .show(ui, |ui| {
                egui::Grid::new("tracks")
                    .striped(true)
                    .num_columns(if scales { 9 } else { 8 })
                    .spacing([10.0, 3.0])
                    .show(ui, |ui| {
                        self.header(ui, "#", SortBy::Queue);
                        self.header(ui, "id", SortBy::Id);
                        self.header(ui, "obs", SortBy::Observations);
                        ui.label("state");
                        self.header(ui, "sure %", SortBy::Confidence);
                        self.header(ui, "dist m", SortBy::Distance);
                        self.header(ui, "zc %", SortBy::ZeroCrossings);
                        if scales {
                            self.header(ui, "scale %", SortBy::DepthScale);
                        }
                        self.header(ui, "loss", SortBy::LossAfter);
                        ui.end_row();
                        for r in &rows {
                            let sel = m.selected == Some(r.track);
                            let q = if r.queue_pos == usize::MAX {
                                String::new()
                            } else {
                                (r.queue_pos + 1).to_string()
                            };
                            ui.label(q);
                            let resp = ui.selectable_label(sel, format!("{}{}", r.track.0, r.mark));
                            if sel && self.scrolled_to != m.selected {
                                // A selection made elsewhere scrolls its row into view.
                                resp.scroll_to_me(Some(egui::Align::Center));
                                self.scrolled_to = m.selected;
                            }
                            if resp.clicked() {
                                event = Some(ViewEvent::SelectAndJump(r.track));
                            }
                            // The review actions on a right click, as the keys do.
                            resp.on_hover_text("click: select · right click: decide")
                                .context_menu(|ui| {
                                    if let Some(a) = decision_menu(ui, r.track) {
                                        event = Some(ViewEvent::Act(a));
                                        ui.close();
                                    }
                                });
                            ui.label(r.observations.to_string());
                            ui.label(
                                RichText::new(format!(
                                    "{}{}",
                                    state_word(r.state),
                                    if r.overridden { "*" } else { "" }
                                ))
                                .color(state_colour(r.state)),
                            );
                            ui.label(if r.overridden || r.state == MotionState::Undecided {
                                "–".to_string()
                            } else {
                                format!("{:.0}", 100.0 * r.confidence)
                            });
                            ui.label(format!("{:.1}", r.distance));
                            ui.label(format!("{:.0}", 100.0 * r.zcr));
                            if scales {
                                // The detector's depth error the refinement took out of this car.
                                ui.label(
                                    r.depth_scale
                                        .map_or_else(String::new, |b| format!("{:+.1}", 100.0 * b)),
                                )
                                .on_hover_text(
                                    "the car's own depth scale, undone (a static car without lidar)",
                                );
                            }
                            ui.label(format!("{:.2}→{:.2}", r.loss_before, r.loss_after));
                            ui.end_row();
                        }
                    });
            });
        event
    }
}

/// The review actions as menu entries; returns the one chosen.
fn decision_menu(ui: &mut egui::Ui, t: TrackId) -> Option<crate::review::Action> {
    use crate::review::Action;
    let items = [
        ("Accept (A)", Action::Accept { track: t }),
        ("Reject (R)", Action::Reject { track: t }),
        (
            "Static (S)",
            Action::SetState {
                track: t,
                state: MotionState::Static,
            },
        ),
        (
            "Moving (M)",
            Action::SetState {
                track: t,
                state: MotionState::Moving,
            },
        ),
        (
            "Undecided (U)",
            Action::SetState {
                track: t,
                state: MotionState::Undecided,
            },
        ),
    ];
    items
        .into_iter()
        .find_map(|(label, a)| ui.button(label).clicked().then_some(a))
}
