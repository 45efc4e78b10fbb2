//! Text events for people: printed on stderr and published on the events topic, so the logger
//! puts them in the MCAP's `/log` channel (Foxglove's Log panel) and `launch` can show them.
//!
//! Never called inside a real-time cycle: formatting allocates and publishing is not needed there
//! (counters are reported at the end instead).

use crate::services::{self, IpcError, StackNode};
use flexjoint_msgs::clock::monotonic_ns;
use flexjoint_msgs::samples::{LogEvent, LogLevel};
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
    pub fn open(node: &StackNode, source: &'static str) -> Result<Self, IpcError> {
        let service = services::open_events(node)?;
        let publisher = service.publisher_builder().create().ok();
        Ok(Self { source, seq: 0, publisher, _service: Some(service) })
    }

    /// Print and publish one event; the caller's file and line go with it (`foxglove.Log`).
    #[track_caller]
    pub fn emit(&mut self, level: LogLevel, text: &str) {
        let at = std::panic::Location::caller();
        // Never a panic on a write error (a full disk under the run directory's log, a closed
        // pipe): the event still goes to the topic.
        let _ = writeln!(std::io::stderr(), "{}: {}{text}", self.source, level.tag());
        if let Some(p) = &self.publisher {
            let e = LogEvent::new(self.seq, monotonic_ns(), level, self.source, text).at(at.file(), at.line());
            if let Ok(s) = p.loan_uninit() {
                let _ = s.write_payload(e).send();
            }
        }
        self.seq += 1;
    }

    /// Publish an event prepared elsewhere (and printed there), without printing or formatting:
    /// for the real-time loop, which hands over lines its companion thread wrote. Returns the
    /// loans taken (0 or 1). Allocation-free but for iceoryx2's one `Rc` per loan.
    pub fn publish_prepared(&mut self, mut e: LogEvent) -> u64 {
        let Some(p) = &self.publisher else { return 0 };
        e.seq = self.seq;
        self.seq += 1;
        match p.loan_uninit() {
            Ok(s) => {
                let _ = s.write_payload(e).send();
                1
            }
            Err(_) => 0,
        }
    }

    /// Publish an event without printing it: allocation-free (the text is copied into the fixed
    /// event; iceoryx2 adds its one `Rc` per loan) and without I/O, for a real-time loop. Print
    /// a summary outside the loop instead. Returns the loans taken (0 or 1).
    #[track_caller]
    pub fn publish_quiet(&mut self, level: LogLevel, text: &str) -> u64 {
        let at = std::panic::Location::caller();
        self.publish_prepared(LogEvent::new(0, monotonic_ns(), level, self.source, text).at(at.file(), at.line()))
    }

    /// An informational event.
    #[track_caller]
    pub fn info(&mut self, text: &str) {
        self.emit(LogLevel::Info, text);
    }
    /// A warning.
    #[track_caller]
    pub fn warn(&mut self, text: &str) {
        self.emit(LogLevel::Warning, text);
    }
    /// An error.
    #[track_caller]
    pub fn error(&mut self, text: &str) {
        self.emit(LogLevel::Error, text);
    }
}
