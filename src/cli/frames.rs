//! `mcstereo bench --frames N`: one model on N consecutive pairs of one size,
//! as a camera feeds it; the first frame (which transforms the filters it
//! uses and grows the heap) apart from the steady state.

use std::time::Instant;

use super::stdout::outln;
use anyhow::Result;
use mcstereo::candle::{Device, Tensor};
use mcstereo::MCStereo;

/// The size and iterations every frame of a run has.
pub struct Frames {
    pub height: usize,
    pub width: usize,
    pub iters: usize,
    pub count: usize,
}

/// A random pair of images of one size on `device`, the right one brighter.
pub fn random_pair(height: usize, width: usize, device: &Device) -> Result<(Tensor, Tensor)> {
    let image = |offset: f64| -> Result<Tensor> {
        let t = Tensor::rand(0f32, 255f32, (1, 3, height, width), device)?;
        Ok((t + offset)?.clamp(0f32, 255f32)?)
    };
    Ok((image(0.0)?, image(3.0)?))
}

/// Seconds of each frame, in order. Each frame gets a pair of its own, made
/// before its clock starts, so no frame reuses the previous one's inputs.
pub fn time_frames(model: &MCStereo, frames: &Frames, device: &Device) -> Result<Vec<f64>> {
    let mut times = Vec::with_capacity(frames.count);
    for _ in 0..frames.count {
        let (left, right) = random_pair(frames.height, frames.width, device)?;
        let start = Instant::now();
        model.disparity(&left, &right, frames.iters)?;
        // A GPU runs ahead of the host: a time counts only the finished work.
        device.synchronize()?;
        times.push(start.elapsed().as_secs_f64());
    }
    Ok(times)
}

/// The first frame, and the median and 99th percentile of the rest.
#[derive(Debug, PartialEq)]
pub struct FrameSummary {
    pub first: f64,
    pub median: f64,
    pub p99: f64,
}

impl FrameSummary {
    /// `times` holds at least two frames (`--frames` refuses fewer).
    pub fn of(times: &[f64]) -> Self {
        let mut rest = times[1..].to_vec();
        rest.sort_by(f64::total_cmp);
        // Nearest rank: the smallest time that at least 99 % of frames do not exceed.
        let p99_rank = (rest.len() * 99).div_ceil(100);
        Self {
            first: times[0],
            median: rest[rest.len() / 2],
            p99: rest[p99_rank - 1],
        }
    }
}

pub fn report(frames: &Frames, model: &MCStereo, summary: &FrameSummary, json: bool) -> Result<()> {
    let FrameSummary { first, median, p99 } = summary;
    let (threads, isa) = (model.threads(), model.isa().name());
    if json {
        let line = serde_json::json!({
            "height": frames.height, "width": frames.width, "iters": frames.iters,
            "frames": frames.count, "threads": threads, "isa": isa,
            "precision": model.config().feature_precision,
            "first_s": first, "median_s": median, "p99_s": p99,
        });
        return Ok(outln!("{line}")?);
    }
    outln!(
        "{}x{}, {} iterations, {threads} threads, {} frames, {isa} kernels",
        frames.height,
        frames.width,
        frames.iters,
        frames.count
    )?;
    outln!(
        "first {first:.3} s; the other {}: median {median:.3} s, p99 {p99:.3} s",
        frames.count - 1
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_keeps_the_first_frame_out_of_the_rest() {
        let s = FrameSummary::of(&[9.0, 1.0, 3.0, 2.0]);
        assert_eq!(
            s,
            FrameSummary {
                first: 9.0,
                median: 2.0,
                p99: 3.0
            }
        );
    }

    #[test]
    fn p99_of_a_hundred_frames_is_the_99th_smallest() {
        // Frames after the first take 1..=100 s, shuffled by a stride coprime to 100.
        let times: Vec<f64> = std::iter::once(0.5)
            .chain((0..100).map(|i| ((i * 37) % 100 + 1) as f64))
            .collect();
        let s = FrameSummary::of(&times);
        assert_eq!((s.first, s.median, s.p99), (0.5, 51.0, 99.0));
    }
}
