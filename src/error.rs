//! The library's one error type. Variants carry the file and the values involved so the CLI can
//! print a message a user can act on ("000123.bin: 1000003 bytes is not a multiple of 16").

use std::path::PathBuf;

/// Everything that can go wrong in the library.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An I/O failure on a named file or folder.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A dataset or input file whose content is not what its format requires.
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    /// A text file with a bad line (1-based line number).
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    /// An MCAP file that cannot be read or written.
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A protobuf message in an MCAP file that does not decode.
    #[error("{topic}: message {index}: {message}")]
    Message {
        topic: String,
        index: u64,
        message: String,
    },
    /// Arguments or data that make the requested work impossible.
    #[error("{0}")]
    Invalid(String),
    /// A model checkpoint or a model computation that failed.
    #[error("model: {0}")]
    Model(String),
}

/// The library's result alias.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// A format error on `path`.
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Format {
            path: path.into(),
            message: message.into(),
        }
    }

    /// A parse error on line `line` (1-based) of `path`.
    pub fn parse(path: impl Into<PathBuf>, line: usize, message: impl Into<String>) -> Self {
        Error::Parse {
            path: path.into(),
            line,
            message: message.into(),
        }
    }

    /// An invalid-argument error.
    pub fn invalid(message: impl Into<String>) -> Self {
        Error::Invalid(message.into())
    }
}
