//! Reading a recording back: the messages of an MCAP file written by `phototaxis record`
//! (each a payload's JSON on its stream's channel) and the resolved config it holds. The one
//! reader of `replay`, `plot` and the bridge's playback (`run --replay`); every error names
//! the file, and the channel when a message is at fault.

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use crate::writer::{CONFIG_KEY, CONFIG_METADATA};

/// What is wrong with a recording.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file: {detail}")]
    NotMcap { path: PathBuf, detail: String },
    #[error("{path}: {topic}: not JSON: {detail}")]
    NotJson {
        path: PathBuf,
        topic: String,
        detail: String,
    },
}

/// A recording, read whole.
#[derive(Debug)]
pub struct Recording {
    path: PathBuf,
    bytes: Vec<u8>,
}

/// One recorded message: its channel's topic (`/<robot>/<stream>`) and its JSON.
#[derive(Debug)]
pub struct Recorded<'a> {
    pub topic: String,
    data: Cow<'a, [u8]>,
    path: &'a Path,
}

impl Recorded<'_> {
    /// The message as JSON.
    pub fn json(&self) -> Result<serde_json::Value, ReadError> {
        serde_json::from_slice(&self.data).map_err(|e| ReadError::NotJson {
            path: self.path.to_path_buf(),
            topic: self.topic.clone(),
            detail: e.to_string(),
        })
    }

    /// True when it is a message of `stream` (`frame`, `sample`, `summary`, ...).
    pub fn is(&self, stream: &str) -> bool {
        self.topic
            .rsplit_once('/')
            .is_some_and(|(_, name)| name == stream)
    }
}

impl Recording {
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn not_mcap(&self, detail: impl ToString) -> ReadError {
        ReadError::NotMcap {
            path: self.path.clone(),
            detail: detail.to_string(),
        }
    }

    /// The resolved config `phototaxis run --record` keeps in the file, if it holds one.
    pub fn config(&self) -> Result<Option<String>, ReadError> {
        let mut recorded = None;
        let reader = mcap::read::LinearReader::new(&self.bytes).map_err(|e| self.not_mcap(e))?;
        for record in reader {
            if let mcap::records::Record::Metadata(m) = record.map_err(|e| self.not_mcap(e))? {
                if m.name == CONFIG_METADATA {
                    recorded = m.metadata.get(CONFIG_KEY).cloned();
                }
            }
        }
        Ok(recorded)
    }

    /// Every message, in the file's order.
    pub fn messages(
        &self,
    ) -> Result<impl Iterator<Item = Result<Recorded<'_>, ReadError>>, ReadError> {
        let stream = mcap::MessageStream::new(&self.bytes).map_err(|e| self.not_mcap(e))?;
        Ok(stream.map(move |message| {
            let message = message.map_err(|e| self.not_mcap(e))?;
            Ok(Recorded {
                topic: message.channel.topic.clone(),
                data: message.data,
                path: &self.path,
            })
        }))
    }
}
