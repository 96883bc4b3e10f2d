//! 8-bit PNG files of in-memory float images (renders, previews, the
//! synthetic city's photos), each value through the one quantisation,
//! `urbangs_engine::image::quantise`.

use std::path::{Path, PathBuf};

use urbangs_engine::image::ImageF32;

#[derive(Debug, thiserror::Error)]
pub enum PngError {
    #[error("cannot write a {channels}-channel image as PNG ({})", path.display())]
    Channels { channels: usize, path: PathBuf },
    #[error("writing {}: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
}

/// Writes a 1-channel (grey) or 3-channel (RGB) image with values in
/// `[0, 1]` as an 8-bit PNG.
pub fn save_png(img: &ImageF32, path: &Path) -> Result<(), PngError> {
    let (w, h) = (img.width as u32, img.height as u32);
    let res = match img.channels {
        1 => image::GrayImage::from_raw(w, h, img.to_u8())
            .expect("buffer size")
            .save(path),
        3 => image::RgbImage::from_raw(w, h, img.to_u8())
            .expect("buffer size")
            .save(path),
        channels => {
            return Err(PngError::Channels {
                channels,
                path: path.to_owned(),
            });
        }
    };
    res.map_err(|source| PngError::Write {
        path: path.to_owned(),
        source,
    })
}
