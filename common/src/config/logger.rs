//! `[logger]`: where and how the MCAP logger writes a run.
//!
//! Why a section of its own: only the logger reads it, and its chunk size bounds what a crash of
//! the logger loses.

use super::ConfigError;
use super::check::invalid;
use serde::{Deserialize, Serialize};

/// MCAP compression of the logger's chunks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zstd (Foxglove's and mcap's default).
    Zstd,
    /// lz4: faster, bigger.
    Lz4,
    /// No compression.
    None,
}

/// The MCAP logger.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoggerParams {
    /// Directory for run files (MCAP, .hgrm), created if missing.
    pub output_dir: String,
    /// Uncompressed chunk size target [bytes]: bounds what a crash of the logger loses.
    pub chunk_size_bytes: u64,
    /// "zstd", "lz4" or "none".
    pub compression: Compression,
}

impl Default for LoggerParams {
    fn default() -> Self {
        Self { output_dir: "runs".to_owned(), chunk_size_bytes: 256 * 1024, compression: Compression::Zstd }
    }
}

impl LoggerParams {
    /// Every value of `[logger]`: an output directory is named, chunks are 4 KiB ..= 64 MiB.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        if self.output_dir.is_empty() {
            return Err(invalid("logger.output_dir", "\"\"", "a non-empty path"));
        }
        if !(4096..=64 * 1024 * 1024).contains(&self.chunk_size_bytes) {
            return Err(invalid("logger.chunk_size_bytes", self.chunk_size_bytes, "4096 ..= 67108864"));
        }
        Ok(())
    }
}
