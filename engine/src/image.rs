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

/// `left | right` as one image: rows side by side (same height and
/// channels), for showing a render next to its reference.
pub fn side_by_side(left: &ImageF32, right: &ImageF32) -> ImageF32 {
    assert_eq!(
        (left.height, left.channels),
        (right.height, right.channels),
        "side_by_side needs images of the same height and channels"
    );
    let (lw, rw) = (left.width * left.channels, right.width * right.channels);
    let mut data = Vec::with_capacity(left.data.len() + right.data.len());
    for y in 0..left.height {
        data.extend_from_slice(&left.data[y * lw..(y + 1) * lw]);
        data.extend_from_slice(&right.data[y * rw..(y + 1) * rw]);
    }
    ImageF32::from_vec(left.width + right.width, left.height, left.channels, data)
}

/// `[0, 1]` float to 8 bits, clamping out-of-range values: the one
/// quantisation for PNG pixels, point colours and mesh colours alike.
#[inline]
pub fn quantise(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn side_by_side_interleaves_rows() {
        let a = ImageF32::from_vec(1, 2, 1, vec![1.0, 2.0]);
        let b = ImageF32::from_vec(2, 2, 1, vec![3.0, 4.0, 5.0, 6.0]);
        let c = side_by_side(&a, &b);
        assert_eq!((c.width, c.height), (3, 2));
        assert_eq!(c.data, [1.0, 3.0, 4.0, 2.0, 5.0, 6.0]);
    }

    #[test]
    fn quantise_clamps_and_rounds() {
        assert_eq!(
            [-1.0, 0.0, 0.5, 1.0, 2.0, f32::NAN].map(quantise),
            [0, 0, 128, 255, 255, 0]
        );
    }
}
