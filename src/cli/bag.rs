//! `mcstereo infer --bag IN.mcap --left-topic T --right-topic T --output
//! OUT.mcap`: three threads, so that reading, decoding and writing run beside
//! the network. The reader ([`super::bag_read`]) pairs the frames and hands
//! decoded pairs over a channel of two; this thread runs the model; the
//! writer encodes and writes the messages. Every channel is bounded, so
//! memory does not grow with the bag. A fault or a signal stops the reader;
//! the pairs before it are written and the output is finished (summary and
//! index) either way.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::time::Instant;

use anyhow::{bail, Result};
use indicatif::{ProgressBar, ProgressStyle};
use mcstereo::geometry::Calibration;
use mcstereo::io::bag::msg::Header;
use mcstereo::io::bag::{outputs, schema, BagMessage, BagWriter};
use mcstereo::io::StereoImage;
use mcstereo::predict::{predict, Prediction, Request};
use mcstereo::MCStereo;

use super::bag_read::{self, Reading};
use super::extras::{self, Camera};
use super::stderr::errln;
use super::ModelArgs;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run on a ROS 2 bag (MCAP) and write the results as a bag to --output
    /// OUT.mcap: disparity, depth, point cloud and rectified camera_info on
    /// --topic-prefix topics (see docs/bags.md).
    #[arg(long, value_name = "IN.mcap", conflicts_with_all = ["pairs", "output_dir", "left", "right"],
          requires_all = ["left_topic", "right_topic", "output"])]
    pub bag: Option<PathBuf>,
    /// The left images: sensor_msgs/msg/Image or CompressedImage.
    #[arg(long, value_name = "TOPIC", requires = "bag")]
    pub left_topic: Option<String>,
    /// The right images.
    #[arg(long, value_name = "TOPIC", requires = "bag")]
    pub right_topic: Option<String>,
    /// The left camera_info [default: camera_info beside the left topic].
    #[arg(long, value_name = "TOPIC", requires = "bag")]
    pub left_info_topic: Option<String>,
    /// The right camera_info [default: camera_info beside the right topic].
    #[arg(long, value_name = "TOPIC", requires = "bag")]
    pub right_info_topic: Option<String>,
    /// Pair left and right images whose header.stamp differ by at most MS
    /// milliseconds [default: 0, equal stamps].
    #[arg(long, value_name = "MS", requires = "bag", value_parser = parse_skew)]
    pub max_skew: Option<f64>,
    /// Keep only every N-th pair.
    #[arg(long, value_name = "N", requires = "bag", value_parser = super::parse_count)]
    pub every: Option<usize>,
    /// Skip the images logged before this bag time (seconds, as `ros2 bag info` shows).
    #[arg(long, value_name = "SECONDS", requires = "bag", value_parser = parse_bag_time)]
    pub start: Option<u64>,
    /// Skip the images logged after this bag time (seconds).
    #[arg(long, value_name = "SECONDS", requires = "bag", value_parser = parse_bag_time)]
    pub end: Option<u64>,
    /// The namespace of the topics written.
    #[arg(
        long,
        value_name = "PREFIX",
        requires = "bag",
        default_value = "/mcstereo"
    )]
    pub topic_prefix: String,
    /// Also copy the messages of the input topics (images and camera_info) into the output.
    #[arg(long, requires = "bag")]
    pub copy_input: bool,
    /// Also write the confidence in [0, 1] as a 32FC1 image on PREFIX/confidence.
    #[arg(long, requires = "bag")]
    pub bag_confidence: bool,
}

fn parse_skew(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(ms) if ms.is_finite() && ms >= 0.0 => Ok(ms),
        _ => Err(format!("'{s}' is not a number of milliseconds >= 0")),
    }
}

/// Seconds with up to 9 decimals, to nanoseconds exactly.
fn parse_bag_time(s: &str) -> Result<u64, String> {
    let bad = || format!("'{s}' is not a bag time in seconds (such as 1700000000.25)");
    let (whole, fraction) = s.split_once('.').unwrap_or((s, ""));
    let digits = |t: &str| t.chars().all(|c| c.is_ascii_digit());
    if whole.is_empty() || !digits(whole) || !digits(fraction) || fraction.len() > 9 {
        return Err(bad());
    }
    let nanos: u64 = format!("{fraction:0<9}").parse().map_err(|_| bad())?;
    whole
        .parse::<u64>()
        .ok()
        .and_then(|w| w.checked_mul(1_000_000_000)?.checked_add(nanos))
        .ok_or_else(bad)
}

/// What the run is asked, with its options resolved.
pub struct Config {
    pub input: PathBuf,
    pub left_topic: String,
    pub right_topic: String,
    pub left_info_topic: String,
    pub right_info_topic: String,
    pub max_skew_ns: i64,
    pub every: usize,
    pub start: u64,
    pub end: u64,
    pub copy_input: bool,
    /// From --calib or --focal/--baseline; else the camera_info topics.
    pub camera: Option<Camera>,
}

/// `camera_info` beside an image topic: `/cam/left/image_raw` -> `/cam/left/camera_info`.
fn info_topic_beside(topic: &str) -> String {
    match topic.rsplit_once('/') {
        Some((namespace, _)) => format!("{namespace}/camera_info"),
        None => "camera_info".to_owned(),
    }
}

impl Args {
    fn config(&self, extras: &extras::Args) -> Result<Config> {
        let given = extras.paths();
        if let Some(flag) = given.flagged().next().map(|(flag, _)| flag) {
            bail!("{flag} writes files of single pairs; with --bag every output goes into the --output bag (see --bag-confidence)");
        }
        let camera = extras.camera()?;
        if let Some(c @ Camera::ByHand { .. }) = &camera {
            c.for_image(mcstereo::io::Size::new(1, 1))?;
        }
        let (left_topic, right_topic) = (self.left_topic.clone(), self.right_topic.clone());
        let (Some(left_topic), Some(right_topic)) = (left_topic, right_topic) else {
            bail!("--bag needs --left-topic and --right-topic");
        };
        if left_topic == right_topic {
            bail!("--left-topic and --right-topic are both {left_topic}");
        }
        let (start, end) = (self.start.unwrap_or(0), self.end.unwrap_or(u64::MAX));
        if start > end {
            bail!("--start is after --end");
        }
        Ok(Config {
            input: self.bag.clone().expect("--bag given"),
            left_info_topic: self
                .left_info_topic
                .clone()
                .unwrap_or_else(|| info_topic_beside(&left_topic)),
            right_info_topic: self
                .right_info_topic
                .clone()
                .unwrap_or_else(|| info_topic_beside(&right_topic)),
            left_topic,
            right_topic,
            max_skew_ns: (self.max_skew.unwrap_or(0.0) * 1e6).round() as i64,
            every: self.every.unwrap_or(1),
            start,
            end,
            copy_input: self.copy_input,
            camera,
        })
    }

    fn topic(&self, name: &str) -> String {
        format!("{}/{name}", self.topic_prefix.trim_end_matches('/'))
    }
}

/// A pair ready for the network.
pub struct Pair {
    pub header: Header,
    pub log_time: u64,
    pub left: StereoImage,
    pub right: StereoImage,
    pub calibration: Calibration,
    /// "topic T at log time S" of the left image, for errors.
    pub place: String,
}

/// What the writer thread is given.
pub enum Write {
    Copy(BagMessage),
    Pair(Box<(Pair, Prediction)>),
}

/// Set by SIGINT or SIGTERM (see [`super::stage::signal_received`]) or by a
/// failed writer: every thread stops at its next message.
pub fn stopping(failed: &AtomicBool) -> bool {
    failed.load(Ordering::Relaxed) || super::stage::signal_received().is_some()
}

pub fn run(
    args: &Args,
    model_args: &ModelArgs,
    extras: &extras::Args,
    output: &Path,
    max_pixels: Option<usize>,
) -> Result<ExitCode> {
    model_args.check()?;
    let config = args.config(extras)?;
    check_paths(&config.input, output)?;
    let summary = mcstereo::io::bag::read_summary(&config.input);
    bag_read::check_topics(&config, summary.as_ref())?;
    let model = model_args.load()?.with_max_pixels(max_pixels);
    super::stage::defer_signals();
    let start = Instant::now();
    let writer = BagWriter::create(output)?;
    let bar = progress_bar(summary.as_ref());
    let failed = AtomicBool::new(false);
    let request = Request {
        iters: model_args.iters,
        confidence: args.bag_confidence,
        lr_check: extras.lr_check,
    };
    let (reading, written, network) = std::thread::scope(|scope| {
        let (pairs_tx, pairs_rx) = sync_channel::<Pair>(2);
        let (writes_tx, writes_rx) = sync_channel::<Write>(2);
        let copies = config.copy_input.then(|| writes_tx.clone());
        let reader = scope.spawn(|| bag_read::read(&config, pairs_tx, copies, &bar, &failed));
        let writing = scope.spawn(|| write_all(args, writer, writes_rx, &failed));
        let network = run_network(&model, &request, pairs_rx, writes_tx, &failed);
        let reading = reader.join().expect("the reader thread does not panic");
        (
            reading,
            writing.join().expect("the writer thread does not panic"),
            network,
        )
    });
    bar.finish_and_clear();
    report(&reading, written.as_ref().ok(), output, start)?;
    let fault = reading.fault.or(network.err().map(anyhow::Error::from));
    if let Some(fault) = fault.or(written.err()) {
        return Err(fault);
    }
    Ok(match super::stage::signal_received() {
        Some(signal) => ExitCode::from(128 + signal as u8),
        None => ExitCode::SUCCESS,
    })
}

/// The output must not be the input (it would be truncated before it is read).
fn check_paths(input: &Path, output: &Path) -> Result<()> {
    mcstereo::io::check_regular_file(input)?;
    let same = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        bail!(
            "--output {} is the --bag itself: write elsewhere",
            output.display()
        );
    }
    Ok(())
}

fn progress_bar(summary: Option<&mcap::Summary>) -> ProgressBar {
    let total = summary
        .and_then(|s| s.stats.as_ref())
        .map(|s| s.message_count);
    let bar = ProgressBar::new(total.unwrap_or(0));
    let template = match total {
        Some(_) => "{bar:40} {pos}/{len} messages  {per_sec}  eta {eta}  {msg}",
        None => "{spinner} {pos} messages  {per_sec}  {msg}",
    };
    bar.set_style(ProgressStyle::with_template(template).expect("valid template"));
    bar
}

/// Runs the network on each pair until the reader stops; a pair that fails
/// stops the run, with its place.
fn run_network(
    model: &MCStereo,
    request: &Request,
    pairs: Receiver<Pair>,
    writes: SyncSender<Write>,
    failed: &AtomicBool,
) -> mcstereo::Result<()> {
    for pair in pairs {
        let mut interrupt = |_, _| match stopping(failed) {
            true => Err(mcstereo::Error::input("interrupted")),
            false => Ok(()),
        };
        let prediction = match predict(model, &pair.left, &pair.right, request, &mut interrupt) {
            Ok(p) => p,
            Err(_) if stopping(failed) => break,
            Err(e) => {
                failed.store(true, Ordering::Relaxed);
                return Err(mcstereo::Error::input(format!("{}: {e}", pair.place)));
            }
        };
        if writes
            .send(Write::Pair(Box::new((pair, prediction))))
            .is_err()
        {
            break; // the writer failed; its error is the one reported
        }
    }
    Ok(())
}

/// Writes what it is given, then the summary and index; the pairs written.
fn write_all(
    args: &Args,
    mut writer: BagWriter,
    writes: Receiver<Write>,
    failed: &AtomicBool,
) -> Result<usize> {
    let mut pairs = 0;
    let result = writes.iter().try_for_each(|write| {
        match write {
            Write::Copy(message) => writer.copy(&message)?,
            Write::Pair(pair) => {
                write_pair(args, &mut writer, &pair.0, &pair.1)?;
                pairs += 1;
            }
        }
        Ok::<_, mcstereo::Error>(())
    });
    if let Err(e) = result {
        failed.store(true, Ordering::Relaxed);
        return Err(e.into());
    }
    writer.finish()?;
    Ok(pairs)
}

fn write_pair(
    args: &Args,
    writer: &mut BagWriter,
    pair: &Pair,
    prediction: &Prediction,
) -> mcstereo::Result<()> {
    let (header, calib) = (&pair.header, &pair.calibration);
    let disparity = &prediction.disparity;
    let mut messages = vec![
        (
            "disparity",
            &schema::DISPARITY_IMAGE_MSG,
            outputs::disparity_image(header, disparity, calib).encode(),
        ),
        (
            "depth",
            &schema::IMAGE_MSG,
            outputs::depth_image(header, disparity, calib).encode(),
        ),
        (
            "points",
            &schema::POINT_CLOUD2_MSG,
            outputs::point_cloud(header, disparity, &pair.left, calib).encode(),
        ),
        (
            "camera_info",
            &schema::CAMERA_INFO_MSG,
            outputs::camera_info(header, disparity.size, calib).encode(),
        ),
    ];
    if let Some(confidence) = &prediction.confidence {
        let image = mcstereo::io::bag::pixels::float_image(confidence, header, f32::NAN);
        messages.push(("confidence", &schema::IMAGE_MSG, image.encode()));
    }
    for (name, ty, data) in messages {
        writer.write(&args.topic(name), ty, pair.log_time, &data)?;
    }
    Ok(())
}

/// The summary: pairs written, messages read, frames dropped and why.
fn report(reading: &Reading, written: Option<&usize>, output: &Path, start: Instant) -> Result<()> {
    let d = &reading.dropped;
    let written = written.map_or("no".to_owned(), |n| n.to_string());
    errln!(
        "{written} pairs written to {} from {} messages in {:.1} s",
        output.display(),
        reading.messages,
        start.elapsed().as_secs_f64()
    )?;
    errln!(
        "{} frames dropped unpaired ({} without a partner, {} pushed out of the pairing window, {} left at the end); \
         {} pairs left out by --every, {} without camera_info yet",
        d.total(),
        d.no_partner,
        d.window_full,
        d.at_end,
        reading.skipped_every,
        reading.without_info
    )?;
    if super::stage::signal_received().is_some() {
        errln!("interrupted: the output holds the pairs done")?;
    }
    Ok(())
}
