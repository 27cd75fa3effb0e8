//! Result files, written whole or not at all ([`vantage_files::write_atomic`]): a crash never
//! leaves half a report, map or picture.

use image::ImageEncoder;
use std::path::Path;
use thiserror::Error;
pub use vantage_files::{
    escapes, inside, remove_stale_temps, write_atomic, EscapeError, WriteError,
};

#[derive(Debug, Error)]
pub enum PngError {
    #[error("encoding {width}x{height} RGB8 as PNG ({bytes} bytes given): {source}")]
    Encode {
        width: u32,
        height: u32,
        bytes: usize,
        source: image::ImageError,
    },
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// An RGB8 image as a PNG, written atomically.
pub fn write_png_rgb(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<(), PngError> {
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|source| PngError::Encode {
            width,
            height,
            bytes: rgb.len(),
            source,
        })?;
    Ok(write_atomic(path, &png)?)
}
