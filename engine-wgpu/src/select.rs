//! Engine selection for `engine.backend: auto|cpu|wgpu` and one rasteriser
//! type over both engines, so stages stay generic-free.
//!
//! `auto` picks wgpu when a real GPU (discrete, integrated or virtual)
//! adapter exists and the CPU engine otherwise: a software adapter
//! (lavapipe) is slower than the CPU engine at the same work
//! (`cargo bench -p urbangs-wgpu --bench raster`; docs/benchmarks.md).

use urbangs_engine::camera::Camera;
use urbangs_engine::gaussians::Gaussians;
use urbangs_engine::raster::{
    CpuContext, CpuRasterizer, GaussianGrads, OutputGrads, RasterError, Rasterizer, RenderOptions,
    RenderOutputs,
};
use urbangs_engine::train::engine::{TrainState, TrainingEngine};
use urbangs_engine::train::host::HostEngine;
use urbangs_engine::train::trainer::{TrainError, cpu_engine};

use crate::device::{GpuDevice, list_adapters};
use crate::raster::{WgpuContext, WgpuRasterizer};
use crate::resident::{DeviceEngine, VIEW_CACHE_BYTES};

/// What the user asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    Auto,
    Cpu,
    Wgpu,
}

urbangs_engine::named_enum!(Backend, "engine backend", {
    Auto => "auto",
    Cpu => "cpu",
    Wgpu => "wgpu",
});

/// Either engine behind one [`Rasterizer`].
#[derive(Debug)]
pub enum AnyRasterizer {
    Cpu(CpuRasterizer),
    Wgpu(Box<WgpuRasterizer>),
}

/// The context of whichever engine rendered.
pub enum AnyContext {
    Cpu(CpuContext),
    Wgpu(WgpuContext),
}

impl AnyRasterizer {
    /// Opens the requested engine; `device` is the adapter index (the
    /// runner's GPU slot), `None` = the first real GPU, else the first adapter.
    pub fn open(backend: Backend, device: Option<usize>) -> Result<AnyRasterizer, String> {
        let wgpu = |device| {
            GpuDevice::open(device)
                .map(|d| AnyRasterizer::Wgpu(Box::new(WgpuRasterizer::new(d))))
                .map_err(|e| format!("engine.backend=wgpu: {e}"))
        };
        match backend {
            Backend::Cpu => Ok(AnyRasterizer::Cpu(CpuRasterizer)),
            Backend::Wgpu => wgpu(device),
            Backend::Auto => {
                let gpus: Vec<usize> = list_adapters()
                    .iter()
                    .filter(|a| a.is_gpu)
                    .map(|a| a.index)
                    .collect();
                match device {
                    Some(i) if gpus.contains(&i) => wgpu(Some(i)),
                    None if !gpus.is_empty() => wgpu(Some(gpus[0])),
                    _ => Ok(AnyRasterizer::Cpu(CpuRasterizer)),
                }
            }
        }
    }

    /// The training engine of this engine, starting from `state`: the
    /// CPU engine, or the device-resident one on the wgpu device.
    pub fn training_engine(
        &self,
        state: TrainState,
    ) -> Result<Box<dyn TrainingEngine>, TrainError> {
        Ok(match self {
            AnyRasterizer::Cpu(_) => cpu_engine(state),
            AnyRasterizer::Wgpu(r) => Box::new(DeviceEngine::new(r, state, VIEW_CACHE_BYTES)?),
        })
    }

    /// The wgpu rasteriser behind a host training engine (losses, Adam and
    /// density control on the CPU, images and gradients read back every
    /// step): the path the device-resident engine replaced, kept for
    /// comparisons. The CPU engine for a CPU rasteriser.
    pub fn host_training_engine(&self, state: TrainState) -> Box<dyn TrainingEngine> {
        match self {
            AnyRasterizer::Cpu(_) => cpu_engine(state),
            AnyRasterizer::Wgpu(r) => Box::new(HostEngine::new(
                r.as_ref().clone(),
                format!("{} (host loop)", self.describe()),
                state,
            )),
        }
    }

    /// `cpu` or `wgpu (<adapter name>)`, for logs and reports.
    pub fn describe(&self) -> String {
        match self {
            AnyRasterizer::Cpu(_) => "cpu".to_string(),
            AnyRasterizer::Wgpu(r) => format!("wgpu ({})", r.device().info.name),
        }
    }
}

impl Rasterizer for AnyRasterizer {
    type Context = AnyContext;

    fn forward(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        options: &RenderOptions,
    ) -> Result<(RenderOutputs, AnyContext), RasterError> {
        match self {
            AnyRasterizer::Cpu(r) => r
                .forward(gaussians, camera, options)
                .map(|(o, c)| (o, AnyContext::Cpu(c))),
            AnyRasterizer::Wgpu(r) => r
                .forward(gaussians, camera, options)
                .map(|(o, c)| (o, AnyContext::Wgpu(c))),
        }
    }

    fn backward(
        &self,
        gaussians: &Gaussians,
        context: &AnyContext,
        grads: &OutputGrads,
    ) -> Result<GaussianGrads, RasterError> {
        match (self, context) {
            (AnyRasterizer::Cpu(r), AnyContext::Cpu(c)) => r.backward(gaussians, c, grads),
            (AnyRasterizer::Wgpu(r), AnyContext::Wgpu(c)) => r.backward(gaussians, c, grads),
            _ => Err(RasterError::Backend(
                "backward called with another engine's forward context".to_string(),
            )),
        }
    }
}
