//! `mcstereo infer`: one pair to one file, or many pairs into a folder.

use std::ffi::{OsStr, OsString};
use std::path::{Component, Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use mcstereo::io::{load_image, read_image_header, Colormap, MapFormat, Size, StereoImage};
use mcstereo::message::Escaped;
use mcstereo::predict::{predict, Request};
use mcstereo::MCStereo;

use super::extras::{self, Camera};
use super::output::{self, PngStyle};
use super::pair_outputs::{self, PairOutputs};
use super::plan::Plan;
use super::shard::{self, Shard};
use super::stderr::errln;
use super::{pairs, rig, ModelArgs};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    model: ModelArgs,
    /// Left image(s): a file, a folder, or a quoted glob such as 'data/*/im0.png'.
    #[arg(long, required_unless_present_any = ["pairs", "bag"])]
    left: Option<String>,
    /// Right image(s), paired with the left ones by name: the same path below
    /// the folder (or the glob's folders), with the last left/right marker
    /// (im0/im1, image_2/image_3, left/right, _L/_R, cam0/cam1) set aside.
    #[arg(long, required_unless_present_any = ["pairs", "bag"])]
    right: Option<String>,
    /// Run the pairs found even when some images have no partner by name
    /// (they are still listed); without it they are an error.
    #[arg(long, conflicts_with = "pairs")]
    allow_unpaired: bool,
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
    /// Format of the files written into --output-dir [default: npy].
    #[arg(long, value_parser = MapFormat::EXTENSIONS)]
    format: Option<String>,
    /// Name each file in --output-dir after the left image's path below the
    /// folder common to all left images, `/` as `_`, its extension kept
    /// (`c1/scene/im0.png` -> `c1_scene_im0.png.npy`): for inputs whose
    /// names collide.
    #[arg(long, requires = "output_dir")]
    name_from_path: bool,
    /// Write .png outputs as 8-bit colour pictures instead of 16-bit maps
    /// [default colormap, for a bare --color: turbo].
    #[arg(long, num_args = 0..=1, default_missing_value = "turbo", value_name = "COLORMAP",
          value_parser = colormap_parser())]
    color: Option<Colormap>,
    /// Disparity shown as the top of the --color scale, > 0 (default: the map's own range).
    #[arg(long, value_parser = parse_positive)]
    max_disp: Option<f32>,
    /// Refuse images whose padded size exceeds this many pixels (default: what
    /// fits in the memory available now).
    #[arg(long, value_parser = super::parse_count)]
    max_pixels: Option<usize>,
    #[command(flatten)]
    extras: extras::Args,
    #[command(flatten)]
    rectify: rig::InferArgs,
    /// Only part I (from 0) of N of the sorted pairs: every N-th pair from the
    /// I-th on; the N parts are disjoint and together cover every pair.
    #[arg(long, value_name = "I/N", conflicts_with = "output")]
    shard: Option<Shard>,
    /// Leave a pair alone when all its outputs exist (a pair is committed
    /// whole, its disparity last, so such a pair is complete).
    #[arg(long)]
    skip_existing: bool,
    #[command(flatten)]
    bag: super::bag::Args,
}

struct Job {
    left: PathBuf,
    right: PathBuf,
    outputs: PairOutputs,
}

/// What a pair needs besides its paths.
struct Run<'a> {
    args: &'a Args,
    camera: Option<Camera>,
    style: PngStyle,
}

fn colormap_parser() -> impl clap::builder::TypedValueParser<Value = Colormap> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(["turbo", "gray"])
        .try_map(|name| name.parse::<Colormap>().map_err(|e| e.to_string()))
}

fn parse_positive(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("'{s}' is not a finite number > 0")),
    }
}

pub fn run(args: Args) -> Result<ExitCode> {
    if let (Some(_), Some(output)) = (&args.bag.bag, &args.output) {
        return super::bag::run(
            &args.bag,
            &args.model,
            &args.extras,
            output,
            args.max_pixels,
        );
    }
    args.model.check()?;
    let calib = args.extras.calib.as_deref();
    let rig = rig::Rectify::for_infer(&args.rectify, calib, args.extras.calib_scale.is_some())?;
    let camera = args.extras.check(args.color.is_some(), rig)?;
    let (jobs, skipped): (Vec<Job>, Vec<Job>) = plan(&args, camera.as_ref())?
        .into_iter()
        .partition(|job| !(args.skip_existing && job.outputs.complete()));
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
            errln!("skipped: every output exists (--skip-existing)")?;
            return Ok(ExitCode::SUCCESS);
        };
        let model = args.model.load()?.with_max_pixels(args.max_pixels);
        infer_pair(&model, job, &cx)?;
        let written: Vec<String> = job.outputs.all().map(|p| p.display().to_string()).collect();
        errln!("wrote {}", written.join(", "))?;
        return Ok(ExitCode::SUCCESS);
    }
    run_batch(&jobs, skipped.len(), &cx)
}

/// Resolves every pair's inputs and outputs and checks them as one plan (see
/// [`Plan`]), then creates --output-dir: all before the model loads. The
/// plan covers every pair, not only this shard's, so that shards cannot
/// overwrite each other's outputs.
fn plan(args: &Args, camera: Option<&Camera>) -> Result<Vec<Job>> {
    let inputs = inputs(args)?;
    let jobs = match (&args.output, &args.output_dir) {
        (Some(_), Some(_)) => {
            bail!("give --output (one pair) or --output-dir (many pairs), not both")
        }
        (Some(out), None) => {
            let [(left, right, _)]: [_; 1] = inputs.try_into().map_err(|all: Vec<_>| {
                anyhow::anyhow!("--left/--right match {} pairs: use --output-dir", all.len())
            })?;
            // Before the model loads: a FIFO or a device is no image.
            mcstereo::io::check_regular_file(&left)?;
            mcstereo::io::check_regular_file(&right)?;
            let outputs = PairOutputs {
                disparity: out.clone(),
                extras: args.extras.paths(),
            };
            vec![Job {
                left,
                right,
                outputs,
            }]
        }
        (None, dir) => batch_jobs(args, inputs, dir.as_deref())?,
    };
    check_options(args, &jobs)?;
    if let Some(camera) = camera {
        check_image_sizes(camera, &jobs)?;
    }
    let mut plan = Plan::default();
    plan.weights(args.model.weights.as_deref());
    if let Some(list) = &args.pairs {
        plan.input("the --pairs file", list);
    }
    if let Some(calib) = &args.extras.calib {
        plan.input("the --calib file", calib);
    }
    if let Some(dir) = &args.output_dir {
        plan.creates(dir);
    }
    for job in &jobs {
        let pair = plan.pair(&job.left, &job.right);
        job.outputs.plan(&mut plan, &pair)?;
    }
    plan.check()?;
    if let Some(dir) = &args.output_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--output-dir {}: cannot create it", dir.display()))?;
    }
    pair_outputs::remove_leftovers(jobs.iter().map(|j| &j.outputs));
    Ok(shard::select(args.shard, jobs)
        .into_iter()
        .map(|(_, job)| job)
        .collect())
}

/// The jobs of a batch: each output from the --pairs OUTPUT column or named
/// in --output-dir.
fn batch_jobs(
    args: &Args,
    inputs: Vec<(PathBuf, PathBuf, Option<PathBuf>)>,
    dir: Option<&Path>,
) -> Result<Vec<Job>> {
    let lefts: Vec<&Path> = inputs.iter().map(|(l, _, _)| l.as_path()).collect();
    let base = common_folder(&lefts);
    let format = args.format.as_deref().unwrap_or("npy");
    let mut named_by_format = false;
    let jobs = inputs
        .into_iter()
        .map(|(left, right, output)| {
            let output = match (output, dir) {
                (Some(output), _) => output,
                (None, Some(dir)) => {
                    named_by_format = true;
                    let name = match args.name_from_path {
                        true => name_from_path(&left, &base, format),
                        false => output_name(&left, format),
                    };
                    dir.join(name)
                }
                (None, None) => bail!(
                    "{}: no output: give --output FILE (one pair), --output-dir DIR, or an OUTPUT column in --pairs",
                    left.display()
                ),
            };
            let extras = args.extras.paths_beside(&output);
            let outputs = PairOutputs { disparity: output, extras };
            Ok(Job { left, right, outputs })
        })
        .collect::<Result<Vec<_>>>()?;
    if args.format.is_some() && !named_by_format {
        bail!("--format names the files written into --output-dir, and every output of this run is named in --pairs: drop --format");
    }
    Ok(jobs)
}

/// Refuses the output options that would do nothing in this run.
fn check_options(args: &Args, jobs: &[Job]) -> Result<()> {
    if args.format.is_some() && args.output.is_some() {
        bail!("--format names the files written into --output-dir; with --output the extension picks the format: drop --format");
    }
    let png = |p: &Option<PathBuf>| p.as_deref().is_some_and(output::is_png);
    let png_disparity = jobs.iter().any(|j| output::is_png(&j.outputs.disparity));
    let any_png = png_disparity
        || jobs.iter().any(|j| {
            let extras = &j.outputs.extras;
            png(&extras.confidence) || png(&extras.depth)
        });
    if args.color.is_some() && !any_png {
        bail!("--color changes only .png outputs (disparity, --confidence, --depth), and this run writes none: drop --color or write a .png");
    }
    if args.max_disp.is_some() && !(args.color.is_some() && png_disparity) {
        bail!("--max-disp sets the top of the --color scale of a .png disparity: add --color and a .png output, or drop --max-disp");
    }
    Ok(())
}

/// Refuses a calibration of another size than a pair's images, reading only
/// the images' headers (a pair whose header cannot be read fails on its own later).
fn check_image_sizes(camera: &Camera, jobs: &[Job]) -> Result<()> {
    if let Some(rig) = camera.rig() {
        return rig.check_pairs(jobs.iter().map(|j| (j.left.as_path(), j.right.as_path())));
    }
    let Camera::File { file, .. } = camera else {
        return Ok(());
    };
    if file.image_size.is_none() {
        return Ok(());
    }
    for job in jobs {
        if let Ok(header) = read_image_header(&job.left) {
            camera
                .for_image(header.size)
                .with_context(|| format!("{}", job.left.display()))?;
        }
    }
    Ok(())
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
        (None, Some(left), Some(right)) => {
            pairs::pair(left, right, args.allow_unpaired, &mut |l| errln!("{l}"))?
                .into_iter()
                .map(|(l, r)| (l, r, None))
                .collect()
        }
        _ => bail!("give --left and --right, or --pairs FILE"),
    };
    inputs.sort();
    Ok(inputs)
}

/// `scene/im0.png` -> `scene_im0.npy`: the parent folder keeps Middlebury-style
/// layouts (every left image is im0.png) from colliding. Names that are not
/// UTF-8 are kept as they are.
fn output_name(left: &Path, format: &str) -> OsString {
    let stem = left.file_stem().unwrap_or(OsStr::new("disparity"));
    let mut name = OsString::new();
    if matches!(stem.to_str(), Some("im0" | "left" | "view1")) {
        if let Some(parent) = left.parent().and_then(|p| p.file_name()) {
            name.push(parent);
            name.push("_");
        }
    }
    name.push(stem);
    name.push(".");
    name.push(format);
    name
}

/// `--name-from-path`: the left image's path below `base`, `/` as `_`.
pub(super) fn name_from_path(left: &Path, base: &Path, format: &str) -> OsString {
    let relative = left.strip_prefix(base).unwrap_or(left);
    let mut name = OsString::new();
    for (i, part) in relative.components().enumerate() {
        if i > 0 {
            name.push("_");
        }
        name.push(part.as_os_str());
    }
    name.push(".");
    name.push(format);
    name
}

/// The deepest folder holding every one of `files`.
pub(super) fn common_folder(files: &[&Path]) -> PathBuf {
    fn folder(f: &Path) -> Vec<Component<'_>> {
        f.parent()
            .map(|p| p.components().collect())
            .unwrap_or_default()
    }
    let Some(first) = files.first() else {
        return PathBuf::new();
    };
    let mut common = folder(first);
    for f in &files[1..] {
        let shared = common
            .iter()
            .zip(folder(f))
            .take_while(|(a, b)| **a == *b)
            .count();
        common.truncate(shared);
    }
    common.iter().collect()
}

fn infer_pair(model: &MCStereo, job: &Job, cx: &Run) -> Result<()> {
    let args = cx.args;
    let iters = args.model.iters;
    let (left, right) = load_pair(&job.left, &job.right, args.max_pixels)?;
    let rig = cx.camera.as_ref().and_then(Camera::rig);
    let raw_size = left.size;
    let (left, right) = match rig {
        Some(rig) => rig.pair(&left, &right)?,
        None => (left, right),
    };
    let request = Request {
        iters,
        confidence: job.outputs.extras.confidence.is_some(),
        lr_check: args.extras.lr_check,
    };
    let prediction = predict(model, &left, &right, &request, &mut |_, _| Ok(()))?;
    let (left, prediction) = match rig {
        Some(rig) => rig.turn_back(raw_size, &left, prediction)?,
        None => (left, prediction),
    };
    job.outputs.write(|staged| {
        output::write_disparity(&staged.disparity, &prediction.disparity, cx.style)?;
        extras::write(
            &args.extras,
            &staged.extras,
            cx.camera.as_ref(),
            args.color,
            &left,
            &prediction,
        )
    })
}

/// Loads a pair after checking, from the two headers alone, that it has one
/// size and fits in memory: no pixel is decoded before that.
pub fn load_pair(
    left: &Path,
    right: &Path,
    max_pixels: Option<usize>,
) -> Result<(StereoImage, StereoImage)> {
    let size = pair_size(left, right)?;
    super::memory::check_fits(size.height, size.width, max_pixels)
        .with_context(|| format!("{}", left.display()))?;
    Ok((load_image(left)?, load_image(right)?))
}

/// The size of a pair, from its headers; a pair of two sizes is refused.
pub(super) fn pair_size(left: &Path, right: &Path) -> Result<Size> {
    let (l, r) = (read_image_header(left)?, read_image_header(right)?);
    if l.size != r.size {
        bail!(
            "{} is {} but {} is {}: a stereo pair must have one size",
            left.display(),
            l.size,
            right.display(),
            r.size
        );
    }
    Ok(l.size)
}

fn run_batch(jobs: &[Job], skipped: usize, cx: &Run) -> Result<ExitCode> {
    let start = Instant::now();
    let mut failures = Vec::new();
    if !jobs.is_empty() {
        let model = cx.args.model.load()?.with_max_pixels(cx.args.max_pixels);
        let bar = ProgressBar::new(jobs.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} pairs  {per_sec}  eta {eta}  {msg}")
                .expect("valid template"),
        );
        for job in jobs {
            bar.set_message(Escaped(job.left.display()).to_string());
            if let Err(e) = infer_pair(&model, job, cx) {
                let line = format!("{}: {e:#}", job.left.display());
                bar.println(format!("error: {}", Escaped(&line)));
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
    errln!(
        "{} of {} pairs written{skipped_note} in {:.1} s",
        jobs.len() - failures.len(),
        jobs.len() + skipped,
        start.elapsed().as_secs_f64()
    )?;
    if failures.is_empty() {
        return Ok(ExitCode::SUCCESS);
    }
    errln!("{} failed:", failures.len())?;
    for f in &failures {
        errln!("  {f}")?;
    }
    Ok(ExitCode::FAILURE)
}
