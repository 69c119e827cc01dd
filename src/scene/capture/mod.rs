//! Loading and validating input images. Every failure names the file and
//! says what to do; nothing here panics on bad input.

pub mod folder;
pub mod gt;

use crate::raster::Raster;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// Check that `path` is a readable regular file, with a message per case.
pub fn check_input_file(path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            bail!("{}: no such file", path.display())
        }
        Err(e) => bail!("{}: cannot read: {e}", path.display()),
        Ok(m) if m.is_dir() => bail!("{}: is a directory; expected an image file (JPEG or PNG)", path.display()),
        Ok(_) => Ok(()),
    }
}

/// A JPEG whose last scan has no end-of-image marker after it was cut short.
/// Decoders tend to fill the missing rows with grey instead of failing, which
/// would be a silent wrong result.
fn jpeg_is_truncated(bytes: &[u8]) -> bool {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return false;
    }
    let last = |m: u8| bytes.windows(2).rposition(|w| w[0] == 0xFF && w[1] == m);
    match (last(0xDA), last(0xD9)) {
        (Some(sos), Some(eoi)) => eoi < sos,
        (Some(_), None) => true,
        _ => true,
    }
}

/// The most pixels an input image may have: 16384 x 8192, twice the
/// widest 360 camera's output, so that a header claiming more (a corrupt
/// file, or a decompression bomb) is refused before its pixels are decoded.
pub const MAX_PIXELS: u64 = 16384 * 8192;

/// Refuses an image whose header claims more than [`MAX_PIXELS`], naming its size and the limit.
pub fn check_pixel_count(path: &Path, w: u32, h: u32) -> Result<()> {
    let px = w as u64 * h as u64;
    if px > MAX_PIXELS {
        bail!(
            "{}: image is {w}x{h} ({:.0} megapixels), more than the {:.0} megapixels (16384x8192) an input image may have; \
             resize it (for example to 8192x4096)",
            path.display(),
            px as f64 / 1e6,
            MAX_PIXELS as f64 / 1e6
        );
    }
    Ok(())
}

/// An image's size from its header alone.
fn header_size(path: &Path, bytes: &[u8]) -> Result<(u32, u32)> {
    image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .into_dimensions()
        .map_err(|e| anyhow::anyhow!("{}: cannot decode image: {e}; the file may be corrupt, or not a JPEG/PNG", path.display()))
}

/// Decode any JPEG or PNG (grey, RGB, RGBA, 8 or 16 bit) to RGBA8.
pub fn load_image(path: &Path) -> Result<image::RgbaImage> {
    check_input_file(path)?;
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    if bytes.is_empty() {
        bail!("{}: file is empty", path.display());
    }
    if jpeg_is_truncated(&bytes) {
        bail!("{}: JPEG is truncated (no end-of-image marker); re-copy or re-export the file", path.display());
    }
    let (w, h) = header_size(path, &bytes)?;
    check_pixel_count(path, w, h)?;
    let mut reader = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?;
    // Room for the largest image allowed, at 16 bits per channel with alpha.
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(MAX_PIXELS * 8 + (64 << 20));
    reader.limits(limits);
    let img = reader.decode().map_err(|e| {
        anyhow::anyhow!("{}: cannot decode image: {e}; the file may be corrupt or truncated, or not a JPEG/PNG", path.display())
    })?;
    Ok(img.to_rgba8())
}

pub fn check_erp_size(path: &Path, w: u32, h: u32) -> Result<()> {
    if w == 0 || h == 0 || w != 2 * h {
        bail!(
            "{}: image is {w}x{h}, but an equirectangular panorama must be 2:1 (width = 2 x height); \
             check that it is an ERP panorama, or crop/resize it to 2:1",
            path.display()
        );
    }
    Ok(())
}

/// An ERP panorama as an RGBA8 raster, opaque: an image's own alpha is
/// not a mask (stitchers write it for their own reasons); masks come from
/// `masks/`, and [`apply_mask`] writes them into alpha.
pub fn load_erp(path: &Path) -> Result<Raster> {
    let mut img = load_image(path)?;
    check_erp_size(path, img.width(), img.height())?;
    img.pixels_mut().for_each(|p| p.0[3] = 255);
    Ok(Raster::from_rgba8(&img))
}

/// Apply a mask (0 = ignore) as the alpha channel of `img`. The mask must
/// match the image's size.
pub fn apply_mask(img: &mut Raster, mask_path: &Path) -> Result<()> {
    let m = load_image(mask_path)?;
    if m.dimensions() != (img.width, img.height) {
        bail!(
            "{}: mask is {}x{} but its image is {}x{}; masks must have the image's size",
            mask_path.display(),
            m.width(),
            m.height(),
            img.width,
            img.height
        );
    }
    for (w, p) in img.words.iter_mut().zip(m.pixels()) {
        // A mask may be grey or RGB; any non-zero value keeps the pixel.
        let keep = p.0[0] != 0 || p.0[1] != 0 || p.0[2] != 0;
        *w = (*w & 0x00FF_FFFF) | if keep { 0xFF00_0000 } else { 0 };
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncation_is_detected_only_when_the_eoi_is_missing() {
        let good = [0xFF, 0xD8, 0xFF, 0xDA, 1, 2, 3, 0xFF, 0xD9];
        assert!(!jpeg_is_truncated(&good));
        assert!(jpeg_is_truncated(&good[..7]));
        // An embedded thumbnail's EOI before the main scan does not count.
        let thumb = [0xFF, 0xD8, 0xFF, 0xD9, 0xFF, 0xDA, 1, 2];
        assert!(jpeg_is_truncated(&thumb));
        assert!(!jpeg_is_truncated(b"\x89PNG...."));
    }
}

/// A capture folder: `images/` (ERP panoramas, one size), optional `masks/`
/// (same stems, PNG, 0 = ignore), `pairs.txt` and `gt.json`.
#[derive(Clone, Debug)]
pub struct Capture {
    pub root: std::path::PathBuf,
    pub names: Vec<String>,
    pub images: Vec<std::path::PathBuf>,
    pub masks: Vec<Option<std::path::PathBuf>>,
    /// Images left out as byte-for-byte copies of another: (copy, kept).
    pub duplicates: Duplicates,
    /// Entries of `images/` and `masks/` not taken, with the reason (each also logged).
    pub skipped: Vec<folder::Skipped>,
    /// What the capture's panoramas and masks are, by name and content, as
    /// one line of text: outputs record it, so that a folder of another
    /// capture's outputs is never taken for this one's.
    pub identity: String,
}

/// Each image's name, size and content hash, and its mask's.
fn identity(names: &[String], contents: &[(u64, u64)], masks: &[Option<std::path::PathBuf>]) -> Result<String> {
    let mut parts = Vec::with_capacity(names.len());
    for ((name, (len, hash)), mask) in names.iter().zip(contents).zip(masks) {
        let mask = match mask {
            Some(m) => {
                let b = std::fs::read(m).with_context(|| format!("{}: cannot read", m.display()))?;
                format!(" mask {} {:016x}", b.len(), content_hash(&b))
            }
            None => String::new(),
        };
        parts.push(format!("{name} {len} {hash:016x}{mask}"));
    }
    Ok(parts.join(", "))
}

/// The entries that were not taken, for an error that found no image.
fn skipped_summary(skipped: &[folder::Skipped]) -> String {
    match skipped {
        [] => String::new(),
        [e, ..] => format!(" ({} entries not taken; {}: {})", skipped.len(), e.path.display(), e.why),
    }
}

/// (copy, kept) file names.
type Duplicates = Vec<(String, String)>;

/// Each kept image's byte length and content hash.
type Contents = Vec<(u64, u64)>;

fn content_hash(bytes: &[u8]) -> u64 {
    crate::digest::fnv1a(bytes)
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Leaves out byte-for-byte copies (a panorama exported twice would be a
/// zero-baseline pair that poisons the mapper), keeping the first by
/// name, with a warning; refuses two images of one stem (a.jpg, a.png),
/// whose masks and outputs would collide.
fn drop_duplicates(images: Vec<std::path::PathBuf>) -> Result<(Vec<std::path::PathBuf>, Contents, Duplicates)> {
    use std::collections::HashMap;
    let mut stems: HashMap<String, &Path> = HashMap::new();
    for p in &images {
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        if let Some(other) = stems.insert(stem.clone(), p) {
            bail!(
                "{} and {}: two images named {stem:?}; masks and outputs are named by stem, so rename or remove one",
                other.display(),
                p.display()
            );
        }
    }
    let mut seen: HashMap<(u64, u64), usize> = HashMap::new();
    let (mut kept, mut contents, mut duplicates) = (Vec::new(), Vec::new(), Vec::new());
    for p in images {
        let bytes = std::fs::read(&p).with_context(|| format!("{}: cannot read", p.display()))?;
        let key = (bytes.len() as u64, content_hash(&bytes));
        match seen.get(&key) {
            // A hash match is confirmed byte for byte before anything is left out.
            Some(&k) if std::fs::read(&kept[k]).ok().as_deref() == Some(&bytes[..]) => {
                let first: &std::path::PathBuf = &kept[k];
                log::warn!("{}: a byte-for-byte copy of {}; left out", p.display(), first.display());
                duplicates.push((file_name(&p), file_name(first)));
            }
            _ => {
                seen.insert(key, kept.len());
                kept.push(p);
                contents.push(key);
            }
        }
    }
    Ok((kept, contents, duplicates))
}

/// Every image's header (not its pixels): each must be a 2:1 panorama of
/// the first one's size, so that a bad file fails the run at once, not an
/// hour into it.
fn check_sizes(images: &[std::path::PathBuf]) -> Result<()> {
    let mut first: Option<(u32, u32, &Path)> = None;
    for p in images {
        let (w, h) = image::ImageReader::open(p)
            .and_then(|r| r.with_guessed_format())
            .map_err(|e| anyhow::anyhow!("{}: cannot read: {e}", p.display()))?
            .into_dimensions()
            .map_err(|e| anyhow::anyhow!("{}: cannot decode image: {e}; the file may be corrupt, or not a JPEG/PNG", p.display()))?;
        check_pixel_count(p, w, h)?;
        check_erp_size(p, w, h)?;
        match first {
            None => first = Some((w, h, p)),
            Some((w0, h0, p0)) if (w0, h0) != (w, h) => bail!(
                "{}: image is {w}x{h}, but {} is {w0}x{h0}; a capture's panoramas must all have one size (resize them to one)",
                p.display(),
                p0.display()
            ),
            _ => {}
        }
    }
    Ok(())
}

impl Capture {
    pub fn open(root: &Path) -> Result<Self> {
        if !root.is_dir() {
            bail!("{}: not a capture folder (expected a directory with images/)", root.display());
        }
        let dir = root.join("images");
        if !dir.is_dir() {
            bail!("{}: no images/ folder; a capture holds its panoramas in images/", root.display());
        }
        let (images, mut skipped) = folder::images(&dir)?;
        if images.is_empty() {
            bail!("{}: no JPEG or PNG panoramas{}", dir.display(), skipped_summary(&skipped));
        }
        let (images, contents, duplicates) = drop_duplicates(images)?;
        check_sizes(&images)?;
        let names: Vec<String> = images.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
        let (masks, not_masks) = folder::masks(root, &images)?;
        skipped.extend(not_masks);
        for e in &skipped {
            log::warn!("{}: {}; not used", e.path.display(), e.why);
        }
        let identity = identity(&names, &contents, &masks)?;
        Ok(Self { root: root.to_path_buf(), names, images, masks, duplicates, skipped, identity })
    }

    /// Decodes every image whole, with its mask, and reads `gt.json` when
    /// there is one: what `open` (headers only) cannot see, such as a file
    /// cut short, is found before any work rather than when its turn comes.
    pub fn verify(&self, mut progress: impl FnMut(usize)) -> Result<()> {
        for i in 0..self.images.len() {
            self.load(i)?;
            progress(i + 1);
        }
        let gt = self.root.join("gt.json");
        if gt.is_file() {
            gt::GroundTruth::load(&gt)?;
        }
        Ok(())
    }

    /// The names of the images left out as copies.
    pub fn left_out(&self) -> Vec<String> {
        self.duplicates.iter().map(|(copy, _)| copy.clone()).collect()
    }

    /// The panoramas' size (each has the first one's: `open` checked).
    pub fn size(&self) -> Result<(u32, u32)> {
        let (r, _) = self.load(0)?;
        Ok((r.width, r.height))
    }

    /// Image `i` as RGBA8 with its mask in alpha; `true` when it has a mask.
    pub fn load(&self, i: usize) -> Result<(Raster, bool)> {
        let mut r = load_erp(&self.images[i])?;
        let masked = match &self.masks[i] {
            Some(m) => {
                apply_mask(&mut r, m)?;
                true
            }
            None => false,
        };
        Ok((r, masked))
    }
}
