//! The exact GELU pass (`kernels::gelu_erf`) on one thread, by how many of
//! its inputs need erf's tail (|x| >= 1.25√2): the share that decides its cost.
//!
//!     MCSTEREO_ISA=avx2 cargo run --release --example gelu [-- RUNS]
//!
//! Inputs: 1M values uniform in ±scale, the scales picked for 0 %, 7 % and
//! 29 % tail values (29 %: what `mcstereo bench --random-weights` gives the
//! encoders at 480x640, where GELU took 9 % of a 1-thread AVX2 frame against
//! 3 % with the original's init, which `bench/compare` times). Prints the median nanoseconds per value, f32 and f64.
use mcstereo::candle::{DType, Result};
use mcstereo_kernels::testing::{random_tensor, Rng};
use mcstereo_kernels::{gelu_erf, isa};
use std::time::Instant;

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() -> Result<()> {
    let runs: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let tier = isa::Tier::detect().map_err(|e| mcstereo::candle::Error::Msg(e.to_string()))?;
    println!("isa = {tier}, 1 thread, {runs} runs");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("rayon pool");
    let n = 1 << 20;
    let mut rng = Rng::new(1);
    for (scale, tails) in [(1.5, "0 %"), (1.9, "7 %"), (2.49, "29 %")] {
        for dtype in [DType::F32, DType::F64] {
            let x = random_tensor(&mut rng, n, scale, dtype);
            let times: Vec<f64> = (0..runs + 2)
                .map(|_| {
                    let s = Instant::now();
                    pool.install(|| gelu_erf(&x, tier)).map(|_| ())?;
                    Ok(s.elapsed().as_secs_f64() * 1e9 / n as f64)
                })
                .collect::<Result<_>>()?;
            println!(
                "{dtype:?} tails {tails:>4}: {:.2} ns per value",
                median(times[2..].to_vec())
            );
        }
    }
    Ok(())
}
