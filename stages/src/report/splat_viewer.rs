//! The interactive splat viewer of the report (and of `urbangs view`): the
//! compact model it loads, its page section, a standalone page, and the
//! WebGL2 script (`splat_viewer/viewer.js`, written next to the data).
//!
//! Contract with the script: `assets/splats/model.js` sets
//! `window.URBANGS_SPLATS = {header fields…, "data": [BASE64, …]}` (a
//! script, not a fetched file, so the page works from `file://`). The data
//! is one little-endian buffer, base64-encoded in pieces of
//! [`DATA_CHUNK`] bytes (a browser parses many 1 MB string literals several
//! times faster than one of 20 MB), of planar sections, each starting on a
//! 4-byte boundary, at the `[offset, bytes]` the header's `sections` name:
//!
//! | section | type | per Gaussian | decoded |
//! | --- | --- | --- | --- |
//! | `means` | f32 | 3 | exact |
//! | `log_scales` | u16 | 3 | `lo + q·(hi−lo)/65535`, `log_scale_range` |
//! | `quats` | i16 | 4 | `q/32767` (w x y z of the unit quaternion) |
//! | `opacity` | u16 | 1 | `q/65535` (the sigmoid, not the logit) |
//! | `sh_dc` | u16 | 3 | over `sh_dc_range` |
//! | `sh_rest` | u8 | 3·((d+1)²−1) | `(q−127.5)/127.5·sh_rest_range`, `[k][rgb]` |
//! | `blocks` | u16 | 1 | owner block (only with a partition) |
//!
//! Cameras are the scene's, world-to-camera (`R` row-major, `t`), with
//! their intrinsics at the stored resolution, so the viewer reproduces our
//! renderer's projection exactly. Above the size limit the viewer gets the
//! most opaque Gaussians (in model order) and the header says how many of
//! how many. Same inputs → same bytes.

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;
use urbangs_engine::camera::Camera;
use urbangs_engine::gaussians::{Gaussians, sh_coeffs};
use urbangs_engine::partition::picture::block_colour;

use super::html::{ASSETS_DIR, base64, escape, group};

/// The viewer script (and its sort worker).
pub const SCRIPT: &str = include_str!("splat_viewer/viewer.js");
/// Report-relative paths of the two assets.
pub const DATA_ASSET: &str = "splats/model.js";
pub const SCRIPT_ASSET: &str = "splats/viewer.js";
pub const FORMAT: &str = "urbangs-splats";
pub const FORMAT_VERSION: u32 = 1;
/// Quantised `|sh_rest|` range: this quantile of the magnitudes, so a few
/// outliers do not coarsen the step of all the others (they are clamped).
const SH_REST_QUANTILE: f64 = 0.999;
/// Room left in the size limit for the header (cameras, ranges) and the
/// quotes between the data's pieces.
const HEADER_ALLOWANCE: u64 = 512;
/// Bytes per base64 piece of the data: a multiple of 3, so each piece
/// decodes on its own, to 1 MiB of text.
pub const DATA_CHUNK: usize = 3 << 18;

/// One camera the viewer can jump to.
#[derive(Clone, Debug)]
pub struct ViewerCamera {
    pub name: String,
    /// `train` or `test`.
    pub split: String,
    pub camera: Camera,
}

/// What goes into the viewer's data asset.
#[derive(Clone, Debug)]
pub struct ViewerModel<'a> {
    pub gaussians: &'a Gaussians,
    /// Owner block of every Gaussian, when a partition plan is known.
    pub blocks: Option<&'a [u32]>,
    pub cameras: Vec<ViewerCamera>,
    /// World up (orbit controls turn about it).
    pub up: [f64; 3],
    /// The renderer's background (the metrics' one in the report).
    pub background: [f32; 3],
    /// Size limit of the data asset in bytes.
    pub max_bytes: u64,
    /// Highest SH degree to ship (capped by the model's).
    pub max_sh_degree: u32,
}

/// The encoded data asset and what it holds.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewerData {
    /// The whole script asset (`window.URBANGS_SPLATS = …;`).
    pub script: String,
    /// Gaussians in the asset / renderable in the model.
    pub shown: usize,
    pub total: usize,
    pub sh_degree: u32,
    pub model_sh_degree: u32,
    /// Number of blocks when block colours are present.
    pub blocks: Option<usize>,
    pub max_bytes: u64,
}

impl ViewerData {
    /// The page's note when the size limit dropped Gaussians.
    pub fn limit_note(&self) -> Option<String> {
        (self.shown < self.total).then(|| {
            format!(
                "the viewer shows the {} most opaque of {} Gaussians: the rest exceed its size limit of {:.1} MB",
                group(self.shown as u64),
                group(self.total as u64),
                self.max_bytes as f64 / 1e6
            )
        })
    }
}

#[derive(Serialize)]
struct CameraJson<'a> {
    name: &'a str,
    split: &'a str,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    /// World-to-camera rotation, row-major.
    #[serde(rename = "R")]
    r: [f64; 9],
    t: [f64; 3],
}

#[derive(Serialize, Default)]
struct Sections {
    means: [usize; 2],
    log_scales: [usize; 2],
    quats: [usize; 2],
    opacity: [usize; 2],
    sh_dc: [usize; 2],
    sh_rest: [usize; 2],
    #[serde(skip_serializing_if = "Option::is_none")]
    blocks: Option<[usize; 2]>,
}

#[derive(Serialize)]
struct Header<'a> {
    format: &'static str,
    version: u32,
    count: usize,
    total: usize,
    sh_degree: u32,
    model_sh_degree: u32,
    log_scale_range: [f32; 2],
    sh_dc_range: [f32; 2],
    sh_rest_range: f32,
    num_blocks: Option<usize>,
    /// sRGB colour of each block, as the partition picture draws it.
    block_colours: Vec<[u8; 3]>,
    background: [f32; 3],
    up: [f64; 3],
    cameras: Vec<CameraJson<'a>>,
    sections: Sections,
}

/// Bytes one Gaussian takes in the data buffer (before base64).
pub fn bytes_per_gaussian(sh_degree: u32, blocks: bool) -> u64 {
    let rest = 3 * (sh_coeffs(sh_degree) as u64 - 1);
    12 + 6 + 8 + 2 + 6 + rest + if blocks { 2 } else { 0 }
}

/// A Gaussian the viewer can draw: finite mean and opacity.
fn renderable(g: &Gaussians, i: usize) -> bool {
    g.mean(i).iter().all(|x| x.is_finite()) && g.opacity_logits[i].is_finite()
}

/// Indices of the Gaussians the asset holds, in model order: all
/// renderable ones, or the `limit` most opaque (ties by index).
fn select(g: &Gaussians, limit: usize) -> (Vec<usize>, usize) {
    let mut keep: Vec<usize> = (0..g.len()).filter(|&i| renderable(g, i)).collect();
    let total = keep.len();
    if keep.len() > limit {
        keep.sort_by(|&a, &b| {
            g.opacity_logits[b]
                .total_cmp(&g.opacity_logits[a])
                .then(a.cmp(&b))
        });
        keep.truncate(limit);
        keep.sort_unstable();
    }
    (keep, total)
}

fn range(values: impl Iterator<Item = f32>) -> [f32; 2] {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi { [0.0, 0.0] } else { [lo, hi] }
}

fn q16(x: f32, [lo, hi]: [f32; 2]) -> u16 {
    if hi <= lo || !x.is_finite() {
        return 0;
    }
    ((x - lo) / (hi - lo) * 65535.0).round().clamp(0.0, 65535.0) as u16
}

fn q8_symmetric(x: f32, r: f32) -> u8 {
    if !x.is_finite() {
        return 128;
    }
    ((x / r).clamp(-1.0, 1.0) * 127.5 + 127.5).round() as u8
}

/// Appends a section, padded to a 4-byte boundary, and returns its
/// `[offset, bytes]`.
fn section(buf: &mut Vec<u8>, bytes: &[u8]) -> [usize; 2] {
    while !buf.len().is_multiple_of(4) {
        buf.push(0);
    }
    let at = buf.len();
    buf.extend_from_slice(bytes);
    [at, bytes.len()]
}

fn camera_json(c: &ViewerCamera) -> CameraJson<'_> {
    let k = &c.camera.intrinsics;
    // Row-major: glam's matrices are column-major.
    let r = c.camera.pose.rotation().transpose().to_cols_array();
    CameraJson {
        name: &c.name,
        split: &c.split,
        width: k.width,
        height: k.height,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        r,
        t: c.camera.pose.tvec,
    }
}

/// The symmetric range of the higher SH bands' 8-bit codes: the
/// [`SH_REST_QUANTILE`] of their magnitudes (1 when there are none), so a
/// few outliers do not flatten every other coefficient to zero.
fn sh_rest_scale(values: impl Iterator<Item = f32>) -> f32 {
    let mut mags: Vec<f32> = values.map(f32::abs).filter(|x| x.is_finite()).collect();
    if mags.is_empty() {
        return 1.0;
    }
    let at = ((mags.len() - 1) as f64 * SH_REST_QUANTILE).round() as usize;
    let (_, q, _) = mags.select_nth_unstable_by(at, f32::total_cmp);
    if *q > 0.0 { *q } else { 1.0 }
}

/// The kept Gaussians' rotations as unit quaternions in signed 16-bit
/// fixed point, little endian.
fn unit_quats_i16(g: &Gaussians, keep: &[usize]) -> Vec<u8> {
    keep.iter()
        .flat_map(|&i| {
            let q = &g.quats[4 * i..4 * i + 4];
            let norm = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            // A zero quaternion stays zero: the renderer culls it, so does the viewer.
            let unit = if norm > 0.0 && norm.is_finite() {
                norm
            } else {
                f32::INFINITY
            };
            q.iter()
                .map(move |&x| ((x / unit) * 32767.0).round().clamp(-32767.0, 32767.0) as i16)
                .collect::<Vec<_>>()
        })
        .flat_map(i16::to_le_bytes)
        .collect()
}

/// Encodes the viewer's data asset.
pub fn encode(m: &ViewerModel<'_>) -> Result<ViewerData, String> {
    let g = m.gaussians;
    g.validate()?;
    if let Some(b) = m.blocks
        && b.len() != g.len()
    {
        return Err(format!(
            "{} block labels for {} Gaussians",
            b.len(),
            g.len()
        ));
    }
    let degree = m.max_sh_degree.min(g.sh_degree);
    let per = bytes_per_gaussian(degree, m.blocks.is_some());
    let cameras: Vec<CameraJson<'_>> = m.cameras.iter().map(camera_json).collect();
    let camera_bytes = serde_json::to_string(&cameras)
        .map_err(|e| e.to_string())?
        .len() as u64;
    let budget = m
        .max_bytes
        .saturating_sub(HEADER_ALLOWANCE + camera_bytes)
        .saturating_mul(3)
        / 4;
    let limit = usize::try_from(budget / per).unwrap_or(usize::MAX);
    let (keep, total) = select(g, limit);
    let n = keep.len();
    let k_all = g.coeffs();
    let basis = sh_coeffs(degree);

    let log_scale_range = range(
        keep.iter()
            .flat_map(|&i| g.log_scales[3 * i..3 * i + 3].iter().copied()),
    );
    let sh_dc_range = range(
        keep.iter()
            .flat_map(|&i| g.sh[3 * k_all * i..3 * k_all * i + 3].iter().copied()),
    );
    let rest = |i: usize| &g.sh[3 * k_all * i + 3..3 * k_all * i + 3 * basis];
    let sh_rest_range = sh_rest_scale(keep.iter().flat_map(|&i| rest(i).iter().copied()));

    let mut buf = Vec::with_capacity(n * per as usize + 32);
    let mut s = Sections {
        means: section(
            &mut buf,
            &keep
                .iter()
                .flat_map(|&i| g.mean(i).map(f32::to_le_bytes))
                .flatten()
                .collect::<Vec<u8>>(),
        ),
        ..Default::default()
    };
    let le16 = |v: Vec<u16>| -> Vec<u8> { v.into_iter().flat_map(u16::to_le_bytes).collect() };
    s.log_scales = section(
        &mut buf,
        &le16(
            keep.iter()
                .flat_map(|&i| {
                    g.log_scales[3 * i..3 * i + 3]
                        .iter()
                        .map(|&x| q16(x, log_scale_range))
                })
                .collect(),
        ),
    );
    let quats = unit_quats_i16(g, &keep);
    s.quats = section(&mut buf, &quats);
    s.opacity = section(
        &mut buf,
        &le16(
            keep.iter()
                .map(|&i| q16(g.opacity(i), [0.0, 1.0]))
                .collect(),
        ),
    );
    s.sh_dc = section(
        &mut buf,
        &le16(
            keep.iter()
                .flat_map(|&i| {
                    g.sh[3 * k_all * i..3 * k_all * i + 3]
                        .iter()
                        .map(|&x| q16(x, sh_dc_range))
                })
                .collect(),
        ),
    );
    if let Some(blocks) = m.blocks {
        s.blocks = Some(section(
            &mut buf,
            &le16(
                keep.iter()
                    .map(|&i| blocks[i].min(u16::MAX as u32) as u16)
                    .collect(),
            ),
        ));
    }
    s.sh_rest = section(
        &mut buf,
        &keep
            .iter()
            .flat_map(|&i| rest(i).iter().map(|&x| q8_symmetric(x, sh_rest_range)))
            .collect::<Vec<u8>>(),
    );
    let num_blocks = m
        .blocks
        .map(|b| b.iter().map(|&x| x as usize + 1).max().unwrap_or(0));
    let header = Header {
        format: FORMAT,
        version: FORMAT_VERSION,
        count: n,
        total,
        sh_degree: degree,
        model_sh_degree: g.sh_degree,
        log_scale_range,
        sh_dc_range,
        sh_rest_range,
        num_blocks,
        block_colours: (0..num_blocks.unwrap_or(0)).map(block_colour).collect(),
        background: m.background,
        up: m.up,
        cameras,
        sections: s,
    };
    let mut json = serde_json::to_string(&header).map_err(|e| e.to_string())?;
    json.pop(); // the closing brace: the data goes last
    let pieces: Vec<String> = buf
        .chunks(DATA_CHUNK)
        .map(|c| format!("\"{}\"", base64(c)))
        .collect();
    let script = format!(
        "window.URBANGS_SPLATS={json},\"data\":[{}]}};\n",
        pieces.join(",\n")
    );
    Ok(ViewerData {
        script,
        shown: n,
        total,
        sh_degree: degree,
        model_sh_degree: g.sh_degree,
        blocks: num_blocks,
        max_bytes: m.max_bytes,
    })
}

/// What the page section links to and says.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewerSection {
    /// Report-relative paths of the data and script assets.
    pub data: String,
    pub script: String,
    /// The mesh viewer's data asset, when the mesh toggle is offered.
    pub mesh_data: Option<String>,
    pub shown: usize,
    pub total: usize,
    pub sh_degree: u32,
    pub model_sh_degree: u32,
    pub blocks: Option<usize>,
    pub limit_note: Option<String>,
    /// Canvas size (the first camera's aspect).
    pub canvas: [u32; 2],
}

/// Writes the two assets under `<dir>/assets/` and returns the section.
pub fn write_assets(
    dir: &Path,
    data: &ViewerData,
    cameras: &[ViewerCamera],
    mesh_data: Option<String>,
) -> std::io::Result<ViewerSection> {
    let assets = dir.join(ASSETS_DIR);
    for (name, text) in [(DATA_ASSET, data.script.as_str()), (SCRIPT_ASSET, SCRIPT)] {
        let path = assets.join(name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::write(&path, text).map_err(|e| {
            std::io::Error::new(e.kind(), format!("writing {}: {e}", path.display()))
        })?;
    }
    let width = 960;
    let height = cameras.first().map_or(600, |c| {
        let k = &c.camera.intrinsics;
        ((width as f64 * k.height as f64 / k.width as f64).round() as u32).clamp(240, 1080)
    });
    Ok(ViewerSection {
        data: format!("{ASSETS_DIR}/{DATA_ASSET}"),
        script: format!("{ASSETS_DIR}/{SCRIPT_ASSET}"),
        mesh_data,
        shown: data.shown,
        total: data.total,
        sh_degree: data.sh_degree,
        model_sh_degree: data.model_sh_degree,
        blocks: data.blocks,
        limit_note: data.limit_note(),
        canvas: [width, height],
    })
}

/// The viewer's section of a page: canvas, toolbar, and the scripts
/// (deferred, so the mesh data anywhere on the page is loaded first).
pub fn section_html(h: &mut String, s: &ViewerSection) {
    let _ = writeln!(
        h,
        "<h2 id=\"viewer\">Model viewer</h2>\n<p>{} Gaussians, SH degree {}{}. Drag to orbit (right or \
         shift-drag: pan; wheel: zoom); in fly mode drag to look and move with W A S D, Q / E. Click a \
         camera frustum (test: orange, training: blue) or pick it in the list to see its view.</p>",
        group(s.shown as u64),
        s.sh_degree,
        if s.sh_degree < s.model_sh_degree {
            format!(" (the model has {})", s.model_sh_degree)
        } else {
            String::new()
        }
    );
    if let Some(n) = &s.limit_note {
        let _ = writeln!(h, "<p class=\"sv-limit\"><b>Note:</b> {}.</p>", escape(n));
    }
    h.push_str(
        "<div id=\"splat-viewer\" class=\"sv\" style=\"display:inline-block;max-width:100%\"><div class=\"sv-bar\">\
         <label>camera <select class=\"sv-camera\"></select></label> \
         <button type=\"button\" class=\"sv-overview\">overview</button> \
         <label>controls <select class=\"sv-mode\"><option value=\"orbit\">orbit</option>\
         <option value=\"fly\">fly</option></select></label> \
         <label>colour <select class=\"sv-colour\"><option value=\"rgb\">SH colour</option>",
    );
    if let Some(b) = s.blocks {
        let _ = write!(
            h,
            "<option value=\"blocks\">owner block ({b} blocks)</option>"
        );
    }
    h.push_str(
        "</select></label> <label><input type=\"checkbox\" class=\"sv-splats\" checked> splats</label> \
         <label><input type=\"checkbox\" class=\"sv-frusta\" checked> cameras</label>",
    );
    if s.mesh_data.is_some() {
        h.push_str(" <label><input type=\"checkbox\" class=\"sv-mesh\"> mesh</label>");
    }
    let _ = writeln!(
        h,
        "</div>\n<canvas class=\"sv-canvas\" tabindex=\"0\" width=\"{}\" height=\"{}\" \
         style=\"max-width:100%;border:1px solid #ddd;touch-action:none;cursor:grab;background:#000\"></canvas>\
         <p class=\"sv-status\">loading…</p></div>",
        s.canvas[0], s.canvas[1]
    );
    if let Some(m) = &s.mesh_data {
        let _ = writeln!(h, "<script defer src=\"{}\"></script>", escape(m));
    }
    let _ = writeln!(
        h,
        "<script defer src=\"{}\"></script>\n<script defer src=\"{}\"></script>",
        escape(&s.data),
        escape(&s.script)
    );
}

/// A page holding only the viewer (`urbangs view`).
pub fn standalone_html(title: &str, s: &ViewerSection) -> String {
    let mut h = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{t}</title>\n<style>body{{font-family:system-ui,sans-serif;margin:0 auto;padding:1em 2em;\
         max-width:84em;color:#222}}</style></head><body>\n<h1>{t}</h1>\n",
        t = escape(title)
    );
    section_html(&mut h, s);
    h.push_str("</body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use urbangs_engine::camera::{Intrinsics, Pose};

    fn model(n: usize, degree: u32) -> Gaussians {
        let mut g = Gaussians::empty(degree);
        let k = sh_coeffs(degree);
        for i in 0..n {
            let f = i as f32;
            let sh: Vec<f32> = (0..3 * k)
                .map(|j| ((i * 7 + j) % 11) as f32 * 0.1 - 0.5)
                .collect();
            g.push(
                [f, -f * 0.5, 2.0 + f],
                [-3.0 + 0.01 * f, -2.0, -1.0],
                [1.0 + f, 0.5, -0.25, 0.0],
                (i % 13) as f32 - 6.0,
                &sh,
            );
        }
        g
    }

    fn cams() -> Vec<ViewerCamera> {
        vec![ViewerCamera {
            name: "a \"b\".png".into(),
            split: "test".into(),
            camera: Camera {
                intrinsics: Intrinsics {
                    width: 64,
                    height: 48,
                    fx: 50.0,
                    fy: 55.0,
                    cx: 30.0,
                    cy: 26.0,
                },
                pose: Pose {
                    qvec: [0.9, 0.1, -0.3, 0.2],
                    tvec: [1.0, 2.0, 3.0],
                },
            },
        }]
    }

    fn input<'a>(g: &'a Gaussians, blocks: Option<&'a [u32]>, max_bytes: u64) -> ViewerModel<'a> {
        ViewerModel {
            gaussians: g,
            blocks,
            cameras: cams(),
            up: [0.0, 0.0, 1.0],
            background: [0.0; 3],
            max_bytes,
            max_sh_degree: 3,
        }
    }

    /// The header (JSON) and decoded data buffer of an asset.
    fn parse(script: &str) -> (serde_json::Value, Vec<u8>) {
        let json = script
            .strip_prefix("window.URBANGS_SPLATS=")
            .and_then(|s| s.strip_suffix(";\n"))
            .expect("the asset assigns one object");
        let v: serde_json::Value = serde_json::from_str(json).unwrap();
        let data: Vec<u8> = v["data"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|piece| decode_base64(piece.as_str().unwrap()))
            .collect();
        (v, data)
    }

    fn decode_base64(s: &str) -> Vec<u8> {
        const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let val = |c: u8| A.iter().position(|&a| a == c).unwrap() as u32;
        let bytes = s.trim_end_matches('=').as_bytes();
        let mut out = Vec::new();
        for c in bytes.chunks(4) {
            let mut v = 0u32;
            for (i, &ch) in c.iter().enumerate() {
                v |= val(ch) << (18 - 6 * i);
            }
            for i in 0..c.len() - 1 {
                out.push((v >> (16 - 8 * i)) as u8);
            }
        }
        out
    }

    fn get<const W: usize>(data: &[u8], sec: &serde_json::Value) -> Vec<[u8; W]> {
        let (at, len) = (
            sec[0].as_u64().unwrap() as usize,
            sec[1].as_u64().unwrap() as usize,
        );
        assert_eq!(at % 4, 0, "sections start on 4-byte boundaries");
        data[at..at + len]
            .chunks_exact(W)
            .map(|c| c.try_into().unwrap())
            .collect()
    }

    #[test]
    fn round_trip_within_the_quantisation_steps() {
        let g = model(40, 3);
        let blocks: Vec<u32> = (0..40).map(|i| i % 3).collect();
        let d = encode(&input(&g, Some(&blocks), 1 << 20)).unwrap();
        assert_eq!(
            (d.shown, d.total, d.sh_degree, d.blocks),
            (40, 40, 3, Some(3))
        );
        assert_eq!(d.limit_note(), None);
        let (h, data) = parse(&d.script);
        assert_eq!(h["format"], FORMAT);
        assert_eq!(h["count"], 40);
        assert_eq!(h["cameras"][0]["name"], "a \"b\".png");
        // Row-major world-to-camera: R·p + t is what the renderer computes.
        let cam = &cams()[0].camera;
        let r: Vec<f64> = serde_json::from_value(h["cameras"][0]["R"].clone()).unwrap();
        let p = glam::DVec3::new(0.3, -1.0, 2.0);
        let want = cam.pose.world_to_camera(p);
        let got = [0, 1, 2].map(|row| {
            r[3 * row] * p.x + r[3 * row + 1] * p.y + r[3 * row + 2] * p.z + cam.pose.tvec[row]
        });
        assert!((glam::DVec3::from_array(got) - want).length() < 1e-12);

        let s = &h["sections"];
        let means = get::<4>(&data, &s["means"]);
        let ls = get::<2>(&data, &s["log_scales"]);
        let quats = get::<2>(&data, &s["quats"]);
        let op = get::<2>(&data, &s["opacity"]);
        let dc = get::<2>(&data, &s["sh_dc"]);
        let rest = get::<1>(&data, &s["sh_rest"]);
        let bl = get::<2>(&data, &s["blocks"]);
        let range = |k: &str| -> [f32; 2] { serde_json::from_value(h[k].clone()).unwrap() };
        let (lsr, dcr) = (range("log_scale_range"), range("sh_dc_range"));
        let rr = h["sh_rest_range"].as_f64().unwrap() as f32;
        let u16v = |b: [u8; 2]| u16::from_le_bytes(b) as f32;
        for i in 0..40 {
            for a in 0..3 {
                assert_eq!(f32::from_le_bytes(means[3 * i + a]), g.means[3 * i + a]);
                let x = lsr[0] + u16v(ls[3 * i + a]) * (lsr[1] - lsr[0]) / 65535.0;
                assert!((x - g.log_scales[3 * i + a]).abs() <= (lsr[1] - lsr[0]) / 65535.0);
                let x = dcr[0] + u16v(dc[3 * i + a]) * (dcr[1] - dcr[0]) / 65535.0;
                assert!((x - g.sh[48 * i + a]).abs() <= (dcr[1] - dcr[0]) / 65535.0);
            }
            let q = &g.quats[4 * i..4 * i + 4];
            let n = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            for a in 0..4 {
                let x = i16::from_le_bytes(quats[4 * i + a]) as f32 / 32767.0;
                assert!((x - q[a] / n).abs() <= 1.0 / 32767.0);
            }
            assert!((u16v(op[i]) / 65535.0 - g.opacity(i)).abs() <= 1.0 / 65535.0);
            for j in 0..45 {
                let x = (rest[45 * i + j][0] as f32 - 127.5) / 127.5 * rr;
                let want = g.sh[48 * i + 3 + j].clamp(-rr, rr);
                assert!(
                    (x - want).abs() <= rr / 127.5,
                    "rest {i}/{j}: {x} vs {want}"
                );
            }
            assert_eq!(u16::from_le_bytes(bl[i]) as u32, blocks[i]);
        }
    }

    #[test]
    fn the_size_limit_keeps_the_most_opaque_and_says_so() {
        let g = model(200, 1);
        let all = encode(&input(&g, None, 1 << 20)).unwrap();
        let limit = all.script.len() as u64 / 2;
        let d = encode(&input(&g, None, limit)).unwrap();
        assert!(
            d.script.len() as u64 <= limit,
            "{} > {limit}",
            d.script.len()
        );
        assert!(d.shown < 200 && d.shown > 50, "{}", d.shown);
        let note = d.limit_note().unwrap();
        assert!(
            note.contains("most opaque") && note.contains("200"),
            "{note}"
        );
        // The kept ones are the most opaque: every dropped one is at most as
        // opaque as every kept one.
        let (h, data) = parse(&d.script);
        let kept: Vec<f32> = get::<4>(&data, &h["sections"]["means"])
            .chunks(3)
            .map(|c| f32::from_le_bytes(c[0]))
            .collect();
        let kept_idx: Vec<usize> = kept.iter().map(|&x| x as usize).collect();
        assert!(kept_idx.windows(2).all(|w| w[0] < w[1]), "model order");
        let min_kept = kept_idx
            .iter()
            .map(|&i| g.opacity_logits[i])
            .fold(f32::INFINITY, f32::min);
        for i in (0..200).filter(|i| !kept_idx.contains(i)) {
            assert!(g.opacity_logits[i] <= min_kept);
        }
        assert_eq!(d.sh_degree, 1);
        // The buffer is what the size limit counts: the sections plus at
        // most 3 bytes of padding before each of the 5 after the first.
        let (_, buf) = parse(&all.script);
        let per = bytes_per_gaussian(1, false) as usize;
        assert!(
            (200 * per..=200 * per + 15).contains(&buf.len()),
            "{} bytes",
            buf.len()
        );
    }

    #[test]
    fn the_same_model_gives_the_same_bytes_and_the_sh_cap_holds() {
        let g = model(30, 3);
        let a = encode(&input(&g, None, 1 << 20)).unwrap();
        assert_eq!(encode(&input(&g, None, 1 << 20)).unwrap(), a);
        let mut m = input(&g, None, 1 << 20);
        m.max_sh_degree = 0;
        let d0 = encode(&m).unwrap();
        assert_eq!((d0.sh_degree, d0.model_sh_degree), (0, 3));
        let (h, _) = parse(&d0.script);
        assert_eq!(h["sections"]["sh_rest"][1], 0);
        assert!(d0.script.len() < a.script.len());
    }

    #[test]
    fn large_data_comes_in_pieces_that_decode_alone() {
        let g = model(12000, 3);
        let d = encode(&input(&g, None, 1 << 30)).unwrap();
        let (h, data) = parse(&d.script);
        let pieces = h["data"].as_array().unwrap();
        assert_eq!(pieces.len(), data.len().div_ceil(DATA_CHUNK));
        assert!(pieces.len() >= 2, "{} bytes", data.len());
        for p in &pieces[..pieces.len() - 1] {
            let p = p.as_str().unwrap();
            assert_eq!(p.len(), DATA_CHUNK / 3 * 4);
            assert!(!p.contains('='), "only the last piece is padded");
        }
        // The last Gaussian's mean, read across the joined pieces.
        let means = get::<4>(&data, &h["sections"]["means"]);
        assert_eq!(f32::from_le_bytes(means[3 * 11999]), g.means[3 * 11999]);
    }

    #[test]
    fn non_finite_gaussians_are_left_out_and_labels_must_match() {
        let mut g = model(5, 0);
        g.means[3] = f32::NAN;
        let d = encode(&input(&g, None, 1 << 20)).unwrap();
        assert_eq!((d.shown, d.total), (4, 4));
        let e = encode(&input(&g, Some(&[0, 1]), 1 << 20)).unwrap_err();
        assert!(e.contains("2 block labels for 5"), "{e}");
    }

    #[test]
    fn section_links_its_assets_and_offers_only_what_it_has() {
        let g = model(3, 0);
        let d = encode(&input(&g, None, 1 << 20)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let s = write_assets(dir.path(), &d, &cams(), None).unwrap();
        assert!(dir.path().join("assets/splats/model.js").is_file());
        assert_eq!(
            std::fs::read_to_string(dir.path().join("assets/splats/viewer.js")).unwrap(),
            SCRIPT
        );
        assert_eq!(s.canvas, [960, 720]);
        let page = standalone_html("m", &s);
        assert!(page.contains("src=\"assets/splats/model.js\""));
        assert!(!page.contains("value=\"blocks\"") && !page.contains("sv-mesh"));
        assert!(!page.contains("http"), "nothing from the network");
    }
}
