//! Per-tile alpha compositing, forward and backward.
//!
//! Loops run Gaussian-major: for each Gaussian of the tile's depth-sorted
//! list, the rows of the tile its culling rectangle touches are processed
//! as 16-lane vectors (one lane per pixel column, state in tile-sized
//! structure-of-arrays on the stack). The bodies are branch-free so LLVM
//! vectorises them; they are compiled once generically and once with
//! AVX2/AVX-512 enabled, picked at run time. Without fused multiply-add
//! contraction both versions give identical bits.
//!
//! The backward pass walks the list in reverse and reconstructs each
//! pixel's transmittance by division (as INRIA's does), so nothing per
//! Gaussian × pixel is stored. Both passes evaluate a Gaussian with the
//! same function ([`alpha_at`]), so skip/stop decisions agree bit for bit.

use super::bin::TileGrid;
use super::project::{Projected, ProjectedGrad};
use super::{ALPHA_MAX, ALPHA_MIN, T_MIN, TILE};

/// Defines `$name` with `$imp`'s signature: it runs `$imp` compiled with
/// AVX-512 or AVX2 enabled when the CPU has them (checked at run time; the
/// check is a cached load), else the baseline build of it.
macro_rules! simd_dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $imp:ident) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,bmi2")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn avx512($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn avx2($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                use std::arch::is_x86_feature_detected as has;
                if has!("avx512f") && has!("avx512vl") && has!("avx512dq") && has!("bmi2") {
                    // SAFETY: the CPU has every feature `avx512` enables.
                    return unsafe { avx512($($arg),*) };
                }
                if has!("avx2") {
                    // SAFETY: as above, for `avx2`.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $imp($($arg),*)
        }
    };
}

/// Final per-pixel state of the forward pass (what outputs and backward need).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct PixelOut {
    /// `Σ wᵢ cᵢ` (without background).
    pub rgb: [f32; 3],
    /// `Σ wᵢ` (computed as `1 − T`).
    pub alpha: f32,
    /// `Σ wᵢ dᵢ`.
    pub depth_sum: f32,
    /// `Σ wᵢ nᵢ`.
    pub normal_sum: [f32; 3],
    /// Transmittance after the last blended Gaussian.
    pub t_final: f32,
    /// Number of list entries up to and including the last blended one.
    pub last: u32,
    pub median: f32,
}

/// Per-entry forward statistics: pixels blended and `Σ α T`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EntryStats {
    pub hits: u32,
    pub significance: f32,
}

/// Camera constants compositing needs for intersection depths.
#[derive(Clone, Copy, Debug)]
pub struct RayParams {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub grazing_cos: f32,
    pub near: f32,
}

/// Upstream gradients of one pixel, already converted to the gradients of
/// the linear sums (`Σ wc`, `Σ w`, `Σ wd`, `Σ wn`) the forward pass built.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PixelGrad {
    pub rgb: [f32; 3],
    pub alpha: f32,
    pub depth_sum: f32,
    pub normal_sum: [f32; 3],
    /// `∂L/∂T_final` (from the background term).
    pub t_final: f32,
}

const L: usize = TILE;

/// `exp(x)` to about 1 ulp for `x ≤ 0` (Cody–Waite reduction and Cephes'
/// polynomial), branch-free so it vectorises; below `−87` it returns
/// `≈ 2⁻¹²⁶` instead of underflowing, which is far under `1/255`.
#[inline(always)]
pub fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const SHIFT: f32 = 12_582_912.0; // 1.5·2²³: adding it rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + SHIFT;
    let n = t - SHIFT;
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // The low mantissa bits of `t` hold n; build 2ⁿ with integer ops only
    // (a float→int cast would not vectorise as cheaply).
    let n_int = t.to_bits() as i32 - SHIFT.to_bits() as i32;
    y * f32::from_bits(((n_int + 127) as u32) << 23)
}

/// One Gaussian at one pixel offset `(dx, dy) = mean2d − pixel`:
/// `(σ, G = exp(−σ), o·G, α = min(0.99, o·G))`.
#[inline(always)]
fn alpha_at(g: &Projected, dx: f32, dy: f32) -> (f32, f32, f32, f32) {
    let [a, b, c] = g.conic;
    let sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy;
    let gv = fast_exp(-sigma);
    let raw = g.opacity * gv;
    (sigma, gv, raw, raw.min(ALPHA_MAX))
}

/// Intersection depth of `g` for the ray with `n·r = nr` and `|r| = rnorm`:
/// `(d, used_plane)`; falls back to the centre depth when grazing or when
/// the plane is met behind the near plane.
#[inline(always)]
fn depth_at(g: &Projected, nr: f32, rnorm: f32, rp: &RayParams) -> (f32, bool) {
    let d = g.n_dot_p / nr;
    let ok = (nr.abs() >= rp.grazing_cos * rnorm) & (d >= rp.near);
    (if ok { d } else { g.z }, ok)
}

/// Pixel-centre coordinates, ray terms and in-image flags of a tile.
struct TileRays {
    /// `u` of each column (pixel centre).
    u: [f32; L],
    /// `(u − cx)/fx` of each column.
    rx: [f32; L],
    /// `|r|` per pixel, `[row][lane]`.
    rnorm: [[f32; L]; L],
}

impl TileRays {
    #[inline(always)]
    fn new(b: [usize; 4], rp: &RayParams) -> TileRays {
        let mut t = TileRays {
            u: [0.0; L],
            rx: [0.0; L],
            rnorm: [[1.0; L]; L],
        };
        for l in 0..L {
            t.u[l] = (b[0] + l) as f32 + 0.5;
            t.rx[l] = (t.u[l] - rp.cx) / rp.fx;
        }
        for row in 0..L {
            let ry = ((b[1] + row) as f32 + 0.5 - rp.cy) / rp.fy;
            for l in 0..L {
                t.rnorm[row][l] = (t.rx[l] * t.rx[l] + ry * ry + 1.0).sqrt();
            }
        }
        t
    }
}

/// Rows of tile `b` touched by `g`'s rectangle (relative to the tile).
#[inline(always)]
fn rows(g: &Projected, b: [usize; 4]) -> Option<(usize, usize)> {
    let x0 = (g.rect[0] as usize).max(b[0]);
    let x1 = (g.rect[2] as usize).min(b[2]);
    let y0 = (g.rect[1] as usize).max(b[1]);
    let y1 = (g.rect[3] as usize).min(b[3]);
    (x0 <= x1 && y0 <= y1).then_some((y0 - b[1], y1 - b[1]))
}

/// Per-pixel forward state of one tile (structure of arrays).
/// Indexed `[row][lane]` so the lane loops need no bounds checks.
struct FwdState {
    t: [Row; L],
    rgb: [[Row; L]; 3],
    dsum: [Row; L],
    nsum: [[Row; L]; 3],
    last: [[u32; L]; L],
    med: [Row; L],
    done: [[u32; L]; L],
}

type Row = [f32; L];

simd_dispatch! {
    /// Forward compositing of tile `t`. `list` holds indices into `sorted`,
    /// front to back; `pixels` (tile-major, [`TILE_PIXELS`] long) receives the
    /// final state; `stats[k]` receives entry `k`'s statistics.
    pub fn forward_tile(
        grid: &TileGrid,
        t: usize,
        list: &[u32],
        sorted: &[Projected],
        rp: &RayParams,
        median: bool,
        pixels: &mut [PixelOut],
        stats: &mut [EntryStats],
    ) => forward_impl
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn forward_impl(
    grid: &TileGrid,
    t: usize,
    list: &[u32],
    sorted: &[Projected],
    rp: &RayParams,
    median: bool,
    pixels: &mut [PixelOut],
    stats: &mut [EntryStats],
) {
    let b = grid.bounds(t);
    let rays = TileRays::new(b, rp);
    let mut s = FwdState {
        t: [[1.0; L]; L],
        rgb: [[[0.0; L]; L]; 3],
        dsum: [[0.0; L]; L],
        nsum: [[[0.0; L]; L]; 3],
        last: [[0; L]; L],
        med: [[0.0; L]; L],
        done: [[1; L]; L],
    };
    let (cols, nrows) = (b[2] - b[0] + 1, b[3] - b[1] + 1);
    for row in 0..nrows {
        for l in 0..cols {
            s.done[row][l] = 0;
        }
    }
    let live = (cols * nrows) as u32;
    let mut n_done = 0u32;
    for (k, &gi) in list.iter().enumerate() {
        let g = &sorted[gi as usize];
        let Some((r0, r1)) = rows(g, b) else {
            stats[k] = EntryStats::default();
            continue;
        };
        let k1 = k as u32 + 1;
        let mut hits = 0u32;
        // Per-lane sums: an in-order float sum would block vectorisation.
        let mut sig = [0.0f32; L];
        for row in r0..=r1 {
            let v = (b[1] + row) as f32 + 0.5;
            let dy = g.mean2d[1] - v;
            let nr_row = g.nr[1] * v + g.nr[2];
            let rnorm = &rays.rnorm[row];
            let (t_row, done, last, med) = (
                &mut s.t[row],
                &mut s.done[row],
                &mut s.last[row],
                &mut s.med[row],
            );
            let [r_r, r_g, r_b] = &mut s.rgb;
            let (r_r, r_g, r_b) = (&mut r_r[row], &mut r_g[row], &mut r_b[row]);
            let [n_x, n_y, n_z] = &mut s.nsum;
            let (n_x, n_y, n_z) = (&mut n_x[row], &mut n_y[row], &mut n_z[row]);
            let dsum = &mut s.dsum[row];
            let mut row_hits = 0u32;
            let mut row_stop = 0u32;
            for l in 0..L {
                let dx = g.mean2d[0] - rays.u[l];
                let (sigma, _, _, alpha) = alpha_at(g, dx, dy);
                let t_old = t_row[l];
                let t_new = t_old * (1.0 - alpha);
                let valid = (sigma >= 0.0) & (alpha >= ALPHA_MIN) & (done[l] == 0);
                let stop = valid & (t_new < T_MIN);
                let blend = valid & !stop;
                let w = if blend { alpha * t_old } else { 0.0 };
                r_r[l] += w * g.color[0];
                r_g[l] += w * g.color[1];
                r_b[l] += w * g.color[2];
                n_x[l] += w * g.normal[0];
                n_y[l] += w * g.normal[1];
                n_z[l] += w * g.normal[2];
                let nr = g.nr[0] * rays.u[l] + nr_row;
                let (d, _) = depth_at(g, nr, rnorm[l], rp);
                dsum[l] += w * d;
                if median {
                    let cross = blend & (t_old > 0.5) & (t_new <= 0.5);
                    med[l] = if cross { d } else { med[l] };
                }
                t_row[l] = if blend { t_new } else { t_old };
                done[l] |= stop as u32;
                last[l] = if blend { k1 } else { last[l] };
                row_hits += blend as u32;
                row_stop += stop as u32;
                sig[l] += w;
            }
            hits += row_hits;
            n_done += row_stop;
        }
        stats[k] = EntryStats {
            hits,
            significance: hsum(&sig),
        };
        if n_done == live {
            for st in &mut stats[k + 1..] {
                *st = EntryStats::default();
            }
            break;
        }
    }
    for row in 0..nrows {
        for l in 0..cols {
            pixels[row * L + l] = PixelOut {
                rgb: [s.rgb[0][row][l], s.rgb[1][row][l], s.rgb[2][row][l]],
                alpha: 1.0 - s.t[row][l],
                depth_sum: s.dsum[row][l],
                normal_sum: [s.nsum[0][row][l], s.nsum[1][row][l], s.nsum[2][row][l]],
                t_final: s.t[row][l],
                last: s.last[row][l],
                median: s.med[row][l],
            };
        }
    }
}

/// Per-pixel backward state and upstream gradients of one tile.
struct BwdState {
    t: [Row; L],
    /// g·(contribution of everything behind the current Gaussian).
    suffix: [Row; L],
    last: [[u32; L]; L],
    g_rgb: [[Row; L]; 3],
    g_alpha: [Row; L],
    g_depth: [Row; L],
    g_normal: [[Row; L]; 3],
}

simd_dispatch! {
    /// Backward compositing of tile `t`: writes entry `k`'s gradient into
    /// `grads[k]` (entries no pixel reached get zero).
    pub fn backward_tile(
        grid: &TileGrid,
        t: usize,
        list: &[u32],
        sorted: &[Projected],
        rp: &RayParams,
        pixels: &[PixelOut],
        pgrads: &[PixelGrad],
        grads: &mut [ProjectedGrad],
    ) => backward_impl
}

/// Lane-wise accumulators of one Gaussian's gradient over a tile.
#[derive(Clone, Copy)]
struct Acc {
    m0: [f32; L],
    m1: [f32; L],
    c0: [f32; L],
    c1: [f32; L],
    c2: [f32; L],
    op: [f32; L],
    col: [[f32; L]; 3],
    dp: [f32; L],
    dz: [f32; L],
    n: [[f32; L]; 3],
}

#[inline(always)]
fn hsum(v: &[f32; L]) -> f32 {
    // Fixed pairwise order: deterministic and accurate.
    let mut w = *v;
    let mut n = L;
    while n > 1 {
        n /= 2;
        for l in 0..n {
            w[l] += w[l + n];
        }
    }
    w[0]
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward_impl(
    grid: &TileGrid,
    t: usize,
    list: &[u32],
    sorted: &[Projected],
    rp: &RayParams,
    pixels: &[PixelOut],
    pgrads: &[PixelGrad],
    grads: &mut [ProjectedGrad],
) {
    let b = grid.bounds(t);
    let rays = TileRays::new(b, rp);
    let mut s = BwdState {
        t: [[0.0; L]; L],
        suffix: [[0.0; L]; L],
        last: [[0; L]; L],
        g_rgb: [[[0.0; L]; L]; 3],
        g_alpha: [[0.0; L]; L],
        g_depth: [[0.0; L]; L],
        g_normal: [[[0.0; L]; L]; 3],
    };
    let (cols, nrows) = (b[2] - b[0] + 1, b[3] - b[1] + 1);
    let mut kmax = 0u32;
    for row in 0..nrows {
        for l in 0..cols {
            let i = row * L + l;
            let (p, g) = (&pixels[i], &pgrads[i]);
            s.t[row][l] = p.t_final;
            s.suffix[row][l] = p.t_final * g.t_final;
            s.last[row][l] = p.last;
            kmax = kmax.max(p.last);
            for ch in 0..3 {
                s.g_rgb[ch][row][l] = g.rgb[ch];
                s.g_normal[ch][row][l] = g.normal_sum[ch];
            }
            s.g_alpha[row][l] = g.alpha;
            s.g_depth[row][l] = g.depth_sum;
        }
    }
    for gr in grads[kmax as usize..].iter_mut() {
        *gr = ProjectedGrad::default();
    }
    let zero = [0.0f32; L];
    for k in (0..kmax as usize).rev() {
        let g = &sorted[list[k] as usize];
        let Some((r0, r1)) = rows(g, b) else {
            grads[k] = ProjectedGrad::default();
            continue;
        };
        let [ca, cb, cc] = g.conic;
        let k1 = k as u32 + 1;
        let mut acc = Acc {
            m0: zero,
            m1: zero,
            c0: zero,
            c1: zero,
            c2: zero,
            op: zero,
            col: [zero; 3],
            dp: zero,
            dz: zero,
            n: [zero; 3],
        };
        for row in r0..=r1 {
            let v = (b[1] + row) as f32 + 0.5;
            let ry = (v - rp.cy) / rp.fy;
            let dy = g.mean2d[1] - v;
            let nr_row = g.nr[1] * v + g.nr[2];
            let rnorm = &rays.rnorm[row];
            let (t_row, suffix, last) = (&mut s.t[row], &mut s.suffix[row], &s.last[row]);
            let (g_r, g_g, g_b) = (&s.g_rgb[0][row], &s.g_rgb[1][row], &s.g_rgb[2][row]);
            let (g_nx, g_ny, g_nz) = (
                &s.g_normal[0][row],
                &s.g_normal[1][row],
                &s.g_normal[2][row],
            );
            let (g_a, g_d) = (&s.g_alpha[row], &s.g_depth[row]);
            for l in 0..L {
                let dx = g.mean2d[0] - rays.u[l];
                let (sigma, gv, raw, alpha) = alpha_at(g, dx, dy);
                let active = (k1 <= last[l]) & (sigma >= 0.0) & (alpha >= ALPHA_MIN);
                let one_minus = 1.0 - alpha;
                let t_i = t_row[l] / one_minus;
                let w = alpha * t_i;
                let nr = g.nr[0] * rays.u[l] + nr_row;
                let (d, ok) = depth_at(g, nr, rnorm[l], rp);
                let gf = g_r[l] * g.color[0]
                    + g_g[l] * g.color[1]
                    + g_b[l] * g.color[2]
                    + g_a[l]
                    + g_d[l] * d
                    + g_nx[l] * g.normal[0]
                    + g_ny[l] * g.normal[1]
                    + g_nz[l] * g.normal[2];
                let d_alpha = t_i * gf - suffix[l] / one_minus;
                let wa = if active { w } else { 0.0 };
                suffix[l] += wa * gf;
                t_row[l] = if active { t_i } else { t_row[l] };
                acc.col[0][l] += wa * g_r[l];
                acc.col[1][l] += wa * g_g[l];
                acc.col[2][l] += wa * g_b[l];
                // d = n·p / n·r: ∂d/∂p = n/(n·r), ∂d/∂n = (p − d r)/(n·r).
                let ddw = wa * g_d[l];
                let q = if ok { ddw / nr } else { 0.0 };
                acc.dp[l] += q;
                acc.n[0][l] += wa * g_nx[l] - q * d * rays.rx[l];
                acc.n[1][l] += wa * g_ny[l] - q * d * ry;
                acc.n[2][l] += wa * g_nz[l] - q * d;
                acc.dz[l] += if ok { 0.0 } else { ddw };
                // The α cap passes no gradient to o or σ.
                let unclamped = active & (raw <= ALPHA_MAX);
                let da = if unclamped { d_alpha } else { 0.0 };
                acc.op[l] += da * gv;
                // α = o·exp(−σ) ⇒ ∂α/∂σ = −α.
                let ds = -da * alpha;
                acc.m0[l] += ds * (ca * dx + cb * dy);
                acc.m1[l] += ds * (cb * dx + cc * dy);
                acc.c0[l] += ds * 0.5 * dx * dx;
                acc.c1[l] += ds * dx * dy;
                acc.c2[l] += ds * 0.5 * dy * dy;
            }
        }
        grads[k] = ProjectedGrad {
            mean2d: [hsum(&acc.m0), hsum(&acc.m1)],
            conic: [hsum(&acc.c0), hsum(&acc.c1), hsum(&acc.c2)],
            opacity: hsum(&acc.op),
            color: [hsum(&acc.col[0]), hsum(&acc.col[1]), hsum(&acc.col[2])],
            depth_p: hsum(&acc.dp),
            depth_z: hsum(&acc.dz),
            normal: [hsum(&acc.n[0]), hsum(&acc.n[1]), hsum(&acc.n[2])],
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_is_accurate_where_it_matters() {
        let mut x = -20.0f32;
        while x <= 0.0 {
            let (a, b) = (fast_exp(x), x.exp());
            assert!((a - b).abs() <= 4.0 * f32::EPSILON * b, "{x}: {a} vs {b}");
            x += 1e-3;
        }
        assert!(fast_exp(-200.0) < 1e-30);
        assert_eq!(fast_exp(0.0), 1.0);
    }
}
