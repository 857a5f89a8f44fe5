//! The ConvNeXt MLP products: `kernels::Dense` (packed weights, bias and GELU
//! fused) against gemm followed by `bias_add`, the same bits.
//!
//!     MCSTEREO_ISA=avx2 cargo run --release --example dense [-- THREADS [RUNS]]
//!
//! Shapes: a 4096-pixel pass of each MLP layer (`model/features.rs`). Prints
//! the median milliseconds of each, alternating the two per run.
use mcstereo::candle::{DType, Result};
use mcstereo_kernels::testing::{random_tensor, Rng};
use mcstereo_kernels::{bias_add, isa, matmul, Dense};
use std::time::Instant;

fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let threads: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let runs: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(20);
    let tier = isa::Tier::detect().map_err(|e| mcstereo::candle::Error::Msg(e.to_string()))?;
    println!("isa = {tier}, threads = {threads}");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("rayon pool");
    let mut rng = Rng::new(1);
    for (k, n, gelu) in [(128, 512, true), (512, 128, false), (256, 1024, true)] {
        let x = random_tensor(&mut rng, (4096, k), 1.0, DType::F32);
        let w = random_tensor(&mut rng, (k, n), 0.1, DType::F32);
        let b = random_tensor(&mut rng, n, 0.1, DType::F32);
        let dense = Dense::new(w.clone(), tier)?;
        let (mut ours, mut theirs) = (Vec::new(), Vec::new());
        for _ in 0..runs + 2 {
            let s = Instant::now();
            pool.install(|| dense.forward(&x, Some(&b), gelu))?;
            ours.push(s.elapsed().as_secs_f64() * 1e3);
            let s = Instant::now();
            pool.install(|| bias_add(matmul(&x, &w)?, &b, gelu, tier))?;
            theirs.push(s.elapsed().as_secs_f64() * 1e3);
        }
        let (o, t) = (median(ours), median(theirs));
        let gflop = 2.0 * (4096 * k * n) as f64 / 1e6;
        println!(
            "4096 x {k} -> {n}{}: Dense {o:.3} ms ({:.1} GFLOP/s), gemm + bias_add {t:.3} ms ({:.1}), ratio {:.3}",
            if gelu { ", GELU" } else { "" },
            gflop / o,
            gflop / t,
            o / t
        );
    }
    Ok(())
}
