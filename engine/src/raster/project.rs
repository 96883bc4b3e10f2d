//! Per-Gaussian projection, forward and backward: world → camera, EWA
//! Jacobian (with gsplat's field-of-view clamp), dilated 2D covariance and
//! its conic, opacity, SH colour, the plane normal (smallest-scale axis,
//! turned towards the camera) with the coefficients of the intersection
//! depth, and the opacity-aware screen extent used for binning.

use glam::{Mat3, Vec3};

use super::{ALPHA_MIN, DILATION, EXTENT_SIGMAS};
use crate::gaussians::{Gaussians, sigmoid};
use crate::sh;

/// Camera constants in `f32`, shared by every Gaussian of a render.
#[derive(Clone, Copy, Debug)]
pub struct CameraF32 {
    /// World-to-camera rotation.
    pub rot: Mat3,
    pub trans: Vec3,
    /// Camera centre in world coordinates.
    pub center: Vec3,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    pub width: u32,
    pub height: u32,
    /// Tangent limits of gsplat's clamp of `x/z`, `y/z` in the Jacobian.
    pub lim_x: (f32, f32),
    pub lim_y: (f32, f32),
}

impl CameraF32 {
    pub fn new(cam: &crate::camera::Camera) -> CameraF32 {
        let k = &cam.intrinsics;
        let (w, h) = (k.width as f64, k.height as f64);
        let tan_x = 0.5 * w / k.fx;
        let tan_y = 0.5 * h / k.fy;
        CameraF32 {
            rot: cam.rotation_f32(),
            trans: cam.translation_f32(),
            center: cam.pose.center().as_vec3(),
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            width: k.width,
            height: k.height,
            lim_x: (
                (k.cx / k.fx + 0.3 * tan_x) as f32,
                ((w - k.cx) / k.fx + 0.3 * tan_x) as f32,
            ),
            lim_y: (
                (k.cy / k.fy + 0.3 * tan_y) as f32,
                ((h - k.cy) / k.fy + 0.3 * tan_y) as f32,
            ),
        }
    }
}

/// What compositing needs of one projected Gaussian (packed, 72 bytes).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct Projected {
    pub mean2d: [f32; 2],
    /// Inverse 2D covariance `(a, b, c)`: `σ = ½(a dx² + c dy²) + b dx dy`.
    pub conic: [f32; 3],
    pub opacity: f32,
    pub color: [f32; 3],
    /// Plane normal in the camera frame, `n·p < 0`.
    pub normal: [f32; 3],
    /// `n·p` (numerator of the intersection depth).
    pub n_dot_p: f32,
    /// `n·r = nr[0]·u + nr[1]·v + nr[2]` for the ray through pixel
    /// position `(u, v)`, `r = ((u−cx)/fx, (v−cy)/fy, 1)`.
    pub nr: [f32; 3],
    /// Camera-space depth of the mean (sort key, depth fallback).
    pub z: f32,
    /// Inclusive pixel rectangle `x0, y0, x1, y1` outside which `α < 1/255`.
    pub rect: [u16; 4],
}

/// Projects Gaussian `i`. Returns `None` when it cannot contribute to any
/// pixel (behind the near plane, degenerate, too transparent, off-screen).
// The negated comparisons are deliberate: they also reject NaN.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub fn project_one(
    g: &Gaussians,
    i: usize,
    cam: &CameraF32,
    sh_degree: u32,
    near: f32,
) -> Option<(Projected, f32)> {
    let mean = Vec3::from_slice(&g.means[3 * i..3 * i + 3]);
    let p = cam.rot * mean + cam.trans;
    if !(p.z >= near) {
        return None;
    }
    let opacity = sigmoid(g.opacity_logits[i]);
    // Largest σ at which α can still reach 1/255.
    let sigma_max = (opacity / ALPHA_MIN).ln();
    if !(sigma_max > 0.0) {
        return None;
    }
    let f = Footprint::new(g, i, cam, p)?;
    let (sa, sc) = (f.sa, f.sc);
    if !(f.det > 0.0) {
        return None;
    }
    let conic = [f.sc / f.det, -f.sb / f.det, f.sa / f.det];
    let (ls, wr) = (f.log_scales, f.wr);
    let mean2d = [cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy];
    // |dx| ≤ sqrt(2 σ_max Σxx) holds wherever σ ≤ σ_max (the marginal bound),
    // so this box keeps every pixel whose α passes the 1/255 test; the small
    // inflation absorbs rounding at its edge.
    let k = (2.0 * sigma_max).sqrt().min(EXTENT_SIGMAS) * 1.001 + 1e-3;
    let ex = k * sa.sqrt();
    let ey = k * sc.sqrt();
    let rect = pixel_rect(mean2d, ex, ey, cam.width, cam.height)?;

    let kmin = smallest_axis(ls);
    let mut n = wr.col(kmin);
    if n.dot(p) > 0.0 {
        n = -n;
    }
    let nr = [
        n.x / cam.fx,
        n.y / cam.fy,
        n.z - n.x * cam.cx / cam.fx - n.y * cam.cy / cam.fy,
    ];
    let k3 = g.coeffs() * 3;
    let dir = mean - cam.center;
    let color = sh::eval_color(sh_degree, &g.sh[k3 * i..k3 * (i + 1)], dir.to_array());
    Some((
        Projected {
            mean2d,
            conic,
            opacity,
            color,
            normal: n.to_array(),
            n_dot_p: n.dot(p),
            nr,
            z: p.z,
            rect,
        },
        ex.max(ey),
    ))
}

/// Per-Gaussian gradients of the projected quantities, summed over pixels
/// by the compositing backward pass.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C)]
pub struct ProjectedGrad {
    pub mean2d: [f32; 2],
    pub conic: [f32; 3],
    pub opacity: f32,
    pub color: [f32; 3],
    /// `Σ ∂L/∂dᵢ / (n·r)`: the intersection depth's gradient w.r.t. the
    /// camera-space mean is `n` times this.
    pub depth_p: f32,
    /// `∂L/∂z` from pixels that used the centre-depth fallback.
    pub depth_z: f32,
    /// Gradient w.r.t. the normal except the `p · depth_p` part.
    pub normal: [f32; 3],
}

impl ProjectedGrad {
    #[inline]
    pub fn add(&mut self, o: &ProjectedGrad) {
        for a in 0..2 {
            self.mean2d[a] += o.mean2d[a];
        }
        for a in 0..3 {
            self.conic[a] += o.conic[a];
            self.color[a] += o.color[a];
            self.normal[a] += o.normal[a];
        }
        self.opacity += o.opacity;
        self.depth_p += o.depth_p;
        self.depth_z += o.depth_z;
    }
}

/// Output slots of one Gaussian's parameter gradients.
pub struct ParamGradSlots<'a> {
    pub mean: &'a mut [f32],
    pub log_scale: &'a mut [f32],
    pub quat: &'a mut [f32],
    pub opacity_logit: &'a mut f32,
    pub sh: &'a mut [f32],
}

/// Backward of [`project_one`] for a Gaussian that was not culled: chains
/// `pg` to the parameters of Gaussian `i` and writes them into `out`.
pub fn project_one_backward(
    g: &Gaussians,
    i: usize,
    cam: &CameraF32,
    sh_degree: u32,
    pg: &ProjectedGrad,
    out: ParamGradSlots<'_>,
) {
    let mean = Vec3::from_slice(&g.means[3 * i..3 * i + 3]);
    let p = cam.rot * mean + cam.trans;
    let opacity = sigmoid(g.opacity_logits[i]);
    let Some(f) = Footprint::new(g, i, cam, p) else {
        // Culled in the forward pass for a zero quaternion: no pixel saw it.
        return;
    };
    let Footprint {
        qn,
        qh,
        r,
        s,
        log_scales: ls,
        wr,
        m,
        j0,
        j1,
        clamped_x,
        clamped_y,
        t0,
        t1,
        det,
        ..
    } = f;
    let (qa, qb, qc) = (f.sc / det, -f.sb / det, f.sa / det);

    // Conic → 2D covariance: G_Σ = −Q G_Q Q with G_Q = [[ga, gb/2], [gb/2, gc]].
    let (ga, gb, gc) = (pg.conic[0], 0.5 * pg.conic[1], pg.conic[2]);
    // X = G_Q Q
    let x00 = ga * qa + gb * qb;
    let x01 = ga * qb + gb * qc;
    let x10 = gb * qa + gc * qb;
    let x11 = gb * qb + gc * qc;
    let gs00 = -(qa * x00 + qb * x10);
    let gs01 = -(qa * x01 + qb * x11);
    let gs11 = -(qb * x01 + qc * x11);
    // Σ2d = T2 T2ᵀ ⇒ G_T2 = 2 G_Σ T2 (G_Σ symmetric).
    let gt0 = 2.0 * (t0 * gs00 + t1 * gs01);
    let gt1 = 2.0 * (t0 * gs01 + t1 * gs11);
    // T2 rows tᵣ = Mᵀ jᵣ ⇒ G_M = Σᵣ jᵣ G_tᵣᵀ, G_jᵣ = M G_tᵣ.
    let gm = outer(j0, gt0) + outer(j1, gt1);
    let gj0 = m * gt0;
    let gj1 = m * gt1;

    // Jacobian entries → camera-space mean.
    let mut gp = Vec3::ZERO;
    let (fx, fy) = (cam.fx, cam.fy);
    let z = p.z;
    let (tx, ty) = (
        clamp_tan(p.x, z, cam.lim_x) * z,
        clamp_tan(p.y, z, cam.lim_y) * z,
    );
    let z2 = z * z;
    let z3 = z2 * z;
    gp.z += gj0.x * (-fx / z2) + gj0.z * (2.0 * fx * tx / z3);
    gp.z += gj1.y * (-fy / z2) + gj1.z * (2.0 * fy * ty / z3);
    let gtx = gj0.z * (-fx / z2);
    let gty = gj1.z * (-fy / z2);
    if clamped_x {
        gp.z += gtx * tx / z;
    } else {
        gp.x += gtx;
    }
    if clamped_y {
        gp.z += gty * ty / z;
    } else {
        gp.y += gty;
    }
    // Screen-space mean.
    let (gu, gv) = (pg.mean2d[0], pg.mean2d[1]);
    gp.x += fx / z * gu;
    gp.y += fy / z * gv;
    gp.z += -fx * p.x / z2 * gu - fy * p.y / z2 * gv;

    // Normal (oriented) and intersection depth.
    let kmin = smallest_axis(ls);
    let mut n = wr.col(kmin);
    let sign = if n.dot(p) > 0.0 { -1.0 } else { 1.0 };
    n *= sign;
    gp += n * pg.depth_p;
    gp.z += pg.depth_z;
    let gn = Vec3::from_array(pg.normal) + p * pg.depth_p;

    // M = W R S and n = ±W R_k.
    let wt = cam.rot.transpose();
    let grs = wt * gm; // gradient w.r.t. R S
    let mut gr = Mat3::from_cols(grs.x_axis * s.x, grs.y_axis * s.y, grs.z_axis * s.z);
    let gn_r = wt * gn * sign;
    match kmin {
        0 => gr.x_axis += gn_r,
        1 => gr.y_axis += gn_r,
        _ => gr.z_axis += gn_r,
    }
    let rs = [r.x_axis, r.y_axis, r.z_axis];
    let grs_c = [grs.x_axis, grs.y_axis, grs.z_axis];
    let sv = s.to_array();
    for a in 0..3 {
        out.log_scale[a] = sv[a] * rs[a].dot(grs_c[a]);
    }
    let gq = rotation_backward(qh, &gr);
    let dot = gq[0] * qh[0] + gq[1] * qh[1] + gq[2] * qh[2] + gq[3] * qh[3];
    for a in 0..4 {
        out.quat[a] = (gq[a] - qh[a] * dot) / qn;
    }

    // Colour through SH (also moves the mean via the view direction).
    let k3 = g.coeffs() * 3;
    let dir = mean - cam.center;
    let gdir = sh::eval_color_backward(
        sh_degree,
        &g.sh[k3 * i..k3 * (i + 1)],
        dir.to_array(),
        pg.color,
        out.sh,
    );
    let gmean = wt * gp + Vec3::from_array(gdir);
    out.mean.copy_from_slice(&gmean.to_array());
    *out.opacity_logit = pg.opacity * opacity * (1.0 - opacity);
}

/// Gaussian `i`'s covariance factor in the camera frame and its EWA
/// projection: what the forward pass computes and the backward pass
/// recomputes, so both read it from one place.
struct Footprint<'a> {
    /// Norm of the stored quaternion and the unit quaternion `w x y z`.
    qn: f32,
    qh: [f32; 4],
    /// Local axes in world (`R`), scales (`S`), and the stored log-scales.
    r: Mat3,
    s: Vec3,
    log_scales: &'a [f32],
    /// `W R` and `M = W R S`, so `Σ_cam = M Mᵀ`.
    wr: Mat3,
    m: Mat3,
    /// Jacobian rows and which tangents were clamped.
    j0: Vec3,
    j1: Vec3,
    clamped_x: bool,
    clamped_y: bool,
    /// `T2 = J M` (rows); `Σ2d = T2 T2ᵀ + dilation = [[sa, sb], [sb, sc]]`.
    t0: Vec3,
    t1: Vec3,
    sa: f32,
    sb: f32,
    sc: f32,
    det: f32,
}

impl<'a> Footprint<'a> {
    /// `None` for a quaternion of zero (or NaN) norm; `p` is the mean in the
    /// camera frame.
    // The negated comparison is deliberate: it also rejects NaN.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    #[inline]
    fn new(g: &'a Gaussians, i: usize, cam: &CameraF32, p: Vec3) -> Option<Footprint<'a>> {
        let q = &g.quats[4 * i..4 * i + 4];
        let qn = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if !(qn > 0.0) {
            return None;
        }
        let qh = [q[0] / qn, q[1] / qn, q[2] / qn, q[3] / qn];
        let r = rotation(qh[0], qh[1], qh[2], qh[3]);
        let log_scales = &g.log_scales[3 * i..3 * i + 3];
        let s = Vec3::new(
            log_scales[0].exp(),
            log_scales[1].exp(),
            log_scales[2].exp(),
        );
        let wr = cam.rot * r;
        let m = Mat3::from_cols(wr.x_axis * s.x, wr.y_axis * s.y, wr.z_axis * s.z);
        let (j0, j1, clamped_x, clamped_y) = jacobian(cam, p);
        let t0 = m.transpose() * j0;
        let t1 = m.transpose() * j1;
        let sa = t0.dot(t0) + DILATION;
        let sb = t0.dot(t1);
        let sc = t1.dot(t1) + DILATION;
        Some(Footprint {
            qn,
            qh,
            r,
            s,
            log_scales,
            wr,
            m,
            j0,
            j1,
            clamped_x,
            clamped_y,
            t0,
            t1,
            sa,
            sb,
            sc,
            det: sa * sc - sb * sb,
        })
    }
}

/// Rows of the EWA Jacobian at camera-space `p`, with gsplat's clamp of
/// the tangent so Gaussians far outside the view do not blow up; the flags
/// say which tangent was clamped (its gradient then flows into `z`).
#[inline]
fn jacobian(cam: &CameraF32, p: Vec3) -> (Vec3, Vec3, bool, bool) {
    let z = p.z;
    let ux = clamp_tan(p.x, z, cam.lim_x);
    let uy = clamp_tan(p.y, z, cam.lim_y);
    let cx = ux != p.x / z;
    let cy = uy != p.y / z;
    let j0 = Vec3::new(cam.fx / z, 0.0, -cam.fx * ux / z);
    let j1 = Vec3::new(0.0, cam.fy / z, -cam.fy * uy / z);
    (j0, j1, cx, cy)
}

#[inline]
fn clamp_tan(x: f32, z: f32, (neg, pos): (f32, f32)) -> f32 {
    (x / z).clamp(-neg, pos)
}

/// Index of the smallest scale (first one on ties).
#[inline]
pub fn smallest_axis(ls: &[f32]) -> usize {
    let mut k = 0;
    for a in 1..3 {
        if ls[a] < ls[k] {
            k = a;
        }
    }
    k
}

/// Inclusive pixel rectangle whose centres lie within `±(ex, ey)` of
/// `mean2d`, clipped to the image; `None` when empty.
#[inline]
fn pixel_rect(mean2d: [f32; 2], ex: f32, ey: f32, w: u32, h: u32) -> Option<[u16; 4]> {
    // Centre of pixel i is i + 0.5.
    let x0 = (mean2d[0] - ex - 0.5).ceil().max(0.0);
    let x1 = (mean2d[0] + ex - 0.5).floor().min(w as f32 - 1.0);
    let y0 = (mean2d[1] - ey - 0.5).ceil().max(0.0);
    let y1 = (mean2d[1] + ey - 0.5).floor().min(h as f32 - 1.0);
    if !(x0 <= x1 && y0 <= y1) {
        return None;
    }
    Some([x0 as u16, y0 as u16, x1 as u16, y1 as u16])
}

/// Rotation matrix (columns = local axes in world) of a unit quaternion
/// `w x y z`.
#[inline]
pub fn rotation(w: f32, x: f32, y: f32, z: f32) -> Mat3 {
    Mat3::from_cols(
        Vec3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + w * z),
            2.0 * (x * z - w * y),
        ),
        Vec3::new(
            2.0 * (x * y - w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + w * x),
        ),
        Vec3::new(
            2.0 * (x * z + w * y),
            2.0 * (y * z - w * x),
            1.0 - 2.0 * (x * x + y * y),
        ),
    )
}

/// `∂L/∂(w, x, y, z)` of [`rotation`] given `∂L/∂R`.
#[inline]
fn rotation_backward(q: [f32; 4], g: &Mat3) -> [f32; 4] {
    let [w, x, y, z] = q;
    // g.col(c)[r] = ∂L/∂R[r][c].
    let e = |r: usize, c: usize| g.col(c)[r];
    let gw =
        2.0 * (-z * e(0, 1) + y * e(0, 2) + z * e(1, 0) - x * e(1, 2) - y * e(2, 0) + x * e(2, 1));
    let gx = 2.0
        * (y * e(0, 1) + z * e(0, 2) + y * e(1, 0) - 2.0 * x * e(1, 1) - w * e(1, 2)
            + z * e(2, 0)
            + w * e(2, 1)
            - 2.0 * x * e(2, 2));
    let gy = 2.0
        * (-2.0 * y * e(0, 0) + x * e(0, 1) + w * e(0, 2) + x * e(1, 0) + z * e(1, 2)
            - w * e(2, 0)
            + z * e(2, 1)
            - 2.0 * y * e(2, 2));
    let gz = 2.0
        * (-2.0 * z * e(0, 0) - w * e(0, 1) + x * e(0, 2) + w * e(1, 0) - 2.0 * z * e(1, 1)
            + y * e(1, 2)
            + x * e(2, 0)
            + y * e(2, 1));
    [gw, gx, gy, gz]
}

/// `a bᵀ` as a matrix.
#[inline]
fn outer(a: Vec3, b: Vec3) -> Mat3 {
    Mat3::from_cols(a * b.x, a * b.y, a * b.z)
}
