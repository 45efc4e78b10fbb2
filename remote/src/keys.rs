//! The key expressions of one instance on Zenoh — the one place that names them.
//!
//! ```text
//! flexjoint/<instance>/<topic>          every recorded topic, e.g. flexjoint/bench-3/joint/sensor
//!                                       (the MCAP channel name without its leading '/')
//! flexjoint/<instance>/bridge/info      queryable: the run's description (RunInfo, JSON)
//! flexjoint/<instance>/bridge/end       put once: the end of the run (RunEnd, JSON)
//! flexjoint/<instance>/bridge/alive     liveliness token of the bridge
//! flexjoint/<instance>/bridge/param     queryable: a parameter change (ParamChange -> ParamOutcome)
//! ```
//!
//! `flexjoint/<instance>/**` is everything one stack publishes; `flexjoint/*/bridge/alive` lists
//! the stacks of a lab.

use flexjoint_common::config::InstanceName;
use flexjoint_common::topics::Topic;

/// The keys of one instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    root: String,
}

/// What a received key is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// A recorded topic.
    Topic(Topic),
    /// The end of the run.
    End,
    /// Something else under the instance (ignored).
    Other,
}

impl Keys {
    /// The keys of `instance` (instance names are valid key chunks: `[A-Za-z0-9_-]`).
    pub fn of(instance: &InstanceName) -> Self {
        Self { root: format!("flexjoint/{instance}") }
    }

    /// `flexjoint/<instance>/<topic>`.
    pub fn topic(&self, t: Topic) -> String {
        format!("{}/{}", self.root, t.key_suffix())
    }

    /// Everything the instance publishes: `flexjoint/<instance>/**`.
    pub fn all(&self) -> String {
        format!("{}/**", self.root)
    }

    /// The run's description (queryable).
    pub fn info(&self) -> String {
        format!("{}/bridge/info", self.root)
    }

    /// The end of the run.
    pub fn end(&self) -> String {
        format!("{}/bridge/end", self.root)
    }

    /// The bridge's liveliness token.
    pub fn alive(&self) -> String {
        format!("{}/bridge/alive", self.root)
    }

    /// Parameter changes (queryable).
    pub fn param(&self) -> String {
        format!("{}/bridge/param", self.root)
    }

    /// What `key` is.
    pub fn classify(&self, key: &str) -> Key {
        let Some(rest) = key.strip_prefix(&self.root).and_then(|r| r.strip_prefix('/')) else {
            return Key::Other;
        };
        if rest == "bridge/end" {
            return Key::End;
        }
        Topic::ALL.into_iter().find(|t| t.key_suffix() == rest).map_or(Key::Other, Key::Topic)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_key_classifies_back_to_its_topic() {
        let k = Keys::of(&InstanceName::new("bench-3").unwrap());
        assert_eq!(k.topic(Topic::Sensor), "flexjoint/bench-3/joint/sensor");
        assert_eq!(k.topic(Topic::Log), "flexjoint/bench-3/log");
        for t in Topic::ALL {
            assert_eq!(k.classify(&k.topic(t)), Key::Topic(t));
        }
        assert_eq!(k.classify(&k.end()), Key::End);
        assert_eq!(k.classify(&k.info()), Key::Other);
        // Another instance whose name starts with this one's is not this one's.
        assert_eq!(k.classify("flexjoint/bench-30/joint/sensor"), Key::Other);
    }
}
