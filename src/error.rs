//! The one error type of the crate.
//!
//! Every error that comes from outside data names the file, and where there is one, the line
//! (1-based) and what is wrong, so that a user can open the file and fix it.

use std::fmt;
use std::path::{Path, PathBuf};

/// Result with the crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What is wrong with one line (or record) of a file.
#[derive(Debug, Clone, PartialEq)]
pub enum ParseKind {
    /// The line has the wrong number of columns.
    ColumnCount {
        /// What the format allows, e.g. "15 or 16".
        expected: String,
        /// How many columns the line has.
        found: usize,
    },
    /// A column that must be a number is not one.
    NotANumber {
        /// 1-based column.
        column: usize,
        /// The token found there.
        token: String,
    },
    /// A column holds NaN or an infinity.
    NotFinite {
        /// 1-based column.
        column: usize,
        /// The token found there.
        token: String,
    },
    /// A value is a number but outside what the field allows.
    OutOfRange {
        /// 1-based column.
        column: usize,
        /// What the field allows.
        what: String,
    },
    /// Frames in a per-sequence file must not decrease.
    FramesOutOfOrder {
        /// The frame of the previous line.
        previous: u32,
        /// The frame of this line.
        found: u32,
    },
    /// A line refers to a frame the sequence does not have.
    FrameOutOfRange {
        /// The frame on this line.
        frame: u32,
        /// How many frames the sequence has.
        frames: u32,
    },
    /// A key/value file has a line whose key is unknown or has no values.
    BadLine(String),
}

impl fmt::Display for ParseKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ColumnCount { expected, found } => {
                write!(f, "expected {expected} columns, found {found}")
            }
            Self::NotANumber { column, token } => {
                write!(f, "column {column}: {token:?} is not a number")
            }
            Self::NotFinite { column, token } => {
                write!(f, "column {column}: {token:?} is not a finite number")
            }
            Self::OutOfRange { column, what } => write!(f, "column {column}: {what}"),
            Self::FramesOutOfOrder { previous, found } => write!(
                f,
                "frame {found} comes after frame {previous}: frames must not decrease"
            ),
            Self::FrameOutOfRange { frame, frames } => write!(
                f,
                "frame {frame} is past the end of the sequence, which has {frames} frames"
            ),
            Self::BadLine(what) => f.write_str(what),
        }
    }
}

/// Every error the library reports.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// One line of a text file is malformed.
    #[error("{}:{line}: {kind}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        kind: ParseKind,
    },
    /// A calibration file lacks a key the tool needs.
    #[error("{}: missing calibration key {key} (looked for {tried})", path.display())]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The canonical key name.
        key: &'static str,
        /// The spellings looked for.
        tried: String,
    },
    /// A calibration matrix cannot be inverted.
    #[error("{}: calibration {what} is not invertible", path.display())]
    NotInvertible {
        /// The file.
        path: PathBuf,
        /// Which transform.
        what: &'static str,
    },
    /// A velodyne `.bin` file is malformed.
    #[error("{}: {what}", path.display())]
    Velodyne {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// An image could not be decoded.
    #[error("{}: cannot decode image: {what}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        what: String,
    },
    /// A JSON file the tool owns is malformed.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's error (with line and column).
        source: serde_json::Error,
    },
    /// A folder is not a dataset the tool recognises, or lacks what a command needs.
    #[error("{}: {what}", path.display())]
    Dataset {
        /// The folder or file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
    /// A request the input cannot satisfy (an unknown sequence, a bad option value).
    #[error("{0}")]
    Usage(String),
    /// Inputs that disagree with each other or cannot support the request, where no one
    /// file is at fault (detections past the ego poses, a report without ground truth,
    /// scans too sparse for lidar odometry).
    #[error("{0}")]
    Inputs(String),
    /// The review app could not open its window, finish loading or render.
    #[error("{0}")]
    App(String),
    /// A broken invariant of the tool itself (a bug, not bad input).
    #[error("internal error: {0}; a bug: please report it")]
    Internal(String),
    /// The user cancelled the work (the refinement's cancel switch).
    #[error("refinement cancelled")]
    Cancelled,
    /// A fault injected by a test (the `fault-injection` feature only).
    #[error("{0}: injected fault")]
    Injected(String),
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// A parse error at `path:line`.
    pub fn parse(path: impl AsRef<Path>, line: usize, kind: ParseKind) -> Self {
        Self::Parse {
            path: path.as_ref().to_path_buf(),
            line,
            kind,
        }
    }

    /// A dataset-level problem at `path`.
    pub fn dataset(path: impl AsRef<Path>, what: impl Into<String>) -> Self {
        Self::Dataset {
            path: path.as_ref().to_path_buf(),
            what: what.into(),
        }
    }

    /// The file the error is about, if any.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::Io { path, .. }
            | Self::Parse { path, .. }
            | Self::MissingKey { path, .. }
            | Self::NotInvertible { path, .. }
            | Self::Velodyne { path, .. }
            | Self::Image { path, .. }
            | Self::Json { path, .. }
            | Self::Dataset { path, .. } => Some(path),
            Self::Usage(_)
            | Self::Inputs(_)
            | Self::App(_)
            | Self::Internal(_)
            | Self::Cancelled
            | Self::Injected(_) => None,
        }
    }
}
