//! `mcstereo infer`: one pair to one file, or many pairs into a folder.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::Device;
use indicatif::{ProgressBar, ProgressStyle};
use mcstereo::io::{load_image, Colormap, DisparityMap};
use mcstereo::MCStereo;

use super::output::{self, PngStyle};
use super::{pairs, ModelArgs};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    model: ModelArgs,
    /// Left image(s): a file, a folder, or a quoted glob such as 'data/*/im0.png'.
    #[arg(long)]
    left: String,
    /// Right image(s), paired with the left ones by sorted name.
    #[arg(long)]
    right: String,
    /// Output file for one pair; its extension picks the format:
    /// .npy (float32 H x W), .pfm (Middlebury), .png (KITTI 16-bit: round(d * 256), 0 = invalid).
    #[arg(long, short)]
    output: Option<PathBuf>,
    /// Output folder for many pairs: one file per pair, named after the left image.
    #[arg(long)]
    output_dir: Option<PathBuf>,
    /// Format of the files written into --output-dir.
    #[arg(long, default_value = "npy", value_parser = ["npy", "pfm", "png"])]
    format: String,
    /// Write .png outputs as 8-bit colour pictures instead of KITTI 16-bit maps.
    #[arg(long, num_args = 0..=1, default_missing_value = "turbo", value_name = "COLORMAP")]
    color: Option<Colormap>,
    /// Disparity shown as the top of the colour scale (default: the map's own range).
    #[arg(long)]
    max_disp: Option<f32>,
    /// Refuse images whose padded size exceeds this many pixels (default: what
    /// fits in the memory available now).
    #[arg(long)]
    max_pixels: Option<usize>,
}

struct Job {
    left: PathBuf,
    right: PathBuf,
    output: PathBuf,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let jobs = plan(&args)?;
    let model = args.model.load()?;
    let png = PngStyle {
        color: args.color,
        max_disp: args.max_disp,
    };
    if jobs.len() == 1 {
        let job = &jobs[0];
        infer_pair(&model, job, &args, png)?;
        eprintln!("wrote {}", job.output.display());
        return Ok(ExitCode::SUCCESS);
    }
    run_batch(&model, &jobs, &args, png)
}

/// Resolves inputs and outputs, refusing bad output paths before any work.
fn plan(args: &Args) -> Result<Vec<Job>> {
    let pairs = pairs::pair(&args.left, &args.right)?;
    let jobs: Vec<Job> = match (&args.output, &args.output_dir) {
        (Some(_), Some(_)) => {
            bail!("give --output (one pair) or --output-dir (many pairs), not both")
        }
        (Some(out), None) if pairs.len() == 1 => {
            let (left, right) = pairs.into_iter().next().expect("one pair");
            vec![Job {
                left,
                right,
                output: out.clone(),
            }]
        }
        (Some(_), None) => bail!(
            "--left/--right match {} pairs: use --output-dir",
            pairs.len()
        ),
        (None, Some(dir)) => {
            if !dir.is_dir() {
                bail!("--output-dir {}: no such folder", dir.display());
            }
            pairs
                .into_iter()
                .map(|(left, right)| {
                    let output = dir.join(output_name(&left, &args.format));
                    Job {
                        left,
                        right,
                        output,
                    }
                })
                .collect()
        }
        (None, None) => bail!("give --output FILE (.npy, .pfm or .png) or --output-dir DIR"),
    };
    for job in &jobs {
        output::check_extension(&job.output)?;
    }
    Ok(jobs)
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

fn infer_pair(model: &MCStereo, job: &Job, args: &Args, png: PngStyle) -> Result<()> {
    let map = disparity(
        model,
        &job.left,
        &job.right,
        args.model.iters,
        args.max_pixels,
    )?;
    output::write(&job.output, &map, png)
}

/// Loads a pair, checks it, and returns the disparity of the left image.
pub fn disparity(
    model: &MCStereo,
    left: &Path,
    right: &Path,
    iters: usize,
    max_pixels: Option<usize>,
) -> Result<DisparityMap> {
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
    let device = Device::Cpu;
    let disp = model.disparity(&l.to_tensor(&device)?, &r.to_tensor(&device)?, iters)?;
    Ok(DisparityMap::from_tensor(&disp)?)
}

fn run_batch(model: &MCStereo, jobs: &[Job], args: &Args, png: PngStyle) -> Result<ExitCode> {
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} pairs  {per_sec}  eta {eta}  {msg}")
            .expect("valid template"),
    );
    let start = Instant::now();
    let mut failures = Vec::new();
    for job in jobs {
        bar.set_message(job.left.display().to_string());
        if let Err(e) = infer_pair(model, job, args, png) {
            let line = format!("{}: {e:#}", job.left.display());
            bar.println(format!("error: {line}"));
            failures.push(line);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let done = jobs.len() - failures.len();
    eprintln!(
        "{done} of {} pairs written in {:.1} s",
        jobs.len(),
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
