//! Text events for people: printed on stderr and published on the events topic, so the logger
//! puts them in the MCAP's `/log` channel (Foxglove's Log panel) and `launch` can show them.
//!
//! Never called inside a real-time cycle: formatting allocates and publishing is not needed there
//! (counters are reported at the end instead).

use crate::clock::monotonic_ns;
use crate::samples::{LogEvent, log_level};
use crate::services::{self, ServiceError, StackNode};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use std::io::Write;

/// Publishes [`LogEvent`]s of one process.
pub struct EventLog {
    source: &'static str,
    seq: u64,
    publisher: Option<Publisher<ipc::Service, LogEvent, ()>>,
    _service: Option<services::PubSub<LogEvent>>,
}

impl std::fmt::Debug for EventLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventLog").field("source", &self.source).field("seq", &self.seq).finish()
    }
}

impl EventLog {
    /// Events of `source` (the process role) on this node's instance.
    pub fn open(node: &StackNode, source: &'static str) -> Result<Self, ServiceError> {
        let service = services::open_events(node)?;
        let publisher = service.publisher_builder().create().ok();
        Ok(Self { source, seq: 0, publisher, _service: Some(service) })
    }

    /// Print and publish one event.
    pub fn emit(&mut self, level: u64, text: &str) {
        let tag = match level {
            log_level::WARNING => "WARNING: ",
            log_level::ERROR | log_level::FATAL => "ERROR: ",
            _ => "",
        };
        // Never a panic on a write error (a full disk under the run directory's log, a closed
        // pipe): the event still goes to the topic.
        let _ = writeln!(std::io::stderr(), "{}: {tag}{text}", self.source);
        if let Some(p) = &self.publisher {
            let e = LogEvent::new(self.seq, monotonic_ns(), level, self.source, text);
            if let Ok(s) = p.loan_uninit() {
                let _ = s.write_payload(e).send();
            }
        }
        self.seq += 1;
    }

    /// An informational event.
    pub fn info(&mut self, text: &str) {
        self.emit(log_level::INFO, text);
    }
    /// A warning.
    pub fn warn(&mut self, text: &str) {
        self.emit(log_level::WARNING, text);
    }
    /// An error.
    pub fn error(&mut self, text: &str) {
        self.emit(log_level::ERROR, text);
    }
}
