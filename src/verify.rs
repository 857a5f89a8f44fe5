//! Stage-by-stage comparison with a dump of the original model (a folder laid
//! out like `shared/parity/case-a`, as `convert/dump_reference.py` writes it).
//! Each stage gets the dumped inputs, so an error points at one layer.
//!
//! The pass rules live here, so `mcstereo verify` and the parity tests apply the
//! same ones: a float stage within [`STAGE_TOLERANCE`] relative L2, a top-k
//! pick exactly equal, and free running within [`END_TO_END_MAX_PX`] everywhere
//! with every iteration's hypotheses equal to the dump's.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::error::{Error, Result};
use crate::io::{read_npy_f32, read_npy_i64};
use crate::model::context::ContextOutputs;
use crate::model::correlation::{correlation_volume, initial_hypotheses, CostPyramid};
use crate::model::{BlockGates, IterationTrace, Probe, Step, Want};
use crate::stereo::{MCStereo, Options};
use crate::testing::{max_abs_diff, rel_l2};

/// Relative L2 error a float stage may show and still be float32 noise (the
/// stages measure 1e-7..1e-6; an error in a layer gives 1e-2 or more).
pub const STAGE_TOLERANCE: f64 = 1e-4;
/// The largest end-to-end difference in pixels that passes (measured: 4.6e-5
/// on case-a, 2.3e-5 on case-b).
pub const END_TO_END_MAX_PX: f64 = 1e-3;

/// One row of the report.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageError {
    pub stage: String,
    /// ||ours - original|| / ||original||.
    pub rel_l2: f64,
    pub max_abs: f64,
    /// Integer picks (top-k indices) must be equal; float stages close.
    pub exact: bool,
}

impl StageError {
    pub fn passes(&self) -> bool {
        if self.exact {
            self.max_abs == 0.0
        } else {
            self.rel_l2 <= STAGE_TOLERANCE
        }
    }
}

/// Free running from the dumped images.
#[derive(Debug, Clone)]
pub struct EndToEnd {
    pub iterations: usize,
    /// Largest and median |ours - original| of the output, in pixels.
    pub max_abs: f64,
    pub median_abs: f64,
    /// Fraction of pixels within 0.01 px.
    pub within_0_01: f64,
    /// Per iteration: how many hypotheses differ from the dump's.
    pub hypotheses_differing: Vec<usize>,
}

impl EndToEnd {
    pub fn passes(&self) -> bool {
        self.max_abs <= END_TO_END_MAX_PX && self.hypotheses_differing.iter().all(|&n| n == 0)
    }
}

/// A dump folder.
#[derive(Clone, Debug)]
pub struct Dump {
    dir: PathBuf,
    /// Where [`Dump::load`] puts the arrays.
    device: Device,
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
            device: Device::Cpu,
        })
    }

    /// The same dump, loading onto `device`: a model's inputs must be on its device.
    pub fn on(&self, device: &Device) -> Self {
        Self {
            dir: self.dir.clone(),
            device: device.clone(),
        }
    }

    fn has(&self, name: &str) -> bool {
        self.path(name).is_file()
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.npy"))
    }

    /// A tensor error of the model run on this dump's arrays (one of them
    /// has a shape the model cannot take) names the dump folder.
    fn blame(&self, e: Error) -> Error {
        let reason = match e {
            // The message alone: under RUST_BACKTRACE a backtrace rides along.
            Error::Candle(candle_core::Error::WithBacktrace { inner, .. }) => inner.to_string(),
            Error::Candle(e) => e.to_string(),
            e => return e,
        };
        Error::format(
            &self.dir,
            format!("the model cannot run on this dump's arrays: {reason}"),
        )
    }

    /// A float32 array, or an int64 one converted to float32.
    pub fn load(&self, name: &str) -> Result<Tensor> {
        let path = self.path(name);
        match read_npy_f32(&path) {
            Ok((shape, data)) => Ok(Tensor::from_vec(data, shape, &self.device)?),
            Err(f32_error) => match read_npy_i64(&path) {
                Ok((shape, data)) => {
                    Ok(Tensor::from_vec(data, shape, &self.device)?.to_dtype(DType::F32)?)
                }
                // Both reasons: the array may be a broken float32 one.
                Err(i64_error) => Err(Error::format(
                    &path,
                    format!("neither a float32 array ({f32_error}) nor an int64 one ({i64_error})"),
                )),
            },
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

/// Compares `ours` with the dump's array `name`; an error names its file.
fn compare(stage: String, ours: &Tensor, dump: &Dump, name: &str) -> Result<StageError> {
    Ok(compare_dumped(stage, ours, dump, name)?.0)
}

/// [`compare`], also returning the dumped array, which later stages take in.
fn compare_dumped(
    stage: String,
    ours: &Tensor,
    dump: &Dump,
    name: &str,
) -> Result<(StageError, Tensor)> {
    let theirs = dump.load(name)?;
    let row = compare_with(stage, ours, &theirs, &dump.path(name))?;
    Ok((row, theirs))
}

/// Compares `ours` with `theirs`, read from `file`.
fn compare_with(stage: String, ours: &Tensor, theirs: &Tensor, file: &Path) -> Result<StageError> {
    if ours.dims() != theirs.dims() {
        return Err(Error::format(
            file,
            format!(
                "{stage}: holds shape {:?}, the model gives {:?} (is the dump from another model or image?)",
                theirs.dims(),
                ours.dims()
            ),
        ));
    }
    let named = |e: Error| Error::format(file, format!("{stage}: {e}"));
    Ok(StageError {
        rel_l2: rel_l2(ours, theirs).map_err(named)?,
        max_abs: max_abs_diff(ours, theirs).map_err(named)?,
        exact: false,
        stage,
    })
}

/// A comparison of picks: passes only when equal.
fn compare_picks(stage: String, ours: &Tensor, dump: &Dump, name: &str) -> Result<StageError> {
    let row = compare(stage, ours, dump, name)?;
    Ok(StageError { exact: true, ..row })
}

/// Runs every stage the dump holds and returns its errors, in network order.
pub fn verify(model: &MCStereo, dump: &Dump) -> Result<Vec<StageError>> {
    stages(model, &dump.on(model.device())).map_err(|e| dump.blame(e))
}

fn stages(model: &MCStereo, dump: &Dump) -> Result<Vec<StageError>> {
    let mut rows = Vec::new();
    for side in ["left", "right"] {
        let fmap = model.features(&dump.load(&format!("image_{side}"))?)?;
        rows.push(compare(
            format!("fnet {side}"),
            &fmap,
            dump,
            &format!("fmap_{side}"),
        )?);
    }
    let image = dump.load("image_left")?.affine(2.0 / 255.0, -1.0)?;
    let outputs = model.network().context(&image)?;
    for (l, level) in outputs.iter().enumerate() {
        for (j, out) in level.iter().enumerate() {
            let name = format!("cnet_{l}_{j}");
            rows.push(compare(name.clone(), out, dump, &name)?);
        }
    }
    let depth = model.config().volume_depth();
    let (left, right) = (dump.load("fmap_left")?, dump.load("fmap_right")?);
    let volume = correlation_volume(&left, &right, depth, model.network().tier())?;
    let volume_file = dump.path("corr_volume");
    let dumped_volume = dump
        .load("corr_volume")?
        .squeeze(1)
        .map_err(|e| Error::format(&volume_file, e.to_string()))?;
    rows.push(compare_with(
        "correlation volume".into(),
        &volume,
        &dumped_volume,
        &volume_file,
    )?);
    let topk = initial_hypotheses(&dumped_volume, model.config().peaks)?;
    rows.push(compare_picks(
        "initial top-k".into(),
        &topk,
        dump,
        "init_topk_index",
    )?);
    let load = |l: usize, j: usize| dump.load(&format!("cnet_{l}_{j}"));
    let dumped_cnet = (0..model.config().n_gru_layers)
        .map(|l| Ok([load(l, 0)?, load(l, 1)?]))
        .collect::<Result<_>>()?;
    rows.extend(iterations(model, dump, &dumped_volume, &dumped_cnet)?);
    Ok(rows)
}

/// Each dumped iteration through the model's own step function, from the
/// dump's hypotheses and hidden states, with [`DumpProbe`] comparing every
/// intermediate and going on with the dump's.
fn iterations(
    model: &MCStereo,
    dump: &Dump,
    volume: &Tensor,
    cnet: &ContextOutputs,
) -> Result<Vec<StageError>> {
    let net = model.network();
    let pyramid = CostPyramid::new(volume, model.config().corr_levels)?;
    let gates = net.gates(cnet)?;
    let context = dump.load(&it(0, "in_net0"))?;
    let mut block_gates = BlockGates::new(&gates, &context);
    let mut rows = Vec::new();
    for i in dump.full_iterations() {
        let disp_topk = dump.load(&it(i, "in_disp_topk"))?;
        let load_net = |l: usize| dump.load(&it(i, &format!("in_net{l}")));
        let mut hidden = (0..model.config().n_gru_layers)
            .map(load_net)
            .collect::<Result<Vec<_>>>()?;
        let step = Step {
            index: i,
            gates: &mut block_gates,
            pyramid: &pyramid,
            disp_topk: &disp_topk,
            want: Want {
                mask: true,
                confidence: false,
            },
        };
        let mut probe = DumpProbe {
            dump,
            i,
            rows: &mut rows,
        };
        let (next_topk, output) = net.step(step, &mut hidden, None, &mut probe)?;
        let up = output.ok_or_else(|| Error::bug("an iteration asked for its mask gave none"))?;
        rows.push(compare(
            it(i, "upsampled"),
            &up.disparity,
            dump,
            &it(i, "disp_up"),
        )?);
        let next = it(i + 1, "in_disp_topk");
        if dump.has(&next) {
            rows.push(compare_picks(it(i, "next top-k"), &next_topk, dump, &next)?);
        }
    }
    Ok(rows)
}

/// Compares each intermediate of iteration `i` with the dump's and hands the
/// dump's on, so that an error points at one stage.
struct DumpProbe<'a> {
    dump: &'a Dump,
    i: usize,
    rows: &'a mut Vec<StageError>,
}

impl DumpProbe<'_> {
    fn swap(&mut self, stage: &str, ours: Tensor, name: &str) -> Result<Tensor> {
        let (row, theirs) = compare_dumped(it(self.i, stage), &ours, self.dump, &it(self.i, name))?;
        self.rows.push(row);
        Ok(theirs)
    }
}

impl Probe for DumpProbe<'_> {
    fn correlation(&mut self, corr: Tensor) -> Result<Tensor> {
        self.swap("lookup", corr, "in_corr")
    }

    fn hidden(&mut self, net: &[Tensor]) -> Result<()> {
        for (l, h) in net.iter().enumerate() {
            let (stage, name) = (format!("net{l}"), format!("out_net{l}"));
            let row = compare(it(self.i, &stage), h, self.dump, &it(self.i, &name))?;
            self.rows.push(row);
        }
        Ok(())
    }

    fn delta_cost(&mut self, delta: Tensor) -> Result<Tensor> {
        self.swap("delta cost", delta, "out_delta_cost")
    }

    fn mask(&mut self, mask: Tensor) -> Result<Tensor> {
        self.swap("mask", mask, "out_mask")
    }
}

/// Runs the model freely from the dumped images for `iters` iterations and
/// compares every iteration's hypotheses and the output with the dump.
pub fn end_to_end(model: &MCStereo, dump: &Dump, iters: usize) -> Result<EndToEnd> {
    free_run(model, &dump.on(model.device()), iters).map_err(|e| dump.blame(e))
}

fn free_run(model: &MCStereo, dump: &Dump, iters: usize) -> Result<EndToEnd> {
    let mut hypotheses_differing = Vec::with_capacity(iters);
    let mut observer = |t: &IterationTrace| -> Result<()> {
        let theirs = dump.load(&it(t.index, "in_disp_topk"))?;
        hypotheses_differing.push(count_differing(t.disp_topk, &theirs)?);
        Ok(())
    };
    let (left, right) = (dump.load("image_left")?, dump.load("image_right")?);
    let options = Options {
        iters,
        observer: Some(&mut observer),
        ..Options::default()
    };
    // (B, H, W), as the dump's (B, 1, H, W).
    let disp = model.run(&left, &right, options)?.disparity.unsqueeze(1)?;
    let theirs = dump.load("disparity")?;
    let max_abs = max_abs_diff(&disp, &theirs)?;
    let mut diffs = abs_diffs(&disp, &theirs)?;
    diffs.sort_by(f64::total_cmp);
    let within = diffs.iter().filter(|&&d| d <= 0.01).count();
    Ok(EndToEnd {
        iterations: iters,
        max_abs,
        median_abs: diffs.get(diffs.len() / 2).copied().unwrap_or(0.0),
        within_0_01: within as f64 / diffs.len().max(1) as f64,
        hypotheses_differing,
    })
}

fn abs_diffs(ours: &Tensor, theirs: &Tensor) -> Result<Vec<f64>> {
    let flat = |t: &Tensor| t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>();
    let (a, b) = (flat(ours)?, flat(theirs)?);
    if a.len() != b.len() {
        return Err(Error::input(
            "the dump's disparity has another size than its images",
        ));
    }
    Ok(a.iter().zip(&b).map(|(x, y)| (x - y).abs()).collect())
}

fn count_differing(ours: &Tensor, theirs: &Tensor) -> Result<usize> {
    Ok(abs_diffs(ours, theirs)?
        .iter()
        .filter(|&&d| d != 0.0)
        .count())
}

/// The number of iterations the dump ran (its highest `itNN_in_disp_topk`
/// + 1; a lean dump keeps `itNN_disp_up` only where it keeps everything).
pub fn dumped_iterations(dump: &Dump) -> usize {
    (0..10_000)
        .take_while(|&i| dump.has(&it(i, "in_disp_topk")))
        .count()
}
