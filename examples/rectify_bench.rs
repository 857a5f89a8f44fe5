//! The time of a rig's rectification maps and of one pair's remap, for
//! bench/rectify (which runs OpenCV's beside it):
//!
//!     cargo run --release --example rectify_bench -- RIG.yml LEFT.png RIGHT.png [THREADS] [RUNS]
//!
//! Prints the median of RUNS runs of each, in milliseconds, on THREADS threads.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use mcstereo::geometry::{Rectifier, Rig};
use mcstereo::io::load_image;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [rig, left, right, rest @ ..] = args.as_slice() else {
        bail!("usage: rectify_bench RIG.yml LEFT.png RIGHT.png [THREADS] [RUNS]");
    };
    let number = |i: usize, default: usize| -> Result<usize> {
        rest.get(i).map_or(Ok(default), |n| {
            n.parse().context("THREADS and RUNS are whole numbers")
        })
    };
    let (threads, runs) = (number(0, 2)?, number(1, 20)?);
    let rig = Rig::read(rig, None)?;
    let (left, right) = (load_image(left)?, load_image(right)?);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    pool.install(|| -> Result<()> {
        let maps = median_ms(runs, || Rectifier::new(&rig, left.size, 0.0).map(drop))?;
        let rectifier = Rectifier::new(&rig, left.size, 0.0)?;
        let remap = median_ms(runs, || rectifier.rectify(&left, &right).map(drop))?;
        println!(
            "mcstereo {} on {threads} threads: maps {maps:.2} ms, pair remapped {remap:.2} ms",
            left.size
        );
        Ok(())
    })
}

/// The median wall time of `runs` calls of `f`, after one warm-up call.
fn median_ms(runs: usize, mut f: impl FnMut() -> mcstereo::Result<()>) -> Result<f64> {
    f()?;
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs.max(1) {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}
