//! The F(4x4) Winograd 3x3 convolution at several work-block sizes, alternated, to tune
//! `Conv3x3`'s block rule (`block_size` in the kernels' `winograd/mod.rs`):
//!
//!     MCSTEREO_ISA=avx2 cargo run --release --example conv3x3_blocks -- THREADS ROUNDS CINxCOUTxHxW TILES,TILES,..
//!
//! TILES 0 is the automatic size. Each round times every size once (the order reversed
//! every other round, so that a load change falls on all of them); prints the median and
//! the minimum per size. Checks first that every size gives the same bits.

use mcstereo::candle::{Device, Tensor};
use mcstereo_kernels::isa;
use mcstereo_kernels::{Conv3x3, Tile};
use std::time::Instant;

fn main() -> mcstereo::candle::Result<()> {
    let usage = "usage: conv3x3_blocks THREADS ROUNDS CINxCOUTxHxW TILES,TILES,..";
    let args: Vec<String> = std::env::args().collect();
    let [_, nt, rounds, shape, tpbs] = &args[..] else {
        panic!("{usage}");
    };
    let nt: usize = nt.parse().expect(usage);
    let rounds: usize = rounds.parse().expect(usage);
    let sides: Vec<usize> = shape.split('x').map(|s| s.parse().expect(usage)).collect();
    let [cin, cout, h, w] = sides[..] else {
        panic!("{usage}");
    };
    let tpbs: Vec<usize> = tpbs.split(',').map(|s| s.parse().expect(usage)).collect();
    std::env::set_var("RAYON_NUM_THREADS", nt.to_string());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(nt)
        .build()
        .unwrap();
    let dev = Device::Cpu;
    let tier = isa::Tier::detect().unwrap();
    let x = Tensor::randn(0f32, 1.0, (1, cin, h, w), &dev)?;
    let wt = (Tensor::randn(0f32, 1.0, (cout, cin, 3, 3), &dev)? / (9.0 * cin as f64).sqrt())?;
    let convs: Vec<Conv3x3> = tpbs
        .iter()
        .map(|&t| {
            Conv3x3::new(&wt, None, tier, Tile::F4x4)
                .unwrap()
                .with_tiles_per_block(t)
        })
        .collect();
    let mut times = vec![vec![]; tpbs.len()];
    pool.install(|| {
        let bits = |c: &Conv3x3| {
            c.forward(&x)
                .and_then(|y| y.flatten_all()?.to_vec1::<f32>())
                .unwrap()
        };
        // Also the warm-up: each size's first call transforms its filters and sizes its scratch.
        let first = bits(&convs[0]);
        for (c, t) in convs.iter().zip(&tpbs) {
            assert_eq!(bits(c), first, "{t} tiles per block changed the bits");
        }
        for r in 0..rounds {
            for i in 0..convs.len() {
                let i = if r % 2 == 0 { i } else { convs.len() - 1 - i };
                let s = Instant::now();
                convs[i].forward(&x).unwrap();
                times[i].push(s.elapsed().as_secs_f64() * 1e3);
            }
        }
    });
    println!("isa {tier} threads {nt} shape {cin}x{cout}x{h}x{w}");
    for (t, v) in tpbs.iter().zip(times.iter_mut()) {
        v.sort_by(f64::total_cmp);
        println!(
            "tpb {t:>4}: median {:.2} ms, min {:.2}",
            v[v.len() / 2],
            v[0]
        );
    }
    Ok(())
}
