//! The Gaussian model as structure-of-arrays `f32` buffers.
//!
//! Layout (the contract every engine — CPU and wgpu — and every file format
//! converts to and from):
//!
//! | buffer            | length      | meaning                                        |
//! |-------------------|-------------|------------------------------------------------|
//! | `means`           | `3N`        | world position `x y z`                         |
//! | `log_scales`      | `3N`        | natural log of the three axis scales           |
//! | `quats`           | `4N`        | rotation `w x y z` (normalised when used)      |
//! | `opacity_logits`  | `N`         | opacity = sigmoid(logit)                       |
//! | `sh`              | `N·K·3`     | SH coefficients, `[n][k][rgb]`, `K = (d+1)²`   |
//!
//! The SH order is INRIA 3DGS's: coefficient 0 is the DC term, 1..3 degree
//! one, and so on; colour = `SH(dir) + 0.5`, clamped at 0.

use serde::{Deserialize, Serialize};

/// Number of SH coefficients per channel for a degree.
pub const fn sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// Zeroth-order SH basis constant `1 / (2√π)`: DC coefficient = (rgb − 0.5) / C0.
pub const SH_C0: f32 = 0.282_094_8;

/// A set of 3D Gaussians.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Gaussians {
    /// Highest SH degree stored in `sh` (0..=3).
    pub sh_degree: u32,
    pub means: Vec<f32>,
    pub log_scales: Vec<f32>,
    pub quats: Vec<f32>,
    pub opacity_logits: Vec<f32>,
    pub sh: Vec<f32>,
}

impl Gaussians {
    /// An empty model with storage for SH up to `sh_degree`.
    pub fn empty(sh_degree: u32) -> Gaussians {
        Gaussians {
            sh_degree,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.opacity_logits.len()
    }

    pub fn is_empty(&self) -> bool {
        self.opacity_logits.is_empty()
    }

    /// SH coefficients per channel.
    pub fn coeffs(&self) -> usize {
        sh_coeffs(self.sh_degree)
    }

    /// Appends one Gaussian; `sh` must hold `K·3` values in `[k][rgb]` order.
    pub fn push(
        &mut self,
        mean: [f32; 3],
        log_scale: [f32; 3],
        quat: [f32; 4],
        opacity_logit: f32,
        sh: &[f32],
    ) {
        assert_eq!(
            sh.len(),
            self.coeffs() * 3,
            "SH length does not match degree"
        );
        self.means.extend_from_slice(&mean);
        self.log_scales.extend_from_slice(&log_scale);
        self.quats.extend_from_slice(&quat);
        self.opacity_logits.push(opacity_logit);
        self.sh.extend_from_slice(sh);
    }

    /// Checks that every buffer has the length the layout requires.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.len();
        let k = self.coeffs();
        let checks = [
            ("means", self.means.len(), 3 * n),
            ("log_scales", self.log_scales.len(), 3 * n),
            ("quats", self.quats.len(), 4 * n),
            ("sh", self.sh.len(), 3 * k * n),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(format!(
                    "{name} has {got} values, expected {want} for {n} Gaussians"
                ));
            }
        }
        if self.sh_degree > 3 {
            return Err(format!("SH degree {} is above 3", self.sh_degree));
        }
        Ok(())
    }

    /// Indices of the Gaussians with a NaN or infinite parameter (a zero
    /// quaternion counts too: it has no rotation). Renderers would cull them
    /// silently, so readers refuse models that have any.
    pub fn broken_rows(&self) -> Vec<usize> {
        let k3 = self.coeffs() * 3;
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        (0..self.len())
            .filter(|&i| {
                let q = &self.quats[4 * i..4 * i + 4];
                !(finite(&self.means[3 * i..3 * i + 3])
                    && finite(&self.log_scales[3 * i..3 * i + 3])
                    && finite(q)
                    && q.iter().any(|&x| x != 0.0)
                    && self.opacity_logits[i].is_finite()
                    && finite(&self.sh[k3 * i..k3 * (i + 1)]))
            })
            .collect()
    }

    /// Keeps only the Gaussians whose `keep` flag is set, preserving order.
    pub fn retain(&mut self, keep: &[bool]) {
        assert_eq!(keep.len(), self.len());
        let k3 = self.coeffs() * 3;
        retain_chunks(&mut self.means, 3, keep);
        retain_chunks(&mut self.log_scales, 3, keep);
        retain_chunks(&mut self.quats, 4, keep);
        retain_chunks(&mut self.opacity_logits, 1, keep);
        retain_chunks(&mut self.sh, k3, keep);
    }

    /// The Gaussians at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Gaussians {
        let k3 = self.coeffs() * 3;
        Gaussians {
            sh_degree: self.sh_degree,
            means: gather_chunks(&self.means, 3, indices),
            log_scales: gather_chunks(&self.log_scales, 3, indices),
            quats: gather_chunks(&self.quats, 4, indices),
            opacity_logits: gather_chunks(&self.opacity_logits, 1, indices),
            sh: gather_chunks(&self.sh, k3, indices),
        }
    }

    /// Appends all Gaussians of `other` (which must have the same SH degree).
    pub fn extend(&mut self, other: &Gaussians) {
        assert_eq!(self.sh_degree, other.sh_degree, "SH degrees differ");
        self.means.extend_from_slice(&other.means);
        self.log_scales.extend_from_slice(&other.log_scales);
        self.quats.extend_from_slice(&other.quats);
        self.opacity_logits.extend_from_slice(&other.opacity_logits);
        self.sh.extend_from_slice(&other.sh);
    }

    pub fn mean(&self, i: usize) -> [f32; 3] {
        [
            self.means[3 * i],
            self.means[3 * i + 1],
            self.means[3 * i + 2],
        ]
    }

    pub fn scale(&self, i: usize) -> [f32; 3] {
        let s = &self.log_scales[3 * i..3 * i + 3];
        [s[0].exp(), s[1].exp(), s[2].exp()]
    }

    pub fn opacity(&self, i: usize) -> f32 {
        sigmoid(self.opacity_logits[i])
    }
}

#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Inverse of [`sigmoid`] for `p` in `(0, 1)`.
#[inline]
pub fn logit(p: f32) -> f32 {
    (p / (1.0 - p)).ln()
}

/// Keeps the rows of `buf` (rows of `width` values, one per entry of
/// `keep`) whose `keep` is true, in order, in place.
pub(crate) fn retain_chunks(buf: &mut Vec<f32>, width: usize, keep: &[bool]) {
    let mut write = 0;
    for (i, &k) in keep.iter().enumerate() {
        if k {
            if write != i {
                buf.copy_within(i * width..(i + 1) * width, write * width);
            }
            write += 1;
        }
    }
    buf.truncate(write * width);
}

fn gather_chunks(buf: &[f32], width: usize, indices: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(indices.len() * width);
    for &i in indices {
        out.extend_from_slice(&buf[i * width..(i + 1) * width]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn three() -> Gaussians {
        let mut g = Gaussians::empty(0);
        for i in 0..3 {
            let f = i as f32;
            g.push([f, f, f], [f; 3], [1.0, 0.0, 0.0, f], f, &[f, f, f]);
        }
        g
    }

    #[test]
    fn retain_and_select_agree() {
        let mut g = three();
        let picked = g.select(&[0, 2]);
        g.retain(&[true, false, true]);
        assert_eq!(g, picked);
        assert!(g.validate().is_ok());
        assert_eq!(g.mean(1), [2.0; 3]);
    }

    #[test]
    fn broken_rows_names_non_finite_and_rotationless_gaussians() {
        let mut g = three();
        assert!(g.broken_rows().is_empty());
        g.means[3] = f32::NAN;
        let last = g.sh.len() - 1;
        g.sh[last] = f32::INFINITY;
        assert_eq!(g.broken_rows(), vec![1, 2]);
        let mut g = three();
        g.quats[..4].fill(0.0);
        assert_eq!(g.broken_rows(), vec![0]);
    }

    #[test]
    fn validate_catches_bad_lengths() {
        let mut g = three();
        g.sh.pop();
        assert!(g.validate().unwrap_err().contains("sh"));
    }

    #[test]
    fn logit_inverts_sigmoid() {
        for p in [0.01f32, 0.1, 0.5, 0.9] {
            assert!((sigmoid(logit(p)) - p).abs() < 1e-6);
        }
    }
}
