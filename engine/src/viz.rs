//! False-colour pictures of rendered maps, for people rather than losses:
//! the turbo colour map, depth previews, normal previews and per-pixel
//! error heat maps. `urbangs render` and the run report share them so a
//! depth map looks the same wherever it is shown; the synthetic city's
//! previews of its exact depth use [`inverse_depth_preview`].

use rayon::prelude::*;

use crate::image::ImageF32;

/// Turbo colour map (Google's polynomial fit) of `x ∈ [0, 1]`.
pub fn turbo(x: f32) -> [f32; 3] {
    let x = x.clamp(0.0, 1.0);
    let poly = |c: [f32; 6]| c[0] + x * (c[1] + x * (c[2] + x * (c[3] + x * (c[4] + x * c[5]))));
    [
        poly([
            0.135_721_4,
            4.615_392_6,
            -42.660_324,
            132.131_08,
            -152.942_4,
            59.286_38,
        ]),
        poly([
            0.091_402_6,
            2.194_188_4,
            4.842_966_6,
            -14.185_033,
            4.277_298_5,
            2.829_566,
        ]),
        poly([
            0.106_673_3,
            12.641_946,
            -60.582_05,
            110.362_77,
            -89.903_11,
            27.348_25,
        ]),
    ]
}

/// Depth preview: turbo over the 2nd–98th percentile of the covered
/// pixels (near = red end), black where nothing was rendered (depth 0).
pub fn depth_preview(d: &ImageF32) -> ImageF32 {
    let mut valid: Vec<f32> = d.data.iter().copied().filter(|v| *v > 0.0).collect();
    let mut out = ImageF32::zeros(d.width, d.height, 3);
    if valid.is_empty() {
        return out;
    }
    valid.par_sort_unstable_by(f32::total_cmp);
    let lo = valid[valid.len() / 50];
    let hi = valid[valid.len() * 49 / 50].max(lo + 1e-6);
    for (i, &v) in d.data.iter().enumerate() {
        if v > 0.0 {
            let c = turbo(1.0 - (v - lo) / (hi - lo));
            out.data[3 * i..3 * i + 3].copy_from_slice(&c);
        }
    }
    out
}

/// A perceptual blue–green–yellow ramp of `t ∈ [0, 1]`.
pub fn ramp(t: f64) -> [f32; 3] {
    let stops = [
        [0.05, 0.03, 0.25],
        [0.15, 0.3, 0.6],
        [0.1, 0.6, 0.55],
        [0.55, 0.8, 0.25],
        [0.99, 0.9, 0.15],
    ];
    let x = t.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    [0, 1, 2].map(|c| (stops[i][c] * (1.0 - f) + stops[i + 1][c] * f) as f32)
}

/// Preview of an exact z-depth map (the synthetic city's GT): [`ramp`]
/// over inverse depth from the farthest to the nearest surface (near =
/// bright), black where there is none (depth 0). Inverse depth spreads the
/// ramp evenly over near and far structure.
pub fn inverse_depth_preview(depth: &ImageF32) -> ImageF32 {
    let inv: Vec<f64> = depth
        .data
        .iter()
        .map(|&z| if z > 0.0 { 1.0 / z as f64 } else { 0.0 })
        .collect();
    let (lo, hi) = inv
        .iter()
        .filter(|&&d| d > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(a, b), &d| (a.min(d), b.max(d)));
    let mut out = ImageF32::zeros(depth.width, depth.height, 3);
    for (px, &d) in out.data.chunks_exact_mut(3).zip(&inv) {
        if d > 0.0 {
            px.copy_from_slice(&ramp((d - lo) / (hi - lo).max(1e-12)));
        }
    }
    out
}

/// Normal preview `(n + 1) / 2`, black where undefined (all zero).
pub fn normal_preview(n: &ImageF32) -> ImageF32 {
    let mut out = n.clone();
    for px in out.data.chunks_exact_mut(3) {
        if px.iter().any(|v| *v != 0.0) {
            px.iter_mut().for_each(|v| *v = 0.5 * (*v + 1.0));
        }
    }
    out
}

/// Heat map of the per-pixel mean absolute error between two RGB images
/// of the same size, turbo over `[0, max_error]` (errors above saturate).
/// A fixed scale rather than the image's own maximum, so that heat maps of
/// different views and runs can be compared by eye.
pub fn error_heat_map(a: &ImageF32, b: &ImageF32, max_error: f32) -> ImageF32 {
    assert_eq!(
        (a.width, a.height, a.channels),
        (b.width, b.height, b.channels),
        "error_heat_map needs images of the same shape"
    );
    let c = a.channels.max(1);
    let mut out = ImageF32::zeros(a.width, a.height, 3);
    out.data
        .par_chunks_mut(3)
        .zip(a.data.par_chunks(c).zip(b.data.par_chunks(c)))
        .for_each(|(o, (pa, pb))| {
            let e = pa.iter().zip(pb).map(|(x, y)| (x - y).abs()).sum::<f32>() / c as f32;
            o.copy_from_slice(&turbo(e / max_error.max(1e-12)));
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_runs_blue_to_red_and_error_map_saturates() {
        // The polynomial fit is near-black at exactly 0 (r 0.136 > b 0.107),
        // so the blue end is checked just above it.
        let (lo, hi) = (turbo(0.1), turbo(1.0));
        assert!(lo[2] > 2.0 * lo[0], "turbo(0.1) is bluish: {lo:?}");
        assert!(hi[0] > hi[2], "turbo(1) is reddish: {hi:?}");
        let a = ImageF32::from_vec(2, 1, 3, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        let b = ImageF32::zeros(2, 1, 3);
        let e = error_heat_map(&a, &b, 0.5);
        assert_eq!(&e.data[0..3], &turbo(0.0));
        assert_eq!(&e.data[3..6], &turbo(1.0));
    }

    #[test]
    fn previews_keep_empty_pixels_black() {
        let d = ImageF32::from_vec(3, 1, 1, vec![0.0, 1.0, 2.0]);
        let p = depth_preview(&d);
        assert_eq!(&p.data[0..3], &[0.0; 3]);
        assert_eq!(&p.data[3..6], &turbo(1.0), "nearest is the red end");
        let n = normal_preview(&ImageF32::from_vec(
            2,
            1,
            3,
            vec![0.0, 0.0, 0.0, 0.0, 0.0, -1.0],
        ));
        assert_eq!(n.data, vec![0.0, 0.0, 0.0, 0.5, 0.5, 0.0]);
    }
}
