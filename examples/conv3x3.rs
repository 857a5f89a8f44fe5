//! 3x3 / stride 1 / padding 1 convolution: candle's conv2d against the Winograd kernel.
//!
//!     MCSTEREO_ISA=avx2 cargo run --release --example conv3x3 [-- THREADS[,THREADS..] [RUNS] [SHAPES]]
//! The Winograd kernel runs on the tier `MCSTEREO_ISA` names (default: the widest the CPU has).
//! Each shape runs with both output tiles (`tile`: 2 for F(2x2, 3x3), 4 for F(4x4, 3x3)).
//! SHAPES is a comma list of `CINxCOUTxHxW` (default: the shapes below, from 128x256 frames).
//! Default threads "1,2", 10 timed runs (after warm-up); prints the median time and the
//! "effective" GFLOP/s of a direct convolution (2 * Cout * Cin * 9 * H * W per conv) for both,
//! plus the Winograd GFLOP/s of the fastest run ("best") and its relative L2 error against
//! conv2d. For each thread
//! count the work runs inside a rayon pool of that size with RAYON_NUM_THREADS set to match
//! (candle's CPU backend reads it on every call).

use mcstereo::candle::{Device, Tensor};
use mcstereo_kernels::isa;
use mcstereo_kernels::{conv3x3_reference, Conv3x3, Tile};
use std::time::Instant;

/// Reference and Winograd (median, min) milliseconds, and the relative L2 error.
type Measured = ((f64, f64), (f64, f64), f64);

/// (median, min) milliseconds of `runs` calls after two warm-up calls.
fn time_ms(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
    for _ in 0..2 {
        f();
    }
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (t[t.len() / 2], t[0])
}

/// `CINxCOUTxHxW`, e.g. `384x256x120x160`.
fn parse_shape(text: &str) -> (usize, usize, usize, usize) {
    let sides: Vec<usize> = text
        .split('x')
        .map(|s| s.trim().parse().expect("a shape is CINxCOUTxHxW"))
        .collect();
    match sides[..] {
        [cin, cout, h, w] => (cin, cout, h, w),
        _ => panic!("a shape is CINxCOUTxHxW, got {text}"),
    }
}

fn main() -> mcstereo::candle::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let threads: Vec<usize> = args
        .get(1)
        .map(|s| s.split(',').filter_map(|t| t.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![1, 2]);
    let runs: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(10);
    let shapes = args.get(3).map_or_else(
        || {
            vec![
                (512, 128, 32, 64),
                (384, 128, 16, 32),
                (128, 256, 32, 64),
                (256, 75, 32, 64),
                (512, 128, 64, 128),
            ]
        },
        |list| list.split(',').map(parse_shape).collect(),
    );
    let dev = Device::Cpu;
    let tier = isa::Tier::detect().map_err(|e| mcstereo::candle::Error::Msg(e.to_string()))?;
    println!("isa = {tier}");
    for &nt in &threads {
        // No other thread reads the environment here.
        std::env::set_var("RAYON_NUM_THREADS", nt.to_string());
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(nt)
            .build()
            .expect("rayon pool");
        println!("threads = {nt}");
        println!(
            "{:>5} {:>5} {:>4} {:>4} {:>4} | {:>10} {:>8} | {:>10} {:>8} {:>8} | {:>7} {:>9}",
            "Cin",
            "Cout",
            "H",
            "W",
            "tile",
            "conv2d ms",
            "GFLOP/s",
            "wino ms",
            "GFLOP/s",
            "best",
            "speedup",
            "rel L2"
        );
        for &(cin, cout, h, w) in &shapes {
            let x = Tensor::randn(0f32, 1.0, (1, cin, h, w), &dev)?;
            let wt =
                (Tensor::randn(0f32, 1.0, (cout, cin, 3, 3), &dev)? / (9.0 * cin as f64).sqrt())?;
            let b = Tensor::randn(0f32, 0.1, cout, &dev)?;
            let flop = 2.0 * (cout * cin * 9 * h * w) as f64;
            for tile in Tile::ALL {
                let conv = Conv3x3::new(&wt, Some(&b), tier, tile)?;
                let (t_ref, t_win, err) =
                    pool.install(|| -> mcstereo::candle::Result<Measured> {
                        let t_ref = time_ms(runs, || {
                            conv3x3_reference(&x, &wt, Some(&b)).unwrap();
                        });
                        let t_win = time_ms(runs, || {
                            conv.forward(&x).unwrap();
                        });
                        let r = conv3x3_reference(&x, &wt, Some(&b))?;
                        let y = conv.forward(&x)?;
                        let num = (&y - &r)?.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
                        let den = r.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
                        Ok((t_ref, t_win, (num / den).sqrt()))
                    })?;
                println!(
                    "{:>5} {:>5} {:>4} {:>4} {:>4} | {:>10.3} {:>8.1} | {:>10.3} {:>8.1} {:>8.1} | {:>6.2}x {:>9.2e}",
                    cin,
                    cout,
                    h,
                    w,
                    tile.side(),
                    t_ref.0,
                    flop / t_ref.0 / 1e6,
                    t_win.0,
                    flop / t_win.0 / 1e6,
                    flop / t_win.1 / 1e6,
                    t_ref.0 / t_win.0,
                    err
                );
            }
        }
    }
    Ok(())
}
