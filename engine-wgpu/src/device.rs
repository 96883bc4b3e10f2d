//! Adapter discovery and device setup: lists the adapters wgpu can see
//! (what `urbangs devices` prints), opens one by index (the runner's GPU
//! slot) with the adapter's own limits, and enables float atomics when the
//! adapter has them.

use std::sync::Arc;

use crate::GpuError;

/// One adapter as listed by [`list_adapters`].
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    /// Index to pass to [`GpuDevice::open`].
    pub index: usize,
    pub name: String,
    pub backend: String,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` or `Other`.
    pub device_type: String,
    pub driver: String,
    /// True for real GPUs (discrete, integrated, virtual); false for
    /// software rasterisers such as lavapipe.
    pub is_gpu: bool,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub float32_atomics: bool,
}

fn instance() -> wgpu::Instance {
    // Honours WGPU_BACKEND etc.; no display connection is needed for compute.
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

fn adapters(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    // Compute needs a full (non-downlevel) adapter: leave out GL ones.
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .into_iter()
        .filter(|a| a.get_downlevel_capabilities().is_webgpu_compliant())
        .collect()
}

fn summary(index: usize, a: &wgpu::Adapter) -> AdapterSummary {
    let info = a.get_info();
    let limits = a.limits();
    AdapterSummary {
        index,
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info)
            .trim()
            .to_string(),
        is_gpu: matches!(
            info.device_type,
            wgpu::DeviceType::DiscreteGpu
                | wgpu::DeviceType::IntegratedGpu
                | wgpu::DeviceType::VirtualGpu
        ),
        max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
        max_buffer_size: limits.max_buffer_size,
        float32_atomics: a.features().contains(wgpu::Features::SHADER_FLOAT32_ATOMIC),
    }
}

/// Every compute-capable adapter, in the order [`GpuDevice::open`] indexes them.
pub fn list_adapters() -> Vec<AdapterSummary> {
    adapters(&instance())
        .iter()
        .enumerate()
        .map(|(i, a)| summary(i, a))
        .collect()
}

/// An opened device and what the kernels need to know about it.
#[derive(Clone)]
pub struct GpuDevice {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: Arc<AdapterSummary>,
    pub limits: wgpu::Limits,
    /// `atomic<f32>` with `atomicAdd` is available (else compare-exchange).
    pub float32_atomics: bool,
}

impl std::fmt::Debug for GpuDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuDevice")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

impl GpuDevice {
    /// Opens adapter `index` of [`list_adapters`]; `None` picks the first
    /// real GPU, else the first adapter (a software one).
    pub fn open(index: Option<usize>) -> Result<GpuDevice, GpuError> {
        let instance = instance();
        let list = adapters(&instance);
        if list.is_empty() {
            return Err(GpuError::NoAdapter);
        }
        let i = match index {
            Some(i) if i < list.len() => i,
            Some(i) => {
                return Err(GpuError::AdapterIndex {
                    index: i,
                    count: list.len(),
                });
            }
            None => (0..list.len())
                .find(|&i| summary(i, &list[i]).is_gpu)
                .unwrap_or(0),
        };
        let adapter = &list[i];
        let info = summary(i, adapter);
        let mut features = wgpu::Features::empty();
        if info.float32_atomics {
            features |= wgpu::Features::SHADER_FLOAT32_ATOMIC;
        }
        // The adapter's own limits: large storage bindings and buffers are
        // what lets big scenes fit (the defaults cap bindings at 128 MiB).
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("urbangs"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device(format!("{}: {e}", info.name)))?;
        Ok(GpuDevice {
            device,
            queue,
            float32_atomics: info.float32_atomics,
            info: Arc::new(info),
            limits,
        })
    }

    /// Largest buffer the kernels may bind as one storage array (bytes).
    pub fn max_binding(&self) -> u64 {
        self.limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size)
    }
}

/// Opens the default device for tests: `None` (with a loud message) when
/// there is no adapter, unless `URBANGS_REQUIRE_ADAPTER=1`, where it panics.
pub fn test_device() -> Option<GpuDevice> {
    match GpuDevice::open(None) {
        Ok(d) => Some(d),
        Err(e) => {
            if std::env::var("URBANGS_REQUIRE_ADAPTER").is_ok_and(|v| v == "1") {
                panic!(
                    "URBANGS_REQUIRE_ADAPTER=1 but no wgpu adapter opened: {e} \
                     (install mesa-vulkan-drivers for the lavapipe software adapter)"
                );
            }
            eprintln!(
                "\n*** SKIPPED: no wgpu adapter ({e}); install mesa-vulkan-drivers \
                 (lavapipe) or set URBANGS_REQUIRE_ADAPTER=1 to make this a failure ***\n"
            );
            None
        }
    }
}
