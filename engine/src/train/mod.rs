//! The training loop of UrbanGS (3DGS optimisation with the Depth-Consistent
//! D-Normal regulariser) and what it needs around it.
//!
//! * [`checkpoint`]: the byte encoding of resumable state;
//! * [`engine`]: the step-level training engine the trainer drives;
//! * [`host`]: the engine with its state in host memory (the CPU engine);
//! * [`init`]: initial Gaussians from sparse points (or random) and the
//!   scene extent;
//! * [`trainer`]: one run as a resumable, deterministic state machine;
//! * [`views`]: training views at a lower resolution;
//! * [`sky`]: the sky as Gaussians on a sphere beyond the scene.

pub mod checkpoint;
pub mod engine;
pub mod eval;
pub mod host;
pub mod init;
pub mod sky;
pub mod trainer;
pub mod views;
