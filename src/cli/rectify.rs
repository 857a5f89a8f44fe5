//! `mcstereo rectify`: raw pairs and their rig's calibration to rectified
//! 8-bit PNG pairs, as `cv2.stereoRectify` + `initUndistortRectifyMap` +
//! `remap` make them, and the rectified rig for `infer --calib`.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use mcstereo::geometry::write_rectified_calib;
use mcstereo::io::{read_image_header, write_rgb_png};

use super::infer::{common_folder, load_pair, name_from_path};
use super::output::check_extension;
use super::pairs;
use super::plan::Plan;
use super::rig::{Rectify, RigArgs};
use super::stderr::errln;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The raw rig's calibration: OpenCV FileStorage YAML or XML
    /// (stereo_calib's M1 D1 M2 D2 R T, or R1 R2 P1 P2 too), a ROS
    /// camera_info pair (with --calib-right), KITTI raw calib_cam_to_cam.txt
    /// or a Kalibr camchain.yaml.
    #[arg(long, value_name = "FILE")]
    calib: PathBuf,
    #[command(flatten)]
    rig: RigArgs,
    /// `auto`: rescale a calibration made for another image size instead of refusing it.
    #[arg(long, value_parser = ["auto"])]
    calib_scale: Option<String>,
    /// Raw left image(s): a file, a folder, or a quoted glob (as `infer` takes them).
    #[arg(long)]
    left: String,
    /// Raw right image(s), paired with the left ones by name (as `infer` pairs them).
    #[arg(long)]
    right: String,
    /// Rectify the pairs found even when some images have no partner by name.
    #[arg(long)]
    allow_unpaired: bool,
    /// The rectified left image of one pair (.png, 8-bit RGB).
    #[arg(
        long,
        value_name = "FILE.png",
        requires = "output_right",
        conflicts_with = "output_dir"
    )]
    output_left: Option<PathBuf>,
    /// The rectified right image of one pair (.png, 8-bit RGB).
    #[arg(long, value_name = "FILE.png", requires = "output_left")]
    output_right: Option<PathBuf>,
    /// A folder for many pairs: DIR/left/NAME.png and DIR/right/NAME.png,
    /// NAME the image's path below the folder common to its side, `/` as
    /// `_`; `infer --left DIR/left --right DIR/right` pairs them again.
    #[arg(long, value_name = "DIR")]
    output_dir: Option<PathBuf>,
    /// Also write the rectified rig (P1, P2, Q, size): OpenCV YAML (.yml,
    /// .yaml) or a Middlebury calib.txt (.txt) that `infer --calib` reads.
    #[arg(long, value_name = "FILE")]
    write_calib: Option<PathBuf>,
}

/// One pair's raw inputs and rectified outputs.
struct Job {
    left: PathBuf,
    right: PathBuf,
    output_left: PathBuf,
    output_right: PathBuf,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let rectify = Rectify::read(&args.calib, &args.rig, args.calib_scale.is_some(), false)?;
    let jobs = plan(&args, &rectify)?;
    for job in &jobs {
        let (left, right) = load_pair(&job.left, &job.right, None)?;
        let (left, right) = rectify.pair(&left, &right)?;
        write_rgb_png(&job.output_left, &left)?;
        write_rgb_png(&job.output_right, &right)?;
    }
    if let Some(path) = &args.write_calib {
        let size = read_image_header(&jobs[0].left)?.size;
        let rectifier = rectify.rectifier(size)?;
        let rectification = rectifier.output_rectification();
        write_rectified_calib(
            path,
            &rectification,
            rectifier.output_size(),
            rectify.millimetres_per_unit(),
        )?;
    }
    errln!(
        "rectified {} pair{}",
        jobs.len(),
        if jobs.len() == 1 { "" } else { "s" }
    )?;
    Ok(ExitCode::SUCCESS)
}

/// Every pair's inputs and outputs, checked as one plan, the rig built for
/// every size, and the output folders created: all before any image is read.
fn plan(args: &Args, rectify: &Rectify) -> Result<Vec<Job>> {
    let pairs = pairs::pair(&args.left, &args.right, args.allow_unpaired, &mut |l| {
        errln!("{l}")
    })?;
    let jobs = match (&args.output_left, &args.output_right, &args.output_dir) {
        (Some(left), Some(right), None) => {
            let [(l, r)]: [_; 1] = pairs.try_into().map_err(|all: Vec<_>| {
                anyhow::anyhow!("--left/--right match {} pairs: use --output-dir", all.len())
            })?;
            vec![Job {
                left: l,
                right: r,
                output_left: left.clone(),
                output_right: right.clone(),
            }]
        }
        (None, None, Some(dir)) => folder_jobs(pairs, dir),
        _ => bail!(
            "give --output-left and --output-right (one pair), or --output-dir DIR (many pairs)"
        ),
    };
    let mut plan = Plan::default();
    plan.input("the --calib file", &args.calib);
    if let Some(right) = &args.rig.calib_right {
        plan.input("the --calib-right file", right);
    }
    if let Some(dir) = &args.output_dir {
        plan.creates(dir);
    }
    for job in &jobs {
        let pair = plan.pair(&job.left, &job.right);
        check_extension("--output-left", &job.output_left, "png")?;
        check_extension("--output-right", &job.output_right, "png")?;
        plan.output("--output-left", &job.output_left, pair.clone());
        plan.output("--output-right", &job.output_right, pair);
    }
    if let Some(path) = &args.write_calib {
        plan.output("--write-calib", path, "the rectified rig");
    }
    plan.check()?;
    rectify.check_pairs(jobs.iter().map(|j| (j.left.as_path(), j.right.as_path())))?;
    check_one_size(args, &jobs)?;
    if let Some(dir) = &args.output_dir {
        for side in ["left", "right"] {
            std::fs::create_dir_all(dir.join(side))
                .with_context(|| format!("--output-dir {}: cannot create it", dir.display()))?;
        }
    }
    Ok(jobs)
}

/// `--write-calib` describes one image size.
fn check_one_size(args: &Args, jobs: &[Job]) -> Result<()> {
    if args.write_calib.is_none() {
        return Ok(());
    }
    let mut sizes: Vec<_> = jobs
        .iter()
        .map(|j| read_image_header(&j.left).map(|h| h.size))
        .collect::<Result<_, _>>()?;
    sizes.dedup();
    if sizes.len() > 1 {
        bail!("--write-calib: the pairs have {} sizes, and a calibration describes one: rectify each size on its own", sizes.len());
    }
    Ok(())
}

/// `scene/im0.jpg` below `base` -> `scene_im0.png`.
fn png_name(image: &Path, base: &Path) -> OsString {
    name_from_path(&image.with_extension(""), base, "png")
}

/// `DIR/left/NAME.png` and `DIR/right/NAME.png` for each pair.
fn folder_jobs(pairs: Vec<(PathBuf, PathBuf)>, dir: &Path) -> Vec<Job> {
    let lefts: Vec<&Path> = pairs.iter().map(|(l, _)| l.as_path()).collect();
    let rights: Vec<&Path> = pairs.iter().map(|(_, r)| r.as_path()).collect();
    let (left_base, right_base) = (common_folder(&lefts), common_folder(&rights));
    pairs
        .iter()
        .map(|(l, r)| Job {
            left: l.clone(),
            right: r.clone(),
            output_left: dir.join("left").join(png_name(l, &left_base)),
            output_right: dir.join("right").join(png_name(r, &right_base)),
        })
        .collect()
}
