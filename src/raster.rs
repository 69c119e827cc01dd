//! `Raster`: an image laid out exactly as the kernels see it, so upload and
//! readback are a byte copy.
//!
//! * `Rgba8`: one `u32` per pixel, `r | g << 8 | b << 16 | a << 24`.
//! * `F32 { channels }`: `channels` consecutive `f32` words per pixel.
//!
//! Row-major, no padding. Kernels read every format through `fetch`, which
//! yields `[f32; 4]` (RGBA8 scaled to [0, 1]; missing float channels are 0),
//! and write through `store`, which rounds RGBA8 to nearest. The WGSL twin is
//! `wgsl/common/pixel.wgsl`.

use std::fmt;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    Rgba8,
    F32 { channels: u32 },
}

impl PixelFormat {
    /// `u32` words per pixel.
    pub fn words_per_pixel(self) -> u32 {
        match self {
            PixelFormat::Rgba8 => 1,
            PixelFormat::F32 { channels } => channels,
        }
    }

    pub fn channels(self) -> u32 {
        match self {
            PixelFormat::Rgba8 => 4,
            PixelFormat::F32 { channels } => channels,
        }
    }

    /// The `format` code the shaders switch on.
    pub fn code(self) -> u32 {
        match self {
            PixelFormat::Rgba8 => 0,
            PixelFormat::F32 { .. } => 1,
        }
    }
}

impl fmt::Display for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PixelFormat::Rgba8 => write!(f, "rgba8"),
            PixelFormat::F32 { channels } => write!(f, "f32x{channels}"),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Raster {
    pub width: u32,
    pub height: u32,
    pub format: PixelFormat,
    pub words: Vec<u32>,
}

impl Raster {
    pub fn new(width: u32, height: u32, format: PixelFormat) -> Self {
        assert!(format.words_per_pixel() >= 1 && format.words_per_pixel() <= 4, "1 to 4 channels");
        let n = width as usize * height as usize * format.words_per_pixel() as usize;
        Self { width, height, format, words: vec![0; n] }
    }

    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn byte_len(&self) -> u64 {
        self.words.len() as u64 * 4
    }

    fn word_index(&self, x: u32, y: u32) -> usize {
        (y as usize * self.width as usize + x as usize) * self.format.words_per_pixel() as usize
    }

    pub fn fetch(&self, x: u32, y: u32) -> [f32; 4] {
        let i = self.word_index(x, y);
        match self.format {
            PixelFormat::Rgba8 => unpack_rgba8(self.words[i]),
            PixelFormat::F32 { channels } => {
                let mut v = [0.0; 4];
                for (c, slot) in v.iter_mut().enumerate().take(channels as usize) {
                    *slot = f32::from_bits(self.words[i + c]);
                }
                v
            }
        }
    }

    pub fn store(&mut self, x: u32, y: u32, v: [f32; 4]) {
        let i = self.word_index(x, y);
        match self.format {
            PixelFormat::Rgba8 => self.words[i] = pack_rgba8(v),
            PixelFormat::F32 { channels } => {
                for (w, x) in self.words[i..i + channels as usize].iter_mut().zip(v) {
                    *w = x.to_bits();
                }
            }
        }
    }

    pub fn from_rgba8(img: &image::RgbaImage) -> Self {
        let (w, h) = img.dimensions();
        let words = img.pixels().map(|p| u32::from_le_bytes(p.0)).collect();
        Self { width: w, height: h, format: PixelFormat::Rgba8, words }
    }

    /// RGBA8 copy of the first four channels (floats are clamped to [0, 1]).
    pub fn to_rgba8(&self) -> image::RgbaImage {
        let mut out = image::RgbaImage::new(self.width, self.height);
        for (x, y, p) in out.enumerate_pixels_mut() {
            let v = self.fetch(x, y);
            let v = match self.format {
                PixelFormat::F32 { channels } if channels < 4 => {
                    let g = if channels == 1 { [v[0]; 3] } else { [v[0], v[1], v[2]] };
                    [g[0], g[1], g[2], 1.0]
                }
                _ => v,
            };
            p.0 = pack_rgba8(v).to_le_bytes();
        }
        out
    }

    /// The largest absolute difference over all channels, in [0, 1] units for RGBA8.
    pub fn max_abs_diff(&self, other: &Raster) -> f32 {
        assert_eq!((self.width, self.height, self.format), (other.width, other.height, other.format));
        let mut m = 0.0f32;
        for y in 0..self.height {
            for x in 0..self.width {
                let (a, b) = (self.fetch(x, y), other.fetch(x, y));
                for c in 0..4 {
                    m = m.max((a[c] - b[c]).abs());
                }
            }
        }
        m
    }
}

pub fn unpack_rgba8(w: u32) -> [f32; 4] {
    let b = w.to_le_bytes();
    [b[0] as f32 / 255.0, b[1] as f32 / 255.0, b[2] as f32 / 255.0, b[3] as f32 / 255.0]
}

/// Round to nearest, clamped; matches WGSL `pack4x8unorm`.
pub fn pack_rgba8(v: [f32; 4]) -> u32 {
    let q = |x: f32| (x.clamp(0.0, 1.0) * 255.0 + 0.5).floor() as u32;
    q(v[0]) | q(v[1]) << 8 | q(v[2]) << 16 | q(v[3]) << 24
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgba8_pack_round_trips_every_byte() {
        for b in 0..=255u32 {
            let w = b | (255 - b) << 8 | (b / 2) << 16 | 7 << 24;
            assert_eq!(pack_rgba8(unpack_rgba8(w)), w);
        }
    }

    #[test]
    fn float_store_fetch() {
        let mut r = Raster::new(3, 2, PixelFormat::F32 { channels: 3 });
        r.store(2, 1, [0.25, -1.5, 7.0, 9.0]);
        assert_eq!(r.fetch(2, 1), [0.25, -1.5, 7.0, 0.0]);
        assert_eq!(r.words.len(), 18);
    }
}
