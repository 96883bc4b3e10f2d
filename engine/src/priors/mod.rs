//! Monocular geometry priors (Depth-Anything-V2 style relative depth, DSINE
//! style normals): the math that turns maps produced by external networks
//! into supervision in the scene's metric frame.
//!
//! * [`maps`]: bilinear sampling and resizing of depth and normal maps with
//!   invalid (NaN) pixels masked out;
//! * [`convention`]: depth kinds (inverse relative / relative / metric) and
//!   normal frames (OpenCV / OpenGL, towards / away from the camera);
//! * [`align`]: per-view scale/shift fitting of a prior to the sparse SfM
//!   depths (`median-mad` as CityGaussian / Hierarchical-3DGS, and a robust
//!   least-squares fit), and rejection of outlier views;
//! * [`view`]: the per-view steps from raw maps to training-resolution
//!   metric depth and engine-convention normals.
//!
//! Reading the files belongs to `urbangs_artifacts::prior_maps`.

pub use crate::config::UnknownName;

pub mod align;
pub mod convention;
pub mod maps;
pub mod view;
