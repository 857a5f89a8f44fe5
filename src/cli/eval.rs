//! `mcstereo eval`: benchmark metrics over a dataset, or a merge of shards' results.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use mcstereo::eval::sparsification::{sparsification, STEPS};
use mcstereo::eval::{self, EvalPair};
use mcstereo::predict::{predict, Request};
use mcstereo::MCStereo;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use super::plan::{resolve, Plan};
use super::report::{self, PairRecord, Report};
use super::shard::{self, Shard};
use super::{pairs, ModelArgs};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Dataset {
    /// Scene folders with im0.png, im1.png, disp0GT.pfm (inf = unknown).
    Middlebury,
    /// training/image_2, image_3 and disp_occ_0 (16-bit PNG, 0 = unknown).
    Kitti2015,
    /// Scene folders with im0.png, im1.png, disp0GT.pfm.
    Eth3d,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, value_enum, requires = "root", conflicts_with = "pairs")]
    dataset: Option<Dataset>,
    /// The dataset's root folder.
    #[arg(long)]
    root: Option<PathBuf>,
    /// A text file with one "LEFT RIGHT GROUND_TRUTH" line per pair (.pfm, .png or .npy ground truth).
    #[arg(long)]
    pairs: Option<PathBuf>,
    #[command(flatten)]
    model: ModelArgs,
    /// Refuse images whose padded size exceeds this many pixels.
    #[arg(long, value_parser = super::parse_count)]
    max_pixels: Option<usize>,
    /// Also score the model's confidence: the area under the sparsification
    /// curve of EPE (AUC, px) and the optimal AUC (pixels ranked by true error).
    #[arg(long)]
    confidence: bool,
    /// Only part I (from 0) of N of the sorted pairs (see `infer --shard`).
    #[arg(long, value_name = "I/N")]
    shard: Option<Shard>,
    /// Also write one JSON line per pair and one with the totals to FILE, for --merge.
    #[arg(long, value_name = "FILE")]
    json_out: Option<PathBuf>,
    /// Combine the --json-out files of all shards into the table and JSON of
    /// one unsharded run (runs no model).
    #[arg(long, value_name = "FILE", num_args = 1..,
          conflicts_with_all = ["dataset", "root", "pairs", "shard", "confidence", "weights"])]
    merge: Vec<PathBuf>,
}

pub fn run(args: Args) -> Result<ExitCode> {
    args.model.check()?;
    super::stdout::ensure_open()?;
    if !args.merge.is_empty() {
        let mut plan = Plan::default();
        for file in &args.merge {
            plan.input("a --merge file", file);
        }
        check_json_out(plan, &args)?;
        let (records, listed, run) = report::read_shards(&args.merge)?;
        let confidence = records.iter().any(|r| r.sparsification.is_some());
        let mut report = Report::new(confidence, listed, run)?;
        for record in records {
            report.add(record)?;
        }
        return report.finish(args.json_out.as_deref());
    }
    let mut pairs = match (&args.dataset, &args.root, &args.pairs) {
        (Some(d), Some(root), None) => discover(*d, root)?,
        (None, _, Some(list)) => read_pair_list(list)?,
        _ => bail!("give --dataset NAME --root DIR, --pairs FILE, or --merge FILE..."),
    };
    pairs.sort_by(|a, b| a.left.cmp(&b.left));
    let mut plan = Plan::default();
    plan.weights(args.model.weights.as_deref());
    if let Some(list) = &args.pairs {
        plan.input("the --pairs file", list);
    }
    for pair in &pairs {
        plan.input(format!("the left image of {}", pair.name), &pair.left);
        plan.input(format!("the right image of {}", pair.name), &pair.right);
        plan.input(format!("the ground truth of {}", pair.name), &pair.gt);
    }
    check_json_out(plan, &args)?;
    let listed = pairs.len();
    let model = args.model.load()?.with_max_pixels(args.max_pixels);
    let run = run_record(&args, &model, &pairs)?;
    let mut report = Report::new(args.confidence, listed, Some(run))?;
    for (index, pair) in shard::select(args.shard, pairs) {
        let record = match score(&model, &pair, &args) {
            Ok((counts, sparsification)) => {
                PairRecord::scored(index, pair.name, counts, sparsification)
            }
            Err(e) => PairRecord::failed(index, pair.name, format!("{e:#}")),
        };
        report.add(record)?;
    }
    report.finish(args.json_out.as_deref())
}

/// Checks `--json-out` against the run's inputs and its folder, before any work.
fn check_json_out(mut plan: Plan, args: &Args) -> Result<()> {
    if let Some(out) = &args.json_out {
        plan.output("--json-out", out, "the run");
    }
    plan.check()
}

/// What makes the `--json-out` files of shards parts of one run, for
/// `--merge` to compare: the weights (and their SHA-256), iterations,
/// precision, whether confidence is scored, the dataset and its root (or the
/// pair list), and the SHA-256 of the sorted pair list.
fn run_record(args: &Args, model: &MCStereo, pairs: &[EvalPair]) -> Result<Value> {
    let (dataset, root) = match (&args.dataset, &args.root, &args.pairs) {
        (Some(d), Some(root), _) => (format!("{d:?}").to_lowercase(), root),
        (_, _, Some(list)) => ("pairs".to_string(), list),
        _ => bail!("give --dataset NAME --root DIR or --pairs FILE"),
    };
    let mut list = Sha256::new();
    for p in pairs {
        for field in [
            PathBuf::from(&p.name),
            resolve(&p.left),
            resolve(&p.right),
            resolve(&p.gt),
        ] {
            list.update(field.as_os_str().as_encoded_bytes());
            list.update([0]);
        }
    }
    Ok(json!({
        "weights": args.model.weights,
        "weights_sha256": args.model.weights.as_deref().map(weights_sha256).transpose()?,
        "iterations": args.model.iters,
        "precision": model.config().feature_precision,
        "confidence": args.confidence,
        "dataset": dataset,
        "root": resolve(root),
        "pair_list_sha256": hex(&list.finalize()),
    }))
}

/// SHA-256 of a weights file, or of a folder's files in name order; `None`
/// for a hub id (no local file).
fn weights_sha256(weights: &str) -> Result<Option<String>> {
    let path = Path::new(weights);
    let mut files = match std::fs::read_dir(path) {
        Ok(entries) => entries.filter_map(|e| Some(e.ok()?.path())).collect(),
        Err(_) if path.is_file() => vec![path.to_path_buf()],
        Err(_) => return Ok(None),
    };
    files.sort();
    let mut hash = Sha256::new();
    for f in files.iter().filter(|f| f.is_file()) {
        let mut file =
            std::fs::File::open(f).with_context(|| format!("--weights {}", f.display()))?;
        std::io::copy(&mut file, &mut hash)
            .with_context(|| format!("--weights {}", f.display()))?;
    }
    Ok(Some(hex(&hash.finalize())))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// One pair's error counts and, with --confidence, its sparsification.
fn score(
    model: &MCStereo,
    pair: &EvalPair,
    args: &Args,
) -> Result<(
    eval::ErrorCounts,
    Option<eval::sparsification::Sparsification>,
)> {
    let (left, right) = super::infer::load_pair(&pair.left, &pair.right, args.max_pixels)?;
    let gt = mcstereo::io::read_disparity(&pair.gt)?;
    if gt.size != left.size {
        bail!(
            "the ground truth {} is {} but the images are {}",
            pair.gt.display(),
            gt.size,
            left.size
        );
    }
    let request = Request {
        confidence: args.confidence,
        ..Request::new(args.model.iters)
    };
    let prediction = predict(model, &left, &right, &request, &mut |_, _| Ok(()))?;
    let (pred, confidence) = (prediction.disparity, prediction.confidence);
    let counts = eval::error_counts(&pred, &gt, None)?;
    let sparsification = match &confidence {
        Some(c) => sparsification(&pred, &gt, c, None, STEPS)?,
        None => None,
    };
    Ok((counts, sparsification))
}

fn discover(dataset: Dataset, root: &Path) -> Result<Vec<EvalPair>> {
    let pairs = match dataset {
        Dataset::Middlebury => eval::middlebury_pairs(root)?,
        Dataset::Kitti2015 => eval::kitti2015_pairs(root)?,
        Dataset::Eth3d => eval::eth3d_pairs(root)?,
    };
    if pairs.is_empty() {
        bail!("--root {}: no pairs found", root.display());
    }
    Ok(pairs)
}

fn read_pair_list(list: &Path) -> Result<Vec<EvalPair>> {
    let rows = pairs::read_list(list, &["LEFT", "RIGHT", "GROUND_TRUTH"], 0)?;
    let base = list.parent().unwrap_or(Path::new("."));
    Ok(rows
        .into_iter()
        .map(|row| {
            let [left, right, gt]: [PathBuf; 3] = row.try_into().expect("3 columns");
            let name = left
                .strip_prefix(base)
                .unwrap_or(&left)
                .display()
                .to_string();
            EvalPair {
                name,
                left,
                right,
                gt,
                nocc_mask: None,
            }
        })
        .collect())
}
