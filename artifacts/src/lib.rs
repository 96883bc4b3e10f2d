//! `urbangs-artifacts`: everything UrbanGS keeps on disk.
//!
//! * [`manifest`]: the `manifest.json` every artifact directory carries, and
//!   the writer stages use to produce one;
//! * [`protocol`]: the contract between the runner and a stage executable
//!   (the spec file and the JSON-lines progress events);
//! * [`colmap`]: COLMAP sparse models (binary and text);
//! * [`npy`]: float arrays in NumPy `.npy` files;
//! * [`sfm`]: structure from motion, photos → a COLMAP dataset, by
//!   driving the COLMAP program.
//!
//! Typed artifacts (scene, model, priors, partition plan, mesh, metrics)
//! each have a module of their own that owns its kind name and schema
//! version.

pub mod atomic_file;
pub mod colmap;
pub mod lpips_weights;
pub mod manifest;
pub mod mesh;
pub mod metrics;
pub mod model;
pub mod npy;
pub mod partition_plan;
pub mod ply;
pub mod ply_mesh;
pub mod png;
pub mod prior_maps;
pub mod priors;
pub mod protocol;
pub mod report;
pub mod run_record;
pub mod scene;
pub mod sfm;
pub mod synth_dataset;
pub mod train_views;
