//! Golden digests: the tiered kernels whose bits must not depend on the tier
//! (all but the Winograd convolution, whose SIMD and portable tiers differ and
//! which has digests per class in `winograd::tests`),
//! run on fixed inputs at every tier this CPU has, must give output bits whose
//! CRC-32 equals a committed constant. So a machine with a single tier (the
//! qemu aarch64 run, NEON only) still proves it gives the bits the others do,
//! and a change to a kernel's arithmetic fails here, on any machine.
//!
//! The digests were made by running `digests_are_the_committed_ones` on an
//! x86_64 CPU with AVX-512, AVX2 and the portable tier (all three agreed),
//! with `MCSTEREO_GOLDEN_PRINT=1` to print them. Inputs come from
//! `testing::Rng` with the seeds below; the CRC is `testing::crc32` over the
//! little-endian bytes of the output, in order.

use candle_core::{DType, Device, Result, Tensor};

use super::isa::Tier;
use super::{correlation_volume, depthwise_conv2d, gelu_erf, Gru};
use crate::testing::{crc32, Rng};

const DEPTHWISE_F32: u32 = 0x35A6_77EF;
const DEPTHWISE_F64: u32 = 0x42F0_9863;
const CORRELATION_F32: u32 = 0x8CEC_0E8E;
const CORRELATION_F64: u32 = 0x96D2_7D8C;
const GELU_F32: u32 = 0x65AD_154C;
const GELU_F64: u32 = 0xF317_4B3D;
const GRU_GATES: u32 = 0x7E1F_F853;
const GRU_BLEND: u32 = 0xB801_9804;

fn tensor(rng: &mut Rng, shape: &[usize], scale: f32, dtype: DType) -> Result<Tensor> {
    let n = shape.iter().product();
    Tensor::from_vec(rng.uniform_vec(n, scale), shape, &Device::Cpu)?.to_dtype(dtype)
}

/// CRC-32 of the output's bits, little-endian, in order.
fn digest(t: &Tensor) -> Result<u32> {
    let flat = t.flatten_all()?;
    let bytes: Vec<u8> = match t.dtype() {
        DType::F32 => flat
            .to_vec1::<f32>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        DType::F64 => flat
            .to_vec1::<f64>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        other => candle_core::bail!("no digest for {other:?}"),
    };
    Ok(crc32(&bytes))
}

fn depthwise(tier: Tier, dtype: DType) -> Result<u32> {
    let mut rng = Rng::new(0x5702);
    let x = tensor(&mut rng, &[2, 5, 11, 45], 1.0, dtype)?;
    let w = tensor(&mut rng, &[5, 1, 7, 7], 0.3, dtype)?;
    let b = tensor(&mut rng, &[5], 1.0, dtype)?;
    digest(&depthwise_conv2d(&x, &w, &b, tier)?)
}

fn correlation(tier: Tier, dtype: DType) -> Result<u32> {
    let mut rng = Rng::new(0x5703);
    let l = tensor(&mut rng, &[1, 19, 3, 41], 1.0, dtype)?;
    let r = tensor(&mut rng, &[1, 19, 3, 41], 1.0, dtype)?;
    digest(&correlation_volume(&l, &r, 24, tier)?)
}

fn gelu(tier: Tier, dtype: DType) -> Result<u32> {
    let mut rng = Rng::new(0x5704);
    // Wide enough to reach every branch of the erf, the tails included.
    digest(&gelu_erf(&tensor(&mut rng, &[3, 1001], 8.0, dtype)?, tier)?)
}

fn gru(tier: Tier) -> Result<(u32, u32)> {
    let mut rng = Rng::new(0x5705);
    let shape = [1, 6, 7, 9];
    let zr = tensor(&mut rng, &[1, 12, 7, 9], 3.0, DType::F32)?;
    let [cz, cr, h, q, cq] = [(); 5].map(|_| tensor(&mut rng, &shape, 3.0, DType::F32));
    let (cz, cr, h, q, cq) = (cz?, cr?, h?, q?, cq?);
    let gru = Gru::for_tier(tier);
    let z_rh = gru.gates(&zr, &cz, &cr, &h)?;
    let z = z_rh.narrow(1, 0, 6)?;
    Ok((digest(&z_rh)?, digest(&gru.blend(&q, &cq, &z, &h)?)?))
}

/// Every digest at `tier`, by name, with the committed value.
fn digests(tier: Tier) -> Result<Vec<(&'static str, u32, u32)>> {
    let (gates, blend) = gru(tier)?;
    Ok(vec![
        ("depthwise f32", depthwise(tier, DType::F32)?, DEPTHWISE_F32),
        ("depthwise f64", depthwise(tier, DType::F64)?, DEPTHWISE_F64),
        (
            "correlation f32",
            correlation(tier, DType::F32)?,
            CORRELATION_F32,
        ),
        (
            "correlation f64",
            correlation(tier, DType::F64)?,
            CORRELATION_F64,
        ),
        ("gelu f32", gelu(tier, DType::F32)?, GELU_F32),
        ("gelu f64", gelu(tier, DType::F64)?, GELU_F64),
        ("gru gates", gates, GRU_GATES),
        ("gru blend", blend, GRU_BLEND),
    ])
}

#[test]
fn digests_are_the_committed_ones() -> Result<()> {
    let print = std::env::var_os("MCSTEREO_GOLDEN_PRINT").is_some();
    let mut wrong = Vec::new();
    for tier in Tier::available() {
        println!("golden digests: tier {tier}");
        for (name, got, want) in digests(tier)? {
            if print {
                println!("  {name}: {got:#010X}");
            }
            if got != want {
                wrong.push(format!(
                    "{name} on {tier}: {got:#010X}, committed {want:#010X}"
                ));
            }
        }
    }
    assert!(wrong.is_empty(), "outputs changed:\n{}", wrong.join("\n"));
    Ok(())
}
