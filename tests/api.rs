//! `MCStereo::run` with `Options` is the one way to run the model: the
//! progress callback sees (1, n) .. (n, n) after each iteration, the
//! confidence comes from the same pass without changing a bit of the
//! disparity.

mod common;

use candle_core::Tensor;
use common::{fixture_path, load};
use mcstereo::{MCStereo, Options};

fn model() -> MCStereo {
    MCStereo::builder()
        .threads(2)
        .load(fixture_path("case-a", "checkpoint.pth"))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn pair() -> (Tensor, Tensor) {
    (load("case-b", "image_left"), load("case-b", "image_right"))
}

fn bits(t: &Tensor) -> Vec<u32> {
    let values: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
    values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn progress_is_called_after_each_iteration_from_1_to_n() {
    let (model, (l, r)) = (model(), pair());
    let mut seen = Vec::new();
    let mut progress = |i: usize, n: usize| {
        seen.push((i, n));
        Ok(())
    };
    let options = Options {
        iters: 3,
        progress: Some(&mut progress),
        ..Options::default()
    };
    model.run(&l, &r, options).unwrap();
    assert_eq!(seen, [(1, 3), (2, 3), (3, 3)]);
}

#[test]
fn the_confidence_leaves_the_disparity_bit_identical() {
    let (model, (l, r)) = (model(), pair());
    let options = Options {
        iters: 2,
        confidence: true,
        ..Options::default()
    };
    let out = model.run(&l, &r, options).unwrap();
    let confidence = out.confidence.expect("asked for");
    assert_eq!(confidence.dims(), &[1, 96, 160]);
    let values: Vec<f32> = confidence.flatten_all().unwrap().to_vec1().unwrap();
    assert!(values.iter().all(|c| (0.0..=1.0).contains(c)));
    assert_eq!(
        bits(&out.disparity),
        bits(&model.disparity(&l, &r, 2).unwrap())
    );
    let plain = model.run(
        &l,
        &r,
        Options {
            iters: 2,
            ..Options::default()
        },
    );
    assert!(plain.unwrap().confidence.is_none());
}
