//! Upload and readback, and the read-only textures of `Access::Texture`.
//! Storage buffers larger than the adapter's binding limit are refused at
//! bind time (`GpuContext::dispatch_bound`), with the kernel named.

use super::{error::GpuError, GpuContext};
use wgpu::util::DeviceExt;

/// A storage buffer and its logical length in bytes. Cloning shares the
/// buffer (wgpu buffers are reference-counted handles).
#[derive(Clone)]
pub struct GpuBuffer {
    pub buffer: wgpu::Buffer,
    pub size: u64,
}

impl std::ops::Deref for GpuBuffer {
    type Target = wgpu::Buffer;
    fn deref(&self) -> &wgpu::Buffer {
        &self.buffer
    }
}

const STORAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

/// A buffer of `size` bytes (rounded up to 4, at least 4), or the
/// device's refusal (out of memory, a limit) as an error that names it:
/// a failed creation would otherwise surface as a panic at first use.
fn create(ctx: &GpuContext, label: &str, size: u64, usage: wgpu::BufferUsages) -> Result<wgpu::Buffer, GpuError> {
    ctx.check_buffer_size(label, size)?;
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(4).next_multiple_of(4),
        usage,
        mapped_at_creation: false,
    });
    match pollster::block_on(scope.pop()) {
        Some(e) => Err(GpuError::Wgpu { what: format!("buffer {label}"), message: format!("{size} bytes: {e}") }),
        None => Ok(buffer),
    }
}

/// A storage buffer holding `data`. Zero-length data gets a 4-byte buffer,
/// since wgpu refuses empty bindings.
pub fn upload_storage(ctx: &GpuContext, label: &str, data: &[u8]) -> Result<GpuBuffer, GpuError> {
    let buffer = create(ctx, label, data.len() as u64, STORAGE)?;
    let aligned = data.len() / 4 * 4;
    ctx.queue.write_buffer(&buffer, 0, &data[..aligned]);
    if aligned < data.len() {
        let mut tail = data[aligned..].to_vec();
        tail.resize(4, 0);
        ctx.queue.write_buffer(&buffer, aligned as u64, &tail);
    }
    Ok(GpuBuffer { buffer, size: data.len() as u64 })
}

/// A storage buffer holding `data` as an array of `T`; an empty slice gets
/// one zeroed element, because a binding must hold at least one element of
/// the shader's type (the kernel's own count keeps it from being read).
pub fn upload_array<T: bytemuck::Pod>(ctx: &GpuContext, label: &str, data: &[T]) -> Result<GpuBuffer, GpuError> {
    if data.is_empty() {
        let mut b = upload_storage(ctx, label, bytemuck::bytes_of(&T::zeroed()))?;
        b.size = 0;
        return Ok(b);
    }
    upload_storage(ctx, label, bytemuck::cast_slice(data))
}

pub fn upload_words(ctx: &GpuContext, label: &str, words: &[u32]) -> Result<GpuBuffer, GpuError> {
    upload_storage(ctx, label, bytemuck::cast_slice(words))
}

/// A uniform block of `size` bytes (rounded up to 16) starting with `data`,
/// zero after it: a WGSL uniform array has a fixed length, and its binding
/// must cover all of it.
pub fn upload_uniform(ctx: &GpuContext, label: &str, data: &[u8], size: u64) -> Result<GpuBuffer, GpuError> {
    let size = size.max(data.len() as u64).max(16).next_multiple_of(16);
    if size > ctx.limits.max_uniform_buffer_binding_size {
        return Err(GpuError::Wgpu {
            what: format!("uniform block {label}"),
            message: format!("{size} bytes exceeds this adapter's uniform binding size of {}", ctx.limits.max_uniform_buffer_binding_size),
        });
    }
    let mut bytes = data.to_vec();
    bytes.resize(size as usize, 0);
    let buffer = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: &bytes,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
    });
    Ok(GpuBuffer { buffer, size })
}

/// `data` as uniform blocks of `per_block` items of `item` elements each
/// (every block sized for a full one, the last zero-padded), with the item
/// count of each: the tables a kernel walks block by block, one dispatch per
/// block (`Access::Uniform`).
pub fn upload_uniform_blocks<T: bytemuck::Pod>(
    ctx: &GpuContext,
    label: &str,
    data: &[T],
    item: usize,
    per_block: usize,
) -> Result<Vec<(GpuBuffer, u32)>, GpuError> {
    let block_bytes = (per_block * item * std::mem::size_of::<T>()) as u64;
    data.chunks(per_block * item)
        .map(|c| Ok((upload_uniform(ctx, label, bytemuck::cast_slice(c), block_bytes)?, (c.len() / item) as u32)))
        .collect()
}

/// A zeroed storage buffer of `size` bytes (rounded up to 4).
pub fn storage_zeroed(ctx: &GpuContext, label: &str, size: u64) -> Result<GpuBuffer, GpuError> {
    Ok(GpuBuffer { buffer: create(ctx, label, size, STORAGE)?, size })
}

/// Copy `size` bytes of `src` back to the host (waits for the queue).
pub fn readback(ctx: &GpuContext, src: &wgpu::Buffer, size: u64) -> Result<Vec<u8>, GpuError> {
    readback_at(ctx, src, 0, size)
}

/// Copy `size` bytes of `src` from byte `offset` (a multiple of 4) back to the host.
pub fn readback_at(ctx: &GpuContext, src: &wgpu::Buffer, offset: u64, size: u64) -> Result<Vec<u8>, GpuError> {
    if size == 0 {
        return Ok(Vec::new());
    }
    let padded = size.next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT);
    let staging = staging_buffer(ctx, padded);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_buffer(src, offset, &staging, 0, padded);
    let mut bytes = read_staging(ctx, enc, &staging)?;
    bytes.truncate(size as usize);
    Ok(bytes)
}

/// Every buffer of `bufs`, whole, back to the host in one submission and
/// one wait: a batch's outputs cost one round trip, not one each.
pub fn readback_many(ctx: &GpuContext, bufs: &[&GpuBuffer]) -> Result<Vec<Vec<u8>>, GpuError> {
    let padded: Vec<u64> = bufs.iter().map(|b| b.size.next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT)).collect();
    let total: u64 = padded.iter().sum();
    if total == 0 {
        return Ok(bufs.iter().map(|_| vec![]).collect());
    }
    let staging = staging_buffer(ctx, total);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let mut at = 0;
    for (b, &n) in bufs.iter().zip(&padded) {
        if n > 0 {
            enc.copy_buffer_to_buffer(b, 0, &staging, at, n);
        }
        at += n;
    }
    let bytes = read_staging(ctx, enc, &staging)?;
    let mut at = 0;
    Ok(bufs
        .iter()
        .zip(&padded)
        .map(|(b, &n)| {
            let part = bytes[at as usize..(at + b.size) as usize].to_vec();
            at += n;
            part
        })
        .collect())
}

fn staging_buffer(ctx: &GpuContext, size: u64) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Submit `enc` (which fills `staging`), wait, and copy `staging` out.
fn read_staging(ctx: &GpuContext, enc: wgpu::CommandEncoder, staging: &wgpu::Buffer) -> Result<Vec<u8>, GpuError> {
    crate::timing::count("gpu.submits", 1);
    crate::timing::count("gpu.readbacks", 1);
    ctx.queue.submit([enc.finish()]);
    let slice = staging.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait()?;
    rx.recv().map_err(|e| GpuError::Readback(e.to_string()))?.map_err(|e| GpuError::Readback(e.to_string()))?;
    let bytes = slice.get_mapped_range().map_err(|e| GpuError::Readback(e.to_string()))?.to_vec();
    staging.unmap();
    Ok(bytes)
}

pub fn readback_words(ctx: &GpuContext, buf: &GpuBuffer) -> Result<Vec<u32>, GpuError> {
    readback_array(ctx, buf)
}

/// The whole logical length of `buf` as an array of `T`.
pub fn readback_array<T: bytemuck::Pod>(ctx: &GpuContext, buf: &GpuBuffer) -> Result<Vec<T>, GpuError> {
    Ok(bytemuck::pod_collect_to_vec(&readback(ctx, buf, buf.size)?))
}

/// A read-only 2D array texture of `Rgba32Uint` texels, bound as
/// `Access::Texture`.
#[derive(Clone)]
pub struct GpuTexture {
    pub texture: wgpu::Texture,
    pub view: wgpu::TextureView,
}

impl GpuTexture {
    /// The texture with its whole-array view, as kernels bind it.
    fn new(texture: wgpu::Texture) -> Self {
        let view = texture
            .create_view(&wgpu::TextureViewDescriptor { dimension: Some(wgpu::TextureViewDimension::D2Array), ..Default::default() });
        Self { texture, view }
    }
}

/// An `Rgba32Uint` texture that kernels read and copies fill.
fn rgba32uint_texture(ctx: &GpuContext, label: &str, size: wgpu::Extent3d) -> wgpu::Texture {
    ctx.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Uint,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    })
}

/// Bytes per texel of a `GpuTexture`.
const TEXEL_BYTES: u32 = 16;

/// Texels per row a buffer must hold for `texture_from_buffer`: wgpu copies
/// rows at a pitch that is a multiple of 256 bytes.
pub fn texture_row_pitch(width: u32) -> u32 {
    width.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT / TEXEL_BYTES)
}

/// `layers` images of `width` x `height` `vec4<u32>` texels from `src`,
/// whose rows are `texture_row_pitch(width)` texels apart, layer after layer.
pub fn texture_from_buffer(
    ctx: &GpuContext,
    label: &str,
    src: &wgpu::Buffer,
    width: u32,
    height: u32,
    layers: u32,
) -> Result<GpuTexture, GpuError> {
    let (max_side, max_layers) = (ctx.limits.max_texture_dimension_2d, ctx.limits.max_texture_array_layers);
    if width == 0 || height == 0 || layers == 0 || width > max_side || height > max_side || layers > max_layers {
        return Err(GpuError::Wgpu {
            what: format!("texture {label}"),
            message: format!(
                "{layers} images of {width}x{height}: this adapter takes 1 to {max_side} texels a side and 1 to {max_layers} images; use smaller or fewer images"
            ),
        });
    }
    let size = wgpu::Extent3d { width, height, depth_or_array_layers: layers };
    let texture = rgba32uint_texture(ctx, label, size);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    enc.copy_buffer_to_texture(
        wgpu::TexelCopyBufferInfo {
            buffer: src,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(texture_row_pitch(width) * TEXEL_BYTES),
                rows_per_image: Some(height),
            },
        },
        texture.as_image_copy(),
        size,
    );
    ctx.submit_checked(label, enc)?;
    Ok(GpuTexture::new(texture))
}

/// Texels per row of `upload_texels`' textures (`TEXEL_ROW` in the kernels
/// that read them, e.g. `wgsl/common/bvh.wgsl`).
pub const TEXEL_ROW: u32 = 4096;

/// `words`, four to a texel, as a one-layer texture of `TEXEL_ROW`-wide
/// rows (texel `i` at column `i % TEXEL_ROW`, row `i / TEXEL_ROW`): tables
/// that lanes read at scattered places, as `Access::Texture`. An empty
/// table gets one zero texel, since a texture cannot be empty.
pub fn upload_texels(ctx: &GpuContext, label: &str, words: &[u32]) -> Result<GpuTexture, GpuError> {
    if !words.len().is_multiple_of(4) {
        return Err(GpuError::Wgpu {
            what: format!("texture {label}"),
            message: format!("{} words are not whole texels of four", words.len()),
        });
    }
    let n = (words.len() / 4).max(1) as u64;
    let width = n.min(TEXEL_ROW as u64) as u32;
    let height = u32::try_from(n.div_ceil(TEXEL_ROW as u64)).unwrap_or(u32::MAX);
    let max_side = ctx.limits.max_texture_dimension_2d;
    if height > max_side || width > max_side {
        return Err(GpuError::Wgpu {
            what: format!("texture {label}"),
            message: format!("{n} texels in rows of {width}: {height} rows; this adapter's textures take {max_side} texels a side"),
        });
    }
    let mut data = words.to_vec();
    data.resize(width as usize * height as usize * 4, 0);
    let size = wgpu::Extent3d { width, height, depth_or_array_layers: 1 };
    let texture = rgba32uint_texture(ctx, label, size);
    ctx.queue.write_texture(
        texture.as_image_copy(),
        bytemuck::cast_slice(&data),
        wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(width * TEXEL_BYTES), rows_per_image: Some(height) },
        size,
    );
    Ok(GpuTexture::new(texture))
}
