//! `urbangs-engine`: the reconstruction math of UrbanGS.
//!
//! Everything here is pure computation on in-memory buffers; reading and
//! writing files belongs to the `urbangs-artifacts` crate, and orchestration
//! to the stage binaries. Conventions shared by every module:
//!
//! * cameras follow COLMAP: world-to-camera pose, OpenCV camera frame
//!   (x right, y down, z forward), pixel centres at `(x + 0.5, y + 0.5)`;
//! * Gaussians are stored structure-of-arrays in flat `f32` buffers
//!   ([`gaussians::Gaussians`]);
//! * images are row-major, channel-interleaved `f32` ([`image::ImageF32`]).

pub mod bench;
pub mod camera;
pub mod config;
pub mod densify;
pub mod gaussians;
pub mod image;
pub mod loss;
pub mod mesh;
pub mod metrics;
pub mod optim;
pub mod partition;
pub mod priors;
pub mod raster;
pub mod sagp;
pub mod sh;
pub mod synth;
pub mod train;
pub mod undistort;
pub mod viz;
