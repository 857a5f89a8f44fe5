//! The reader thread of `infer --bag`: messages in file order, the chosen
//! topics checked and decoded, frames paired by stamp, pairs handed to the
//! network with their calibration. It stops at the first fault, which it
//! returns with the counts of what it read.

use std::sync::atomic::AtomicBool;
use std::sync::mpsc::SyncSender;

use anyhow::{anyhow, bail, Result};
use indicatif::ProgressBar;
use mcstereo::geometry::{Calibration, Rectifier};
use mcstereo::io::bag::camera_info::{is_rectified, raw_rig, rectified_calibration};
use mcstereo::io::bag::msg::{CameraInfo, CompressedImage, Header, Image};
use mcstereo::io::bag::pixels::{compressed_image, raw_image};
use mcstereo::io::bag::{BagMessage, BagReader, Dropped, MessageKind, StampPairer};
use mcstereo::io::pairing::View;
use mcstereo::io::StereoImage;

use super::bag::{stopping, Config, Pair, Write};

/// Frames that wait for a partner, per side. Frames wait undecoded.
const WINDOW: usize = 16;

/// What the reader did, and the fault that stopped it.
#[derive(Default)]
pub struct Reading {
    pub messages: u64,
    pub dropped: Dropped,
    pub skipped_every: usize,
    pub without_info: usize,
    pub fault: Option<anyhow::Error>,
}

/// A frame waiting for its partner, its pixels not yet decoded.
struct Frame {
    header: Header,
    log_time: u64,
    place: String,
    pixels: Pixels,
}

enum Pixels {
    Raw(Image),
    Compressed(CompressedImage),
}

#[derive(Clone, Copy)]
enum Role {
    Image(View),
    Info(View),
}

/// Refuses, from the summary section (when the bag has one), image topics
/// that are not in the bag and camera_info topics that are needed and absent.
pub fn check_topics(config: &Config, summary: Option<&mcap::Summary>) -> Result<()> {
    let Some(summary) = summary else {
        return Ok(());
    };
    let topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    let mut needed = vec![
        ("--left-topic", &config.left_topic),
        ("--right-topic", &config.right_topic),
    ];
    if config.camera.is_none() {
        needed.push(("--left-info-topic", &config.left_info_topic));
        needed.push(("--right-info-topic", &config.right_info_topic));
    }
    for (flag, topic) in needed {
        if !topics.contains(&topic.as_str()) {
            let mut all = topics.clone();
            all.sort();
            bail!(
                "{}: no topic {topic} ({flag}{}); the bag has: {}",
                config.input.display(),
                match flag.contains("info") {
                    true => ", or give --calib FILE",
                    false => "",
                },
                all.join(", ")
            );
        }
    }
    Ok(())
}

struct State<'a> {
    config: &'a Config,
    reader: BagReader,
    pairer: StampPairer<Frame>,
    infos: [Option<CameraInfo>; 2],
    /// The maps of raw images, built for the camera_info pair they hold.
    rectifier: Option<([CameraInfo; 2], Rectifier)>,
    paired: usize,
    reading: Reading,
}

pub fn read(
    config: &Config,
    pairs: SyncSender<Pair>,
    copies: Option<SyncSender<Write>>,
    bar: &ProgressBar,
    failed: &AtomicBool,
) -> Reading {
    let reader = match BagReader::open(&config.input) {
        Ok(reader) => reader,
        Err(e) => {
            return Reading {
                fault: Some(e.into()),
                ..Reading::default()
            }
        }
    };
    let mut state = State {
        config,
        reader,
        pairer: StampPairer::new(config.max_skew_ns, WINDOW),
        infos: [None, None],
        rectifier: None,
        paired: 0,
        reading: Reading::default(),
    };
    while let Some(next) = state.reader.next_message() {
        if stopping(failed) {
            break;
        }
        let result = next.map_err(anyhow::Error::from).and_then(|message| {
            state.reading.messages += 1;
            bar.inc(1);
            state.message(message, &pairs, copies.as_ref())
        });
        match result {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                state.reading.fault = Some(e);
                break;
            }
        }
    }
    state.pairer.finish();
    state.reading.dropped = state.pairer.dropped;
    state.reading
}

impl State<'_> {
    fn role(&self, topic: &str) -> Option<Role> {
        let c = self.config;
        Some(match topic {
            t if t == c.left_topic => Role::Image(View::Left),
            t if t == c.right_topic => Role::Image(View::Right),
            t if t == c.left_info_topic && c.camera.is_none() => Role::Info(View::Left),
            t if t == c.right_info_topic && c.camera.is_none() => Role::Info(View::Right),
            _ => return None,
        })
    }

    /// Handles one message; false once the network or the writer is gone.
    fn message(
        &mut self,
        message: BagMessage,
        pairs: &SyncSender<Pair>,
        copies: Option<&SyncSender<Write>>,
    ) -> Result<bool> {
        let c = self.config;
        let Some(role) = self.role(message.topic()) else {
            return Ok(true);
        };
        // camera_info counts whenever it was logged: a bag may hold it once, at its start.
        let outside = message.log_time < c.start || message.log_time > c.end;
        if outside && matches!(role, Role::Image(_)) {
            return Ok(true);
        }
        let copy = copies.map(|_| message.clone());
        match role {
            Role::Info(view) => {
                self.reader.kind(&message, &[MessageKind::CameraInfo])?;
                let info =
                    CameraInfo::decode(&message.data).map_err(|e| self.fault(&message, &e))?;
                self.infos[view as usize] = Some(info);
            }
            Role::Image(view) => {
                if let Some(pair) = self.image(view, message)? {
                    if pairs.send(pair).is_err() {
                        return Ok(false);
                    }
                }
            }
        }
        Ok(match (copies, copy) {
            (Some(tx), Some(copy)) => tx.send(Write::Copy(copy)).is_ok(),
            _ => true,
        })
    }

    fn fault(&self, message: &BagMessage, what: &str) -> anyhow::Error {
        self.reader.fault(&message.place(), what).into()
    }

    /// Adds an image to the pairing; the pair it completes, decoded, if it
    /// is one to run.
    fn image(&mut self, view: View, message: BagMessage) -> Result<Option<Pair>> {
        let kinds = [MessageKind::Image, MessageKind::CompressedImage];
        let (header, pixels) = match self.reader.kind(&message, &kinds)? {
            MessageKind::Image => {
                let image = Image::decode(&message.data).map_err(|e| self.fault(&message, &e))?;
                (image.header.clone(), Pixels::Raw(image))
            }
            _ => {
                let image =
                    CompressedImage::decode(&message.data).map_err(|e| self.fault(&message, &e))?;
                (image.header.clone(), Pixels::Compressed(image))
            }
        };
        let frame = Frame {
            header,
            log_time: message.log_time,
            place: message.place(),
            pixels,
        };
        let stamp = frame.header.stamp.nanos();
        let Some((_, left, right)) = self.pairer.push(view, stamp, frame) else {
            return Ok(None);
        };
        self.paired += 1;
        if !(self.paired - 1).is_multiple_of(self.config.every) {
            self.reading.skipped_every += 1;
            return Ok(None);
        }
        self.decode_pair(left, right)
    }

    fn decode_pair(&mut self, left: Frame, right: Frame) -> Result<Option<Pair>> {
        let (l, r) = (self.pixels(&left)?, self.pixels(&right)?);
        let (l, r, calibration) = match (&self.config.camera, self.infos.clone()) {
            (Some(camera), _) => {
                let calibration = camera.for_image(l.size).map_err(|e| {
                    anyhow!("{}: {}: {e:#}", self.reader.path().display(), left.place)
                })?;
                (l, r, calibration)
            }
            (None, [Some(li), Some(ri)]) if is_rectified(&li) && is_rectified(&ri) => {
                let calibration = rectified_calibration(&li, &ri, l.size)
                    .map_err(|e| self.reader.fault(&left.place, &e))?;
                (l, r, calibration)
            }
            (None, [Some(li), Some(ri)]) => {
                let (l, r, calibration) = self
                    .rectify([li, ri], &l, &r)
                    .map_err(|e| self.reader.fault(&left.place, &e))?;
                (l, r, calibration)
            }
            (None, _) => {
                self.reading.without_info += 1;
                return Ok(None);
            }
        };
        Ok(Some(Pair {
            header: left.header,
            log_time: left.log_time,
            left: l,
            right: r,
            calibration,
            place: left.place,
        }))
    }

    /// A raw pair rectified by its camera_info (D, R and P of each side), the
    /// maps built again only when the camera_info changes.
    fn rectify(
        &mut self,
        infos: [CameraInfo; 2],
        left: &StereoImage,
        right: &StereoImage,
    ) -> std::result::Result<(StereoImage, StereoImage, Calibration), String> {
        if self
            .rectifier
            .as_ref()
            .is_none_or(|(used, _)| *used != infos)
        {
            let rig = raw_rig(&infos[0], &infos[1], left.size)?;
            let rectifier = Rectifier::new(&rig, left.size, 0.0)
                .map_err(|e| format!("the camera_info pair: {e}"))?;
            if rectifier.is_turned() {
                return Err("the camera_info pair is of a vertical rig, or of one whose right camera is on the left: \
                            not rectified for bags yet".to_owned());
            }
            self.rectifier = Some((infos, rectifier));
        }
        let (_, rectifier) = self.rectifier.as_ref().expect("built above");
        let (l, r) = rectifier.rectify(left, right).map_err(|e| e.to_string())?;
        Ok((l, r, rectifier.calibration()))
    }

    fn pixels(&self, frame: &Frame) -> Result<StereoImage> {
        let decoded = match &frame.pixels {
            Pixels::Raw(image) => raw_image(image).map_err(|e| self.reader.fault(&frame.place, &e)),
            Pixels::Compressed(image) => {
                let source = format!("{}: {}", self.reader.path().display(), frame.place);
                compressed_image(image, source.as_ref())
            }
        };
        Ok(decoded?)
    }
}
