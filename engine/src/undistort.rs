//! Lens distortion of COLMAP's SIMPLE_RADIAL, RADIAL and OPENCV models and
//! undistortion to a pinhole camera (pure math, no IO).
//!
//! All three models are the Brown–Conrady polynomial on normalised camera
//! coordinates `(u, v) = (x/z, y/z)` with at most `k1, k2, p1, p2`:
//!
//! ```text
//! r² = u² + v²,  radial = k1 r² + k2 r⁴
//! u_d = u + u·radial + 2 p1 u v + p2 (r² + 2u²)
//! v_d = v + v·radial + 2 p2 u v + p1 (r² + 2v²)
//! ```
//!
//! and pixels are `fx·u_d + cx`, `fy·v_d + cy` (COLMAP's conventions, pixel
//! centres at `+0.5`). Since distortion acts on normalised coordinates, a
//! camera at another image size only rescales `fx, fy, cx, cy`.
//!
//! [`DistortedCamera::undistorted_intrinsics`] keeps the *valid* field of
//! view: the largest axis-aligned pinhole image, at the original focal
//! length, whose every pixel centre maps inside the distorted image (no
//! blank borders). Unlike COLMAP's `image_undistorter`, which scales the
//! image symmetrically around the principal point, the crop may move the
//! principal point off-centre so no valid pixel is thrown away on the side
//! with more room.

use rayon::prelude::*;

use crate::camera::Intrinsics;
use crate::image::ImageF32;

/// Brown–Conrady coefficients; all zero is a pinhole.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
}

impl Distortion {
    pub fn is_identity(&self) -> bool {
        *self == Distortion::default()
    }

    /// Distorted normalised coordinates and the 2×2 Jacobian
    /// `[[∂u_d/∂u, ∂u_d/∂v], [∂v_d/∂u, ∂v_d/∂v]]`.
    pub fn distort_with_jacobian(&self, u: f64, v: f64) -> ([f64; 2], [[f64; 2]; 2]) {
        let Distortion { k1, k2, p1, p2 } = *self;
        let (uu, vv, uv) = (u * u, v * v, u * v);
        let r2 = uu + vv;
        let radial = k1 * r2 + k2 * r2 * r2;
        let ud = u + u * radial + 2.0 * p1 * uv + p2 * (r2 + 2.0 * uu);
        let vd = v + v * radial + 2.0 * p2 * uv + p1 * (r2 + 2.0 * vv);
        // ∂radial/∂u = (k1 + 2 k2 r²)·2u, likewise for v.
        let dr = 2.0 * (k1 + 2.0 * k2 * r2);
        let (dru, drv) = (dr * u, dr * v);
        let j = [
            [
                1.0 + radial + u * dru + 2.0 * p1 * v + 6.0 * p2 * u,
                u * drv + 2.0 * p1 * u + 2.0 * p2 * v,
            ],
            [
                v * dru + 2.0 * p2 * v + 2.0 * p1 * u,
                1.0 + radial + v * drv + 2.0 * p2 * u + 6.0 * p1 * v,
            ],
        ];
        ([ud, vd], j)
    }

    pub fn distort(&self, u: f64, v: f64) -> [f64; 2] {
        self.distort_with_jacobian(u, v).0
    }

    /// Inverts [`Distortion::distort`] by Newton's method. `None` where it
    /// does not converge or lands where the model folds over (non-positive
    /// Jacobian determinant): such points have no meaningful undistortion.
    pub fn undistort(&self, ud: f64, vd: f64) -> Option<[f64; 2]> {
        if self.is_identity() {
            return Some([ud, vd]);
        }
        let (mut u, mut v) = (ud, vd);
        for _ in 0..100 {
            let ([fu, fv], j) = self.distort_with_jacobian(u, v);
            let (eu, ev) = (fu - ud, fv - vd);
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !det.is_finite() || det.abs() < 1e-12 {
                return None;
            }
            let du = (j[1][1] * eu - j[0][1] * ev) / det;
            let dv = (j[0][0] * ev - j[1][0] * eu) / det;
            u -= du;
            v -= dv;
            if du.abs() + dv.abs() < 1e-14 * (1.0 + u.abs() + v.abs()) {
                break;
            }
        }
        let ([fu, fv], j) = self.distort_with_jacobian(u, v);
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        let residual = (fu - ud).abs() + (fv - vd).abs();
        (u.is_finite()
            && v.is_finite()
            && det > 0.0
            && residual < 1e-9 * (1.0 + ud.abs() + vd.abs()))
        .then_some([u, v])
    }
}

/// A camera with lens distortion at a given image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistortedCamera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UndistortError {
    #[error(
        "the lens distortion is too strong to undistort: {0}; undistort the images with `colmap image_undistorter` first"
    )]
    TooStrong(String),
}

impl DistortedCamera {
    /// This camera without its distortion: the same size, focal lengths
    /// and principal point.
    pub fn pinhole(&self) -> Intrinsics {
        Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    /// The same lens at another image size.
    pub fn rescaled(&self, width: u32, height: u32) -> DistortedCamera {
        // The pinhole part scales like any camera; the distortion acts on
        // normalised coordinates and does not change.
        let k = self.pinhole().rescaled(width, height);
        DistortedCamera {
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            distortion: self.distortion,
        }
    }

    /// Distorted pixel of a normalised (undistorted) camera direction.
    pub fn pixel(&self, u: f64, v: f64) -> [f64; 2] {
        let [ud, vd] = self.distortion.distort(u, v);
        [self.fx * ud + self.cx, self.fy * vd + self.cy]
    }

    /// Undistorted normalised coordinates of a distorted pixel.
    pub fn normalised(&self, xy: [f64; 2]) -> Option<[f64; 2]> {
        self.distortion
            .undistort((xy[0] - self.cx) / self.fx, (xy[1] - self.cy) / self.fy)
    }

    /// A distorted pixel's position in the pinhole camera `target`.
    pub fn undistort_pixel(&self, xy: [f64; 2], target: &Intrinsics) -> Option<[f64; 2]> {
        let [u, v] = self.normalised(xy)?;
        Some([target.fx * u + target.cx, target.fy * v + target.cy])
    }

    /// The pinhole camera that keeps the valid field of view (see the
    /// module doc), at this camera's resolution and focal lengths.
    pub fn undistorted_intrinsics(&self) -> Result<Intrinsics, UndistortError> {
        let (w, h) = (self.width as f64, self.height as f64);
        if self.distortion.is_identity() {
            return Ok(self.pinhole());
        }
        // Border pixel centres, undistorted into the pinhole camera with
        // the same focal length and principal point.
        let same = self.pinhole();
        let fail = |x: f64, y: f64| {
            UndistortError::TooStrong(format!(
                "border pixel ({x:.1}, {y:.1}) of the {}x{} image cannot be undistorted",
                self.width, self.height
            ))
        };
        let at = |x: f64, y: f64| {
            self.undistort_pixel([x, y], &same)
                .ok_or_else(|| fail(x, y))
        };
        // Pixel-centre samples plus the principal point's row and column,
        // where the extremes of purely radial models lie.
        let samples = |n: u32, c: f64, size: f64| {
            (0..n)
                .map(|i| i as f64 + 0.5)
                .chain(std::iter::once(c.clamp(0.5, size - 0.5)))
        };
        let (mut left, mut right) = (f64::NEG_INFINITY, f64::INFINITY);
        let (mut top, mut bottom) = (f64::NEG_INFINITY, f64::INFINITY);
        for y in samples(self.height, self.cy, h) {
            left = left.max(at(0.5, y)?[0]);
            right = right.min(at(w - 0.5, y)?[0]);
        }
        for x in samples(self.width, self.cx, w) {
            top = top.max(at(x, 0.5)?[1]);
            bottom = bottom.min(at(x, h - 0.5)?[1]);
        }
        // Between samples the border curves can bulge by far less than this
        // margin; it keeps every new pixel centre strictly inside.
        const MARGIN: f64 = 1e-3;
        let (left, top) = (left + MARGIN, top + MARGIN);
        let (right, bottom) = (right - MARGIN, bottom - MARGIN);
        // New pixel centre 0.5 sits at `left`, the last one at or before `right`.
        let nw = (right - left).floor() + 1.0;
        let nh = (bottom - top).floor() + 1.0;
        if !(nw >= 0.2 * w && nh >= 0.2 * h && nw <= 5.0 * w && nh <= 5.0 * h) {
            return Err(UndistortError::TooStrong(format!(
                "the valid undistorted region would be {nw:.0}x{nh:.0} px for a {}x{} image",
                self.width, self.height
            )));
        }
        Ok(Intrinsics {
            width: nw as u32,
            height: nh as u32,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx - (left - 0.5),
            cy: self.cy - (top - 0.5),
        })
    }
}

/// Samples `img` at continuous pixel position `(x, y)` (pixel centres at
/// `+0.5`) bilinearly, clamping to the border, into `out`.
fn sample_bilinear(img: &ImageF32, x: f64, y: f64, out: &mut [f32]) {
    let sx = (x - 0.5).clamp(0.0, (img.width - 1) as f64);
    let sy = (y - 0.5).clamp(0.0, (img.height - 1) as f64);
    let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(img.width - 1), (y0 + 1).min(img.height - 1));
    let (fx, fy) = ((sx - x0 as f64) as f32, (sy - y0 as f64) as f32);
    let (a, b) = (img.pixel(x0, y0), img.pixel(x1, y0));
    let (c, d) = (img.pixel(x0, y1), img.pixel(x1, y1));
    for k in 0..img.channels {
        let top = a[k] + (b[k] - a[k]) * fx;
        let bot = c[k] + (d[k] - c[k]) * fx;
        out[k] = top + (bot - top) * fy;
    }
}

/// Resamples the distorted image `src` (taken by `cam`, at `src`'s size)
/// into the pinhole camera `dst`, bilinearly. Pixels whose source falls
/// outside `src` (possible only when `dst` is wider than the valid field of
/// view) are zero.
pub fn remap_bilinear(src: &ImageF32, cam: &DistortedCamera, dst: &Intrinsics) -> ImageF32 {
    let cam = cam.rescaled(src.width as u32, src.height as u32);
    let (w, h, c) = (dst.width as usize, dst.height as usize, src.channels);
    let mut out = ImageF32::zeros(w, h, c);
    // Tolerate rounding just outside the outermost pixel centres.
    let (sw, sh) = (src.width as f64, src.height as f64);
    out.data
        .par_chunks_mut(w * c)
        .enumerate()
        .for_each(|(j, row)| {
            let v = (j as f64 + 0.5 - dst.cy) / dst.fy;
            for i in 0..w {
                let u = (i as f64 + 0.5 - dst.cx) / dst.fx;
                let [x, y] = cam.pixel(u, v);
                if x >= 0.0 && y >= 0.0 && x <= sw && y <= sh {
                    sample_bilinear(src, x, y, &mut row[i * c..(i + 1) * c]);
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cams() -> Vec<DistortedCamera> {
        let base = DistortedCamera {
            width: 320,
            height: 240,
            fx: 300.0,
            fy: 310.0,
            cx: 161.0,
            cy: 118.0,
            distortion: Distortion::default(),
        };
        [
            Distortion {
                k1: -0.0336,
                ..Default::default()
            },
            Distortion {
                k1: 0.08,
                ..Default::default()
            },
            Distortion {
                k1: -0.2,
                k2: 0.05,
                ..Default::default()
            },
            Distortion {
                k1: -0.1,
                k2: 0.01,
                p1: 0.002,
                p2: -0.003,
            },
        ]
        .into_iter()
        .map(|distortion| DistortedCamera { distortion, ..base })
        .collect()
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let d = Distortion {
            k1: -0.1,
            k2: 0.03,
            p1: 0.004,
            p2: -0.002,
        };
        let (u, v, e) = (0.3, -0.2, 1e-6);
        let (_, j) = d.distort_with_jacobian(u, v);
        let fd_u =
            |a: [f64; 2], b: [f64; 2]| [(a[0] - b[0]) / (2.0 * e), (a[1] - b[1]) / (2.0 * e)];
        let du = fd_u(d.distort(u + e, v), d.distort(u - e, v));
        let dv = fd_u(d.distort(u, v + e), d.distort(u, v - e));
        for (got, want) in [
            (j[0][0], du[0]),
            (j[1][0], du[1]),
            (j[0][1], dv[0]),
            (j[1][1], dv[1]),
        ] {
            assert!((got - want).abs() < 1e-8, "{got} vs {want}");
        }
    }

    #[test]
    fn undistort_inverts_distort() {
        for cam in cams() {
            for (u, v) in [(0.0, 0.0), (0.4, -0.3), (-0.5, 0.35), (0.1, 0.45)] {
                let [ud, vd] = cam.distortion.distort(u, v);
                let [bu, bv] = cam.distortion.undistort(ud, vd).unwrap();
                assert!((bu - u).abs() < 1e-12 && (bv - v).abs() < 1e-12, "{cam:?}");
            }
        }
    }

    #[test]
    fn undistorted_camera_has_no_blank_pixels_and_keeps_the_fov() {
        for cam in cams() {
            let k = cam.undistorted_intrinsics().unwrap();
            assert_eq!((k.fx, k.fy), (cam.fx, cam.fy));
            let inside = |i: f64, j: f64| {
                let [x, y] = cam.pixel((i - k.cx) / k.fx, (j - k.cy) / k.fy);
                x >= 0.5 - 1e-9
                    && y >= 0.5 - 1e-9
                    && x <= cam.width as f64 - 0.5 + 1e-9
                    && y <= cam.height as f64 - 0.5 + 1e-9
            };
            let (w, h) = (k.width as f64, k.height as f64);
            // Every border pixel centre of the new image maps inside...
            for i in 0..k.width {
                assert!(
                    inside(i as f64 + 0.5, 0.5) && inside(i as f64 + 0.5, h - 0.5),
                    "{cam:?}"
                );
            }
            for j in 0..k.height {
                assert!(
                    inside(0.5, j as f64 + 0.5) && inside(w - 0.5, j as f64 + 0.5),
                    "{cam:?}"
                );
            }
            // ...and one more column or row on any side would not (tight crop).
            let col_out = |x: f64| (0..k.height).any(|j| !inside(x, j as f64 + 0.5));
            let row_out = |y: f64| (0..k.width).any(|i| !inside(i as f64 + 0.5, y));
            let wider = col_out(-0.5) && col_out(w + 0.5) && row_out(-0.5) && row_out(h + 0.5);
            assert!(wider, "crop of {cam:?} is not tight");
        }
    }

    #[test]
    fn remap_moves_content_where_the_model_says() {
        // A smooth image of the distorted pixel coordinates: after remapping,
        // each pixel must hold the coordinates its ray hits in the source.
        let cam = cams()[3];
        let mut src = ImageF32::zeros(cam.width as usize, cam.height as usize, 2);
        for j in 0..src.height {
            for i in 0..src.width {
                let p = src.pixel_mut(i, j);
                p[0] = i as f32 + 0.5;
                p[1] = j as f32 + 0.5;
            }
        }
        let k = cam.undistorted_intrinsics().unwrap();
        let out = remap_bilinear(&src, &cam, &k);
        for (i, j) in [
            (0, 0),
            (10, 100),
            (k.width as usize - 1, k.height as usize - 1),
            (150, 3),
        ] {
            let [x, y] = cam.pixel(
                (i as f64 + 0.5 - k.cx) / k.fx,
                (j as f64 + 0.5 - k.cy) / k.fy,
            );
            let p = out.pixel(i, j);
            assert!(
                (p[0] as f64 - x).abs() < 1e-3 && (p[1] as f64 - y).abs() < 1e-3,
                "{p:?} vs {x},{y}"
            );
        }
    }

    #[test]
    fn folding_distortion_is_refused() {
        let cam = DistortedCamera {
            distortion: Distortion {
                k1: -0.9,
                ..Default::default()
            },
            ..cams()[0]
        };
        let e = cam.undistorted_intrinsics().unwrap_err().to_string();
        assert!(e.contains("colmap image_undistorter"), "{e}");
    }
}
