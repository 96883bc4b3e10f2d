//! `urbangs-wgpu`: the wgpu (WGSL compute) engine of UrbanGS.
//!
//! [`WgpuRasterizer`] implements `urbangs_engine::raster::Rasterizer` with
//! the CPU engine's conventions kernel for kernel (projection with SH,
//! depth sort and tile binning through a portable radix sort, tile
//! ranges, forward and backward compositing, projection backward), so the
//! CPU engine is its reference. It lives in its own crate so the CPU
//! engine's build does not pay for wgpu; [`device`] lists and opens
//! adapters (lavapipe on machines without a GPU).
//!
//! [`DeviceEngine`] is the device-resident training engine behind
//! `urbangs_engine::train::engine::TrainingEngine`: the model, its Adam
//! moments and statistics stay on the device, and the objective
//! ([`loss`]), the optimiser and density control run in WGSL, with every
//! host↔device byte counted ([`link`]).

mod densify;
pub mod device;
mod kernels;
pub mod link;
pub mod loss;
mod model;
mod optim;
mod pooled;
pub mod raster;
pub mod resident;
pub mod select;

pub use device::{AdapterSummary, GpuDevice, list_adapters, test_device};
pub use raster::{WgpuContext, WgpuRasterizer};
pub use resident::DeviceEngine;
pub use select::{AnyContext, AnyRasterizer, Backend};

/// Device setup failures (render-time failures are
/// `RasterError::Backend`).
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no wgpu adapter found (on a machine without a GPU install Debian's \
         mesa-vulkan-drivers for the lavapipe software adapter; `urbangs devices` lists adapters)"
    )]
    NoAdapter,
    #[error(
        "adapter index {index} does not exist: {count} adapter(s) found (`urbangs devices` lists them)"
    )]
    AdapterIndex { index: usize, count: usize },
    #[error("could not open the device: {0}")]
    Device(String),
}
