//! `ttl render`: the whole app drawn offscreen (wgpu, headless) into a PNG, for scripted
//! screenshots; the same code path as the headless tests.

use super::{LaunchOptions, TtlApp};
use crate::error::{Error, Result};
use std::path::Path;

/// Renders the app on `opts` at `size` (points) into `out`, waiting up to `timeout` for the
/// refinement and the frame to be ready.
pub fn render_png(
    opts: LaunchOptions,
    size: [f32; 2],
    out: &Path,
    timeout: std::time::Duration,
) -> Result<()> {
    let mut harness = egui_kittest::Harness::builder()
        .with_size(egui::Vec2::new(size[0], size[1]))
        // A path or name in a script the built-in fonts lack (CJK, a non-UTF-8 byte shown
        // as U+FFFD) is drawn with the fallback glyph, as the app itself draws it.
        .allow_missing_glyphs()
        // The accessibility lint is the tests' (tests/app_harness), not a reason for a
        // screenshot to panic on a view the tests do not open.
        .with_accessibility_check(false)
        .wgpu()
        .build_eframe(|cc| TtlApp::new(cc, opts));
    let t0 = std::time::Instant::now();
    loop {
        harness.step();
        if harness.state().settled() {
            break;
        }
        if t0.elapsed() > timeout {
            return Err(Error::App(format!(
                "the app was not ready after {} s",
                timeout.as_secs()
            )));
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    if let Some(e) = harness.state().failure() {
        return Err(Error::App(e.to_string()));
    }
    if let Some(e) = harness.state().refine_failure() {
        return Err(Error::App(format!("the refinement failed: {e}")));
    }
    harness.run_steps(4);
    harness.state_mut().save_now()?;
    let img = harness
        .render()
        .map_err(|e| Error::App(format!("offscreen rendering failed: {e}")))?;
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .map_err(|e| Error::Image {
            path: out.to_path_buf(),
            what: e.to_string(),
        })?;
    crate::fsutil::write_atomic(out, &buf)
}
