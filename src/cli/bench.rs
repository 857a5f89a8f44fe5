//! `mcstereo bench`: forward-pass timing after a warm-up.

use std::process::ExitCode;
use std::time::Instant;

use super::frames;
use super::stdout::outln;
use anyhow::{bail, Context, Result};
use mcstereo::candle::Device;
use mcstereo::io::image::MAX_IMAGE_SIDE;
use mcstereo::StageTimes;
use mcstereo::{MCStereo, Precision};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Checkpoint to time (any source `infer` takes).
    #[arg(long, conflicts_with = "random_weights")]
    weights: Option<String>,
    /// Time random weights of the released shapes instead of a checkpoint.
    #[arg(long)]
    random_weights: bool,
    #[command(flatten)]
    finite: super::FiniteArg,
    /// Sides of the random pair, 1 to 32768 (what an input image may have).
    #[arg(long, default_value_t = 128)]
    height: usize,
    #[arg(long, default_value_t = 256)]
    width: usize,
    /// Refinement iterations, 1 to 1000.
    #[arg(long, default_value_t = 32)]
    iters: usize,
    /// Refuse a size whose padded pixel count exceeds this, as `infer` does
    /// (default: what fits in the memory available now).
    #[arg(long, value_parser = super::parse_count)]
    max_pixels: Option<usize>,
    /// Worker threads (default: all cores). A list such as `1,2` times each count
    /// in turn within every round (order reversed every other round) and reports
    /// each later count's speed-up over the first as the median of the per-round
    /// ratios, so that a load change on a shared machine hits both sides of a ratio.
    #[arg(long, value_delimiter = ',')]
    threads: Vec<usize>,
    /// Feature precision, f64, f32, mixed or split:LAYER,... (see `infer`; default split:conv1).
    #[arg(long, value_name = "f64|f32|mixed|split:LAYER,...")]
    precision: Option<Precision>,
    /// Timed runs (rounds, with a list of thread counts) after one warm-up
    /// run, 1 to 1000.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print one JSON line instead of text.
    #[arg(long)]
    json: bool,
    /// Where the model runs: cpu, or cuda / cuda:N with the `cuda` feature.
    #[arg(long, default_value = "cpu", value_parser = super::parse_device)]
    device: super::DeviceArg,
    /// Also time each stage (fnet, cnet, volume, lookup, update_block_N,
    /// refine, upsample, other) over --repeats more runs of the first thread
    /// count, encoders one after the other; medians and shares of the total.
    #[arg(long)]
    stages: bool,
    /// Instead of the repeats, run N consecutive pairs (2 to 1000, a new random
    /// pair each) on one model without a warm-up, and report the first frame's
    /// time, the median of the rest and their 99th percentile.
    #[arg(long, value_name = "N", conflicts_with_all = ["stages", "repeats"])]
    frames: Option<usize>,
}

/// The most timed rounds: hours of runs at the released size, far beyond a
/// useful median, and a bound on what the timings keep.
const MAX_REPEATS: usize = 1000;

/// The most thread counts in one `--threads` list: each gets its own copy of
/// the model and its own thread pool.
const MAX_THREAD_COUNTS: usize = 64;

pub fn run(args: Args) -> Result<ExitCode> {
    check_numbers(&args)?;
    super::stdout::ensure_open()?;
    let device = args.device.open()?;
    let start = Instant::now();
    let builder = super::builder(None, args.precision)
        .allow_nonfinite(args.finite.allow_nonfinite)
        .device(&device);
    let model = load(&args, builder, &device)?;
    let load_s = start.elapsed().as_secs_f64();
    // Copies on their own pools share the weights: the peak RSS is one model's.
    let models = match args.threads.as_slice() {
        [] => vec![model],
        counts => counts
            .iter()
            .map(|&n| model.clone().with_threads(n).context("--threads"))
            .collect::<Result<_>>()?,
    };
    if let Some(count) = args.frames {
        return run_frames(&args, &models[0], count, &device);
    }
    let (left, right) = frames::random_pair(args.height, args.width, &device)?;
    // A GPU runs ahead of the host: a time counts only the finished work.
    let times = time_rounds(&models, args.repeats, |model| {
        model.disparity(&left, &right, args.iters)?;
        Ok(device.synchronize()?)
    })?;
    let rss = peak_rss_bytes();
    for (i, model) in models.iter().enumerate() {
        let speedup = (i > 0).then(|| Summary::of(paired_ratios(&times[0], &times[i])));
        let time = Summary::of(times[i].clone());
        report(&args, model, &time, speedup, Measured { load_s, rss })?;
    }
    if args.stages {
        let runs = (0..args.repeats)
            .map(|_| models[0].profile(&left, &right, args.iters))
            .collect::<mcstereo::Result<Vec<_>>>()?;
        report_stages(&args, &median_stages(&runs))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn run_frames(args: &Args, model: &MCStereo, count: usize, device: &Device) -> Result<ExitCode> {
    let (height, width, iters) = (args.height, args.width, args.iters);
    let frames = frames::Frames {
        height,
        width,
        iters,
        count,
    };
    let times = frames::time_frames(model, &frames, device)?;
    frames::report(&frames, model, &frames::FrameSummary::of(&times), args.json)?;
    Ok(ExitCode::SUCCESS)
}

/// Refuses, before anything is allocated, every number out of its range and
/// a size that `infer` would refuse for memory.
fn check_numbers(args: &Args) -> Result<()> {
    let side = MAX_IMAGE_SIDE as usize;
    let sides = "an input image's largest side";
    in_range("--height", args.height, side, sides)?;
    in_range("--width", args.width, side, sides)?;
    mcstereo::check_iters(args.iters).context("--iters")?;
    in_range(
        "--repeats",
        args.repeats,
        MAX_REPEATS,
        "a median needs far fewer",
    )?;
    if let Some(n) = args.frames {
        if !(2..=MAX_REPEATS).contains(&n) {
            bail!(
                "--frames {n} is outside 2..={MAX_REPEATS} (the first frame and at least one more)"
            );
        }
        if args.threads.len() > 1 {
            bail!("--frames times one model: give --threads one count");
        }
    }
    if args.threads.len() > MAX_THREAD_COUNTS {
        bail!(
            "--threads lists {} counts, over {MAX_THREAD_COUNTS} (each runs its own copy of the model)",
            args.threads.len()
        );
    }
    for &n in &args.threads {
        super::check_threads(Some(n))?;
    }
    super::memory::check_fits(args.height, args.width, args.max_pixels)
}

fn in_range(flag: &str, value: usize, max: usize, why: &str) -> Result<()> {
    if !(1..=max).contains(&value) {
        bail!("{flag} {value} is outside 1..={max} ({why})");
    }
    Ok(())
}

fn load(args: &Args, builder: mcstereo::Builder, device: &Device) -> Result<MCStereo> {
    Ok(match (&args.weights, args.random_weights) {
        (Some(w), false) => builder.load(w).map_err(super::with_weights_advice)?,
        (None, true) => builder.build(mcstereo::checkpoint::weights::random(device))?,
        _ => bail!("give --weights FILE or --random-weights"),
    })
}

/// Seconds of each model's runs: one warm-up each, then `rounds` rounds that run
/// every model once, in reverse order every other round. `times[m][r]` is model
/// `m` in round `r`.
fn time_rounds(
    models: &[MCStereo],
    rounds: usize,
    run: impl Fn(&MCStereo) -> mcstereo::Result<()>,
) -> Result<Vec<Vec<f64>>> {
    for model in models {
        run(model)?;
    }
    let mut times = vec![Vec::with_capacity(rounds); models.len()];
    for r in 0..rounds {
        let mut order: Vec<usize> = (0..models.len()).collect();
        if r % 2 == 1 {
            order.reverse();
        }
        for m in order {
            let start = Instant::now();
            run(&models[m])?;
            times[m].push(start.elapsed().as_secs_f64());
        }
    }
    Ok(times)
}

/// `base[r] / other[r]` for every round `r`: how many times faster `other` ran.
fn paired_ratios(base: &[f64], other: &[f64]) -> Vec<f64> {
    base.iter().zip(other).map(|(b, o)| b / o).collect()
}

/// Median, min and max of a set of measurements.
struct Summary {
    median: f64,
    min: f64,
    max: f64,
}

impl Summary {
    fn of(mut values: Vec<f64>) -> Self {
        values.sort_by(f64::total_cmp);
        Self {
            median: values[values.len() / 2],
            min: values[0],
            max: values[values.len() - 1],
        }
    }
}

/// What a run measures besides the forward passes.
struct Measured {
    /// Seconds to load the model (`from_pretrained`, or building random weights).
    load_s: f64,
    /// Peak RSS of the process, where the OS tells it.
    rss: Option<u64>,
}

fn report(
    args: &Args,
    model: &MCStereo,
    time: &Summary,
    speedup: Option<Summary>,
    measured: Measured,
) -> Result<()> {
    let Measured { load_s, rss } = measured;
    let threads = model.threads();
    let base_threads = args.threads.first().copied().unwrap_or(threads);
    let isa = model.isa().name();
    let matmul_isa = mcstereo::matmul_isa().name();
    if args.json {
        let mut json = serde_json::json!({
            "height": args.height, "width": args.width, "iters": args.iters,
            "threads": threads, "repeats": args.repeats, "isa": isa, "matmul_isa": matmul_isa,
            "precision": model.config().feature_precision,
            "median_s": time.median, "min_s": time.min, "max_s": time.max, "peak_rss_bytes": rss,
            "load_s": load_s,
        });
        if let Some(s) = &speedup {
            json["speedup_over_threads"] = base_threads.into();
            json["speedup_median"] = s.median.into();
            json["speedup_min"] = s.min.into();
            json["speedup_max"] = s.max.into();
        }
        return Ok(outln!("{json}")?);
    }
    outln!(
        "{}x{}, {} iterations, {threads} threads, {} runs, {isa} kernels, {matmul_isa} matmuls",
        args.height,
        args.width,
        args.iters,
        args.repeats
    )?;
    outln!(
        "median {:.3} s, min {:.3} s, max {:.3} s (model loaded in {load_s:.3} s)",
        time.median,
        time.min,
        time.max
    )?;
    if let Some(s) = &speedup {
        outln!(
            "speed-up over {base_threads} threads, paired per round: median {:.2}x, min {:.2}x, max {:.2}x",
            s.median,
            s.min,
            s.max
        )?;
    }
    if let Some(rss) = rss {
        outln!(
            "peak RSS {:.1} MiB (of the whole process)",
            rss as f64 / (1 << 20) as f64
        )?;
    }
    Ok(())
}

/// Per stage, in the order of the first run, the median seconds over `runs`;
/// last, the median total.
fn median_stages(runs: &[StageTimes]) -> Vec<(String, f64)> {
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let seconds = |run: &StageTimes, stage: &str| {
        run.stages
            .iter()
            .find(|(name, _)| name == stage)
            .map_or(0.0, |(_, d)| d.as_secs_f64())
    };
    let mut rows: Vec<(String, f64)> = runs[0]
        .stages
        .iter()
        .map(|(stage, _)| {
            let times = runs.iter().map(|r| seconds(r, stage)).collect();
            (stage.clone(), median(times))
        })
        .collect();
    let total = median(runs.iter().map(|r| r.total().as_secs_f64()).collect());
    rows.push(("total".to_owned(), total));
    rows
}

fn report_stages(args: &Args, rows: &[(String, f64)]) -> Result<()> {
    let total = rows.last().map_or(f64::NAN, |(_, s)| *s);
    if args.json {
        let stages: serde_json::Map<String, serde_json::Value> = rows
            .iter()
            .map(|(name, s)| {
                (
                    name.clone(),
                    serde_json::json!({"s": s, "share": s / total}),
                )
            })
            .collect();
        return Ok(outln!("{}", serde_json::json!({ "stages": stages }))?);
    }
    outln!("stage              seconds   share")?;
    for (name, s) in rows {
        outln!("{name:<16} {s:>9.4} {:>6.1} %", 100.0 * s / total)?;
    }
    Ok(())
}

/// VmHWM from /proc/self/status (Linux).
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<u64>().ok()? * 1024)
}
