//! Every test runs once per tier the CPU has and prints the tier.

use super::*;
use crate::test_util::max_abs_diff;
use crate::testing::Rng;

/// The shared relative L2, for an f32 result against an f64 reference.
fn rel_l2(a: &[f32], b: &[f64]) -> f64 {
    let a: Vec<f64> = a.iter().map(|&v| v as f64).collect();
    crate::testing::rel_l2_slices(&a, b)
}

fn case(rng: &mut Rng, b: usize, cin: usize, cout: usize, h: usize, w: usize, tier: Tier) {
    let scale = 1.0 / (9.0 * cin as f32).sqrt();
    let [x, wt, bias] = random_problem(rng, [b, cin, cout, h, w], scale);
    for tile in Tile::ALL {
        for with_bias in [false, true] {
            let bias = with_bias.then_some(&bias);
            let conv = Conv3x3::new(&wt, bias, tier, tile).unwrap();
            let y = conv.forward(&x).unwrap();
            assert_eq!(y.dims(), &[b, cout, h, w]);
            let r = conv3x3_reference(&x, &wt, bias).unwrap();
            let max_abs = max_abs_diff(&y, &r).unwrap();
            let y = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let r: Vec<f64> = r
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                .map(|&v| v as f64)
                .collect();
            let e = rel_l2(&y, &r);
            assert!(
                e < 1e-5 && max_abs < 1e-4,
                "{tier} {tile:?}: b={b} cin={cin} cout={cout} h={h} w={w} bias={with_bias}: \
                 rel_l2={e:e} max_abs={max_abs:e}"
            );
        }
    }
}

/// A convolution's input (B, Cin, H, W), weights (Cout, Cin, 3, 3) of up to
/// `weight_scale` and bias, drawn from `rng` in that order.
fn random_problem(
    rng: &mut Rng,
    [b, cin, cout, h, w]: [usize; 5],
    weight_scale: f32,
) -> [Tensor; 3] {
    let dev = Device::Cpu;
    let x = rng.uniform_vec(b * cin * h * w, 1.0);
    let wt = rng.uniform_vec(cout * cin * 9, weight_scale);
    let bias = rng.uniform_vec(cout, 0.5);
    [
        Tensor::from_vec(x, (b, cin, h, w), &dev).unwrap(),
        Tensor::from_vec(wt, (cout, cin, 3, 3), &dev).unwrap(),
        Tensor::from_vec(bias, cout, &dev).unwrap(),
    ]
}

#[test]
fn matches_candle_conv2d() {
    for tier in Tier::available() {
        println!("winograd matches_candle_conv2d: tier {tier}");
        shapes_match(tier);
    }
}

fn shapes_match(tier: Tier) {
    let mut rng = Rng::new(0x9E3779B97F4A7C15);
    for &(cin, cout) in &[
        (1, 1),
        (3, 5),
        (32, 64),
        (130, 5),
        (3, 64),
        (130, 64),
        (32, 1),
    ] {
        for &h in &[1, 2, 3, 7, 8, 33] {
            for &w in &[1, 2, 3, 7, 8, 33] {
                let b = if (h + w) % 3 == 0 { 2 } else { 1 };
                case(&mut rng, b, cin, cout, h, w, tier);
            }
        }
    }
}

/// The SIMD tiers with FMA do the same operations in the same order (one FMA per product),
/// so they must agree bit for bit; the portable and SIMD128 tiers (no FMA) round products
/// separately, in that order too, and must agree with each other. Each tier's bits are
/// checked against a committed CRC-32 of its class's output (F(2x2)'s made on an x86_64 CPU
/// with AVX-512, AVX2 and portable, where both SIMD tiers agreed; F(4x4)'s on one with AVX2
/// and portable, its transforms being the same plain Rust on every tier; the test prints
/// them), so a CPU with a single SIMD tier, as NEON under qemu, still proves it gives
/// the others' bits, and a change to the arithmetic fails on any CPU.
#[test]
fn simd_tiers_give_the_same_bits() {
    // (tile, SIMD tiers' digest, portable digest)
    const DIGESTS: [(Tile, u32, u32); 2] = [
        (Tile::F2x2, 0x1371_3738, 0x4833_E0EE),
        (Tile::F4x4, 0xC260_05A0, 0x3A73_9EAC),
    ];
    let wrong = changed_digests(
        "simd_tiers_give_the_same_bits",
        DIGESTS,
        three_shapes_digest,
    );
    assert!(wrong.is_empty(), "outputs changed: {wrong:?}");
}

/// As [`simd_tiers_give_the_same_bits`], on rows of more than 16 tiles, where a
/// chunk of 16 lanes is one run inside the image: the transforms' whole-chunk paths.
/// The digests were taken before those paths had code of their own.
#[test]
fn wide_rows_give_the_same_bits() {
    // (tile, SIMD tiers' digest, portable digest)
    const DIGESTS: [(Tile, u32, u32); 2] = [
        (Tile::F2x2, 0x9558_532C, 0x7796_C9E8),
        (Tile::F4x4, 0xA3DE_952C, 0xF112_1840),
    ];
    let shapes = [(8, 16, 9, 161), (24, 9, 13, 130), (5, 3, 4, 256)];
    let digest = |tier, tile| shapes_digest(tier, tile, &shapes);
    let wrong = changed_digests("wide_rows_give_the_same_bits", DIGESTS, digest);
    assert!(wrong.is_empty(), "outputs changed: {wrong:?}");
}

/// The tiers and tiles whose `digest(tier, tile)` is not the committed one
/// of `digests` (tile, SIMD tiers' digest, portable digest), each printed
/// under the test's name.
fn changed_digests(
    test: &str,
    digests: [(Tile, u32, u32); 2],
    digest: impl Fn(Tier, Tile) -> u32,
) -> Vec<String> {
    let mut wrong = Vec::new();
    for (tile, simd, portable) in digests {
        for tier in Tier::available() {
            let fma = !matches!(tier.isa(), isa::Isa::Portable | isa::Isa::Simd128);
            let want = if fma { simd } else { portable };
            let got = digest(tier, tile);
            println!("winograd {test}: tier {tier}, {tile:?}, digest {got:#010X}");
            if got != want {
                wrong.push(format!(
                    "{tier} {tile:?}: {got:#010X}, committed {want:#010X}"
                ));
            }
        }
    }
    wrong
}

/// CRC-32 of the little-endian output bits of three convolutions with bias, cut into
/// ragged tiles, panels and channel blocks.
fn three_shapes_digest(tier: Tier, tile: Tile) -> u32 {
    shapes_digest(
        tier,
        tile,
        &[(3, 5, 7, 33), (32, 64, 8, 8), (130, 13, 33, 7)],
    )
}

/// CRC-32 of the little-endian output bits of convolutions with bias of
/// `(cin, cout, h, w)`, batch 2, weights of up to 0.2.
fn shapes_digest(tier: Tier, tile: Tile, shapes: &[(usize, usize, usize, usize)]) -> u32 {
    let mut rng = Rng::new(12345);
    let mut bytes = Vec::new();
    for &(cin, cout, h, w) in shapes {
        let [x, wt, bias] = random_problem(&mut rng, [2, cin, cout, h, w], 0.2);
        let conv = Conv3x3::new(&wt, Some(&bias), tier, tile).unwrap();
        let y = conv.forward(&x).unwrap().flatten_all().unwrap();
        bytes.extend(
            y.to_vec1::<f32>()
                .unwrap()
                .iter()
                .flat_map(|v| v.to_le_bytes()),
        );
    }
    crate::testing::crc32(&bytes)
}

#[test]
fn tier_is_chosen_at_construction() {
    let wt = Tensor::zeros((4, 3, 3, 3), DType::F32, &Device::Cpu).unwrap();
    for tile in Tile::ALL {
        for tier in Tier::available() {
            let conv = Conv3x3::new(&wt, None, tier, tile).unwrap();
            assert_eq!((conv.tier(), conv.tile()), (tier, tile));
        }
    }
}

/// The code of every tier this build has, whether or not this CPU runs it.
fn every_tier_code() -> Vec<(&'static str, &'static TierCode)> {
    #[allow(unused_mut)]
    let mut codes = vec![("portable", &portable::CODE)];
    #[cfg(target_arch = "x86_64")]
    codes.extend([("avx512", &avx512::CODE), ("avx2", &avx2::CODE)]);
    #[cfg(target_arch = "aarch64")]
    codes.push(("neon", &neon::CODE));
    #[cfg(target_arch = "wasm32")]
    codes.push(("simd128", &simd128::CODE));
    codes
}

#[test]
fn each_tier_has_a_kernel_per_panel_width() {
    for (name, code) in every_tier_code() {
        println!("winograd panels: tier {name}, {} tiles", code.panel);
        assert!(code.panel > 0 && code.panel.is_multiple_of(LANES), "{name}");
        for (r, row) in code.kernels.iter().enumerate() {
            assert_eq!(row.len() * LANES, code.panel, "{name}, {} rows", r + 1);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn input_span_holds_every_pixel_a_block_reads() {
    for (h, w) in [(1, 1), (2, 2), (7, 33), (32, 64), (33, 7)] {
        let geo = Geometry::new(h, w, 2);
        let tiles = geo.tiles_y * geo.tiles_x;
        for t0 in 0..tiles {
            for tn in 1..=(tiles - t0).min(40) {
                let span = input_span(&geo, t0, tn);
                assert!(span.end <= h * w, "{h}x{w} tiles {t0}+{tn}: {span:?}");
                for t in t0..t0 + tn {
                    let (ty, tx) = (t / geo.tiles_x, t % geo.tiles_x);
                    let rows = (2 * ty).saturating_sub(1)..(2 * ty + 3).min(h);
                    let cols = (2 * tx).saturating_sub(1)..(2 * tx + 3).min(w);
                    for y in rows {
                        for x in cols.clone() {
                            assert!(span.contains(&(y * w + x)), "{h}x{w} tiles {t0}+{tn}");
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn block_sizes_and_threads() {
    let [x, wt, _] = random_problem(&mut Rng::new(777), [2, 20, 27, 19, 45], 0.1);
    let r = conv3x3_reference(&x, &wt, None)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let r: Vec<f64> = r.iter().map(|&v| v as f64).collect();
    let sizes = [0, 1, 16, 17, 32, 48, 50, 64, 96, 200, 1000];
    let cases = Tile::ALL.map(|tile| {
        tiers_and(&sizes)
            .into_iter()
            .map(move |(tier, tpb)| (tier, tile, tpb))
    });
    for (tier, tile, tpb) in cases.into_iter().flatten() {
        println!("winograd block_sizes_and_threads: tier {tier}, {tile:?}, {tpb} tiles per block");
        let conv = Conv3x3::new(&wt, None, tier, tile)
            .unwrap()
            .with_tiles_per_block(tpb);
        for threads in crate::testing::thread_counts([1, 2, 3]) {
            let y = crate::testing::on_threads(threads, || conv.forward(&x))
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let e = rel_l2(&y, &r);
            assert!(
                e < 1e-5,
                "{tier} {tile:?}: tpb={tpb} threads={threads}: {e:e}"
            );
        }
    }
}

/// Every (tier, value) pair.
fn tiers_and<T: Copy>(values: &[T]) -> Vec<(Tier, T)> {
    Tier::available()
        .into_iter()
        .flat_map(|tier| values.iter().map(move |&v| (tier, v)))
        .collect()
}

#[test]
fn non_contiguous_input() {
    let mut rng = Rng::new(4242);
    let dev = Device::Cpu;
    let x = Tensor::from_vec(rng.uniform_vec(9 * 4 * 11, 1.0), (1, 9, 11, 4), &dev)
        .unwrap()
        .transpose(2, 3)
        .unwrap();
    let wt = Tensor::from_vec(rng.uniform_vec(6 * 9 * 9, 0.2), (6, 9, 3, 3), &dev).unwrap();
    let r = conv3x3_reference(&x, &wt, None).unwrap();
    for (tier, tile) in tiers_and(&Tile::ALL) {
        println!("winograd non_contiguous_input: tier {tier}, {tile:?}");
        let conv = Conv3x3::new(&wt, None, tier, tile).unwrap();
        let y = conv.forward(&x).unwrap();
        let d = max_abs_diff(&y, &r).unwrap();
        assert!(d < 1e-5, "{tier} {tile:?}: max diff {d:e}");
    }
}

/// A convolution of parts gives the bits of the convolution of their concatenation,
/// on every tier and tile, with parts of one channel and of many, a non-contiguous
/// part, two images, and sizes with partial tiles.
#[test]
fn parts_give_the_bits_of_their_concatenation() {
    let mut rng = Rng::new(77);
    let dev = Device::Cpu;
    let (b, h, w) = (2, 13, 37);
    let wt = Tensor::from_vec(rng.uniform_vec(5 * 40 * 9, 0.1), (5, 40, 3, 3), &dev).unwrap();
    let bias = Tensor::from_vec(rng.uniform_vec(5, 0.5), 5, &dev).unwrap();
    let mut part = |c: usize| {
        Tensor::from_vec(rng.uniform_vec(b * c * h * w, 1.0), (b, c, h, w), &dev).unwrap()
    };
    let (a, one) = (part(20), part(1));
    let transposed = Tensor::from_vec(rng.uniform_vec(b * 19 * h * w, 1.0), (b, 19, w, h), &dev)
        .unwrap()
        .transpose(2, 3)
        .unwrap();
    let parts = [&a, &one, &transposed];
    let whole = Tensor::cat(&parts, 1).unwrap();
    for (tier, tile) in tiers_and(&Tile::ALL) {
        println!("winograd parts_give_the_bits_of_their_concatenation: tier {tier}, {tile:?}");
        let conv = Conv3x3::new(&wt, Some(&bias), tier, tile).unwrap();
        let y = bits(&conv.forward_cat(&parts).unwrap());
        assert_eq!(y, output_bits(&conv, &whole), "{tier} {tile:?}");
    }
}

#[test]
fn parts_that_do_not_fit_are_errors() {
    let dev = Device::Cpu;
    let wt = Tensor::zeros((4, 3, 3, 3), DType::F32, &dev).unwrap();
    let conv = Conv3x3::new(&wt, None, Tier::available()[0], Tile::F4x4).unwrap();
    let x = |c: usize, h: usize| Tensor::zeros((1, c, h, 5), DType::F32, &dev).unwrap();
    assert!(conv.forward_cat(&[]).is_err());
    assert!(conv.forward_cat(&[&x(1, 5), &x(1, 5)]).is_err());
    assert!(conv.forward_cat(&[&x(1, 5), &x(2, 6)]).is_err());
    assert!(conv.forward_cat(&[&x(1, 5), &x(1, 5), &x(1, 5)]).is_ok());
}

#[test]
fn errors_instead_of_panics() {
    let dev = Device::Cpu;
    let wt = Tensor::zeros((4, 3, 3, 3), DType::F32, &dev).unwrap();
    assert!(Conv3x3::new(
        &Tensor::zeros((4, 3, 3), DType::F32, &dev).unwrap(),
        None,
        Tier::PORTABLE,
        Tile::F2x2
    )
    .is_err());
    assert!(Conv3x3::new(
        &Tensor::zeros((4, 3, 5, 5), DType::F32, &dev).unwrap(),
        None,
        Tier::PORTABLE,
        Tile::F2x2
    )
    .is_err());
    assert!(Conv3x3::new(
        &wt.to_dtype(DType::F64).unwrap(),
        None,
        Tier::PORTABLE,
        Tile::F4x4
    )
    .is_err());
    assert!(Conv3x3::new(
        &wt,
        Some(&Tensor::zeros(5, DType::F32, &dev).unwrap()),
        Tier::PORTABLE,
        Tile::F2x2
    )
    .is_err());
    let conv = Conv3x3::new(&wt, None, Tier::available()[0], Tile::F4x4).unwrap();
    assert!(conv
        .forward(&Tensor::zeros((1, 4, 5, 5), DType::F32, &dev).unwrap())
        .is_err());
    assert!(conv
        .forward(&Tensor::zeros((3, 5, 5), DType::F32, &dev).unwrap())
        .is_err());
    assert!(conv
        .forward(&Tensor::zeros((1, 3, 5, 5), DType::F64, &dev).unwrap())
        .is_err());
    let y = conv
        .forward(&Tensor::zeros((0, 3, 5, 5), DType::F32, &dev).unwrap())
        .unwrap();
    assert_eq!(y.dims(), &[0, 4, 5, 5]);
}

/// Accuracy against an f64 direct convolution at a size the network uses.
#[test]
fn accuracy_vs_f64_direct() {
    let (cin, cout, h, w) = (512, 128, 32, 64);
    let mut rng = Rng::new(2024);
    let xs = rng.uniform_vec(cin * h * w, 1.0);
    let ws = rng.uniform_vec(cout * cin * 9, 1.0 / (9.0 * cin as f32).sqrt());
    let bs = rng.uniform_vec(cout, 0.1);
    let dev = Device::Cpu;
    let x = Tensor::from_vec(xs.clone(), (1, cin, h, w), &dev).unwrap();
    let wt = Tensor::from_vec(ws.clone(), (cout, cin, 3, 3), &dev).unwrap();
    let bt = Tensor::from_vec(bs.clone(), cout, &dev).unwrap();
    // f64 direct convolution, one output channel per task.
    let exact: Vec<f64> = (0..cout)
        .into_par_iter()
        .flat_map_iter(|co| {
            let mut acc = vec![bs[co] as f64; h * w];
            for ci in 0..cin {
                let xc = &xs[ci * h * w..(ci + 1) * h * w];
                for ky in 0..3 {
                    for kx in 0..3 {
                        let wv = ws[((co * cin + ci) * 3 + ky) * 3 + kx] as f64;
                        for oy in 0..h {
                            let iy = oy as isize + ky as isize - 1;
                            if iy < 0 || iy >= h as isize {
                                continue;
                            }
                            let xrow = &xc[iy as usize * w..(iy as usize + 1) * w];
                            let arow = &mut acc[oy * w..(oy + 1) * w];
                            let (lo, hi) = (1usize.saturating_sub(kx), (w + 1 - kx).min(w));
                            for ox in lo..hi {
                                arow[ox] += wv * xrow[ox + kx - 1] as f64;
                            }
                        }
                    }
                }
            }
            acc
        })
        .collect();
    let r = conv3x3_reference(&x, &wt, Some(&bt))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let e_c = rel_l2(&r, &exact);
    // The bounds: about 1.5x what each gave when written (F(2x2) 8.0e-7 on
    // AVX2, F(4x4) 4.4e-6; the direct convolution's is 4.0e-7).
    for (tile, bound) in [(Tile::F2x2, 2e-6), (Tile::F4x4, 6e-6)] {
        for tier in Tier::available() {
            let y = Conv3x3::new(&wt, Some(&bt), tier, tile)
                .unwrap()
                .forward(&x)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let e_w = rel_l2(&y, &exact);
            println!("{tier}: rel L2 vs f64 direct: {tile:?} {e_w:.3e}, candle conv2d {e_c:.3e}");
            assert!(e_w < bound, "{tier} {tile:?}: winograd rel L2 {e_w:e}");
        }
    }
}

#[test]
#[cfg_attr(
    target_family = "wasm",
    ignore = "about several threads, which wasm32 has not"
)]
fn each_thread_gets_an_equal_share_of_tiles() {
    // The tile counts of the model's levels at 128x256 and 384x1248, and ragged ones.
    let wt = Tensor::zeros((8, 128, 3, 3), DType::F32, &Device::Cpu).unwrap();
    let conv = Conv3x3::new(&wt, None, Tier::available()[0], Tile::F2x2).unwrap();
    let two_threads = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    // The 1/16 level of a 128x256 input: one block used to leave a thread idle.
    assert_eq!(two_threads.install(|| conv.blocks(32, 1)), [0..16, 16..32]);
    for total in [1, 15, 32, 100, 128, 512, 7488] {
        for (threads, batch) in [(1, 1), (2, 1), (3, 1), (2, 2), (4, 3)] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let blocks = pool.install(|| conv.blocks(total, batch));
            let at = |i: usize| blocks.get(i).map_or(total, |b| b.start);
            for (i, b) in blocks.iter().enumerate() {
                assert!(!b.is_empty() && b.start % LANES == 0, "{total}: {blocks:?}");
                assert_eq!(
                    b.end,
                    at(i + 1),
                    "{total} tiles: gaps or overlaps in {blocks:?}"
                );
            }
            assert_eq!(at(0), 0, "{total}: {blocks:?}");
            // Some block ends within one vector of each thread's ideal boundary.
            let shares = threads.div_ceil(batch);
            if total >= shares * LANES {
                for i in 1..shares {
                    let ideal = i * total / shares;
                    let near = blocks.iter().any(|b| b.end.abs_diff(ideal) <= LANES);
                    assert!(
                        near,
                        "{total}, {threads} threads: no block ends near {ideal}: {blocks:?}"
                    );
                }
            }
        }
    }
}

fn output_bits(conv: &Conv3x3, x: &Tensor) -> Vec<u32> {
    bits(&conv.forward(x).unwrap())
}

fn bits(y: &Tensor) -> Vec<u32> {
    let y = y.flatten_all().unwrap();
    y.to_vec1::<f32>()
        .unwrap()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

/// Making a convolution transforms nothing (a model's update blocks that a
/// schedule never reaches then never hold transformed filters); its first
/// call does, and later calls give that call's bits.
#[test]
fn filters_are_transformed_on_the_first_call() {
    let [x, wt, bias] = random_problem(&mut Rng::new(77), [1, 20, 12, 9, 13], 0.2);
    for (tier, tile) in tiers_and(&Tile::ALL) {
        let conv = Conv3x3::new(&wt, Some(&bias), tier, tile).unwrap();
        assert!(
            !conv.is_transformed(),
            "{tier} {tile:?}: transformed when made"
        );
        let first = output_bits(&conv, &x);
        assert!(
            conv.is_transformed(),
            "{tier} {tile:?}: not transformed by a call"
        );
        assert!(
            first == output_bits(&conv, &x),
            "{tier} {tile:?}: calls differ"
        );
    }
}

/// First calls that race, from every task of a pool and from tasks the pool
/// takes up while a transform waits on it (as for callers sharing a model),
/// neither deadlock nor give other bits than a lone first call.
#[test]
#[cfg_attr(
    target_family = "wasm",
    ignore = "about several threads, which wasm32 has not"
)]
fn racing_first_calls_give_a_lone_calls_bits() {
    let [x, wt, bias] = random_problem(&mut Rng::new(78), [1, 96, 64, 8, 8], 0.2);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for (tier, tile) in tiers_and(&Tile::ALL) {
        let lone = output_bits(&Conv3x3::new(&wt, Some(&bias), tier, tile).unwrap(), &x);
        let conv = Conv3x3::new(&wt, Some(&bias), tier, tile).unwrap();
        let raced: Vec<Vec<u32>> = pool.install(|| {
            (0..8)
                .into_par_iter()
                .map(|_| output_bits(&conv, &x))
                .collect()
        });
        for (i, bits) in raced.iter().enumerate() {
            assert!(*bits == lone, "{tier} {tile:?}: racing call {i} differs");
        }
    }
}
