//! Reading a bag's messages in file order, one chunk in memory at a time.
//! Each chunk's CRC is checked before any of its messages is given out, so
//! that a corrupt chunk gives nothing; every fault names the topic and log
//! time of the message at it, or of the last good message before it.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::sans_io::{LinearReaderOptions, SummaryReadEvent, SummaryReader};
use mcap::{Channel, Message, Summary};

use super::schema::Read as Kind;
use crate::error::{Error, Result};

/// The largest record or chunk read: a chunk of this size is held whole
/// (compressed and decompressed) while its CRC is checked.
pub const MAX_RECORD_BYTES: usize = 1 << 30;

/// Log time in seconds, as `ros2 bag info` and Foxglove show it.
pub fn seconds(log_time: u64) -> String {
    format!(
        "{}.{:09}",
        log_time / 1_000_000_000,
        log_time % 1_000_000_000
    )
}

/// One message as read: its channel, times and CDR bytes.
#[derive(Clone)]
pub struct BagMessage {
    pub channel: Arc<Channel<'static>>,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

impl BagMessage {
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }

    /// "topic T at log time S": where a fault of this message is.
    pub fn place(&self) -> String {
        format!(
            "topic {} at log time {}",
            self.topic(),
            seconds(self.log_time)
        )
    }
}

pub struct BagReader {
    path: PathBuf,
    messages: mcap::io::MessageReader<BufReader<File>>,
    /// Where the last message read was, for faults between messages.
    last: Option<String>,
    /// The type of each channel already checked.
    kinds: HashMap<u16, Kind>,
}

impl BagReader {
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let (file, _) = crate::bounded_read::open_regular_file(&path)?;
        let options = LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(MAX_RECORD_BYTES);
        let messages = mcap::io::MessageReader::new_with_options(BufReader::new(file), options);
        Ok(BagReader {
            path,
            messages,
            last: None,
            kinds: HashMap::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The next message, or the fault that ends the file.
    pub fn next_message(&mut self) -> Option<Result<BagMessage>> {
        let message = match self.messages.next()? {
            Ok(message) => message,
            Err(e) => return Some(Err(self.container_fault(e))),
        };
        let Message {
            channel,
            sequence,
            log_time,
            publish_time,
            data,
        } = message;
        let message = BagMessage {
            channel,
            sequence,
            log_time,
            publish_time,
            data: data.into_owned(),
        };
        self.last = Some(message.place());
        Some(Ok(message))
    }

    fn container_fault(&self, e: mcap::McapError) -> Error {
        let place = match &self.last {
            Some(place) => format!("after {place}"),
            None => "before the first message".to_owned(),
        };
        let what = match e {
            mcap::McapError::UnexpectedEof => {
                "the file ends in the middle of a record (truncated)".to_owned()
            }
            other => other.to_string(),
        };
        self.fault(&place, &what)
    }

    /// A fault at `place`, naming the bag.
    pub fn fault(&self, place: &str, what: &str) -> Error {
        Error::format(&self.path, format!("{place}: {what}"))
    }

    /// The type of a message on a topic the run reads, checked once per
    /// channel: CDR, a `ros2msg` schema of one of `wanted` that parses and
    /// declares the fields decoded.
    pub fn kind(&mut self, message: &BagMessage, wanted: &[Kind]) -> Result<Kind> {
        let channel = &message.channel;
        if let Some(kind) = self.kinds.get(&channel.id) {
            return Ok(*kind);
        }
        let kind =
            check_channel(channel, wanted).map_err(|what| self.fault(&message.place(), &what))?;
        self.kinds.insert(channel.id, kind);
        Ok(kind)
    }
}

fn check_channel(channel: &Channel, wanted: &[Kind]) -> std::result::Result<Kind, String> {
    let names = wanted
        .iter()
        .map(|k| k.name())
        .collect::<Vec<_>>()
        .join(" or ");
    let Some(schema) = &channel.schema else {
        return Err(format!("the channel has no schema; {names} is needed"));
    };
    let kind = Kind::from_name(&schema.name)
        .filter(|k| wanted.contains(k))
        .ok_or_else(|| format!("the messages are {}, not {names}", schema.name))?;
    if channel.message_encoding != "cdr" || schema.encoding != "ros2msg" {
        return Err(format!(
            "messages encoded as '{}' with a '{}' schema; only ROS 2's 'cdr' with 'ros2msg' are read",
            channel.message_encoding, schema.encoding
        ));
    }
    kind.check_schema(&schema.data)
        .map_err(|e| format!("the {} schema does not parse: {e}", schema.name))?;
    Ok(kind)
}

/// The summary section, read from the end of the file without the data
/// section; `None` for a file without one (or a truncated one, whose fault
/// the streaming pass reports where it is).
pub fn read_summary(path: &Path) -> Option<Summary> {
    let mut file = File::open(path).ok()?;
    let mut reader = SummaryReader::new();
    while let Some(event) = reader.next_event() {
        match event.ok()? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need)).ok()?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => reader.notify_seeked(file.seek(to).ok()?),
        }
    }
    reader.finish()
}
