//! Per-pass GPU timing from timestamp queries, with a wall-clock fallback
//! when the adapter has none. Each dispatch is its own compute pass, so a
//! pass's begin/end timestamps time exactly one kernel.

use super::{error::GpuError, GpuContext};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Timing {
    /// From timestamp queries: GPU execution only.
    Gpu,
    /// Submit-to-idle wall clock: includes driver overhead.
    Wall,
}

pub struct Profiler {
    queries: Option<(wgpu::QuerySet, wgpu::Buffer)>,
    capacity: u32,
    labels: Vec<&'static str>,
    wall_start: Option<Instant>,
}

impl Profiler {
    /// Room for `passes` timed passes per `resolve`.
    pub fn new(ctx: &GpuContext, passes: u32) -> Self {
        let queries = ctx.has_timestamps().then(|| {
            let set = ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("profiler"),
                ty: wgpu::QueryType::Timestamp,
                count: passes * 2,
            });
            let buf = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("profiler resolve"),
                size: passes as u64 * 16,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            (set, buf)
        });
        Self { queries, capacity: passes, labels: Vec::new(), wall_start: None }
    }

    pub fn timing(&self) -> Timing {
        if self.queries.is_some() {
            Timing::Gpu
        } else {
            Timing::Wall
        }
    }

    /// Timestamp writes for the next pass, if there is room and support.
    pub fn next_pass(&mut self, label: &'static str) -> Option<wgpu::ComputePassTimestampWrites<'_>> {
        if self.wall_start.is_none() {
            self.wall_start = Some(Instant::now());
        }
        let i = self.labels.len() as u32;
        let Some((set, _)) = self.queries.as_ref() else {
            self.labels.push(label);
            return None;
        };
        if i >= self.capacity {
            return None;
        }
        self.labels.push(label);
        Some(wgpu::ComputePassTimestampWrites {
            query_set: set,
            beginning_of_pass_write_index: Some(2 * i),
            end_of_pass_write_index: Some(2 * i + 1),
        })
    }

    /// Submit `enc` (after appending the query resolve), wait, and return
    /// each pass's duration. Without timestamps it returns one wall-clock
    /// entry for the whole submission, labelled by the first pass.
    pub fn submit_and_read(&mut self, ctx: &GpuContext, mut enc: wgpu::CommandEncoder) -> Result<Vec<(&'static str, Duration)>, GpuError> {
        let n = self.labels.len() as u32;
        if let Some((set, buf)) = &self.queries {
            if n > 0 {
                enc.resolve_query_set(set, 0..2 * n, buf, 0);
            }
        }
        let start = self.wall_start.take().unwrap_or_else(Instant::now);
        ctx.submit_checked("profiled submission", enc)?;
        let wall = start.elapsed();
        let labels = std::mem::take(&mut self.labels);
        match &self.queries {
            Some((_, buf)) if n > 0 => {
                let raw: Vec<u64> = bytemuck::pod_collect_to_vec(&super::buffer::readback(ctx, buf, n as u64 * 16)?);
                let period = ctx.queue.get_timestamp_period() as f64;
                Ok(labels
                    .into_iter()
                    .enumerate()
                    .map(|(i, l)| {
                        let ticks = raw[2 * i + 1].saturating_sub(raw[2 * i]);
                        (l, Duration::from_nanos((ticks as f64 * period).round() as u64))
                    })
                    .collect())
            }
            _ => Ok(vec![(labels.first().copied().unwrap_or("submission"), wall)]),
        }
    }
}

/// Milliseconds per kernel (summed over its passes), largest first: `total ms: label ms, ...`.
pub fn summary(passes: &[(&'static str, std::time::Duration)]) -> String {
    let mut by: Vec<(&str, f64)> = Vec::new();
    for (label, d) in passes {
        match by.iter_mut().find(|(l, _)| l == label) {
            Some((_, ms)) => *ms += d.as_secs_f64() * 1e3,
            None => by.push((label, d.as_secs_f64() * 1e3)),
        }
    }
    by.sort_by(|a, b| b.1.total_cmp(&a.1));
    let total: f64 = by.iter().map(|(_, ms)| ms).sum();
    let parts: Vec<String> = by.iter().map(|(l, ms)| format!("{l} {ms:.1}")).collect();
    format!("{total:.1} ms: {}", parts.join(", "))
}
