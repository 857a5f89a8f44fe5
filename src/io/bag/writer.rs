//! Writing a bag: channels registered on first use, messages in chunks, and
//! on [`BagWriter::finish`] the summary section and indexes. The file is
//! written under a temporary name beside the output and renamed into place
//! by `finish`, so that the output name only ever holds a whole, indexed MCAP.

use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;

use super::reader::BagMessage;
use super::schema::Written;
use crate::error::{Error, Result};

pub struct BagWriter {
    path: PathBuf,
    temporary: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Channel id and next sequence number of each topic.
    channels: HashMap<String, (u16, u32)>,
}

impl BagWriter {
    pub fn create(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let temporary = path.with_file_name(format!(".{name}.mcstereo-{}", std::process::id()));
        let file = File::create(&temporary).map_err(|e| Error::io(&path, e))?;
        let options = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("mcstereo ", env!("CARGO_PKG_VERSION")));
        let writer = options
            .create(BufWriter::new(file))
            .map_err(|e| mcap_error(&path, e))?;
        Ok(BagWriter {
            path,
            temporary,
            writer,
            channels: HashMap::new(),
        })
    }

    /// The channel of `topic`, registered with its (name, encoding, text)
    /// schema if new; a channel without a schema has schema id 0.
    fn channel(
        &mut self,
        topic: &str,
        schema: Option<(&str, &str, &[u8])>,
        encoding: &str,
    ) -> Result<&mut (u16, u32)> {
        if !self.channels.contains_key(topic) {
            let schema_id = match schema {
                None => 0,
                Some((name, schema_encoding, data)) => self
                    .writer
                    .add_schema(name, schema_encoding, data)
                    .map_err(|e| mcap_error(&self.path, e))?,
            };
            let id = self
                .writer
                .add_channel(schema_id, topic, encoding, &Default::default())
                .map_err(|e| mcap_error(&self.path, e))?;
            self.channels.insert(topic.to_owned(), (id, 0));
        }
        Ok(self.channels.get_mut(topic).expect("registered above"))
    }

    /// Writes one CDR message of type `ty` on `topic`, logged and published at `log_time`.
    pub fn write(&mut self, topic: &str, ty: &Written, log_time: u64, data: &[u8]) -> Result<()> {
        let schema = ty.schema();
        let &mut (channel_id, ref mut sequence) =
            self.channel(topic, Some((ty.name, "ros2msg", schema.as_bytes())), "cdr")?;
        let header = MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time,
            publish_time: log_time,
        };
        *sequence += 1;
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_error(&self.path, e))
    }

    /// Copies an input message as it is, with its channel's schema.
    pub fn copy(&mut self, message: &BagMessage) -> Result<()> {
        let channel = &message.channel;
        let schema = channel
            .schema
            .as_deref()
            .map(|s| (s.name.as_str(), s.encoding.as_str(), &s.data[..]));
        let (channel_id, _) = *self.channel(&channel.topic, schema, &channel.message_encoding)?;
        let header = MessageHeader {
            channel_id,
            sequence: message.sequence,
            log_time: message.log_time,
            publish_time: message.publish_time,
        };
        self.writer
            .write_to_known_channel(&header, &message.data)
            .map_err(|e| mcap_error(&self.path, e))
    }

    /// Writes the summary section and indexes, then renames the file into place.
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .map_err(|e| mcap_error(&self.path, e))?;
        std::fs::rename(&self.temporary, &self.path).map_err(|e| Error::io(&self.path, e))
    }
}

impl Drop for BagWriter {
    /// A writer dropped without `finish` (an error while writing) leaves nothing.
    fn drop(&mut self) {
        if self.temporary.exists() {
            let _ = std::fs::remove_file(&self.temporary);
        }
    }
}

fn mcap_error(path: &Path, e: mcap::McapError) -> Error {
    match e {
        mcap::McapError::Io(io) => Error::io(path, io),
        other => Error::format(path, format!("cannot write the MCAP: {other}")),
    }
}
