//! Host↔device traffic of the device-resident engine, through one place
//! that counts it: buffer writes ([`Link::write`]), uniforms that are only
//! written when their contents change ([`Uniform`]), and read-backs through
//! one staging buffer kept between calls ([`Link::read`]), so a steady-state
//! step creates no buffers and its traffic is a measured number.

use std::cell::{Cell, RefCell};

use crate::device::GpuDevice;

/// See the module documentation.
pub struct Link {
    dev: GpuDevice,
    bytes: Cell<u64>,
    staging: RefCell<Option<wgpu::Buffer>>,
}

impl Link {
    pub fn new(dev: GpuDevice) -> Link {
        Link {
            dev,
            bytes: Cell::new(0),
            staging: RefCell::new(None),
        }
    }

    pub fn device(&self) -> &GpuDevice {
        &self.dev
    }

    /// Bytes moved so far, both directions.
    pub fn bytes(&self) -> u64 {
        self.bytes.get()
    }

    /// Host → device.
    pub fn write(&self, buf: &wgpu::Buffer, offset: u64, data: &[u8]) {
        if data.is_empty() {
            return;
        }
        self.dev.queue.write_buffer(buf, offset, data);
        self.bytes.set(self.bytes.get() + data.len() as u64);
    }

    /// Submits `enc` after copying `(buffer, offset, bytes)` regions into
    /// the staging buffer, waits, and returns the regions' bytes.
    pub fn read(
        &self,
        mut enc: wgpu::CommandEncoder,
        regions: &[(&wgpu::Buffer, u64, u64)],
    ) -> Result<Vec<Vec<u8>>, String> {
        let mut offsets = Vec::with_capacity(regions.len());
        let mut total = 0u64;
        for &(_, _, bytes) in regions {
            offsets.push(total);
            total += bytes.next_multiple_of(8);
        }
        let mut staging = self.staging.borrow_mut();
        if staging.as_ref().is_none_or(|s| s.size() < total.max(8)) {
            *staging = Some(self.dev.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("staging"),
                size: total.max(8).next_power_of_two(),
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }));
        }
        let st = staging.as_ref().expect("made above");
        for (&(src, offset, bytes), &dst) in regions.iter().zip(&offsets) {
            if bytes > 0 {
                enc.copy_buffer_to_buffer(src, offset, st, dst, bytes.next_multiple_of(4));
            }
        }
        self.dev.queue.submit([enc.finish()]);
        let slice = st.slice(..total.max(8));
        slice.map_async(wgpu::MapMode::Read, |_| {});
        self.dev
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| format!("waiting for the device failed: {e}"))?;
        let out = {
            let view = slice
                .get_mapped_range()
                .map_err(|e| format!("reading results back failed: {e}"))?;
            regions
                .iter()
                .zip(&offsets)
                .map(|(&(_, _, bytes), &o)| view[o as usize..(o + bytes) as usize].to_vec())
                .collect()
        };
        st.unmap();
        self.bytes.set(self.bytes.get() + total);
        Ok(out)
    }

    /// Submits `enc` without reading anything back.
    pub fn submit(&self, enc: wgpu::CommandEncoder) {
        self.dev.queue.submit([enc.finish()]);
    }

    pub fn encoder(&self) -> wgpu::CommandEncoder {
        self.dev
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default())
    }
}

/// A uniform buffer that remembers what it holds.
pub struct Uniform {
    pub buf: wgpu::Buffer,
    last: RefCell<Vec<u8>>,
}

impl Uniform {
    /// A zeroed uniform of `bytes` (a multiple of 16).
    pub fn new(dev: &GpuDevice, bytes: u64) -> Uniform {
        Uniform {
            buf: dev.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("uniform"),
                size: bytes.max(16).next_multiple_of(16),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
            last: RefCell::new(Vec::new()),
        }
    }

    /// Writes `data` unless the buffer already holds it.
    pub fn set(&self, link: &Link, data: &[u8]) {
        let mut last = self.last.borrow_mut();
        if *last != data {
            link.write(&self.buf, 0, data);
            last.clear();
            last.extend_from_slice(data);
        }
    }
}
