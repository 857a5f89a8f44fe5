use candle_core::{DType, Device, Result, Tensor};

use super::Dense;
use crate::isa::{Isa, Tier};
use crate::testing::{on_threads, random_tensor, thread_counts, Rng};

fn bits(t: &Tensor) -> Result<Vec<u32>> {
    Ok(t.flatten_all()?
        .to_vec1::<f32>()?
        .into_iter()
        .map(f32::to_bits)
        .collect())
}

/// The ConvNeXt MLP shapes (128 -> 512 -> 128, 256 -> 1024 -> 256: the last has k = 1024 and
/// takes gemm), row counts that leave partial tiles and blocks, and gemm's small-matrix edge
/// (8 rows x 32 columns), with and without bias and GELU, on 1 and 2 threads, on AVX2 and
/// (where the CPU has it) AVX-512: the bits of gemm followed by `bias_add`.
#[test]
fn gives_gemms_bits_then_bias_adds() -> Result<()> {
    let tiers: Vec<Tier> = [Isa::Avx512, Isa::Avx2]
        .into_iter()
        .filter_map(Tier::try_new)
        .collect();
    assert!(!tiers.is_empty(), "this test needs a CPU with AVX2 and FMA");
    let mut rng = Rng::new(42);
    let shapes = [
        (4096, 128, 512),
        (1000, 512, 128),
        (97, 256, 1024),
        (5, 32, 64),
        (17, 3, 32),
        (8, 40, 32),
    ];
    for tier in tiers {
        for (m, k, n) in shapes {
            let x = random_tensor(&mut rng, (m, k), 1.0, DType::F32);
            let w = random_tensor(&mut rng, (k, n), 1.0 / (k as f32).sqrt(), DType::F32);
            let b = random_tensor(&mut rng, n, 0.5, DType::F32);
            let dense = Dense::new(w.clone(), tier)?;
            assert_eq!(dense.packed.is_some(), k <= 512, "{tier} {k}x{n}: packed");
            for threads in thread_counts([1, 2]) {
                for (bias, gelu) in [(None, false), (Some(&b), false), (Some(&b), true)] {
                    let ours = on_threads(threads, || dense.forward(&x, bias, gelu))?;
                    let gemm = crate::matmul::matmul_reference(&x, &w)?;
                    let want = match bias {
                        Some(b) => crate::bias_add(gemm, b, gelu, tier)?,
                        None => gemm,
                    };
                    assert_eq!(ours.dims(), &[m, n]);
                    assert!(
                        bits(&ours)? == bits(&want)?,
                        "{tier} {m}x{k}x{n}, bias {}, gelu {gelu}, {threads} threads",
                        bias.is_some()
                    );
                }
            }
        }
    }
    Ok(())
}

#[test]
fn refuses_a_gelu_without_bias() -> Result<()> {
    let tier = Tier::detect().expect("a tier");
    let dense = Dense::new(Tensor::ones((32, 32), DType::F32, &Device::Cpu)?, tier)?;
    let x = Tensor::ones((64, 32), DType::F32, &Device::Cpu)?;
    let err = dense.forward(&x, None, true).unwrap_err().to_string();
    assert!(err.contains("GELU comes after a bias"), "{err}");
    Ok(())
}
