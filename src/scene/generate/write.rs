//! Writing a generated sequence in the KITTI tracking layout (`ttl demo`).

use super::*;

/// One rendered frame.
pub struct FrameOutput {
    /// The scan, velodyne frame.
    pub points: Vec<VeloPoint>,
    /// RGB bytes, row-major.
    pub rgb: Vec<u8>,
    /// Instance id per pixel (track id + 1, 0 = background).
    pub mask: Vec<u16>,
    /// Ground truth of the frame.
    pub labels: Vec<Label>,
    /// Image size.
    pub size: ImageSize,
}

/// What `ttl demo` reports.
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    /// The sequence folder root.
    pub root: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// Ground-truth boxes.
    pub boxes: usize,
    /// Detections written.
    pub detections: usize,
    /// Cars in the scene.
    pub cars: usize,
    /// Mean lidar points per scan.
    pub mean_points: usize,
}

/// Writes pixel bytes as a PNG (fast compression), atomically.
pub(super) fn write_png(
    path: &FsPath,
    w: u32,
    h: u32,
    bytes: &[u8],
    color: image::ExtendedColorType,
) -> Result<()> {
    use image::ImageEncoder;
    let mut buf = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut buf,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(bytes, w, h, color)
    .map_err(|e| Error::Image {
        path: path.to_path_buf(),
        what: e.to_string(),
    })?;
    write_atomic(path, &buf)
}

pub(super) fn png_rgb(path: &FsPath, w: u32, h: u32, rgb: &[u8]) -> Result<()> {
    write_png(path, w, h, rgb, image::ExtendedColorType::Rgb8)
}

pub(super) fn png_u16(path: &FsPath, w: u32, h: u32, v: &[u16]) -> Result<()> {
    // 16-bit samples in native byte order, as the encoder expects.
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_ne_bytes()).collect();
    write_png(path, w, h, &bytes, image::ExtendedColorType::L16)
}

/// Generates and writes a sequence under `out/training/`.
pub fn write_demo(out: &FsPath, config: &DemoConfig, space: &ShapeSpace) -> Result<DemoSummary> {
    write_demo_with(out, config, space, &|_| {})
}

/// One frame of a demo being written, as [`write_demo_with`] reports it.
pub struct FrameWritten<'a> {
    /// Its index.
    pub frame: usize,
    /// Frames written so far, this one included (frames are written in parallel, so not in
    /// order).
    pub done: usize,
    /// Frames in all.
    pub total: usize,
    /// What was rendered.
    pub output: &'a FrameOutput,
}

/// [`write_demo`], calling `on_frame` (from the worker threads) after each frame's files are
/// written: a caller shows progress and the frames as they appear.
pub fn write_demo_with(
    out: &FsPath,
    config: &DemoConfig,
    space: &ShapeSpace,
    on_frame: &(dyn Fn(FrameWritten<'_>) + Sync),
) -> Result<DemoSummary> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let scene = Scene::new(config, space)?;
    let split = out.join("training");
    let seq = &config.sequence;
    write_atomic(
        &split.join("calib").join(format!("{seq}.txt")),
        crate::kitti::calib::demo_calib_text().as_bytes(),
    )?;
    let oxts = scene.oxts_lines().join("\n") + "\n";
    write_atomic(
        &split.join("oxts").join(format!("{seq}.txt")),
        oxts.as_bytes(),
    )?;
    for d in ["velodyne", "image_02", "masks"] {
        let p = split.join(d).join(seq);
        std::fs::create_dir_all(&p).map_err(|e| Error::io(&p, e))?;
    }
    // Frames are taken in order by whichever thread is free (`par_bridge`), so they are
    // written about in order and a caller's preview plays forward; results are put back in
    // frame order below.
    type Written = Result<(Vec<Label>, usize)>;
    let write_frame = |f: usize| -> Written {
        let fr = scene.render(f)?;
        let name = format!("{f:06}");
        write_atomic(
            &split.join("velodyne").join(seq).join(format!("{name}.bin")),
            &encode_velodyne(&fr.points),
        )?;
        png_rgb(
            &split.join("image_02").join(seq).join(format!("{name}.png")),
            fr.size.width,
            fr.size.height,
            &fr.rgb,
        )?;
        png_u16(
            &split.join("masks").join(seq).join(format!("{name}.png")),
            fr.size.width,
            fr.size.height,
            &fr.mask,
        )?;
        on_frame(FrameWritten {
            frame: f,
            done: done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
            total: config.frames,
            output: &fr,
        });
        Ok((fr.labels, fr.points.len()))
    };
    let mut results: Vec<(usize, Written)> = (0..config.frames)
        .par_bridge()
        .map(|f| (f, write_frame(f)))
        .collect();
    results.sort_by_key(|r| r.0);
    let mut labels = Vec::new();
    let mut npoints = 0;
    for (_, r) in results {
        let (l, n) = r?;
        labels.extend(l);
        npoints += n;
    }
    write_atomic(
        &split.join("label_02").join(format!("{seq}.txt")),
        format_labels(&labels, LabelFormat::Tracking).as_bytes(),
    )?;
    // Detections from the noise model, with the true shape codes to perturb.
    let codes: std::collections::BTreeMap<u32, Vec<f64>> = scene
        .truths()
        .iter()
        .map(|t| (t.id, t.code.clone()))
        .collect();
    let dets = perturb(
        &labels,
        &config.noise,
        config.seed ^ 0x5eed,
        Some(&codes),
        Some(scene.calib().p2()),
    );
    write_atomic(
        &split.join("detections").join(format!("{seq}.txt")),
        format_labels(&dets, LabelFormat::Tracking).as_bytes(),
    )?;
    let truth = serde_json::json!({
        "schema": "time-to-label/demo-truth",
        "version": 1,
        "sequence": seq,
        "seed": config.seed,
        "frames": config.frames,
        "cars": scene.truths(),
        "noise": config.noise,
    });
    write_atomic(
        &out.join("demo.json"),
        serde_json::to_string_pretty(&truth)
            .unwrap_or_default()
            .as_bytes(),
    )?;
    Ok(DemoSummary {
        root: out.to_path_buf(),
        frames: config.frames,
        boxes: labels.len(),
        detections: dets.len(),
        cars: scene.actors.len(),
        mean_points: npoints / config.frames.max(1),
    })
}
