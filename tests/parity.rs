//! Stage-by-stage parity with the original PyTorch model (teacher forcing: each
//! stage gets the dumped inputs), then free-running end-to-end parity.

mod common;

use candle_core::{DType, Tensor};
use common::{assert_close, diff_stats, load, model};
use mcstereo::model::correlation::{correlation_volume, initial_hypotheses, CostPyramid};
use mcstereo::model::lookup::multi_peak_lookup;
use mcstereo::model::update::refine;
use mcstereo::model::upsample::upsample_disparity;

const TOL: f64 = 1e-4;
/// Iterations with full dumps in case-a: each block, and every change of radius or K.
const DUMPED: [usize; 6] = [0, 5, 6, 15, 16, 31];

fn it(i: usize, name: &str) -> Tensor {
    load("case-a", &format!("it{i:02}_{name}"))
}

#[test]
fn fnet_matches_on_both_images() {
    for side in ["left", "right"] {
        let fmap = model()
            .features(&load("case-a", &format!("image_{side}")))
            .unwrap();
        assert_close(
            &format!("fnet {side}"),
            &fmap,
            &load("case-a", &format!("fmap_{side}")),
            TOL,
        );
    }
}

#[test]
fn cnet_outputs_match() {
    let image = load("case-a", "image_left")
        .affine(2.0 / 255.0, -1.0)
        .unwrap();
    let outputs = model().cnet.forward(&image).unwrap();
    for (l, level) in outputs.iter().enumerate() {
        for (j, out) in level.iter().enumerate() {
            assert_close(
                &format!("cnet_{l}_{j}"),
                out,
                &load("case-a", &format!("cnet_{l}_{j}")),
                TOL,
            );
        }
    }
}

#[test]
fn correlation_volume_matches() {
    let volume = correlation_volume(
        &load("case-a", "fmap_left"),
        &load("case-a", "fmap_right"),
        48,
    )
    .unwrap();
    assert_close(
        "volume",
        &volume,
        &load("case-a", "corr_volume").squeeze(1).unwrap(),
        TOL,
    );
}

#[test]
fn initial_topk_is_exactly_equal() {
    let volume = load("case-a", "corr_volume").squeeze(1).unwrap();
    let topk = initial_hypotheses(&volume, 3).unwrap();
    let expected = load("case-a", "init_topk_index")
        .to_dtype(DType::F32)
        .unwrap();
    let diffs = common::abs_diffs(&topk, &expected);
    let wrong = diffs.iter().filter(|&&d| d != 0.0).count();
    assert_eq!(
        wrong,
        0,
        "{wrong} of {} initial hypotheses differ",
        diffs.len()
    );
    // The first iteration starts from exactly these.
    assert_eq!(
        common::abs_diffs(&topk, &it(0, "in_disp_topk"))
            .iter()
            .filter(|&&d| d != 0.0)
            .count(),
        0
    );
}

fn pyramid() -> CostPyramid {
    CostPyramid::new(&load("case-a", "corr_volume").squeeze(1).unwrap(), 2).unwrap()
}

#[test]
fn lookup_matches_at_every_stage_change() {
    let pyramid = pyramid();
    for i in DUMPED {
        let stage = model().config.stage(i);
        let lookup = multi_peak_lookup(&pyramid, &it(i, "in_disp_topk"), stage.radius).unwrap();
        assert_close(
            &format!("lookup it{i:02}"),
            &lookup.corr,
            &it(i, "in_corr"),
            TOL,
        );
    }
}

#[test]
fn update_blocks_match_at_every_stage_change() {
    let m = model();
    let cnet = [0, 1, 2].map(|l| [0, 1].map(|j| load("case-a", &format!("cnet_{l}_{j}"))));
    let (_, gates) = m.context_zqr_convs.split(&cnet).unwrap();
    // The motion encoder's context is the hidden state before the first update.
    let context = it(0, "in_net0");
    for i in DUMPED {
        let stage = m.config.stage(i);
        let mut net = [0, 1, 2].map(|l| it(i, &format!("in_net{l}")));
        let block = &m.update_blocks[stage.update_block];
        let out = block
            .forward(
                &mut net,
                &gates,
                &it(i, "in_corr"),
                &it(i, "in_disp_topk"),
                &context,
                true,
            )
            .unwrap();
        for (l, h) in net.iter().enumerate() {
            assert_close(
                &format!("it{i:02} net{l}"),
                h,
                &it(i, &format!("out_net{l}")),
                TOL,
            );
        }
        assert_close(
            &format!("it{i:02} delta"),
            &out.delta_cost,
            &it(i, "out_delta_cost"),
            TOL,
        );
        assert_close(
            &format!("it{i:02} mask"),
            &out.mask.unwrap(),
            &it(i, "out_mask"),
            TOL,
        );
    }
}

#[test]
fn refinement_and_convex_upsampling_match() {
    let pyramid = pyramid();
    for i in DUMPED {
        let stage = model().config.stage(i);
        let disp_topk = it(i, "in_disp_topk");
        let lookup = multi_peak_lookup(&pyramid, &disp_topk, stage.radius).unwrap();
        let local_cost = lookup.local_cost;
        let refined = refine(
            &local_cost,
            &it(i, "out_delta_cost"),
            &disp_topk,
            stage.radius,
            stage.peaks_kept,
        )
        .unwrap();
        let up = upsample_disparity(&refined.disparity, &it(i, "out_mask"), 4).unwrap();
        assert_close(&format!("it{i:02} upsampled"), &up, &it(i, "disp_up"), TOL);
        if i + 1 < 32 {
            let next = it(i + 1, "in_disp_topk");
            let wrong = common::abs_diffs(&refined.disp_topk, &next)
                .iter()
                .filter(|&&d| d != 0.0)
                .count();
            assert_eq!(wrong, 0, "it{i:02}: {wrong} next hypotheses differ");
        }
    }
}

/// Free running from the images: per-iteration hypotheses and upsampled
/// disparities are compared to show where a drift starts, then the output.
fn end_to_end(case: &str, iters: usize) {
    let (left, right) = (load(case, "image_left"), load(case, "image_right"));
    let mut report = Vec::new();
    let mut observer = |t: &mcstereo::model::IterationTrace| -> candle_core::Result<()> {
        let name = |what: &str| format!("it{:02}_{what}", t.index);
        let topk = diff_stats(t.disp_topk, &load(case, &name("in_disp_topk")), 0.0);
        let up = diff_stats(t.disparity_up, &load(case, &name("disp_up")), 0.01);
        report.push((t.index, topk.2, up.0, up.2));
        Ok(())
    };
    let disp = model()
        .run(&left, &right, iters, Some(&mut observer))
        .unwrap();
    for (i, topk_equal, up_max, up_within) in &report {
        println!(
            "{case} it{i:02}: hypotheses equal {:.4}%, upsampled max diff {up_max:.2e} px, within 0.01 px {:.4}%",
            topk_equal * 100.0,
            up_within * 100.0
        );
    }
    assert_eq!(report.len(), iters, "the observer must see every iteration");
    let expected = load(case, "disparity");
    let (max, median, within) = diff_stats(&disp, &expected, 0.01);
    println!(
        "{case}: max diff {max:.3e} px, median {median:.3e} px, {:.4}% within 0.01 px",
        within * 100.0
    );
    assert!(
        within >= 0.999,
        "{case}: only {:.4}% of pixels within 0.01 px",
        within * 100.0
    );
}

#[test]
fn end_to_end_case_a() {
    end_to_end("case-a", 32);
}

#[test]
fn end_to_end_case_b() {
    end_to_end("case-b", 10);
}

#[test]
fn a_batch_of_two_gives_each_pair_its_own_result() {
    let (l, r) = (load("case-b", "image_left"), load("case-b", "image_right"));
    let single = model().run(&l, &r, 3, None).unwrap();
    // Second item: the pair mirrored in brightness, so the two items differ.
    let (l2, r2) = (
        l.affine(-1.0, 255.0).unwrap(),
        r.affine(-1.0, 255.0).unwrap(),
    );
    let single2 = model().run(&l2, &r2, 3, None).unwrap();
    let batch = model()
        .run(
            &Tensor::cat(&[&l, &l2], 0).unwrap(),
            &Tensor::cat(&[&r, &r2], 0).unwrap(),
            3,
            None,
        )
        .unwrap();
    assert_eq!(batch.dims(), &[2, 1, 96, 160]);
    for (i, one) in [single, single2].iter().enumerate() {
        let (max, _, within) = diff_stats(&batch.narrow(0, i, 1).unwrap(), one, 1e-3);
        assert!(
            within >= 0.999,
            "batch item {i}: {:.3}% within 1e-3 px (max {max:.2e})",
            within * 100.0
        );
    }
}

/// Float32 features (`Precision::F32`, the fast mode) run and stay close to the
/// original, though not as close as the default float64 path: near-tied top-k
/// picks can go the other way. The bounds are what was measured (see README,
/// "Precision") less a margin for rounding differences between machines.
#[test]
fn f32_features_stay_close() {
    let path = common::fixture_path("case-a", "checkpoint.pth");
    let cfg = mcstereo::Config {
        feature_precision: mcstereo::Precision::F32,
        ..mcstereo::Config::default()
    };
    let model = mcstereo::MCStereo::load(&path, &cfg, &candle_core::Device::Cpu).unwrap();
    assert_eq!(model.fnet.dtype(), DType::F32);
    for (case, iters, bound) in [("case-a", 32, F32_WITHIN_A), ("case-b", 10, F32_WITHIN_B)] {
        let (left, right) = (load(case, "image_left"), load(case, "image_right"));
        let disp = model.run(&left, &right, iters, None).unwrap();
        let (max, median, within) = diff_stats(&disp, &load(case, "disparity"), 0.01);
        println!(
            "f32 {case}: max diff {max:.3e} px, median {median:.3e} px, {:.4}% within 0.01 px",
            within * 100.0
        );
        assert!(
            within >= bound,
            "f32 {case}: only {:.4}% within 0.01 px (bound {:.2}%)",
            within * 100.0,
            bound * 100.0
        );
    }
}

/// Measured 99.46 %: one pick of iteration 2 flips and spreads to 0.54 % of the
/// pixels; the bound leaves room for about one more such flip.
const F32_WITHIN_A: f64 = 0.990;
/// Measured 100 %; the bound leaves room for one flip the size of case-a's.
const F32_WITHIN_B: f64 = 0.995;
