//! Per-tile alpha compositing, forward and backward.
//!
//! Loops run Gaussian-major: for each Gaussian of the tile's depth-sorted
//! list, each tile row its culling rectangle crosses is processed in
//! eight-pixel chunks ([`F8`] vectors, one lane per pixel column; state in
//! tile-sized structure-of-arrays on the stack). A chunk is skipped when the
//! rectangle misses it, when all its pixels have stopped (forward) or when
//! none of them reached this entry (backward); culling by the ellipse's
//! chord on each row as well cost as much as it saved on a trained lund_door
//! model. The kernels are compiled once generically and once with
//! AVX2/AVX-512 enabled, picked at run time; the lane types give the same
//! bits on each.
//!
//! The backward pass walks the list in reverse and reconstructs each
//! pixel's transmittance by division (as INRIA's does), so nothing per
//! Gaussian × pixel is stored. Both passes evaluate a Gaussian with the
//! same function ([`alpha_at`]), so skip/stop decisions agree bit for bit.

use super::bin::TileGrid;
use super::lanes::{F8, M8, U8, W};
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

/// Pixels per tile row, and eight-lane chunks per row.
const L: usize = TILE;
const C: usize = L / W;
// `hsum` adds the two chunks of a row first: a fixed order, and changing it
// would change every result by rounding.
const _: () = assert!(C == 2);

/// One tile row of per-pixel values.
type Row = [F8; C];
/// One tile row of per-pixel counters.
type RowU = [U8; C];
/// One tile row of per-pixel conditions.
type RowM = [M8; C];

/// `exp(x)` to about 1 ulp for `x ≤ 0` (Cody–Waite reduction and Cephes'
/// polynomial), branch-free; below `−87` it returns `≈ 2⁻¹²⁶` instead of
/// underflowing, which is far under `1/255`.
#[inline(always)]
pub fn fast_exp(x: F8) -> F8 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const SHIFT: f32 = 12_582_912.0; // 1.5·2²³: adding it rounds to an integer
    let x = x.max(F8::splat(-87.0)).min(F8::splat(88.0));
    let t = x * LOG2E + SHIFT;
    let n = t - SHIFT;
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let mut p = F8::splat(1.987_569_1e-4);
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // The low mantissa bits of `t` hold n; build 2ⁿ with integer ops only.
    let n_int = t.to_bits().wrapping_sub(U8::splat(SHIFT.to_bits()));
    y * F8::from_bits(n_int.wrapping_add(U8::splat(127)).shift_left(23))
}

/// One Gaussian at pixel offsets `(dx, dy) = mean2d − pixel`:
/// `(σ, G = exp(−σ), o·G, α = min(0.99, o·G))`.
#[inline(always)]
fn alpha_at(g: &Projected, dx: F8, dy: F8) -> (F8, F8, F8, F8) {
    let [a, b, c] = g.conic;
    let sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy;
    let gv = fast_exp(-sigma);
    let raw = g.opacity * gv;
    (sigma, gv, raw, raw.min(F8::splat(ALPHA_MAX)))
}

/// Intersection depth of `g` for rays with `n·r = nr` and `|r| = rnorm`:
/// `(d, used_plane)`; falls back to the centre depth when grazing or when
/// the plane is met behind the near plane.
#[inline(always)]
fn depth_at(g: &Projected, nr: F8, rnorm: F8, rp: &RayParams) -> (F8, M8) {
    let d = F8::splat(g.n_dot_p) / nr;
    let ok = nr.abs().ge(rp.grazing_cos * rnorm) & d.ge(F8::splat(rp.near));
    (ok.select(d, F8::splat(g.z)), ok)
}

/// Pixel-centre coordinates and ray terms of a tile.
struct TileRays {
    /// `u` of each column (pixel centre).
    u: Row,
    /// `(u − cx)/fx` of each column.
    rx: Row,
    /// `(v − cy)/fy` of each row.
    ry: [f32; L],
    /// `|r|` per pixel.
    rnorm: [Row; L],
}

impl TileRays {
    #[inline(always)]
    fn new(b: [usize; 4], rp: &RayParams) -> TileRays {
        let mut t = TileRays {
            u: [F8::default(); C],
            rx: [F8::default(); C],
            ry: [0.0; L],
            rnorm: [[F8::splat(1.0); C]; L],
        };
        for l in 0..L {
            let (c, i) = (l / W, l % W);
            t.u[c].0[i] = (b[0] + l) as f32 + 0.5;
            t.rx[c].0[i] = (t.u[c].0[i] - rp.cx) / rp.fx;
        }
        for row in 0..L {
            let ry = ((b[1] + row) as f32 + 0.5 - rp.cy) / rp.fy;
            t.ry[row] = ry;
            for l in 0..L {
                let (c, i) = (l / W, l % W);
                let rx = t.rx[c].0[i];
                t.rnorm[row][c].0[i] = (rx * rx + ry * ry + 1.0).sqrt();
            }
        }
        t
    }
}

/// How far ahead in a tile's list the kernels prefetch: entries point all
/// over the depth-sorted array, so without it nearly every entry would start
/// with a cache miss.
const PREFETCH_AHEAD: usize = 4;

/// Hints the CPU to load `v` into cache (no effect on results).
#[inline(always)]
fn prefetch<T>(v: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch only hints the cache; any address is allowed.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>((v as *const T).cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = v;
}

/// Where `g`'s rectangle meets tile `b`: rows `r0..=r1` (relative to the
/// tile) and eight-pixel chunks `c0..c1` of those rows (a small Gaussian
/// often covers one of a row's two chunks); `None` when it misses the tile.
#[inline(always)]
fn footprint(g: &Projected, b: [usize; 4]) -> Option<[usize; 4]> {
    let x0 = (g.rect[0] as usize).max(b[0]);
    let x1 = (g.rect[2] as usize).min(b[2]);
    let y0 = (g.rect[1] as usize).max(b[1]);
    let y1 = (g.rect[3] as usize).min(b[3]);
    (x0 <= x1 && y0 <= y1).then(|| [y0 - b[1], y1 - b[1], (x0 - b[0]) / W, (x1 - b[0]) / W + 1])
}

/// Per-pixel forward state of one tile (structure of arrays, `[row][chunk]`).
struct FwdState {
    t: [Row; L],
    rgb: [[Row; L]; 3],
    dsum: [Row; L],
    nsum: [[Row; L]; 3],
    last: [RowU; L],
    med: [Row; L],
    /// Pixels that stopped or lie outside the image.
    done: [RowM; L],
}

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
// `c` indexes a dozen state arrays at once.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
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
    let zero = [F8::default(); C];
    let mut s = FwdState {
        t: [[F8::splat(1.0); C]; L],
        rgb: [[zero; L]; 3],
        dsum: [zero; L],
        nsum: [[zero; L]; 3],
        last: [[U8::default(); C]; L],
        med: [zero; L],
        done: [[M8::ALL; C]; L],
    };
    let (cols, nrows) = (b[2] - b[0] + 1, b[3] - b[1] + 1);
    for row in 0..nrows {
        for l in 0..cols {
            s.done[row][l / W].0[l % W] = 0;
        }
    }
    let live = (cols * nrows) as u32;
    let mut n_done = 0u32;
    for (k, &gi) in list.iter().enumerate() {
        if let Some(&ahead) = list.get(k + PREFETCH_AHEAD) {
            prefetch(&sorted[ahead as usize]);
        }
        let g = &sorted[gi as usize];
        let Some([r0, r1, c0, c1]) = footprint(g, b) else {
            stats[k] = EntryStats::default();
            continue;
        };
        let k1 = U8::splat(k as u32 + 1);
        let mut hits = U8::default();
        // Per-lane sums: an in-order float sum would serialise the lanes.
        let mut sig = [F8::default(); C];
        for row in r0..=r1 {
            let v = (b[1] + row) as f32 + 0.5;
            let dy = g.mean2d[1] - v;
            let nr_row = g.nr[1] * v + g.nr[2];
            for c in c0..c1 {
                let done = s.done[row][c];
                if done == M8::ALL {
                    continue;
                }
                let u = rays.u[c];
                let dx = g.mean2d[0] - u;
                let (sigma, _, _, alpha) = alpha_at(g, dx, F8::splat(dy));
                let t_old = s.t[row][c];
                let t_new = t_old * (1.0 - alpha);
                let valid = sigma.ge(F8::default()) & alpha.ge(F8::splat(ALPHA_MIN)) & !done;
                let stop = valid & t_new.lt(F8::splat(T_MIN));
                let blend = valid & !stop;
                let w = blend.keep(alpha * t_old);
                for ch in 0..3 {
                    s.rgb[ch][row][c] += w * g.color[ch];
                    s.nsum[ch][row][c] += w * g.normal[ch];
                }
                let nr = g.nr[0] * u + nr_row;
                let (d, _) = depth_at(g, nr, rays.rnorm[row][c], rp);
                s.dsum[row][c] += w * d;
                if median {
                    let cross = blend & t_old.gt(F8::splat(0.5)) & t_new.le(F8::splat(0.5));
                    s.med[row][c] = cross.select(d, s.med[row][c]);
                }
                s.t[row][c] = blend.select(t_new, t_old);
                s.done[row][c] = done | stop;
                s.last[row][c] = blend.select_u(k1, s.last[row][c]);
                hits += blend.ones();
                n_done += stop.ones().sum();
                sig[c] += w;
            }
        }
        stats[k] = EntryStats {
            hits: hits.sum(),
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
            let (c, i) = (l / W, l % W);
            let at = |v: &[Row; L]| v[row][c].0[i];
            pixels[row * L + l] = PixelOut {
                rgb: [at(&s.rgb[0]), at(&s.rgb[1]), at(&s.rgb[2])],
                alpha: 1.0 - at(&s.t),
                depth_sum: at(&s.dsum),
                normal_sum: [at(&s.nsum[0]), at(&s.nsum[1]), at(&s.nsum[2])],
                t_final: at(&s.t),
                last: s.last[row][c].0[i],
                median: at(&s.med),
            };
        }
    }
}

/// Per-pixel backward state and upstream gradients of one tile.
struct BwdState {
    t: [Row; L],
    /// g·(contribution of everything behind the current Gaussian).
    suffix: [Row; L],
    last: [RowU; L],
    /// Largest `last` of each chunk: entries beyond it reach none of its pixels.
    last_max: [[u32; C]; L],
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
#[derive(Clone, Copy, Default)]
struct Acc {
    m0: Row,
    m1: Row,
    c0: Row,
    c1: Row,
    c2: Row,
    op: Row,
    col: [Row; 3],
    dp: Row,
    dz: Row,
    n: [Row; 3],
}

/// Sum of a row's lanes: the two chunks first, then pairwise (fixed order).
#[inline(always)]
fn hsum(v: &Row) -> f32 {
    (v[0] + v[1]).sum()
}

#[inline(always)]
// `c` indexes a dozen state arrays at once.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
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
    let zero = [F8::default(); C];
    let mut s = BwdState {
        t: [zero; L],
        suffix: [zero; L],
        last: [[U8::default(); C]; L],
        last_max: [[0; C]; L],
        g_rgb: [[zero; L]; 3],
        g_alpha: [zero; L],
        g_depth: [zero; L],
        g_normal: [[zero; L]; 3],
    };
    let (cols, nrows) = (b[2] - b[0] + 1, b[3] - b[1] + 1);
    for row in 0..nrows {
        for l in 0..cols {
            let (c, i) = (l / W, l % W);
            let (p, g) = (&pixels[row * L + l], &pgrads[row * L + l]);
            s.t[row][c].0[i] = p.t_final;
            s.suffix[row][c].0[i] = p.t_final * g.t_final;
            s.last[row][c].0[i] = p.last;
            for ch in 0..3 {
                s.g_rgb[ch][row][c].0[i] = g.rgb[ch];
                s.g_normal[ch][row][c].0[i] = g.normal_sum[ch];
            }
            s.g_alpha[row][c].0[i] = g.alpha;
            s.g_depth[row][c].0[i] = g.depth_sum;
        }
        for c in 0..C {
            s.last_max[row][c] = s.last[row][c].max_lane();
        }
    }
    let kmax = s.last_max.iter().flatten().copied().max().unwrap_or(0);
    for gr in grads[kmax as usize..].iter_mut() {
        *gr = ProjectedGrad::default();
    }
    for k in (0..kmax as usize).rev() {
        if let Some(ahead) = k.checked_sub(PREFETCH_AHEAD) {
            prefetch(&sorted[list[ahead] as usize]);
        }
        let g = &sorted[list[k] as usize];
        let Some([r0, r1, c0, c1]) = footprint(g, b) else {
            grads[k] = ProjectedGrad::default();
            continue;
        };
        let [ca, cb, cc] = g.conic;
        let k1 = k as u32 + 1;
        let mut acc = Acc::default();
        for row in r0..=r1 {
            let v = (b[1] + row) as f32 + 0.5;
            let ry = rays.ry[row];
            let dy = F8::splat(g.mean2d[1] - v);
            let nr_row = g.nr[1] * v + g.nr[2];
            for c in c0..c1 {
                if k1 > s.last_max[row][c] {
                    continue;
                }
                let u = rays.u[c];
                let dx = g.mean2d[0] - u;
                let (sigma, gv, raw, alpha) = alpha_at(g, dx, dy);
                let active = U8::splat(k1).le(s.last[row][c])
                    & sigma.ge(F8::default())
                    & alpha.ge(F8::splat(ALPHA_MIN));
                let one_minus = 1.0 - alpha;
                let t_i = s.t[row][c] / one_minus;
                let w = alpha * t_i;
                let nr = g.nr[0] * u + nr_row;
                let (d, ok) = depth_at(g, nr, rays.rnorm[row][c], rp);
                let (g_r, g_g, g_b) = (s.g_rgb[0][row][c], s.g_rgb[1][row][c], s.g_rgb[2][row][c]);
                let (g_nx, g_ny, g_nz) = (
                    s.g_normal[0][row][c],
                    s.g_normal[1][row][c],
                    s.g_normal[2][row][c],
                );
                let (g_a, g_d) = (s.g_alpha[row][c], s.g_depth[row][c]);
                let gf = g_r * g.color[0]
                    + g_g * g.color[1]
                    + g_b * g.color[2]
                    + g_a
                    + g_d * d
                    + g_nx * g.normal[0]
                    + g_ny * g.normal[1]
                    + g_nz * g.normal[2];
                let suffix = s.suffix[row][c];
                let d_alpha = t_i * gf - suffix / one_minus;
                let wa = active.keep(w);
                s.suffix[row][c] = suffix + wa * gf;
                s.t[row][c] = active.select(t_i, s.t[row][c]);
                acc.col[0][c] += wa * g_r;
                acc.col[1][c] += wa * g_g;
                acc.col[2][c] += wa * g_b;
                // d = n·p / n·r: ∂d/∂p = n/(n·r), ∂d/∂n = (p − d r)/(n·r).
                let ddw = wa * g_d;
                let q = ok.keep(ddw / nr);
                acc.dp[c] += q;
                acc.n[0][c] += wa * g_nx - q * d * rays.rx[c];
                acc.n[1][c] += wa * g_ny - q * d * ry;
                acc.n[2][c] += wa * g_nz - q * d;
                acc.dz[c] += (!ok).keep(ddw);
                // The α cap passes no gradient to o or σ.
                let unclamped = active & raw.le(F8::splat(ALPHA_MAX));
                let da = unclamped.keep(d_alpha);
                acc.op[c] += da * gv;
                // α = o·exp(−σ) ⇒ ∂α/∂σ = −α.
                let ds = -da * alpha;
                acc.m0[c] += ds * (ca * dx + cb * dy);
                acc.m1[c] += ds * (cb * dx + cc * dy);
                acc.c0[c] += ds * 0.5 * dx * dx;
                acc.c1[c] += ds * dx * dy;
                acc.c2[c] += ds * 0.5 * dy * dy;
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
            let (a, b) = (fast_exp(F8::splat(x)).0[0], x.exp());
            assert!((a - b).abs() <= 4.0 * f32::EPSILON * b, "{x}: {a} vs {b}");
            x += 1e-3;
        }
        assert!(fast_exp(F8::splat(-200.0)).0[0] < 1e-30);
        assert_eq!(fast_exp(F8::splat(0.0)).0[0], 1.0);
    }
}
