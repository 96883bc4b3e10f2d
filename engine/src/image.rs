//! In-memory float images shared by the rasteriser, the losses and the
//! metrics: row-major, channel-interleaved (`HWC`) `f32`.

/// A `height × width × channels` image of `f32`, row-major, channels
/// interleaved. RGB images hold linear values in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageF32 {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

impl ImageF32 {
    pub fn zeros(width: usize, height: usize, channels: usize) -> ImageF32 {
        ImageF32 {
            width,
            height,
            channels,
            data: vec![0.0; width * height * channels],
        }
    }

    /// Wraps a buffer; panics when its length does not match the shape,
    /// which is a programming error, not bad user input.
    pub fn from_vec(width: usize, height: usize, channels: usize, data: Vec<f32>) -> ImageF32 {
        assert_eq!(
            data.len(),
            width * height * channels,
            "image buffer does not match {width}x{height}x{channels}"
        );
        ImageF32 {
            width,
            height,
            channels,
            data,
        }
    }

    pub fn pixel_count(&self) -> usize {
        self.width * self.height
    }

    #[inline]
    pub fn index(&self, x: usize, y: usize) -> usize {
        (y * self.width + x) * self.channels
    }

    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> &[f32] {
        let i = self.index(x, y);
        &self.data[i..i + self.channels]
    }

    #[inline]
    pub fn pixel_mut(&mut self, x: usize, y: usize) -> &mut [f32] {
        let i = self.index(x, y);
        let c = self.channels;
        &mut self.data[i..i + c]
    }

    /// Every value [`quantise`]d, in the same layout.
    pub fn to_u8(&self) -> Vec<u8> {
        self.data.iter().map(|&v| quantise(v)).collect()
    }
}

/// `[0, 1]` float to 8 bits, clamping out-of-range values: the one
/// quantisation for PNG pixels, point colours and mesh colours alike.
#[inline]
pub fn quantise(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}
