//! The app's input and chrome: the keyboard, the menu bar, the timeline, the status bar,
//! the review panel and the shortcut sheet.

use super::*;

impl TtlApp {
    pub(super) fn keyboard(&mut self, ctx: &egui::Context) {
        if ctx.egui_wants_keyboard_input() {
            return;
        }
        use egui::{Key, Modifiers};
        let (events, mods) = ctx.input(|i| (i.events.clone(), i.modifiers));
        let mut acts: Vec<ViewEvent> = Vec::new();
        let mut undo: Option<bool> = None;
        let Some(l) = self.loaded_mut() else {
            return;
        };
        let sel = l.model.selected;
        let frame = l.model.frame;
        for e in &events {
            match e {
                egui::Event::Text(t) if t == "?" => self.show_help = !self.show_help,
                egui::Event::Key {
                    key,
                    pressed: true,
                    modifiers,
                    ..
                } => {
                    let Some(l) = self.loaded_mut() else {
                        return;
                    };
                    let cmd = modifiers.command || modifiers.ctrl;
                    match key {
                        Key::Z if cmd => undo = Some(modifiers.shift),
                        Key::Y if cmd => undo = Some(true),
                        Key::ArrowRight => acts.push(ViewEvent::Frame(frame + 1)),
                        Key::ArrowLeft => acts.push(ViewEvent::Frame(frame.saturating_sub(1))),
                        Key::Home => acts.push(ViewEvent::Frame(0)),
                        Key::End => acts.push(ViewEvent::Frame(u32::MAX)),
                        Key::Space => l.playing = !l.playing,
                        Key::J => l.model.step_track(-1),
                        Key::K => l.model.step_track(1),
                        Key::F => {
                            let f = !l.bev.follow_ego;
                            l.bev.set_follow(f, &l.model);
                        }
                        Key::Escape => {
                            self.show_help = false;
                            acts.push(ViewEvent::Select(None));
                        }
                        _ if *modifiers != Modifiers::NONE && *modifiers != Modifiers::SHIFT => {}
                        Key::A if modifiers.shift => acts.push(ViewEvent::AcceptConfident(
                            crate::review::queue::BULK_ACCEPT_CONFIDENCE,
                        )),
                        Key::A | Key::R | Key::S | Key::M | Key::U | Key::X => {
                            if let Some(t) = sel {
                                let a = match key {
                                    Key::A => Action::Accept { track: t },
                                    Key::R => Action::Reject { track: t },
                                    Key::S => Action::SetState {
                                        track: t,
                                        state: crate::pipeline::motion::MotionState::Static,
                                    },
                                    Key::M => Action::SetState {
                                        track: t,
                                        state: crate::pipeline::motion::MotionState::Moving,
                                    },
                                    Key::U => Action::SetState {
                                        track: t,
                                        state: crate::pipeline::motion::MotionState::Undecided,
                                    },
                                    _ => {
                                        if l.model.box_rejected(t, frame) {
                                            Action::RestoreBox {
                                                track: t,
                                                frame: crate::kitti::FrameIdx(frame),
                                            }
                                        } else {
                                            Action::RejectBox {
                                                track: t,
                                                frame: crate::kitti::FrameIdx(frame),
                                            }
                                        }
                                    }
                                };
                                acts.push(ViewEvent::Act(a));
                            }
                        }
                        Key::Num1 => l.model.layers.initial = !l.model.layers.initial,
                        Key::Num2 => l.model.layers.refined = !l.model.layers.refined,
                        Key::Num3 => l.model.layers.ground_truth = !l.model.layers.ground_truth,
                        Key::Num4 => {
                            l.model.layers.lidar_in_camera = !l.model.layers.lidar_in_camera;
                        }
                        Key::Num5 => l.model.layers.masks = !l.model.layers.masks,
                        _ => {}
                    }
                }
                _ => {}
            }
        }
        let _ = mods;
        for a in acts {
            self.apply(a);
        }
        if let Some(r) = undo {
            self.undo(r);
        }
    }

    pub(super) fn menu(&mut self, ui: &mut egui::Ui) {
        let mut open: Option<LaunchOptions> = None;
        let mut export = false;
        let mut refine = false;
        let mut bulk = false;
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                if ui.button("Open dataset…").clicked()
                    && let Some(dir) = rfd::FileDialog::new().pick_folder()
                {
                    open = Some(LaunchOptions {
                        root: Some(dir),
                        ..Default::default()
                    });
                }
                ui.menu_button("Recent", |ui| {
                    if self.recent.is_empty() {
                        ui.label("none yet");
                    }
                    for r in &self.recent {
                        if ui.button(r.display().to_string()).clicked() {
                            open = Some(LaunchOptions {
                                root: Some(r.clone()),
                                ..Default::default()
                            });
                        }
                    }
                });
                if ui.button("Open the demo sequence").clicked() {
                    open = Some(LaunchOptions::default());
                }
                ui.separator();
                if ui.button("Export…").clicked() {
                    export = true;
                }
                if ui.button("Re-run refinement").clicked() {
                    refine = true;
                }
            });
            if let Some(l) = self.loaded_mut() {
                ui.menu_button("Review", |ui| {
                    let p = crate::review::queue::BULK_ACCEPT_CONFIDENCE;
                    let n = l
                        .model
                        .session
                        .as_ref()
                        .map_or(0, |s| s.confident_tracks(p).len());
                    if ui
                        .add_enabled(
                            n > 0,
                            egui::Button::new(format!(
                                "Accept the {n} tracks at least {:.0} % sure (Shift+A)",
                                100.0 * p
                            )),
                        )
                        .clicked()
                    {
                        bulk = true;
                    }
                });
                ui.menu_button("View", |ui| {
                    let ly = &mut l.model.layers;
                    ui.checkbox(&mut ly.initial, "initial boxes (1)");
                    ui.checkbox(&mut ly.refined, "refined boxes (2)");
                    ui.checkbox(&mut ly.ground_truth, "ground truth (3)");
                    ui.checkbox(&mut ly.lidar_in_camera, "lidar in camera (4)");
                    ui.checkbox(&mut ly.masks, "instance masks (5)");
                });
            }
            if ui.button("Help (?)").clicked() {
                self.show_help = !self.show_help;
            }
            ui.separator();
            // The sequence picker.
            if let Some(l) = self.loaded() {
                let cur = l.model.source.sequence.clone();
                let names = l.model.source.dataset.sequence_names();
                let root = l.model.source.dataset.root.clone();
                let name = root.file_name().map_or_else(
                    || root.display().to_string(),
                    |n| n.to_string_lossy().into_owned(),
                );
                ui.label(name).on_hover_text(root.display().to_string());
                let combo = egui::ComboBox::from_id_salt("sequence")
                    .selected_text(format!("sequence {cur}"))
                    .show_ui(ui, |ui| {
                        for n in names {
                            if ui.selectable_label(n == cur, &n).clicked() && n != cur {
                                open = Some(LaunchOptions {
                                    root: Some(root.clone()),
                                    sequence: Some(n.clone()),
                                    detections: self.opts.detections.clone(),
                                    ..Default::default()
                                });
                            }
                        }
                    });
                // Its accessible name (screen readers, egui_kittest's queries and check).
                combo.response.widget_info(|| {
                    egui::WidgetInfo::labeled(egui::Role::ComboBox, true, "sequence")
                });
            }
        });
        if refine {
            self.refine_all();
        }
        if bulk {
            self.apply(ViewEvent::AcceptConfident(
                crate::review::queue::BULK_ACCEPT_CONFIDENCE,
            ));
        }
        if export
            && let Some(dir) = rfd::FileDialog::new().set_title("Export to").pick_folder()
            && let Err(e) = self.export_to(&dir, false)
        {
            self.notice = Some(format!("export refused: {e}"));
        }
        if let Some(o) = open {
            self.open(o);
        }
    }

    pub(super) fn timeline(ui: &mut egui::Ui, l: &mut Loaded) -> Option<ViewEvent> {
        let n = l.model.frame_count().max(1);
        let mut ev = None;
        ui.horizontal(|ui| {
            if ui
                .button(if l.playing { "||" } else { "▶" })
                .on_hover_text("play / pause (space)")
                .clicked()
            {
                l.playing = !l.playing;
            }
            if ui.button("◀").on_hover_text("previous frame (←)").clicked() {
                ev = Some(ViewEvent::Frame(l.model.frame.saturating_sub(1)));
            }
            if ui.button("▶|").on_hover_text("next frame (→)").clicked() {
                ev = Some(ViewEvent::Frame(l.model.frame + 1));
            }
            let mut f = l.model.frame;
            ui.spacing_mut().slider_width = (ui.available_width() - 140.0).max(100.0);
            if ui
                .add(egui::Slider::new(&mut f, 0..=n - 1).text(format!("/ {}", n - 1)))
                .changed()
            {
                ev = Some(ViewEvent::Frame(f));
            }
        });
        ev
    }

    pub(super) fn status(ui: &mut egui::Ui, l: &mut Loaded, notice: &Option<String>) {
        ui.horizontal(|ui| {
            if let Some(stage) = l.model.stage {
                let (done, total) = l.worker.progress();
                ui.spinner();
                if total > 0 {
                    ui.add(
                        egui::ProgressBar::new(done as f32 / total as f32)
                            .desired_width(160.0)
                            .text(format!("{stage} {done}/{total}")),
                    );
                } else {
                    ui.label(stage);
                }
                if ui.button("cancel").clicked() {
                    l.worker.cancel();
                }
            } else if !l.model.refining_tracks.is_empty() {
                ui.spinner();
                ui.label("re-refining the track…");
            }
            let (done, total) = l.model.progress();
            ui.label(format!("reviewed {done} / {total} tracks"));
            ui.label(format!("poses: {}", l.model.source.poses_source));
            ui.add(
                egui::ProgressBar::new(if total > 0 {
                    done as f32 / total as f32
                } else {
                    0.0
                })
                .desired_width(100.0),
            );
            ui.label(if l.model.dirty_since.is_some() {
                "unsaved"
            } else {
                "saved"
            });
            if let Some(n) = notice {
                ui.label(n);
            }
            if let Some(e) = l.model.errors.last() {
                ui.colored_label(egui::Color32::LIGHT_RED, e);
            }
        });
    }

    pub(super) fn review_panel(ui: &mut egui::Ui, l: &Loaded) -> Option<ViewEvent> {
        let m = &l.model;
        let mut ev = None;
        ui.heading("Review");
        if !m.source.missing.is_empty() {
            for w in &m.source.missing {
                ui.colored_label(egui::Color32::from_rgb(230, 190, 90), w);
            }
        }
        let Some(t) = m.selected else {
            ui.label("J / K: previous / next track in the review queue");
            return None;
        };
        let d = m.decision(t);
        let st = m.state_of(t);
        ui.horizontal(|ui| {
            ui.colored_label(
                style::state_colour(st),
                format!(
                    "track {} · {}{}{}",
                    t.0,
                    style::state_word(st),
                    if d.state.is_some() { " (reviewer)" } else { "" },
                    style::verdict_mark(d.verdict)
                ),
            );
        });
        if let Some(q) = m.queue.iter().find(|e| e.track == t)
            && !q.reasons.is_empty()
        {
            ui.label(format!("needs a look: {}", q.reasons.join("; ")));
        }
        if let Some(g) = m.gt_states.get(&t) {
            ui.label(format!("ground truth: {}", style::state_word(*g)));
        }
        ui.horizontal_wrapped(|ui| {
            use crate::pipeline::motion::MotionState as S;
            let mut b = |ui: &mut egui::Ui, label: &str, tip: &str, a: Action| {
                if ui.button(label).on_hover_text(tip).clicked() {
                    ev = Some(ViewEvent::Act(a));
                }
            };
            b(ui, "Accept", "A", Action::Accept { track: t });
            b(ui, "Reject", "R", Action::Reject { track: t });
            b(
                ui,
                "Static",
                "S",
                Action::SetState {
                    track: t,
                    state: S::Static,
                },
            );
            b(
                ui,
                "Moving",
                "M",
                Action::SetState {
                    track: t,
                    state: S::Moving,
                },
            );
            b(
                ui,
                "Undecided",
                "U",
                Action::SetState {
                    track: t,
                    state: S::Undecided,
                },
            );
            let f = crate::kitti::FrameIdx(m.frame);
            if m.box_rejected(t, m.frame) {
                b(
                    ui,
                    "Restore box",
                    "X",
                    Action::RestoreBox { track: t, frame: f },
                );
            } else {
                b(
                    ui,
                    "Reject box",
                    "X",
                    Action::RejectBox { track: t, frame: f },
                );
            }
        });
        ev
    }

    pub(super) fn help(&mut self, ctx: &egui::Context) {
        let mut open = self.show_help;
        egui::Window::new("Shortcuts")
            .open(&mut open)
            .collapsible(false)
            .resizable(false)
            .show(ctx, |ui| {
                egui::Grid::new("keys").num_columns(2).show(ui, |ui| {
                    for (k, what) in SHORTCUTS {
                        ui.strong(*k);
                        ui.label(*what);
                        ui.end_row();
                    }
                });
            });
        self.show_help = open;
    }
}
