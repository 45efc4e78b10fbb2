//! The recorded topics: the one list of the channels a run's record holds (the MCAP's channel
//! names, the live view's, the Zenoh bridge's key suffixes, the `zenoh.topics` config values).
//!
//! Why here and not in the logger: the config validates `zenoh.topics` against these names, and
//! the Zenoh bridge keys its topics by them; both sit below the logger.

/// The recorded topics, in channel order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `/joint/sensor`.
    Sensor = 0,
    /// `/motor/command`.
    Command = 1,
    /// `/controller/state`.
    ControllerState = 2,
    /// `/plant/truth`.
    PlantTruth = 3,
    /// `/controller/timing`.
    Timing = 4,
    /// `/log`.
    Log = 5,
    /// `/controller/parameters`.
    Parameters = 6,
    /// `/arm/sensor` (an `[arm]` run's sensor topic).
    ArmSensor = 7,
    /// `/arm/command`.
    ArmCommand = 8,
    /// `/arm/controller/state`.
    ArmControllerState = 9,
    /// `/arm/plant/truth`.
    ArmPlantTruth = 10,
}

/// Number of topics (both stacks).
pub const TOPICS: usize = 11;

/// Which stack a run is: the paper's one joint, or an N-joint arm (`[arm]` in the config). Each
/// has its own data topics (the arm's carry every joint in one sample); the timing, `/log` and
/// parameter topics are shared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Stack {
    /// One flexible joint (eqs. 1-3): `/joint/sensor`, `/motor/command`, ...
    #[default]
    Joint,
    /// N flexible joints from a URDF: `/arm/sensor`, `/arm/command`, ...
    Arm,
}

impl Stack {
    /// The topics a run of this stack records, in channel order.
    pub fn topics(self) -> &'static [Topic] {
        const JOINT: [Topic; 7] = [
            Topic::Sensor,
            Topic::Command,
            Topic::ControllerState,
            Topic::PlantTruth,
            Topic::Timing,
            Topic::Log,
            Topic::Parameters,
        ];
        const ARM: [Topic; 7] = [
            Topic::ArmSensor,
            Topic::ArmCommand,
            Topic::ArmControllerState,
            Topic::ArmPlantTruth,
            Topic::Timing,
            Topic::Log,
            Topic::Parameters,
        ];
        match self {
            Stack::Joint => &JOINT,
            Stack::Arm => &ARM,
        }
    }

    /// The stack's sensor topic (the one a run's record is judged by).
    pub fn sensor(self) -> Topic {
        self.topics()[0]
    }
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; TOPICS] = [
        Topic::Sensor,
        Topic::Command,
        Topic::ControllerState,
        Topic::PlantTruth,
        Topic::Timing,
        Topic::Log,
        Topic::Parameters,
        Topic::ArmSensor,
        Topic::ArmCommand,
        Topic::ArmControllerState,
        Topic::ArmPlantTruth,
    ];

    /// The MCAP channel (topic) name.
    pub fn channel(self) -> &'static str {
        match self {
            Topic::Sensor => "/joint/sensor",
            Topic::Command => "/motor/command",
            Topic::ControllerState => "/controller/state",
            Topic::PlantTruth => "/plant/truth",
            Topic::Timing => "/controller/timing",
            Topic::Parameters => "/controller/parameters",
            Topic::Log => "/log",
            Topic::ArmSensor => "/arm/sensor",
            Topic::ArmCommand => "/arm/command",
            Topic::ArmControllerState => "/arm/controller/state",
            Topic::ArmPlantTruth => "/arm/plant/truth",
        }
    }
}

impl Topic {
    /// The topic whose MCAP channel is `name` (e.g. `/joint/sensor`).
    pub fn from_channel(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.channel() == name)
    }

    /// The channel name without its leading '/': the key suffix under `flexjoint/<instance>/` on
    /// Zenoh (`joint/sensor`, ..., `log`).
    pub fn key_suffix(self) -> &'static str {
        &self.channel()[1..]
    }
}
