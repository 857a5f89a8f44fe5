//! Parity with the original PyTorch model. Stage by stage through
//! `mcstereo::verify` (teacher forcing: each stage gets the dumped inputs, so the
//! walk and its pass rules exist once, shared with `mcstereo verify`), then free
//! running end to end. Every test runs once per kernel tier this CPU has
//! (`common::for_each_tier`, on a model built for that tier), checks that each
//! tiered kernel ran on that tier and no other, and each tier must keep every
//! top-k pick.

mod common;

use common::{diff_stats, dump, for_each_tier, load};
use mcstereo::candle::Tensor;
use mcstereo::verify::{end_to_end, verify, END_TO_END_MAX_PX};
use mcstereo::MCStereo;

/// Iterations with full dumps in case-a: each block, and every change of radius or K.
const DUMPED: [usize; 6] = [0, 5, 6, 15, 16, 31];

#[test]
fn every_stage_of_case_a_matches() {
    for_each_tier(stages_match);
}

fn stages_match(model: &MCStereo) {
    let rows = verify(model, &dump("case-a")).unwrap();
    for r in &rows {
        println!(
            "{:<24} rel L2 {:.3e}  max abs {:.3e}{}",
            r.stage,
            r.rel_l2,
            r.max_abs,
            if r.exact { "  (picks)" } else { "" }
        );
    }
    let failing: Vec<&str> = rows
        .iter()
        .filter(|r| !r.passes())
        .map(|r| r.stage.as_str())
        .collect();
    assert!(failing.is_empty(), "stages off the original: {failing:?}");
    // The walk must have covered every stage the dump holds.
    let mut expected: Vec<String> = ["fnet left", "fnet right", "correlation volume"]
        .map(String::from)
        .to_vec();
    expected.push("initial top-k".into());
    expected.extend((0..3).flat_map(|l| (0..2).map(move |j| format!("cnet_{l}_{j}"))));
    for i in DUMPED {
        for what in [
            "lookup",
            "net0",
            "net1",
            "net2",
            "delta cost",
            "mask",
            "upsampled",
        ] {
            expected.push(format!("it{i:02}_{what}"));
        }
        if i < 31 {
            expected.push(format!("it{i:02}_next top-k"));
        }
    }
    let mut seen: Vec<&str> = rows.iter().map(|r| r.stage.as_str()).collect();
    let mut expected: Vec<&str> = expected.iter().map(String::as_str).collect();
    seen.sort_unstable();
    expected.sort_unstable();
    assert_eq!(seen, expected);
}

/// Free running from the images: every iteration's hypotheses equal to the
/// dump's, the output within `END_TO_END_MAX_PX` everywhere.
fn end_to_end_matches(model: &MCStereo, case: &str, iters: usize) {
    let e2e = end_to_end(model, &dump(case), iters).unwrap();
    for (i, n) in e2e.hypotheses_differing.iter().enumerate() {
        println!("{case} it{i:02}: {n} hypotheses differ");
    }
    println!(
        "{case}: max diff {:.3e} px, median {:.3e} px, {:.4}% within 0.01 px",
        e2e.max_abs,
        e2e.median_abs,
        e2e.within_0_01 * 100.0
    );
    assert_eq!(
        e2e.hypotheses_differing.len(),
        iters,
        "every iteration checked"
    );
    assert!(
        e2e.hypotheses_differing.iter().all(|&n| n == 0),
        "{case}: hypotheses differ at some iteration: {:?}",
        e2e.hypotheses_differing
    );
    assert!(
        e2e.max_abs <= END_TO_END_MAX_PX,
        "{case}: max diff {:.3e} px > {END_TO_END_MAX_PX:.0e}",
        e2e.max_abs
    );
    assert!(e2e.passes());
}

#[test]
fn end_to_end_case_a() {
    for_each_tier(|model| end_to_end_matches(model, "case-a", 32));
}

#[test]
fn end_to_end_case_b() {
    for_each_tier(|model| end_to_end_matches(model, "case-b", 10));
}

#[test]
fn a_batch_of_two_gives_each_pair_its_own_result() {
    for_each_tier(batch_of_two);
}

fn batch_of_two(model: &MCStereo) {
    let (l, r) = (load("case-b", "image_left"), load("case-b", "image_right"));
    let single = model.disparity(&l, &r, 3).unwrap();
    // Second item: the pair mirrored in brightness, so the two items differ.
    let (l2, r2) = (
        l.affine(-1.0, 255.0).unwrap(),
        r.affine(-1.0, 255.0).unwrap(),
    );
    let single2 = model.disparity(&l2, &r2, 3).unwrap();
    let batch = model
        .disparity(
            &Tensor::cat(&[&l, &l2], 0).unwrap(),
            &Tensor::cat(&[&r, &r2], 0).unwrap(),
            3,
        )
        .unwrap();
    assert_eq!(batch.dims(), &[2, 96, 160]);
    for (i, one) in [single, single2].iter().enumerate() {
        let (max, _, within) = diff_stats(&batch.narrow(0, i, 1).unwrap(), one, 1e-3);
        assert!(
            within >= 0.999,
            "batch item {i}: {:.3}% within 1e-3 px (max {max:.2e})",
            within * 100.0
        );
    }
}

/// Float32 features (`Precision::F32`, the fast mode, and `Precision::Mixed`,
/// which forms the volume from them in float64) run and stay close to the
/// original, though not as close as the float64 path: near-tied top-k
/// picks can go the other way. The bounds are what was measured for F32 (see
/// docs/parity.md, "Precision") less a margin for rounding differences between
/// machines; Mixed gave 100 % on both cases where it was measured (EPYCs with
/// AVX2 and with AVX-512).
#[test]
fn f32_features_stay_close() {
    let _alone = common::exclusive();
    let path = common::fixture_path("case-a", "checkpoint.pth");
    for precision in [mcstereo::Precision::F32, mcstereo::Precision::Mixed] {
        let cfg = mcstereo::Config {
            feature_precision: precision,
            ..mcstereo::Config::default()
        };
        let model = mcstereo::MCStereo::builder()
            .config(cfg.clone())
            .load(&path)
            .unwrap();
        assert_eq!(model.feature_dtype(), mcstereo::candle::DType::F32);
        for (case, iters, bound) in [("case-a", 32, F32_WITHIN_A), ("case-b", 10, F32_WITHIN_B)] {
            let (left, right) = (load(case, "image_left"), load(case, "image_right"));
            let disp = model.disparity(&left, &right, iters).unwrap();
            let disp = disp.unsqueeze(1).unwrap(); // as the dump's (1, 1, H, W)
            let (max, median, within) = diff_stats(&disp, &load(case, "disparity"), 0.01);
            println!(
                "{precision:?} {case}: max diff {max:.3e} px, median {median:.3e} px, {:.4}% within 0.01 px",
                within * 100.0
            );
            assert!(
                within >= bound,
                "{precision:?} {case}: only {:.4}% within 0.01 px (bound {:.2}%)",
                within * 100.0,
                bound * 100.0
            );
        }
    }
}

/// Measured 99.46 %: one pick of iteration 2 flips and spreads to 0.54 % of the
/// pixels; the bound leaves room for about one more such flip.
const F32_WITHIN_A: f64 = 0.990;
/// Measured 100 %; the bound leaves room for one flip the size of case-a's.
const F32_WITHIN_B: f64 = 0.995;
