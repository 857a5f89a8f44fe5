//! `mcstereo infer`: one pair to one file, or many pairs into a folder.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::Device;
use indicatif::{ProgressBar, ProgressStyle};
use mcstereo::geometry::right_disparity;
use mcstereo::io::{load_image, Colormap, DisparityMap, StereoImage};
use mcstereo::MCStereo;

use super::extras::{self, Camera, Prediction};
use super::output::{self, PngStyle, MAP_EXTENSIONS};
use super::shard::{self, Shard};
use super::{pairs, ModelArgs};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    model: ModelArgs,
    /// Left image(s): a file, a folder, or a quoted glob such as 'data/*/im0.png'.
    #[arg(long, required_unless_present = "pairs")]
    left: Option<String>,
    /// Right image(s), paired with the left ones by sorted name.
    #[arg(long, required_unless_present = "pairs")]
    right: Option<String>,
    /// A text file with one "LEFT RIGHT [OUTPUT]" line per pair, paths
    /// relative to the file's folder; lines without OUTPUT need --output-dir.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["left", "right", "output"])]
    pairs: Option<PathBuf>,
    /// Output file for one pair; its extension picks the format:
    /// .npy (float32 H x W), .pfm (Middlebury), .png (KITTI 16-bit: round(d * 256), 0 = invalid).
    #[arg(long, short)]
    output: Option<PathBuf>,
    /// Output folder for many pairs (created if missing): one file per pair,
    /// named after the left image.
    #[arg(long)]
    output_dir: Option<PathBuf>,
    /// Format of the files written into --output-dir.
    #[arg(long, default_value = "npy", value_parser = ["npy", "pfm", "png"])]
    format: String,
    /// Write .png outputs as 8-bit colour pictures instead of 16-bit maps.
    #[arg(long, num_args = 0..=1, default_missing_value = "turbo", value_name = "COLORMAP")]
    color: Option<Colormap>,
    /// Disparity shown as the top of the colour scale (default: the map's own range).
    #[arg(long)]
    max_disp: Option<f32>,
    /// Refuse images whose padded size exceeds this many pixels (default: what
    /// fits in the memory available now).
    #[arg(long)]
    max_pixels: Option<usize>,
    #[command(flatten)]
    extras: extras::Args,
    /// Only part I (from 0) of N of the sorted pairs: every N-th pair from the
    /// I-th on; the N parts are disjoint and together cover every pair.
    #[arg(long, value_name = "I/N", conflicts_with = "output")]
    shard: Option<Shard>,
    /// Leave a pair alone when all its outputs exist (they are written
    /// atomically, so an existing one is complete).
    #[arg(long)]
    skip_existing: bool,
}

struct Job {
    left: PathBuf,
    right: PathBuf,
    output: PathBuf,
    extras: extras::Paths,
}

impl Job {
    fn outputs(&self) -> impl Iterator<Item = &PathBuf> {
        std::iter::once(&self.output).chain(self.extras.all())
    }
}

/// What a pair needs besides its paths.
struct Run<'a> {
    args: &'a Args,
    camera: Option<Camera>,
    style: PngStyle,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let camera = args.extras.check()?;
    let (jobs, skipped): (Vec<Job>, Vec<Job>) = plan(&args)?
        .into_iter()
        .partition(|job| !(args.skip_existing && job.outputs().all(|p| p.is_file())));
    let style = PngStyle {
        color: args.color,
        max_disp: args.max_disp,
    };
    let cx = Run {
        args: &args,
        camera,
        style,
    };
    if args.output.is_some() {
        let Some(job) = jobs.first() else {
            eprintln!("skipped: every output exists (--skip-existing)");
            return Ok(ExitCode::SUCCESS);
        };
        infer_pair(&args.model.load()?, job, &cx)?;
        let written: Vec<String> = job.outputs().map(|p| p.display().to_string()).collect();
        eprintln!("wrote {}", written.join(", "));
        return Ok(ExitCode::SUCCESS);
    }
    run_batch(&jobs, skipped.len(), &cx)
}

/// Resolves inputs and outputs, refusing bad output paths (and creating
/// --output-dir) before the model loads.
fn plan(args: &Args) -> Result<Vec<Job>> {
    let inputs = inputs(args)?;
    let jobs = match (&args.output, &args.output_dir) {
        (Some(_), Some(_)) => {
            bail!("give --output (one pair) or --output-dir (many pairs), not both")
        }
        (Some(out), None) => {
            let [(left, right, _)]: [_; 1] = inputs.try_into().map_err(|all: Vec<_>| {
                anyhow::anyhow!("--left/--right match {} pairs: use --output-dir", all.len())
            })?;
            vec![Job {
                left,
                right,
                output: out.clone(),
                extras: args.extras.paths(),
            }]
        }
        (None, dir) => {
            if let Some(dir) = dir {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("--output-dir {}: cannot create it", dir.display()))?;
            }
            shard::select(args.shard, inputs)
                .into_iter()
                .map(|(_, (left, right, output))| {
                    let output = match (output, dir) {
                        (Some(output), _) => output,
                        (None, Some(dir)) => dir.join(output_name(&left, &args.format)),
                        (None, None) => bail!(
                            "{}: no output: give --output FILE (one pair), --output-dir DIR, or an OUTPUT column in --pairs",
                            left.display()
                        ),
                    };
                    let extras = args.extras.paths_beside(&output);
                    Ok(Job { left, right, output, extras })
                })
                .collect::<Result<_>>()?
        }
    };
    for job in &jobs {
        output::check_extension("output", &job.output, MAP_EXTENSIONS)?;
        job.outputs()
            .try_for_each(|p| output::check_folder("output", p))?;
    }
    Ok(jobs)
}

/// (left, right, output if listed), sorted so that shards are the same in every job.
fn inputs(args: &Args) -> Result<Vec<(PathBuf, PathBuf, Option<PathBuf>)>> {
    let mut inputs: Vec<_> = match (&args.pairs, &args.left, &args.right) {
        (Some(list), _, _) => pairs::read_list(list, &["LEFT", "RIGHT", "[OUTPUT]"], 1)?
            .into_iter()
            .map(|row| {
                let mut row = row.into_iter();
                let (l, r) = (row.next().expect("LEFT"), row.next().expect("RIGHT"));
                (l, r, row.next())
            })
            .collect(),
        (None, Some(left), Some(right)) => pairs::pair(left, right)?
            .into_iter()
            .map(|(l, r)| (l, r, None))
            .collect(),
        _ => bail!("give --left and --right, or --pairs FILE"),
    };
    inputs.sort();
    Ok(inputs)
}

/// `scene/im0.png` -> `scene_im0.npy`: the parent folder keeps Middlebury-style
/// layouts (every left image is im0.png) from colliding.
fn output_name(left: &Path, format: &str) -> String {
    let stem = left
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("disparity");
    match left
        .parent()
        .and_then(|p| p.file_name())
        .and_then(|p| p.to_str())
    {
        Some(parent) if matches!(stem, "im0" | "left" | "view1") => {
            format!("{parent}_{stem}.{format}")
        }
        _ => format!("{stem}.{format}"),
    }
}

fn infer_pair(model: &MCStereo, job: &Job, cx: &Run) -> Result<()> {
    let args = cx.args;
    let iters = args.model.iters;
    let (left, right) = load_pair(&job.left, &job.right, args.max_pixels)?;
    let want_confidence = job.extras.confidence.is_some();
    let (mut disparity, confidence) = predict(model, &left, &right, iters, want_confidence)?;
    let valid = extras::lr_check(args.extras.lr_check, &mut disparity, || {
        right_disparity(model, &left, &right, iters, &mut |_, _| Ok(()))
    })?;
    let prediction = Prediction {
        disparity,
        confidence,
        valid,
    };
    output::write_disparity(&job.output, &prediction.disparity, cx.style)?;
    extras::write(
        &args.extras,
        &job.extras,
        cx.camera.as_ref(),
        args.color,
        &left,
        &prediction,
    )
}

/// Loads a pair and checks that it has one size and fits in memory.
pub fn load_pair(
    left: &Path,
    right: &Path,
    max_pixels: Option<usize>,
) -> Result<(StereoImage, StereoImage)> {
    let (l, r) = (load_image(left)?, load_image(right)?);
    if (l.width, l.height) != (r.width, r.height) {
        bail!(
            "{} is {}x{} but {} is {}x{}: a stereo pair must have one size",
            left.display(),
            l.width,
            l.height,
            right.display(),
            r.width,
            r.height
        );
    }
    mcstereo::model::memory::check(l.height, l.width, max_pixels)
        .with_context(|| format!("{}", left.display()))?;
    Ok((l, r))
}

/// The disparity of the left image and, if asked, its confidence (one forward pass).
pub fn predict(
    model: &MCStereo,
    left: &StereoImage,
    right: &StereoImage,
    iters: usize,
    confidence: bool,
) -> Result<(DisparityMap, Option<DisparityMap>)> {
    let device = Device::Cpu;
    let (l, r) = (left.to_tensor(&device)?, right.to_tensor(&device)?);
    if !confidence {
        let disparity = model.disparity(&l, &r, iters)?;
        return Ok((DisparityMap::from_tensor(&disparity)?, None));
    }
    let (disparity, confidence) = model.disparity_with_confidence(&l, &r, iters)?;
    Ok((
        DisparityMap::from_tensor(&disparity)?,
        Some(DisparityMap::from_tensor(&confidence)?),
    ))
}

fn run_batch(jobs: &[Job], skipped: usize, cx: &Run) -> Result<ExitCode> {
    let start = Instant::now();
    let mut failures = Vec::new();
    if !jobs.is_empty() {
        let model = cx.args.model.load()?;
        let bar = ProgressBar::new(jobs.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} pairs  {per_sec}  eta {eta}  {msg}")
                .expect("valid template"),
        );
        for job in jobs {
            bar.set_message(job.left.display().to_string());
            if let Err(e) = infer_pair(&model, job, cx) {
                let line = format!("{}: {e:#}", job.left.display());
                bar.println(format!("error: {line}"));
                failures.push(line);
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
    }
    let skipped_note = match skipped {
        0 => String::new(),
        n => format!(", {n} skipped (outputs exist)"),
    };
    eprintln!(
        "{} of {} pairs written{skipped_note} in {:.1} s",
        jobs.len() - failures.len(),
        jobs.len() + skipped,
        start.elapsed().as_secs_f64()
    );
    if failures.is_empty() {
        return Ok(ExitCode::SUCCESS);
    }
    eprintln!("{} failed:", failures.len());
    for f in &failures {
        eprintln!("  {f}");
    }
    Ok(ExitCode::FAILURE)
}
