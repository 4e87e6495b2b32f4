//! The first start: while the built-in demo sequence is generated, the window shows each
//! frame as it is written (camera image and bird's-eye lidar) under a progress bar, so the
//! user sees the data at once instead of a spinner.

use crate::scene::FrameWritten;
use std::sync::Mutex;

/// Width of the preview's bird's-eye view, metres to each side of the sensor.
const BEV_HALF_WIDTH_M: f32 = 25.0;
/// Range of the preview's bird's-eye view ahead of the sensor, metres.
const BEV_RANGE_M: f32 = 60.0;
/// At most this many lidar points are drawn in the preview.
const MAX_PREVIEW_POINTS: usize = 12_000;

/// The newest frame written and how far generation is.
#[derive(Debug, Clone, Default)]
pub struct DemoPreview {
    /// Frames written.
    pub done: usize,
    /// Frames in all (0 until the first frame is written).
    pub total: usize,
    /// The newest frame shown.
    pub frame: Option<usize>,
    /// Its camera image.
    pub image: Option<egui::ColorImage>,
    /// Its lidar points on the ground plane (velodyne x forward, y left), metres.
    pub points: Vec<[f32; 2]>,
    /// Bumped whenever the image changes (the UI uploads a new texture then).
    pub version: u64,
}

impl DemoPreview {
    /// The preview of one written frame (every n-th point, at most [`MAX_PREVIEW_POINTS`]).
    pub fn of(w: &FrameWritten<'_>, version: u64) -> Self {
        let o = w.output;
        let step = o.points.len().div_ceil(MAX_PREVIEW_POINTS).max(1);
        Self {
            done: w.done,
            total: w.total,
            frame: Some(w.frame),
            image: Some(egui::ColorImage::from_rgb(
                [o.size.width as usize, o.size.height as usize],
                &o.rgb,
            )),
            points: o.points.iter().step_by(step).map(|p| [p.x, p.y]).collect(),
            version,
        }
    }
}

/// Shared between the thread writing the demo and the UI.
#[derive(Debug, Default)]
pub struct DemoProgress {
    state: Mutex<DemoPreview>,
}

impl DemoProgress {
    /// Records a written frame (called from the writer's threads). The counter always
    /// advances; the picture is replaced only by a later frame, so playback looks forward.
    pub fn frame_written(&self, w: &FrameWritten<'_>) {
        let Ok(mut s) = self.state.lock() else {
            return;
        };
        s.done = s.done.max(w.done);
        s.total = w.total;
        if s.frame.is_none_or(|f| w.frame > f) {
            let version = s.version + 1;
            let done = s.done;
            *s = DemoPreview::of(w, version);
            s.done = done;
        }
    }

    /// A copy of the state (cheap unless the image changed: the caller compares versions).
    pub fn counts(&self) -> (usize, usize, u64) {
        self.state
            .lock()
            .map(|s| (s.done, s.total, s.version))
            .unwrap_or_default()
    }

    /// A full copy of the state.
    pub fn snapshot(&self) -> DemoPreview {
        self.state.lock().map(|s| s.clone()).unwrap_or_default()
    }
}

/// The preview's texture, uploaded again when the preview's version changes.
#[derive(Default)]
pub struct PreviewTexture {
    version: u64,
    texture: Option<egui::TextureHandle>,
    points: Vec<[f32; 2]>,
    frame: Option<usize>,
}

impl PreviewTexture {
    /// Brings the texture up to date with `progress`.
    pub fn update(&mut self, ctx: &egui::Context, progress: &DemoProgress) {
        let (_, _, version) = progress.counts();
        if version == self.version && self.texture.is_some() {
            return;
        }
        self.set(ctx, progress.snapshot());
    }

    /// Shows `preview` (tests build one from a rendered frame).
    pub fn set(&mut self, ctx: &egui::Context, preview: DemoPreview) {
        self.version = preview.version;
        self.frame = preview.frame;
        self.points = preview.points;
        if let Some(img) = preview.image {
            match &mut self.texture {
                Some(t) => t.set(img, egui::TextureOptions::LINEAR),
                None => {
                    self.texture =
                        Some(ctx.load_texture("demo-preview", img, egui::TextureOptions::LINEAR));
                }
            }
        }
    }
}

/// Draws the first-start view: what is happening, a progress bar of frames generated, and
/// the newest frame's camera image beside its bird's-eye lidar.
pub fn show(ui: &mut egui::Ui, what: &str, done: usize, total: usize, tex: &PreviewTexture) {
    ui.add_space(8.0);
    ui.heading("Preparing the demo sequence (first start only)");
    ui.label(what);
    ui.add_space(4.0);
    let (fraction, text) = if total == 0 {
        (0.0, "starting the generator …".to_string())
    } else if done < total {
        (
            done as f32 / total as f32,
            format!("frames generated {done} / {total}"),
        )
    } else {
        (1.0, format!("{total} frames generated; refining …"))
    };
    ui.add(egui::ProgressBar::new(fraction).text(text));
    ui.add_space(8.0);
    let avail = ui.available_size();
    let bev_w = (avail.x * 0.28).clamp(160.0, 420.0);
    ui.horizontal_top(|ui| {
        let cam_w = (avail.x - bev_w - 16.0).max(100.0);
        match &tex.texture {
            Some(t) => {
                let s = t.size_vec2();
                let size = egui::vec2(cam_w, cam_w * s.y / s.x.max(1.0));
                ui.vertical(|ui| {
                    ui.image((t.id(), size));
                    if let Some(f) = tex.frame {
                        ui.label(format!("camera, frame {f}"));
                    }
                });
            }
            None => {
                ui.allocate_space(egui::vec2(cam_w, cam_w * 375.0 / 1242.0));
            }
        }
        let h = (avail.y - 60.0).clamp(120.0, bev_w * BEV_RANGE_M / (2.0 * BEV_HALF_WIDTH_M));
        let (resp, painter) = ui.allocate_painter(egui::vec2(bev_w, h), egui::Sense::hover());
        let r = resp.rect;
        painter.rect_filled(r, 4.0, egui::Color32::from_gray(18));
        let scale = (r.width() / (2.0 * BEV_HALF_WIDTH_M)).min(r.height() / BEV_RANGE_M);
        // The sensor at the bottom centre, x forward (up), y left (left).
        let origin = egui::pos2(r.center().x, r.bottom() - 6.0);
        let to_screen = |x: f32, y: f32| origin + egui::vec2(-y * scale, -x * scale);
        for p in &tex.points {
            if p[0] < 0.0 || p[0] > BEV_RANGE_M || p[1].abs() > BEV_HALF_WIDTH_M {
                continue;
            }
            let q = to_screen(p[0], p[1]);
            if r.contains(q) {
                painter.circle_filled(q, 0.8, egui::Color32::from_rgb(120, 200, 255));
            }
        }
        painter.circle_filled(origin, 3.0, egui::Color32::from_rgb(255, 200, 60));
        painter.text(
            r.left_top() + egui::vec2(6.0, 4.0),
            egui::Align2::LEFT_TOP,
            "lidar, bird's-eye",
            egui::FontId::proportional(12.0),
            egui::Color32::GRAY,
        );
    });
}
