//! The library API in a few lines: load a checkpoint, estimate a disparity map,
//! save it.
//!
//!     cargo run --release --example disparity -- WEIGHTS LEFT.png RIGHT.png OUT.npy [ITERS]
//!
//! WEIGHTS is a released `.pth`, a `.safetensors`, or a folder made by `mcstereo convert`.

use anyhow::{bail, Context, Result};
use mcstereo::candle::Device;
use mcstereo::io::{load_image, write_npy_map, FloatMap, MapKind};
use mcstereo::MCStereo;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [weights, left, right, out, rest @ ..] = args.as_slice() else {
        bail!("usage: disparity WEIGHTS LEFT RIGHT OUT.npy [ITERS]");
    };
    let iters = match rest.first() {
        Some(n) => n.parse().context("ITERS must be a whole number")?,
        None => 32,
    };
    let device = Device::Cpu;
    let model = MCStereo::from_pretrained(weights, &device)?;
    let (left, right) = (load_image(left)?, load_image(right)?);
    // (1, H, W): positive disparity of the left image, in pixels, at the input size.
    let disparity =
        model.disparity(&left.to_tensor(&device)?, &right.to_tensor(&device)?, iters)?;
    let map = FloatMap::from_tensor(MapKind::Disparity, &disparity)?;
    write_npy_map(out, &map)?;
    let (lo, hi) = map.finite_range().unwrap_or((0.0, 0.0));
    println!(
        "{} disparity, {lo:.2}..{hi:.2} px, written to {out}",
        map.size
    );
    Ok(())
}
