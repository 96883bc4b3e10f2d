//! Differentiable Gaussian rasterisation: the interface every engine
//! implements (CPU here, wgpu in `urbangs-wgpu`) and the CPU reference
//! engine.
//!
//! Pipeline of one render, one module per step so a GPU engine can mirror
//! it kernel for kernel:
//! 1. [`project`]: per Gaussian — EWA projection, conic, colour from SH,
//!    plane normal and intersection-depth coefficients, screen extent;
//! 2. [`bin`]: global depth sort and 16×16 tile binning;
//! 3. [`composite`]: per tile — front-to-back alpha compositing (forward)
//!    and the reverse sweep (backward);
//! 4. [`cpu`]: orchestration with rayon and the deterministic per-Gaussian
//!    reduction of per-tile gradients.
//!
//! Conventions (INRIA 3DGS, so numbers compare with published tools):
//! `α = min(0.99, o·exp(−σ))`, pixels skip `α < 1/255`, a pixel stops
//! before the Gaussian that would take its transmittance below `1e-4`,
//! 0.3 px² low-pass dilation of the 2D covariance, pixel centres at
//! `(x + 0.5, y + 0.5)`. Depth `D̂ = Σ wᵢ dᵢ / Σ wᵢ` with `dᵢ` the UrbanGS
//! ray–plane intersection depth; normal `N̂ = normalize(Σ wᵢ nᵢ)` in the
//! camera frame, each `nᵢ` turned towards the camera.

pub mod bin;
pub mod composite;
pub mod cpu;
pub mod lanes;
pub mod project;
pub mod scenes;

#[cfg(test)]
mod tests;

pub use cpu::{CpuContext, CpuRasterizer};

use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::image::ImageF32;

/// Side of the square screen tiles Gaussians are binned into.
pub const TILE: usize = 16;
/// Pixels per tile.
pub const TILE_PIXELS: usize = TILE * TILE;
/// Largest opacity a single Gaussian may contribute at a pixel.
pub const ALPHA_MAX: f32 = 0.99;
/// Contributions below this opacity are skipped.
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
/// A pixel stops compositing before its transmittance would drop below this.
pub const T_MIN: f32 = 1e-4;
/// Low-pass dilation added to the 2D covariance diagonal (px²).
pub const DILATION: f32 = 0.3;
/// Screen extent in standard deviations per axis (gsplat's rule); the
/// opacity-aware extent is used when it is smaller.
pub const EXTENT_SIGMAS: f32 = 3.33;

/// Settings of one render.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Active SH degree (progressive SH training); `None` = the model's.
    pub sh_degree: Option<u32>,
    /// Colour behind all Gaussians (linear RGB).
    pub background: [f32; 3],
    /// Gaussians whose camera-space mean has `z` below this are culled.
    pub near: f32,
    /// Also render the median depth (first intersection depth where the
    /// accumulated opacity reaches 0.5), forward only.
    pub median_depth: bool,
    /// When `|n·r̂|` (cosine between a Gaussian's plane normal and the ray)
    /// is below this, or the ray meets the plane behind the near plane, the
    /// intersection depth falls back to the mean's `z`.
    pub grazing_cos: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            sh_degree: None,
            background: [0.0; 3],
            near: 0.01,
            median_depth: false,
            grazing_cos: 0.05,
        }
    }
}

/// Per-Gaussian statistics gathered by one forward pass (index = Gaussian).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianStats {
    /// Pixels where the Gaussian passed the α test and was blended (SAGP's
    /// ray-intersection count `rᵢ`).
    pub hits: Vec<u32>,
    /// LightGaussian significance `Σ_pixels αᵢ Tᵢ`.
    pub significance: Vec<f32>,
    /// Screen radius in pixels (largest half-extent of the culling box);
    /// 0 when culled. Trainers keep the running maximum.
    pub radii: Vec<f32>,
}

/// Images produced by one forward pass (all `H × W`, HWC).
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOutputs {
    /// `C = Σ wᵢ cᵢ + T·background`, 3 channels.
    pub rgb: ImageF32,
    /// Accumulated opacity `A = Σ wᵢ`, 1 channel.
    pub alpha: ImageF32,
    /// Intersection depth `D̂ = Σ wᵢ dᵢ / A` (0 where `A = 0`), 1 channel.
    pub depth: ImageF32,
    /// `N̂ = normalize(Σ wᵢ nᵢ)` in the camera frame (0 where undefined).
    pub normal: ImageF32,
    /// Median depth when requested (0 where `A` never reaches 0.5).
    pub median_depth: Option<ImageF32>,
    pub stats: GaussianStats,
}

/// Upstream gradients `∂L/∂output`, HWC like [`RenderOutputs`]; `None`
/// means zero.
#[derive(Clone, Debug, Default)]
pub struct OutputGrads {
    pub rgb: Option<ImageF32>,
    pub alpha: Option<ImageF32>,
    pub depth: Option<ImageF32>,
    pub normal: Option<ImageF32>,
}

/// `∂L/∂parameters` in the layout of [`Gaussians`], plus the screen-space
/// mean gradient densification uses.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianGrads {
    pub means: Vec<f32>,
    pub log_scales: Vec<f32>,
    pub quats: Vec<f32>,
    pub opacity_logits: Vec<f32>,
    pub sh: Vec<f32>,
    /// `∂L/∂mean2d` in pixels, `2N` (the "view-space positional gradient";
    /// INRIA's NDC version is this times `(W/2, H/2)`).
    pub means2d: Vec<f32>,
}

impl GaussianGrads {
    /// Zero gradients shaped like `g`.
    pub fn zeros_like(g: &Gaussians) -> GaussianGrads {
        let n = g.len();
        GaussianGrads {
            means: vec![0.0; 3 * n],
            log_scales: vec![0.0; 3 * n],
            quats: vec![0.0; 4 * n],
            opacity_logits: vec![0.0; n],
            sh: vec![0.0; g.sh.len()],
            means2d: vec![0.0; 2 * n],
        }
    }

    /// Norm of the screen-space mean gradient of Gaussian `i`.
    pub fn mean2d_norm(&self, i: usize) -> f32 {
        let (x, y) = (self.means2d[2 * i], self.means2d[2 * i + 1]);
        (x * x + y * y).sqrt()
    }
}

/// Errors a render reports instead of panicking.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RasterError {
    #[error("invalid Gaussians: {0}")]
    InvalidGaussians(String),
    #[error("active SH degree {active} exceeds the model's degree {stored}")]
    ShDegree { active: u32, stored: u32 },
    #[error(
        "camera has an empty or oversized image ({width}x{height}; both sides must be 1..=65535)"
    )]
    ImageSize { width: u32, height: u32 },
    #[error(
        "upstream gradient `{name}` has shape {got:?}, expected {want:?} (width, height, channels)"
    )]
    GradShape {
        name: &'static str,
        got: (usize, usize, usize),
        want: (usize, usize, usize),
    },
    #[error("backward called with {got} Gaussians but the forward pass saw {want}")]
    ModelChanged { got: usize, want: usize },
    /// A GPU engine's device failed or cannot hold the render (the message
    /// names the buffer or adapter and what to do).
    #[error("GPU engine: {0}")]
    Backend(String),
}

/// Checks a render's inputs as every engine must, returning the active SH
/// degree.
pub fn check_inputs(
    gaussians: &Gaussians,
    camera: &Camera,
    options: &RenderOptions,
) -> Result<u32, RasterError> {
    gaussians
        .validate()
        .map_err(RasterError::InvalidGaussians)?;
    let sh_degree = options.sh_degree.unwrap_or(gaussians.sh_degree);
    if sh_degree > gaussians.sh_degree {
        return Err(RasterError::ShDegree {
            active: sh_degree,
            stored: gaussians.sh_degree,
        });
    }
    let k = &camera.intrinsics;
    if k.width == 0 || k.height == 0 || k.width > 65535 || k.height > 65535 {
        return Err(RasterError::ImageSize {
            width: k.width,
            height: k.height,
        });
    }
    Ok(sh_degree)
}

/// Checks a backward pass's inputs as every engine must: the model still
/// has the `forward_len` Gaussians the forward pass rendered (densification
/// between the two passes is a caller bug the context cannot survive), and
/// every upstream gradient has the `width × height` shape of the render.
pub fn check_backward_inputs(
    gaussians: &Gaussians,
    forward_len: usize,
    width: usize,
    height: usize,
    grads: &OutputGrads,
) -> Result<(), RasterError> {
    if gaussians.len() != forward_len {
        return Err(RasterError::ModelChanged {
            got: gaussians.len(),
            want: forward_len,
        });
    }
    let (w, h) = (width, height);
    cpu::check_shape("rgb", grads.rgb.as_ref(), w, h, 3)?;
    cpu::check_shape("alpha", grads.alpha.as_ref(), w, h, 1)?;
    cpu::check_shape("depth", grads.depth.as_ref(), w, h, 1)?;
    cpu::check_shape("normal", grads.normal.as_ref(), w, h, 3)
}

/// A differentiable Gaussian rasteriser. The context carries whatever the
/// backward pass needs (for the CPU engine: projected Gaussians, tile
/// lists and per-pixel final state).
pub trait Rasterizer {
    type Context;

    fn forward(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(RenderOutputs, Self::Context), RasterError>;

    /// Gradients for every Gaussian (zero for culled ones). `gaussians`
    /// must be the model given to the matching `forward`.
    fn backward(
        &self,
        gaussians: &Gaussians,
        context: &Self::Context,
        grads: &OutputGrads,
    ) -> Result<GaussianGrads, RasterError>;
}
