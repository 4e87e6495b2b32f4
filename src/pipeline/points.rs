//! Which lidar points belong to a car. With an instance mask (`masks/SSSS/NNNNNN.png`,
//! 16-bit, one id per pixel, as `ttl demo` writes): the points whose image projection falls
//! on the mask instance that covers most of the detection's 2D box. Without: the points in
//! the 2D box's frustum, within a depth gate around the initial estimate, above the ground
//! (a plane fitted per scan by RANSAC), the largest Euclidean cluster.

use crate::geometry::Rect;
use crate::kitti::calib::Calib;
use crate::kitti::velodyne::VeloPoint;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// The least share of a detection's 2D box a mask instance must cover to be its car.
pub const MIN_INSTANCE_SHARE: f64 = 0.1;

/// The largest instance mask read, pixels (8 M: 3840×2160 fits; KITTI's are 0.47 M).
pub const MAX_MASK_PIXELS: u64 = 1 << 23;

/// An observation's lidar points (velodyne frame) and how they were chosen.
pub type Selection = (Vec<[f64; 3]>, PointPath);

/// How an observation's points were chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PointPath {
    /// By the instance mask.
    Mask,
    /// By the frustum, depth gate, ground removal and clustering.
    Frustum,
}

/// An instance mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Instance id per pixel, row-major (0 = none).
    pub ids: Vec<u16>,
}

impl Mask {
    /// Reads a mask file: a COCO RLE JSON (`.json`) or a 16-bit (or 8-bit) grayscale PNG.
    pub fn read(path: &std::path::Path) -> crate::Result<Self> {
        if path.extension().is_some_and(|e| e == "json") {
            return Self::read_coco(path);
        }
        use image::ImageDecoder;
        let bad = |what: String| crate::Error::Image {
            path: path.to_path_buf(),
            what,
        };
        let file = std::fs::File::open(path).map_err(|e| crate::Error::io(path, e))?;
        let decoder = image::codecs::png::PngDecoder::new(std::io::BufReader::new(file))
            .map_err(|e| bad(e.to_string()))?;
        // The header is checked before anything is allocated: a 48-byte file may claim
        // four million columns.
        let (w, h) = decoder.dimensions();
        if u64::from(w) * u64::from(h) > MAX_MASK_PIXELS {
            return Err(bad(format!(
                "the mask is {w}×{h} pixels, over the limit of {MAX_MASK_PIXELS} (a mask has \
                 the image's size)"
            )));
        }
        let colour = decoder.color_type();
        if !matches!(colour, image::ColorType::L8 | image::ColorType::L16) {
            return Err(bad(format!(
                "an instance mask is an 8- or 16-bit greyscale PNG of instance ids, not {colour:?}"
            )));
        }
        let img = image::DynamicImage::from_decoder(decoder).map_err(|e| bad(e.to_string()))?;
        let l = img.into_luma16();
        Ok(Self {
            width: l.width(),
            height: l.height(),
            ids: l.into_raw(),
        })
    }

    /// Reads COCO RLE instance masks as Mask R-CNN tools write them: a JSON list of
    /// `{"size": [h, w], "counts": "<compressed RLE>" | [run lengths], …}` (or
    /// `{"segmentation": {…}}` per entry). Instance k of the list (0-based) gets id k + 1;
    /// where instances overlap the later one wins.
    pub fn read_coco(path: &std::path::Path) -> crate::Result<Self> {
        let bad = |what: String| crate::Error::dataset(path, what);
        let text = crate::fsutil::read_text(path)?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| crate::Error::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
        let list = v
            .as_array()
            .ok_or_else(|| bad("expected a JSON list of RLE masks".into()))?;
        let mut size: Option<(usize, usize)> = None;
        let mut ids: Vec<u16> = Vec::new();
        for (k, entry) in list.iter().enumerate() {
            let rle = entry.get("segmentation").unwrap_or(entry);
            let sz = rle
                .get("size")
                .and_then(|s| s.as_array())
                .ok_or_else(|| bad(format!("mask {k}: no \"size\": [h, w]")))?;
            let (h, w) = match (
                sz.first().and_then(serde_json::Value::as_u64),
                sz.get(1).and_then(serde_json::Value::as_u64),
            ) {
                (Some(h), Some(w)) if h > 0 && w > 0 && h.saturating_mul(w) <= MAX_MASK_PIXELS => {
                    (h as usize, w as usize)
                }
                (Some(h), Some(w)) if h > 0 && w > 0 => {
                    return Err(bad(format!(
                        "mask {k}: size {h}×{w} is over the limit of {MAX_MASK_PIXELS} pixels"
                    )));
                }
                _ => return Err(bad(format!("mask {k}: size must be two positive integers"))),
            };
            match size {
                None => {
                    size = Some((h, w));
                    ids = vec![0; h * w];
                }
                Some(s) if s != (h, w) => {
                    return Err(bad(format!(
                        "mask {k}: size {h}×{w} differs from the first mask's {}×{}",
                        s.0, s.1
                    )));
                }
                _ => {}
            }
            let counts: Vec<u64> = match rle.get("counts") {
                Some(serde_json::Value::String(s)) => decode_rle_string(s)
                    .ok_or_else(|| bad(format!("mask {k}: malformed compressed RLE")))?,
                Some(serde_json::Value::Array(a)) => a
                    .iter()
                    .map(|x| {
                        x.as_u64().ok_or_else(|| {
                            bad(format!(
                                "mask {k}: run lengths must be non-negative integers"
                            ))
                        })
                    })
                    .collect::<crate::Result<_>>()?,
                None => return Err(bad(format!("mask {k}: no \"counts\""))),
                Some(other) => {
                    return Err(bad(format!(
                        "mask {k}: \"counts\" is {other}, neither a compressed RLE string nor a list of run lengths"
                    )));
                }
            };
            let total: u64 = counts.iter().sum();
            if total != (h * w) as u64 {
                return Err(bad(format!(
                    "mask {k}: run lengths cover {total} pixels, the image has {}",
                    h * w
                )));
            }
            let id = u16::try_from(k + 1).map_err(|_| bad("more than 65535 instances".into()))?;
            let mut i = 0usize;
            for (r, &c) in counts.iter().enumerate() {
                let c = c as usize;
                if r % 2 == 1 {
                    // Column-major: pixel index i is (row i % h, column i / h).
                    for j in i..i + c {
                        ids[(j % h) * w + j / h] = id;
                    }
                }
                i += c;
            }
        }
        let (h, w) = size.unwrap_or((0, 0));
        Ok(Self {
            width: w as u32,
            height: h as u32,
            ids,
        })
    }

    fn at(&self, u: f64, v: f64) -> u16 {
        if u < 0.0 || v < 0.0 || u >= self.width as f64 || v >= self.height as f64 {
            return 0;
        }
        self.ids[v as usize * self.width as usize + u as usize]
    }

    /// The instances covering at least `min_share` of a box, most covering first.
    pub fn instances_in(&self, b: &Rect, min_share: f64) -> Vec<u16> {
        if self.ids.is_empty() || self.ids.len() != self.width as usize * self.height as usize {
            return Vec::new();
        }
        // (id, pixels) of the few instances met, the last one first to look at: a row of a
        // box crosses one instance after another in runs (a hash per pixel was slower).
        let mut count: Vec<(u16, usize)> = Vec::new();
        let (x0, x1) = (
            b.x1.max(0.0) as u32,
            (b.x2.min(self.width as f64 - 1.0)).max(0.0) as u32,
        );
        let (y0, y1) = (
            b.y1.max(0.0) as u32,
            (b.y2.min(self.height as f64 - 1.0)).max(0.0) as u32,
        );
        let mut total = 0usize;
        let mut last = 0usize;
        for y in y0..=y1 {
            let row = y as usize * self.width as usize;
            for x in x0..=x1 {
                total += 1;
                let id = self.ids[row + x as usize];
                if id == 0 {
                    continue;
                }
                if count.get(last).is_none_or(|c| c.0 != id) {
                    last = match count.iter().position(|c| c.0 == id) {
                        Some(k) => k,
                        None => {
                            count.push((id, 0));
                            count.len() - 1
                        }
                    };
                }
                count[last].1 += 1;
            }
        }
        let mut v: Vec<(u16, usize)> = count
            .into_iter()
            .filter(|&(_, n)| n as f64 >= min_share * total as f64)
            .collect();
        v.sort_by_key(|&(id, n)| (std::cmp::Reverse(n), id));
        v.into_iter().map(|x| x.0).collect()
    }

    /// The instance covering most of a box (at least [`MIN_INSTANCE_SHARE`] of it), if any.
    pub fn instance_in(&self, b: &Rect) -> Option<u16> {
        self.instances_in(b, MIN_INSTANCE_SHARE).first().copied()
    }
}

/// Decodes COCO's compressed RLE string (pycocotools' `rleFrString`).
pub fn decode_rle_string(s: &str) -> Option<Vec<u64>> {
    let b = s.as_bytes();
    let mut counts: Vec<i64> = Vec::new();
    let mut p = 0;
    while p < b.len() {
        let (mut x, mut k, mut more) = (0i64, 0u32, true);
        while more {
            let c = i64::from(*b.get(p)?) - 48;
            if !(0..64).contains(&c) || k > 12 {
                return None;
            }
            x |= (c & 0x1f) << (5 * k);
            more = c & 0x20 != 0;
            p += 1;
            k += 1;
            if !more && (c & 0x10) != 0 {
                x |= -1i64 << (5 * k);
            }
        }
        if counts.len() > 2 {
            x += counts[counts.len() - 2];
        }
        counts.push(x);
    }
    counts.into_iter().map(|c| u64::try_from(c).ok()).collect()
}

/// A ground plane `n·p = d` in the velodyne frame (n up).
#[derive(Debug, Clone, Copy)]
pub struct Plane {
    /// Unit normal.
    pub n: Vector3<f64>,
    /// Offset.
    pub d: f64,
}

impl Plane {
    /// Height of a point above the plane.
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        self.n.dot(&p.coords) - self.d
    }
}

/// RANSAC ground plane from the scan's low points (z below −1 m, the sensor ≈ 1.7 m up).
pub fn fit_ground(points: &[VeloPoint], seed: u64) -> Option<Plane> {
    let low: Vec<Point3<f64>> = points
        .iter()
        .filter(|p| p.z < -1.0 && (p.x * p.x + p.y * p.y) < 40.0 * 40.0)
        .step_by(4)
        .map(|p| Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z)))
        .collect();
    if low.len() < 50 {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..80 {
        let (a, b, c) = (
            low[rng.random_range(0..low.len())],
            low[rng.random_range(0..low.len())],
            low[rng.random_range(0..low.len())],
        );
        let Some(mut n) = (b - a).cross(&(c - a)).try_normalize(1e-9) else {
            continue;
        };
        if n.z < 0.0 {
            n = -n;
        }
        if n.z < 0.9 {
            continue;
        }
        let pl = Plane {
            n,
            d: n.dot(&a.coords),
        };
        let inl = low.iter().filter(|p| pl.height(p).abs() < 0.1).count();
        if best.as_ref().is_none_or(|b| inl > b.0) {
            best = Some((inl, pl));
        }
    }
    best.map(|b| b.1)
}

/// A scan projected into the image once per frame: the points in front of the camera that
/// project into the frame's detections' region, bucketed by image column, so that each
/// detection only looks at the points of its own columns.
pub struct ProjectedScan {
    /// Per point: velodyne position, camera depth, pixel.
    points: Vec<(Point3<f64>, f64, (f64, f64))>,
    /// Point indices per column bucket of [`COLUMN_BUCKET_PX`] pixels.
    columns: Vec<Vec<u32>>,
}

/// Width of a column bucket, pixels.
pub const COLUMN_BUCKET_PX: f64 = 16.0;

/// The depth gate around a detection's initial depth: points farther than this from it,
/// along the camera axis, are not its (metres).
pub fn depth_gate(depth: f64) -> f64 {
    2.0 + 0.1 * depth
}

/// Where a frame's detections can find points: the pixels of their 2D boxes' hull and the
/// camera depths of their gates' hull. A point outside is no detection's candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanRegion {
    /// Pixel hull: left, top, right, bottom.
    pub pixels: Rect,
    /// Depth hull (open interval), metres.
    pub depth: (f64, f64),
}

impl ScanRegion {
    /// Everywhere.
    pub const ALL: Self = Self {
        pixels: Rect {
            x1: f64::NEG_INFINITY,
            y1: f64::NEG_INFINITY,
            x2: f64::INFINITY,
            y2: f64::INFINITY,
        },
        depth: (f64::NEG_INFINITY, f64::INFINITY),
    };

    /// The hull of detections' 2D boxes and depth gates (`None` for no detections).
    pub fn of(dets: impl IntoIterator<Item = (Rect, f64)>) -> Option<Self> {
        dets.into_iter()
            .fold(None, |hull: Option<Self>, (b, depth)| {
                // A detection tests |z − depth| < gate; the hull is widened by a hair so that no
                // rounding of `depth ± gate` leaves out a point that test would keep.
                let g = depth_gate(depth) * (1.0 + 1e-9) + 1e-9;
                let r = Self {
                    pixels: b,
                    depth: (depth - g, depth + g),
                };
                Some(hull.map_or(r, |h| Self {
                    pixels: h.pixels.hull(&r.pixels),
                    depth: (h.depth.0.min(r.depth.0), h.depth.1.max(r.depth.1)),
                }))
            })
    }
}

impl ProjectedScan {
    /// Projects a scan (points less than 0.5 m ahead of the sensor are left out).
    pub fn new(points: &[VeloPoint], calib: &Calib) -> Self {
        Self::within(points, calib, &ScanRegion::ALL)
    }

    /// [`Self::new`] keeping only the points in `region`: the frame's detections find the
    /// same candidates, and the points no detection can take are not stored.
    pub fn within(points: &[VeloPoint], calib: &Calib, region: &ScanRegion) -> Self {
        let mut out = Vec::new();
        let mut columns: Vec<Vec<u32>> = Vec::new();
        let (r, (z0, z1)) = (&region.pixels, region.depth);
        for p in points {
            let pv = Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
            if pv.x < 0.5 {
                continue;
            }
            let pc = calib.velo_to_cam(&pv);
            // Outside every gate (NaN is too).
            if !(pc.z > z0 && pc.z < z1) {
                continue;
            }
            let Some(px) = calib.project_cam(&pc) else {
                continue;
            };
            if !(px.x.is_finite() && px.y.is_finite()) || px.x < -1.0e5 || px.x > 1.0e5 {
                continue;
            }
            if !r.contains(px.x, px.y) {
                continue;
            }
            let b = ((px.x / COLUMN_BUCKET_PX).floor() + 1.0).max(0.0) as usize;
            if b >= columns.len() {
                columns.resize(b + 1, Vec::new());
            }
            columns[b].push(out.len() as u32);
            out.push((pv, pc.z, (px.x, px.y)));
        }
        Self {
            points: out,
            columns,
        }
    }

    /// The points projecting into `bbox` within `gate` of `depth`.
    fn candidates(
        &self,
        bbox: &Rect,
        depth: f64,
        gate: f64,
    ) -> Vec<(Point3<f64>, f64, (f64, f64))> {
        let bucket = |x: f64| ((x / COLUMN_BUCKET_PX).floor() + 1.0).max(0.0) as usize;
        let (b0, b1) = (
            bucket(bbox.x1),
            bucket(bbox.x2).min(self.columns.len().saturating_sub(1)),
        );
        let mut cand = Vec::new();
        if self.columns.is_empty() || b0 > b1 {
            return cand;
        }
        for col in &self.columns[b0..=b1] {
            for &i in col {
                let c = self.points[i as usize];
                let (x, y) = c.2;
                if bbox.contains(x, y) && (c.1 - depth).abs() < gate {
                    cand.push(c);
                }
            }
        }
        cand
    }
}

/// The points of one detection. `depth` is its initial camera depth (m).
pub fn select(
    points: &[VeloPoint],
    calib: &Calib,
    bbox: &Rect,
    depth: f64,
    mask: Option<&Mask>,
    ground: Option<&Plane>,
) -> (Vec<[f64; 3]>, PointPath) {
    select_projected(
        &ProjectedScan::new(points, calib),
        bbox,
        depth,
        mask,
        ground,
    )
}

/// [`select`] on a scan projected once for all the frame's detections.
pub fn select_projected(
    scan: &ProjectedScan,
    bbox: &Rect,
    depth: f64,
    mask: Option<&Mask>,
    ground: Option<&Plane>,
) -> (Vec<[f64; 3]>, PointPath) {
    let gate = depth_gate(depth);
    if let Some(m) = mask {
        // The mask, not the monocular depth, says which points are the car's: every point
        // projecting into the box is a candidate (a depth off by more than the gate must not
        // cut the car's own points). Of the instances covering at least
        // [`MIN_INSTANCE_SHARE`] of the box, the one whose points lie nearest the detection's
        // depth (an occluding or occluded neighbour covers the box too, at another depth);
        // its points farther than a gate from their own median depth are background seen
        // through the mask's edge.
        let cand = scan.candidates(bbox, depth, f64::INFINITY);
        let ids = m.instances_in(bbox, MIN_INSTANCE_SHARE);
        let mut best: Option<(f64, Vec<Point3<f64>>)> = None;
        for &id in &ids {
            let on: Vec<&(Point3<f64>, f64, (f64, f64))> =
                cand.iter().filter(|c| m.at(c.2.0, c.2.1) == id).collect();
            if on.is_empty() {
                continue;
            }
            let mut z: Vec<f64> = on.iter().map(|c| c.1).collect();
            z.sort_by(f64::total_cmp);
            let median = z[z.len() / 2];
            let dz = (median - depth).abs();
            if best.as_ref().is_none_or(|b| dz < b.0) {
                let own = depth_gate(median);
                let pts = on
                    .iter()
                    .filter(|c| (c.1 - median).abs() < own)
                    .map(|c| c.0)
                    .collect();
                best = Some((dz, pts));
            }
        }
        if let Some((_, pts)) = best {
            return (
                pts.iter().map(|p| [p.x, p.y, p.z]).collect(),
                PointPath::Mask,
            );
        }
        if !ids.is_empty() {
            return (Vec::new(), PointPath::Mask);
        }
    }
    // Candidate points: in front, projecting into the box, within the depth gate.
    let cand = scan.candidates(bbox, depth, gate);
    let above: Vec<Point3<f64>> = cand
        .iter()
        .filter(|c| ground.is_none_or(|g| g.height(&c.0) > 0.15))
        .map(|c| c.0)
        .collect();
    let out = largest_cluster(&above, 0.6);
    (
        out.iter().map(|p| [p.x, p.y, p.z]).collect(),
        PointPath::Frustum,
    )
}

/// The largest Euclidean cluster (points linked within `radius`), by a grid hash.
pub fn largest_cluster(pts: &[Point3<f64>], radius: f64) -> Vec<Point3<f64>> {
    if pts.len() < 2 {
        return pts.to_vec();
    }
    let key = |p: &Point3<f64>| {
        (
            (p.x / radius).floor() as i64,
            (p.y / radius).floor() as i64,
            (p.z / radius).floor() as i64,
        )
    };
    let mut grid: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in pts.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i);
    }
    let mut label = vec![usize::MAX; pts.len()];
    let mut best = (0usize, 0usize);
    let mut next = 0;
    for s in 0..pts.len() {
        if label[s] != usize::MAX {
            continue;
        }
        let mut stack = vec![s];
        label[s] = next;
        let mut size = 0;
        while let Some(i) = stack.pop() {
            size += 1;
            let (kx, ky, kz) = key(&pts[i]);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(cell) = grid.get(&(kx + dx, ky + dy, kz + dz)) {
                            for &j in cell {
                                if label[j] == usize::MAX && (pts[j] - pts[i]).norm() <= radius {
                                    label[j] = next;
                                    stack.push(j);
                                }
                            }
                        }
                    }
                }
            }
        }
        if size > best.1 {
            best = (next, size);
        }
        next += 1;
    }
    pts.iter()
        .zip(&label)
        .filter(|(_, l)| **l == best.0)
        .map(|(p, _)| *p)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tiny_png_claiming_a_huge_mask_is_refused_before_allocating() {
        // Found by cargo-fuzz (mask_png, an out-of-memory at malloc(170 MB)): a 48-byte file
        // whose header says 4 259 848 × 20 pixels (here with valid checksums, which fuzzing
        // builds of the png crate do not check).
        let png: [u8; 68] = [
            0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a, 0x00, 0x00, 0x00, 0x0d, 0x49, 0x48,
            0x44, 0x52, 0x00, 0x41, 0x00, 0x08, 0x00, 0x00, 0x00, 0x14, 0x10, 0x00, 0x00, 0x00,
            0x00, 0x6e, 0x26, 0x04, 0x6b, 0x00, 0x00, 0x00, 0x0b, 0x49, 0x44, 0x41, 0x54, 0x78,
            0x9c, 0x63, 0x60, 0x80, 0x00, 0x00, 0x00, 0x08, 0x00, 0x01, 0xb7, 0x58, 0x73, 0x95,
            0x00, 0x00, 0x00, 0x00, 0x49, 0x45, 0x4e, 0x44, 0xae, 0x42, 0x60, 0x82,
        ];
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("m.png");
        std::fs::write(&p, png).unwrap();
        let e = Mask::read(&p).unwrap_err().to_string();
        assert!(
            e.contains("4259848×20") && e.contains("over the limit"),
            "{e}"
        );
        // A colour PNG is not an id mask.
        let rgb = image::RgbImage::new(4, 3);
        rgb.save(&p).unwrap();
        let e = Mask::read(&p).unwrap_err().to_string();
        assert!(e.contains("greyscale"), "{e}");
        // COCO sizes have the same limit.
        let j = t.path().join("m.json");
        std::fs::write(&j, r#"[{"size": [10000, 10000], "counts": [1]}]"#).unwrap();
        let e = Mask::read(&j).unwrap_err().to_string();
        assert!(e.contains("over the limit"), "{e}");
    }

    #[test]
    fn coco_rle_masks_decode() {
        // Compressed RLE of a 4×3 mask (h = 4, w = 3) with the middle column set, as
        // pycocotools encodes counts [4, 4, 4]: "444" (each < 16, no delta for the first 3).
        assert_eq!(decode_rle_string("444"), Some(vec![4, 4, 4]));
        let t = tempfile::tempdir().unwrap();
        let p = t.path().join("m.json");
        std::fs::write(&p, r#"[{"size": [4, 3], "counts": "444"}, {"segmentation": {"size": [4, 3], "counts": [11, 1]}}]"#).unwrap();
        let m = Mask::read(&p).unwrap();
        assert_eq!((m.width, m.height), (3, 4));
        // Column 1 is instance 1; the last pixel (row 3, column 2) is instance 2.
        assert_eq!(m.ids, vec![0, 1, 0, 0, 1, 0, 0, 1, 0, 0, 1, 2]);
        // An empty list is an empty mask: no instance anywhere, no panic.
        std::fs::write(&p, "[]").unwrap();
        let empty = Mask::read(&p).unwrap();
        assert_eq!(
            empty.instance_in(&Rect {
                x1: 0.0,
                y1: 0.0,
                x2: 10.0,
                y2: 10.0
            }),
            None
        );
        std::fs::write(&p, r#"[{"size": [4, 3], "counts": [5, 4]}]"#).unwrap();
        assert!(
            Mask::read(&p)
                .unwrap_err()
                .to_string()
                .contains("cover 9 pixels")
        );
    }

    #[test]
    fn a_scan_kept_within_its_detections_region_gives_each_the_same_points() {
        let calib = Calib::parse(
            std::path::Path::new("demo calib"),
            &crate::kitti::calib::demo_calib_text(),
        )
        .unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // Points all around, half of them near the cars' depths.
        let scan: Vec<VeloPoint> = (0..40_000)
            .map(|_| VeloPoint {
                x: rng.random_range(-60.0..60.0),
                y: rng.random_range(-40.0..40.0),
                z: rng.random_range(-2.0..1.5),
                reflectance: 0.5,
            })
            .collect();
        let dets: Vec<(Rect, f64)> = (0..6)
            .map(|k| {
                let x1 = 100.0 + 170.0 * f64::from(k);
                let r = Rect {
                    x1,
                    y1: 150.0,
                    x2: x1 + rng.random_range(20.0..250.0),
                    y2: rng.random_range(180.0..370.0),
                };
                (r, rng.random_range(4.0..45.0))
            })
            .collect();
        let region = ScanRegion::of(dets.iter().copied()).unwrap();
        let (all, kept) = (
            ProjectedScan::new(&scan, &calib),
            ProjectedScan::within(&scan, &calib, &region),
        );
        assert!(
            kept.points.len() * 2 < all.points.len(),
            "{}",
            kept.points.len()
        );
        let ground = fit_ground(&scan, 1);
        for (b, depth) in &dets {
            for g in [None, ground.as_ref()] {
                let a = select_projected(&all, b, *depth, None, g);
                assert!(!a.0.is_empty());
                assert_eq!(a, select_projected(&kept, b, *depth, None, g));
            }
        }
        assert_eq!(ScanRegion::of(std::iter::empty()), None);
    }

    #[test]
    fn instances_are_ranked_by_their_share_of_the_box() {
        // A 10×4 mask: instance 3 covers 12 pixels, 5 covers 8 and 9 covers 2.
        let mut ids = vec![0u16; 40];
        for y in 0..4 {
            for x in 0..3 {
                ids[y * 10 + x] = 3;
            }
            for x in 5..7 {
                ids[y * 10 + x] = 5;
            }
        }
        ids[9] = 9;
        ids[19] = 9;
        let m = Mask {
            width: 10,
            height: 4,
            ids,
        };
        let whole = Rect {
            x1: 0.0,
            y1: 0.0,
            x2: 9.0,
            y2: 3.0,
        };
        assert_eq!(m.instances_in(&whole, 0.0), vec![3, 5, 9]);
        assert_eq!(m.instances_in(&whole, 0.1), vec![3, 5]);
        assert_eq!(m.instance_in(&whole), Some(3));
        let right = Rect { x1: 5.0, ..whole };
        assert_eq!(m.instances_in(&right, 0.1), vec![5, 9]);
    }

    /// A car 30 m ahead: a 1.6 m × 1.4 m patch of points, 4 cm apart, its back face at
    /// x = 30 m (velodyne frame), with a wall 12 m behind it; a mask instance 7 covering the
    /// car's image pixels, and the wall's pixels left as instance 0 (background).
    fn car_behind_a_mask() -> (Calib, Vec<VeloPoint>, Mask, Rect) {
        let calib = Calib::parse(
            std::path::Path::new("demo calib"),
            &crate::kitti::calib::demo_calib_text(),
        )
        .unwrap();
        let mut scan = Vec::new();
        for i in 0..40 {
            for j in 0..35 {
                let (y, z) = (-0.8 + 0.04 * f64::from(i), -1.5 + 0.04 * f64::from(j));
                for x in [30.0, 42.0] {
                    scan.push(VeloPoint {
                        x: x as f32,
                        y: y as f32,
                        z: z as f32,
                        reflectance: 0.5,
                    });
                }
            }
        }
        let (w, h) = (1242u32, 375u32);
        let mut ids = vec![0u16; (w * h) as usize];
        let mut bbox = Rect {
            x1: f64::INFINITY,
            y1: f64::INFINITY,
            x2: f64::NEG_INFINITY,
            y2: f64::NEG_INFINITY,
        };
        for p in scan.iter().filter(|p| p.x < 35.0) {
            let pc =
                calib.velo_to_cam(&Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z)));
            let px = calib.project_cam(&pc).unwrap();
            bbox = bbox.hull(&Rect {
                x1: px.x,
                y1: px.y,
                x2: px.x,
                y2: px.y,
            });
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (x, y) = (px.x.round() as i64 + dx, px.y.round() as i64 + dy);
                    ids[(y * i64::from(w) + x) as usize] = 7;
                }
            }
        }
        (
            calib,
            scan,
            Mask {
                width: w,
                height: h,
                ids,
            },
            bbox,
        )
    }

    #[test]
    fn a_mask_keeps_the_cars_points_however_far_off_the_monocular_depth_is() {
        let (calib, scan, mask, bbox) = car_behind_a_mask();
        let scan = ProjectedScan::new(&scan, &calib);
        let truth = select_projected(&scan, &bbox, 30.0, Some(&mask), None);
        assert_eq!(truth.1, PointPath::Mask);
        assert!(truth.0.len() > 1000, "{}", truth.0.len());
        // None of the wall 12 m behind, seen through the mask's edge.
        assert!(truth.0.iter().all(|p| p[0] < 35.0));
        // A monocular depth 7 m short (the gate at 23 m is 4.3 m) or 6 m long: the same
        // points, chosen by the mask, not cut by the gate around the wrong depth.
        for depth in [23.0, 36.0] {
            assert_eq!(
                select_projected(&scan, &bbox, depth, Some(&mask), None),
                truth,
                "{depth}"
            );
        }
    }

    #[test]
    fn the_documented_instance_share_is_the_one_used() {
        // An instance covering 15 % of a box: over MIN_INSTANCE_SHARE, so both the ranking
        // and `instance_in` take it.
        let mut ids = vec![0u16; 100];
        for v in ids.iter_mut().take(15) {
            *v = 4;
        }
        let m = Mask {
            width: 10,
            height: 10,
            ids,
        };
        let whole = Rect {
            x1: 0.0,
            y1: 0.0,
            x2: 9.0,
            y2: 9.0,
        };
        assert_eq!(m.instances_in(&whole, MIN_INSTANCE_SHARE), vec![4]);
        assert_eq!(m.instance_in(&whole), Some(4));
    }

    #[test]
    fn largest_cluster_keeps_the_car_not_the_pole() {
        let mut pts: Vec<Point3<f64>> = (0..50)
            .map(|i| Point3::new(10.0 + (i % 10) as f64 * 0.2, (i / 10) as f64 * 0.2, -1.0))
            .collect();
        pts.extend((0..5).map(|i| Point3::new(14.0, 3.0, -1.5 + i as f64 * 0.3)));
        let c = largest_cluster(&pts, 0.6);
        assert_eq!(c.len(), 50);
    }

    #[test]
    fn the_ground_plane_is_found_under_clutter() {
        // Ground sloping 2° up to the left, 1.73 m below the sensor, 2 cm noise; a third
        // of the low points are not ground: a car's lower body, a wall, a kerb step.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let slope = 2f64.to_radians().tan();
        let ground_z = |y: f64| -1.73 + slope * y;
        let p = |x: f64, y: f64, z: f64| VeloPoint {
            x: x as f32,
            y: y as f32,
            z: z as f32,
            reflectance: 0.3,
        };
        let mut scan: Vec<VeloPoint> = (0..4000)
            .map(|_| {
                let (x, y) = (rng.random_range(-35.0..35.0), rng.random_range(-20.0..20.0));
                p(x, y, ground_z(y) + rng.random_range(-0.02..0.02))
            })
            .collect();
        for _ in 0..700 {
            let (x, y) = (rng.random_range(8.0..12.5), rng.random_range(2.0..3.8));
            scan.push(p(x, y, ground_z(y) + rng.random_range(0.3..0.8)));
            let (x, z) = (rng.random_range(-30.0..30.0), rng.random_range(-1.7..-1.0));
            scan.push(p(x, -9.0, z));
            let (x, y) = (rng.random_range(-30.0..30.0), rng.random_range(6.0..7.0));
            scan.push(p(x, y, ground_z(y) + 0.15));
        }
        // Points above −1 m (the car's roof, trees) are never candidates.
        scan.extend((0..3000).map(|k| p(f64::from(k % 60), 5.0, 0.5)));
        let plane = fit_ground(&scan, 1).expect("a plane");
        let truth = Vector3::new(0.0, -slope, 1.0).normalize();
        assert!(plane.n.angle(&truth).to_degrees() < 0.5, "{:?}", plane.n);
        for (x, y) in [(0.0, 0.0), (20.0, -10.0), (-15.0, 12.0)] {
            let h = plane.height(&Point3::new(x, y, ground_z(y)));
            assert!(h.abs() < 0.05, "height {h} at ({x}, {y})");
        }
        // Too few low points: no plane rather than a guess.
        assert!(fit_ground(&scan[..100], 1).is_none());
    }
}
