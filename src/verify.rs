//! Stage-by-stage comparison with a dump of the original model (a folder laid
//! out like `shared/parity/case-a`, as `convert/dump_reference.py` writes it).
//! Each stage gets the dumped inputs, so an error points at one layer.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::error::{Error, Result};
use crate::io::{read_npy_f32, read_npy_i64};
use crate::model::correlation::{correlation_volume, initial_hypotheses, CostPyramid};
use crate::model::lookup::multi_peak_lookup;
use crate::model::update::refine;
use crate::model::upsample::upsample_disparity;
use crate::model::MCStereo;

/// One row of the report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageError {
    pub stage: String,
    /// ||ours - original|| / ||original||.
    pub rel_l2: f64,
    pub max_abs: f64,
}

/// A dump folder.
pub struct Dump {
    dir: PathBuf,
}

impl Dump {
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.join("image_left.npy").is_file() {
            return Err(Error::format(
                dir,
                "is not a dump folder (no image_left.npy); see convert/dump_reference.py",
            ));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    fn has(&self, name: &str) -> bool {
        self.dir.join(format!("{name}.npy")).is_file()
    }

    /// A float32 array, or an int64 one converted to float32.
    pub fn load(&self, name: &str) -> Result<Tensor> {
        let path = self.dir.join(format!("{name}.npy"));
        match read_npy_f32(&path) {
            Ok((shape, data)) => Ok(Tensor::from_vec(data, shape, &Device::Cpu)?),
            Err(_) => {
                let (shape, data) = read_npy_i64(&path)?;
                Ok(Tensor::from_vec(data, shape, &Device::Cpu)?.to_dtype(DType::F32)?)
            }
        }
    }

    /// Iterations whose update-block inputs and outputs were dumped.
    fn full_iterations(&self) -> Vec<usize> {
        (0..dumped_iterations(self))
            .filter(|&i| self.has(&it(i, "in_corr")))
            .collect()
    }
}

fn it(i: usize, name: &str) -> String {
    format!("it{i:02}_{name}")
}

fn compare(stage: String, ours: &Tensor, theirs: &Tensor) -> Result<StageError> {
    if ours.dims() != theirs.dims() {
        return Err(Error::input(format!(
            "{stage}: shape {:?} but the dump has {:?}",
            ours.dims(),
            theirs.dims()
        )));
    }
    let a = ours.to_dtype(DType::F64)?;
    let b = theirs.to_dtype(DType::F64)?;
    let diff = (&a - &b)?;
    let num = diff.sqr()?.sum_all()?.to_scalar::<f64>()?;
    let den = b.sqr()?.sum_all()?.to_scalar::<f64>()?;
    let max_abs = diff.abs()?.max_all()?.to_scalar::<f64>()?;
    Ok(StageError {
        stage,
        rel_l2: (num / den.max(f64::MIN_POSITIVE)).sqrt(),
        max_abs,
    })
}

/// Runs every stage the dump holds and returns its errors, in network order.
pub fn verify(model: &MCStereo, dump: &Dump) -> Result<Vec<StageError>> {
    let mut rows = Vec::new();
    for side in ["left", "right"] {
        let fmap = model.features(&dump.load(&format!("image_{side}"))?)?;
        rows.push(compare(
            format!("fnet {side}"),
            &fmap,
            &dump.load(&format!("fmap_{side}"))?,
        )?);
    }
    let image = dump.load("image_left")?.affine(2.0 / 255.0, -1.0)?;
    let outputs = model.cnet.forward(&image)?;
    for (l, level) in outputs.iter().enumerate() {
        for (j, out) in level.iter().enumerate() {
            rows.push(compare(
                format!("cnet_{l}_{j}"),
                out,
                &dump.load(&format!("cnet_{l}_{j}"))?,
            )?);
        }
    }
    let depth = model.config.volume_depth();
    let volume = correlation_volume(&dump.load("fmap_left")?, &dump.load("fmap_right")?, depth)?;
    let dumped_volume = dump.load("corr_volume")?.squeeze(1)?;
    rows.push(compare(
        "correlation volume".into(),
        &volume,
        &dumped_volume,
    )?);
    let topk = initial_hypotheses(&dumped_volume, model.config.peaks)?;
    rows.push(compare(
        "initial top-k".into(),
        &topk,
        &dump.load("init_topk_index")?,
    )?);
    let load = |l: usize, j: usize| dump.load(&format!("cnet_{l}_{j}"));
    let dumped_cnet = [
        [load(0, 0)?, load(0, 1)?],
        [load(1, 0)?, load(1, 1)?],
        [load(2, 0)?, load(2, 1)?],
    ];
    rows.extend(iterations(model, dump, &dumped_volume, &dumped_cnet)?);
    Ok(rows)
}

fn iterations(
    model: &MCStereo,
    dump: &Dump,
    volume: &Tensor,
    cnet: &crate::model::context::ContextOutputs,
) -> Result<Vec<StageError>> {
    let pyramid = CostPyramid::new(volume, model.config.corr_levels)?;
    let (_, gates) = model.context_zqr_convs.split(cnet)?;
    let context = dump.load(&it(0, "in_net0"))?;
    let mut rows = Vec::new();
    for i in dump.full_iterations() {
        let stage = model.config.stage(i);
        let disp_topk = dump.load(&it(i, "in_disp_topk"))?;
        let lookup = multi_peak_lookup(&pyramid, &disp_topk, stage.radius)?;
        let corr = dump.load(&it(i, "in_corr"))?;
        rows.push(compare(it(i, "lookup"), &lookup.corr, &corr)?);
        let load_net = |l: usize| dump.load(&it(i, &format!("in_net{l}")));
        let mut net = [load_net(0)?, load_net(1)?, load_net(2)?];
        let block = &model.update_blocks[stage.update_block];
        let out = block.forward(&mut net, &gates, &corr, &disp_topk, &context, true)?;
        for (l, h) in net.iter().enumerate() {
            rows.push(compare(
                it(i, &format!("net{l}")),
                h,
                &dump.load(&it(i, &format!("out_net{l}")))?,
            )?);
        }
        let delta = dump.load(&it(i, "out_delta_cost"))?;
        rows.push(compare(it(i, "delta cost"), &out.delta_cost, &delta)?);
        let mask = dump.load(&it(i, "out_mask"))?;
        let our_mask = out
            .mask
            .ok_or_else(|| Error::input("the update block returned no mask"))?;
        rows.push(compare(it(i, "mask"), &our_mask, &mask)?);
        let refined = refine(
            &lookup.local_cost,
            &delta,
            &disp_topk,
            stage.radius,
            stage.peaks_kept,
        )?;
        let up = upsample_disparity(&refined.disparity, &mask, model.config.factor())?;
        rows.push(compare(
            it(i, "upsampled"),
            &up,
            &dump.load(&it(i, "disp_up"))?,
        )?);
    }
    Ok(rows)
}

/// Free-running end to end: the fraction of pixels within `tol` px of the dump's
/// `disparity`, and the largest difference.
pub fn end_to_end(model: &MCStereo, dump: &Dump, iters: usize, tol: f32) -> Result<(f64, f32)> {
    let disp = model.run(
        &dump.load("image_left")?,
        &dump.load("image_right")?,
        iters,
        None,
    )?;
    let ours = disp.flatten_all()?.to_vec1::<f32>()?;
    let theirs = dump.load("disparity")?.flatten_all()?.to_vec1::<f32>()?;
    if ours.len() != theirs.len() {
        return Err(Error::input(
            "the dump's disparity has another size than its images",
        ));
    }
    let diffs: Vec<f32> = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (a - b).abs())
        .collect();
    let within = diffs.iter().filter(|&&d| d <= tol).count() as f64 / diffs.len() as f64;
    Ok((within, diffs.iter().copied().fold(0.0, f32::max)))
}

/// The number of iterations the dump ran (its highest `itNN_disp_up` + 1).
pub fn dumped_iterations(dump: &Dump) -> usize {
    (0..10_000)
        .take_while(|&i| dump.has(&it(i, "disp_up")))
        .count()
}
