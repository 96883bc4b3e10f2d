//! Evaluation metrics: image quality (PSNR, LPIPS; SSIM lives with the loss
//! in `crate::loss::ssim` so training and evaluation share one
//! implementation) and geometry (precision / recall / F1 of a mesh against a
//! ground-truth point cloud, with optional ICP refinement, and the oracle
//! row: the same extraction and scoring on exact depth), and where the
//! geometry scores are lost (`error_map`).

pub mod error_map;
pub mod geometry;
pub mod icp;
pub mod image;
pub mod lpips;
pub mod oracle;
pub mod psnr;

use crate::image::ImageF32;

/// Errors from comparing two images.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ImageMetricError {
    #[error(
        "images differ in shape: {0}x{1}x{2} vs {3}x{4}x{5} (width x height x channels); render at the ground-truth resolution"
    )]
    ShapeMismatch(usize, usize, usize, usize, usize, usize),
    #[error("{0}")]
    Unsupported(String),
}

/// Checks that two images can be compared value by value.
pub(crate) fn check_same_shape(a: &ImageF32, b: &ImageF32) -> Result<(), ImageMetricError> {
    if (a.width, a.height, a.channels) != (b.width, b.height, b.channels) {
        return Err(ImageMetricError::ShapeMismatch(
            a.width, a.height, a.channels, b.width, b.height, b.channels,
        ));
    }
    Ok(())
}
