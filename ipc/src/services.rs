//! Service names, QoS and the functions that open them: the one place that defines each topic.
//!
//! Why one function per service: iceoryx2 treats QoS values given on `open` as minimum
//! requirements and fails on a mismatch (`IncompatibleOverflowBehavior`, ...). If every process
//! opens a topic through the same function, no two crates can disagree about it.
//!
//! QoS policy, for every topic: safe overflow on (a ring buffer, newest overwrites oldest), so a
//! publisher never blocks on a slow subscriber — the controller's 1 kHz loop must not wait for the
//! logger. A subscriber that falls behind loses the oldest samples, which it sees as gaps in the
//! samples' `seq` numbers and counts. Buffers of the logged topics hold one second at 1 kHz.
//!
//! Isolation: every run has an *instance* name. It becomes the iceoryx2 file prefix
//! (`fj_<instance>.`) and root directory (`<runtime dir>/<instance>`, see [`crate::runtime_dir`]),
//! so two stacks or two parallel tests on one machine never see each other's services. The prefix
//! ends with '.', which instance names cannot contain: no instance's prefix is a prefix of
//! another's (`fj_x_` was one of `fj_x_y_`).

use crate::runtime_dir::{self, RuntimeDirError};
use flexjoint_msgs::instance::{InstanceName, InstanceNameError};
use flexjoint_msgs::samples::{
    ControllerState, JointSensorSample, LogEvent, MotorCommand, ParameterReply, ParameterRequest, ParameterState,
    PlantTruth, TimingSummary,
};
use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::listener::{Listener, ListenerCreateError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::update_connections::ConnectionFailure;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use std::fmt::Debug;
use std::path::PathBuf;

/// A publish-subscribe service of this stack.
pub type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// An event service of this stack.
pub type EventService = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;
/// How a topic treats a subscriber that falls behind. Every process of one instance must use the
/// same (iceoryx2 refuses a mismatch with `IncompatibleOverflowBehavior`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Real-time mode: a ring buffer; a slow subscriber loses the oldest samples (visible as
    /// sequence gaps) and a publisher never waits. The 1 kHz loop must not wait for the logger.
    Lossy,
    /// Lockstep mode: no wall clock to keep, so a publisher waits until a slow subscriber (the
    /// logger) has room: nothing is lost.
    Lossless,
}

/// A node of this stack (one per process), with the instance's delivery policy.
#[derive(Debug)]
pub struct StackNode {
    node: Node<ipc::Service>,
    delivery: Delivery,
}

impl std::ops::Deref for StackNode {
    type Target = Node<ipc::Service>;
    fn deref(&self) -> &Self::Target {
        &self.node
    }
}

impl StackNode {
    /// The delivery policy of this node's topics.
    pub fn delivery(&self) -> Delivery {
        self.delivery
    }
}

/// Service names (relative to the instance: the instance lives in the iceoryx2 prefix).
pub mod names {
    /// [`flexjoint_msgs::samples::JointSensorSample`], plant → controller, logger.
    pub const SENSOR: &str = "flexjoint/joint/sensor";
    /// Event: "a new sensor sample was published" (wakes the controller in lockstep mode).
    pub const SENSOR_EVENT: &str = "flexjoint/joint/sensor/event";
    /// [`flexjoint_msgs::samples::MotorCommand`], controller → plant, logger.
    pub const COMMAND: &str = "flexjoint/motor/command";
    /// Event: "a new command was published" (wakes the plant to apply it at its arrival time).
    pub const COMMAND_EVENT: &str = "flexjoint/motor/command/event";
    /// [`flexjoint_msgs::samples::ControllerState`], controller → logger.
    pub const CONTROLLER_STATE: &str = "flexjoint/controller/state";
    /// [`flexjoint_msgs::samples::PlantTruth`], plant → logger.
    pub const PLANT_TRUTH: &str = "flexjoint/plant/truth";
    /// [`flexjoint_msgs::samples::TimingSummary`], controller → logger, launch.
    pub const CONTROLLER_TIMING: &str = "flexjoint/controller/timing";
    /// [`flexjoint_msgs::samples::LogEvent`], every process → logger, launch.
    pub const EVENTS: &str = "flexjoint/events";
    /// [`flexjoint_msgs::samples::ParameterRequest`], tools (`flexjoint param`, the live view) → controller.
    pub const PARAMETER_REQUEST: &str = "flexjoint/controller/parameters/request";
    /// [`flexjoint_msgs::samples::ParameterReply`], controller → the requesting tool.
    pub const PARAMETER_REPLY: &str = "flexjoint/controller/parameters/reply";
    /// [`flexjoint_msgs::samples::ParameterState`], controller → logger, tools (the values in force).
    pub const PARAMETER_STATE: &str = "flexjoint/controller/parameters";
}

/// Largest subscriber buffer of a 1 kHz topic: one second of samples.
pub const LOGGED_TOPIC_BUFFER: usize = 1000;

/// Nodes that may open one service: plant, controller, logger, launcher, one inspector or
/// test-only injector, and a restarted process whose dead predecessor is not cleaned yet.
pub const MAX_NODES: usize = 6;
/// Samples a subscriber may hold borrowed at once (every service).
pub const SUBSCRIBER_MAX_BORROWED: usize = 2;
/// Notifiers and listeners of an event service (the publisher's process and its subscriber's).
pub const EVENT_PORTS: usize = 2;

/// What went wrong setting up iceoryx2 for an instance: its runtime directory, node, services or
/// ports. The one error every process returns for its shared-memory set-up.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The instance name is not usable as a file-name prefix.
    #[error(transparent)]
    InstanceName(#[from] InstanceNameError),
    /// The runtime directory is missing, unsafe or unusable.
    #[error(transparent)]
    RuntimeDir(#[from] RuntimeDirError),
    /// A shared-memory file of this instance belongs to another user (planted before we started).
    #[error(
        "{path} belongs to uid {owner}, not to this user (uid {me}): instance {instance:?} is another user's, and a stack is reached and tuned only by its own user; refusing to use it (run as uid {owner}, or choose another --instance; if no stack of it runs, its owner can remove the file)"
    )]
    ForeignFile {
        /// The file.
        path: String,
        /// Its owner.
        owner: u32,
        /// Our effective uid.
        me: u32,
        /// The instance.
        instance: String,
    },
    /// The instance's management segment could not be created owner-only.
    #[error("cannot create the management segment of instance {instance:?} owner-only: {message}")]
    GlobalMgmt {
        /// The instance.
        instance: String,
        /// iceoryx2's error.
        message: String,
    },
    /// iceoryx2 rejected a path or a name built from the instance name.
    #[error("iceoryx2 rejected the name {name:?}: {detail}")]
    Name {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The node could not be created.
    #[error("cannot create the iceoryx2 node {role:?} of instance {instance:?}: {source}")]
    Node {
        /// Process role.
        role: String,
        /// Instance name.
        instance: String,
        /// iceoryx2's error.
        source: NodeCreationFailure,
    },
    /// A publish-subscribe service could not be opened.
    #[error("cannot open service {service:?}: {source}")]
    PubSub {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: PublishSubscribeOpenOrCreateError,
    },
    /// An event service could not be opened.
    #[error("cannot open event service {service:?}: {source}")]
    Event {
        /// Service name.
        service: &'static str,
        /// iceoryx2's error.
        source: EventOpenOrCreateError,
    },
    /// A publisher could not be created.
    #[error("cannot create the {port}: {source}")]
    Publisher {
        /// Which port (`command publisher`).
        port: &'static str,
        /// iceoryx2's error.
        #[source]
        source: PublisherCreateError,
    },
    /// A subscriber could not be created.
    #[error("cannot create the {port}: {source}")]
    Subscriber {
        /// Which port.
        port: &'static str,
        /// iceoryx2's error.
        #[source]
        source: SubscriberCreateError,
    },
    /// A notifier could not be created.
    #[error("cannot create the {port}: {source}")]
    Notifier {
        /// Which port.
        port: &'static str,
        /// iceoryx2's error.
        #[source]
        source: NotifierCreateError,
    },
    /// A listener could not be created.
    #[error("cannot create the {port}: {source}")]
    Listener {
        /// Which port.
        port: &'static str,
        /// iceoryx2's error.
        #[source]
        source: ListenerCreateError,
    },
    /// A port could not connect to its peers' ports.
    #[error("cannot connect the {port} to its peers: {source}")]
    Connections {
        /// Which port.
        port: &'static str,
        /// iceoryx2's error.
        #[source]
        source: ConnectionFailure,
    },
}

/// Connect a publisher to its subscribers now (iceoryx2 otherwise connects lazily in the first
/// `send`, which maps shared memory and allocates, and loses a sample sent before a connection).
pub fn connect<T: Debug + ZeroCopySend>(
    publisher: &Publisher<ipc::Service, T, ()>,
    port: &'static str,
) -> Result<(), IpcError> {
    use iceoryx2::port::update_connections::UpdateConnections;
    publisher.update_connections().map_err(|source| IpcError::Connections { port, source })
}

/// The ports' QoS, next to the services' (`TopicQos`): every buffer and loan limit of the stack.
pub mod port_qos {
    /// Subscriber buffer of a loop's 1 kHz input (sensor at the controller, command at the plant):
    /// the newest sample wins, so a few are enough; 16 ms of backlog.
    pub const LOOP_INPUT: usize = 16;
    /// Subscriber buffer of the 1 Hz timing summary (launch, logger).
    pub const TIMING: usize = 16;
    /// Subscriber buffer of the events topic (launch, logger).
    pub const EVENTS: usize = 64;
    /// Events a late-joining logger asks for (the start-up lines it would otherwise miss).
    pub const EVENTS_HISTORY: usize = 16;
    /// Subscriber buffer of the parameter state (logger, live view).
    pub const PARAMETERS: usize = 16;
    /// The logger's buffer of every logged topic: [`super::LOGGED_TOPIC_BUFFER`].
    pub const LOGGED: usize = super::LOGGED_TOPIC_BUFFER;
    /// Samples a publisher holds loaned at once: one (loan, write, send in place).
    pub const LOANS: usize = 1;
}

/// A publisher with the stack's loan limit ([`port_qos::LOANS`]).
pub fn publisher<T: Debug + ZeroCopySend>(
    svc: &PubSub<T>,
    port: &'static str,
) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
    svc.publisher_builder()
        .max_loaned_samples(port_qos::LOANS)
        .create()
        .map_err(|source| IpcError::Publisher { port, source })
}

/// A subscriber holding `buffer` samples (a [`port_qos`] constant; None = the service's maximum).
pub fn subscriber<T: Debug + ZeroCopySend>(
    svc: &PubSub<T>,
    port: &'static str,
    buffer: Option<usize>,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
    let b = svc.subscriber_builder();
    let b = match buffer {
        Some(n) => b.buffer_size(n),
        None => b,
    };
    b.create().map_err(|source| IpcError::Subscriber { port, source })
}

/// A subscriber that also asks for the last `history` samples published before it joined (the
/// logger's events and parameter state, which it would otherwise miss when started late).
pub fn late_joiner<T: Debug + ZeroCopySend>(
    svc: &PubSub<T>,
    port: &'static str,
    buffer: usize,
    history: usize,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
    svc.subscriber_builder()
        .buffer_size(buffer)
        .history_request(history)
        .create()
        .map_err(|source| IpcError::Subscriber { port, source })
}

/// A notifier of an event service.
pub fn notifier(svc: &EventService, port: &'static str) -> Result<Notifier<ipc::Service>, IpcError> {
    svc.notifier_builder().create().map_err(|source| IpcError::Notifier { port, source })
}

/// A listener of an event service.
pub fn listener(svc: &EventService, port: &'static str) -> Result<Listener<ipc::Service>, IpcError> {
    svc.listener_builder().create().map_err(|source| IpcError::Listener { port, source })
}

/// The layout of iceoryx2 0.10's global management segment (`State` of its
/// `node/global_management_segment.rs`: one node counter), which [`Instance::create_node`] creates
/// owner-only before iceoryx2 would create it world-writable.
#[derive(Debug)]
#[repr(C)]
struct GlobalMgmt {
    node_counter: std::sync::atomic::AtomicU32,
}

// SAFETY: one atomic, no pointers: valid in any process that maps it.
unsafe impl ZeroCopySend for GlobalMgmt {}

/// The name iceoryx2 0.10 gives its global management segment (before prefix and suffix).
const GLOBAL_MGMT_NAME: &[u8] = b"node";

/// The type name iceoryx2 0.10's segment is created under (`core::any::type_name` of its `State`).
const ICEORYX2_GLOBAL_MGMT_TYPE: &str = "iceoryx2::node::global_management_segment::State";

/// The iceoryx2 namespace of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instance {
    name: String,
    root: PathBuf,
    delivery: Delivery,
}

impl Instance {
    /// The namespace of the instance `name` (real-time delivery).
    pub fn of(name: &InstanceName) -> Result<Self, IpcError> {
        let root = runtime_dir::base_path()?.join(name.as_str());
        Ok(Self { name: name.to_string(), root, delivery: Delivery::Lossy })
    }

    /// The namespace of an instance named by text (checked as [`InstanceName::new`] checks it).
    pub fn new(name: &str) -> Result<Self, IpcError> {
        Self::of(&InstanceName::new(name)?)
    }

    /// The instance of a run in lockstep (`true`: lossless delivery) or real-time mode.
    pub fn for_mode(name: &InstanceName, lockstep: bool) -> Result<Self, IpcError> {
        let mut i = Self::of(name)?;
        i.delivery = if lockstep { Delivery::Lossless } else { Delivery::Lossy };
        Ok(i)
    }

    /// The name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Directory of this instance's iceoryx2 registry (nodes, static service configs, sockets):
    /// `<runtime dir>/<instance>`, no trailing slash (a link there is never followed).
    pub fn root_path(&self) -> PathBuf {
        self.root.clone()
    }

    /// Prefix of this instance's files in `/dev/shm` and under [`Self::root_path`]; it ends with
    /// '.', which no instance name contains, so it is never the prefix of another instance's.
    pub fn prefix(&self) -> String {
        format!("fj_{}.", self.name)
    }

    /// The iceoryx2 config of this instance, built in code (never from a file in the CWD).
    pub fn iceoryx_config(&self) -> Result<iceoryx2::config::Config, IpcError> {
        let mut cfg = iceoryx2::config::Config::default();
        let root = self.root_path().display().to_string();
        let path = Path::new(root.as_bytes()).map_err(|e| name_err(&root, e))?;
        cfg.global.set_root_path(&path);
        let prefix = self.prefix();
        cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| name_err(&prefix, e))?;
        cfg.global.creation_timeout = core::time::Duration::from_millis(500);
        Ok(cfg)
    }

    /// Create this process's node. Signal handling is ours, not iceoryx2's (see ARCHITECTURE.md).
    /// Creating a node also removes the resources of dead nodes of this instance (iceoryx2's
    /// `cleanup_dead_nodes_on_creation`), which is how a restart after `kill -9` starts clean.
    ///
    /// First the runtime directory is created or checked ([`runtime_dir::secure`]) and every
    /// `/dev/shm` file of the instance must be ours; then the instance's management segment,
    /// which iceoryx2 would create world-writable, is created owner-only if missing
    /// ([`Self::create_global_mgmt_owner_only`]) and made owner-only if an older one is wider
    /// (docs/FAULTS.md).
    pub fn create_node(&self, role: &str) -> Result<StackNode, IpcError> {
        runtime_dir::secure()?;
        self.check_shm_owners()?;
        let cfg = self.iceoryx_config()?;
        self.create_global_mgmt_owner_only(&cfg)?;
        self.restrict_global_mgmt();
        let node_name = NodeName::new(role).map_err(|e| name_err(role, e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|source| IpcError::Node { role: role.to_owned(), instance: self.name.clone(), source })?;
        Ok(StackNode { node, delivery: self.delivery })
    }

    /// Every `/dev/shm` file of this instance must belong to us (`lstat`: a link is judged itself).
    fn check_shm_owners(&self) -> Result<(), IpcError> {
        use std::os::unix::fs::MetadataExt;
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        for name in self.shm_files() {
            let path = format!("/dev/shm/{name}");
            if let Ok(m) = std::fs::symlink_metadata(&path)
                && m.uid() != me
            {
                return Err(IpcError::ForeignFile { path, owner: m.uid(), me, instance: self.name.clone() });
            }
        }
        Ok(())
    }

    /// iceoryx2 0.10 creates the instance's global management segment (one `u32`, the node
    /// counter every new node increments) with global access: `-w-------` while it is initialised,
    /// then `rw-rw-rw-`, so any local user polling `/dev/shm` can open it in that instant and keep
    /// it, and then make every new node of the instance fail (`UnableToGenerateUniqueNodeId`,
    /// issue #25 item 6). Creating it first ourselves — with iceoryx2's own storage builder, the
    /// same name, layout and version stamp, but owner-only — closes that window: iceoryx2 then
    /// opens the existing segment and never widens it. An existing one is left to
    /// [`Self::restrict_global_mgmt`].
    fn create_global_mgmt_owner_only(&self, cfg: &iceoryx2::config::Config) -> Result<(), IpcError> {
        use iceoryx2_cal::dynamic_storage::posix_shared_memory::Storage;
        use iceoryx2_cal::dynamic_storage::{DynamicStorage, DynamicStorageBuilder};
        use iceoryx2_cal::named_concept::{NamedConceptBuilder, NamedConceptConfiguration, NamedConceptMgmt};
        let v = iceoryx2_bb_elementary::package_version::PackageVersion::get();
        let mut suffix = cfg.global.node.global_mgmt_suffix;
        let stamp = format!(".{}_{}_{}", v.major(), v.minor(), v.patch());
        suffix.insert_bytes(0, stamp.as_bytes()).map_err(|e| name_err(&stamp, e))?;
        let mut config = <Storage<GlobalMgmt> as NamedConceptMgmt>::Configuration::default()
            .prefix(&cfg.global.prefix)
            .suffix(&suffix)
            .path_hint(cfg.global.root_path());
        // iceoryx2 names the segment after its type's name too (a hash of it in the file name):
        // ours is its layout under its name. The unit test `the_management_segment_is_owner_only`
        // fails if iceoryx2 ever made a second segment beside ours.
        // SAFETY: `GlobalMgmt` has the layout of the type named (one `AtomicU32`, `repr(C)`).
        unsafe {
            <Storage<GlobalMgmt> as DynamicStorage<GlobalMgmt>>::__internal_set_type_name_in_config(
                &mut config,
                ICEORYX2_GLOBAL_MGMT_TYPE,
            );
        }
        let name = FileName::new(GLOBAL_MGMT_NAME).map_err(|e| name_err("node", e))?;
        <Storage<GlobalMgmt> as DynamicStorage<GlobalMgmt>>::Builder::new(&name)
            .config(&config)
            .has_ownership(false)
            .enable_global_access(false)
            .timeout(cfg.global.creation_timeout)
            .initializer(|value, _| {
                value.write(GlobalMgmt { node_counter: std::sync::atomic::AtomicU32::new(0) });
                true
            })
            .open_or_create()
            .map(drop)
            .map_err(|e| IpcError::GlobalMgmt { instance: self.name.clone(), message: format!("{e:?}") })
    }

    /// iceoryx2 0.10 creates `*.global_mgmt` `rw-rw-rw-` (its node counter: 16 bytes of 0xff
    /// written by anyone make every new node fail). All processes of a stack run as one user, so
    /// ours is made `rw-------` (opened without following a link, changed with `fchmod`).
    fn restrict_global_mgmt(&self) {
        use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
        for name in self.shm_files().iter().filter(|n| n.ends_with(".global_mgmt")) {
            if let Ok(f) = std::fs::OpenOptions::new()
                .read(true)
                .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
                .open(format!("/dev/shm/{name}"))
            {
                let _ = f.set_permissions(std::fs::Permissions::from_mode(0o600));
            }
        }
    }
}

/// Roles of the short-lived inspector nodes a running stack is asked through (`flexjoint param`):
/// they publish nothing a stack runs on, so they do not make an instance "in use".
pub const INSPECTOR_ROLES: [&str; 1] = ["param"];

impl Instance {
    /// Nodes of this instance whose process is alive.
    pub fn alive_nodes(&self) -> Result<usize, IpcError> {
        Ok(self.node_census()?.0)
    }

    /// Nodes of this instance whose process is alive, apart from [`INSPECTOR_ROLES`]: the
    /// processes of a stack (or a stray peer) that a new launch would run next to. A
    /// `flexjoint param get` polling an instance that is still starting must not keep it from
    /// starting.
    pub fn alive_stack_nodes(&self) -> Result<usize, IpcError> {
        use iceoryx2::node::NodeView;
        let cfg = self.iceoryx_config()?;
        let mut alive = 0;
        Node::<ipc::Service>::list(&cfg, |state| {
            if let NodeState::Alive(view) = state {
                let inspector = view.details().as_ref().is_some_and(|d| INSPECTOR_ROLES.contains(&d.name().as_str()));
                if !inspector {
                    alive += 1;
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| name_err(&self.name, e))?;
        Ok(alive)
    }

    /// (alive, dead) nodes of this instance: a dead node is one whose process died without
    /// removing its resources (a crash) and that nobody has cleaned yet.
    pub fn node_census(&self) -> Result<(usize, usize), IpcError> {
        let cfg = self.iceoryx_config()?;
        let (mut alive, mut dead) = (0, 0);
        Node::<ipc::Service>::list(&cfg, |state| {
            match state {
                NodeState::Alive(_) => alive += 1,
                NodeState::Dead(_) => dead += 1,
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
            }
            CallbackProgression::Continue
        })
        .map_err(|e| name_err(&self.name, e))?;
        Ok((alive, dead))
    }

    /// Remove what this instance leaves behind after its last process ended: the resources of
    /// dead nodes (a crash), the registry directory, and the small version-tagged management
    /// segment iceoryx2 keeps in `/dev/shm` after a clean exit. Does nothing and returns `false`
    /// while any node of the instance is alive (never pull shared memory from under a process).
    pub fn remove_leftovers(&self) -> Result<bool, IpcError> {
        use std::os::unix::fs::MetadataExt;
        let cfg = self.iceoryx_config()?;
        let mut alive = 0;
        Node::<ipc::Service>::list(&cfg, |state| {
            match state {
                NodeState::Alive(_) => alive += 1,
                NodeState::Dead(view) => {
                    let _ = view.try_remove_stale_resources();
                }
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
            }
            CallbackProgression::Continue
        })
        .map_err(|e| name_err(&self.name, e))?;
        if alive > 0 {
            return Ok(false);
        }
        // Only inside a checked runtime directory; `remove_dir_all` never follows a link (the
        // root itself, if one, is unlinked; the old trailing '/' made the kernel follow it).
        runtime_dir::secure()?;
        let _ = std::fs::remove_dir_all(self.root_path());
        // A launch killed by SIGKILL leaves its (released) lock file.
        let _ = runtime_dir::remove_stale_lock(&self.name);
        let prefix = self.prefix();
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                let name = e.file_name();
                let name = name.to_string_lossy();
                // Only this instance's files: the prefix ends with '.', so "fj_x." never matches
                // "fj_x_y." (nor "fj_xy.").
                // And only ours: a file another user planted is left for `create_node` to refuse.
                if name.starts_with(&prefix) && e.metadata().is_ok_and(|m| m.uid() == me) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        Ok(true)
    }

    /// Files of this instance in `/dev/shm` (for tests and diagnostics).
    pub fn shm_files(&self) -> Vec<String> {
        let prefix = self.prefix();
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&prefix))
                    .collect()
            })
            .unwrap_or_default()
    }
}

fn name_err(name: &str, e: impl Debug) -> IpcError {
    IpcError::Name { name: name.to_owned(), detail: format!("{e:?}") }
}

/// QoS of one publish-subscribe topic, fixed when its service is created: a process opening the
/// service with other values is refused by iceoryx2 (`flexjoint contract` prints them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicQos {
    /// `max_publishers`.
    pub max_publishers: usize,
    /// `max_subscribers`.
    pub max_subscribers: usize,
    /// `subscriber_max_buffer_size`.
    pub buffer: usize,
    /// `history_size`.
    pub history: usize,
}

/// Whether a service of a run drops the oldest sample when a subscriber's buffer is full
/// (`enable_safe_overflow`): in real time yes (the newest sample wins), in lockstep no (every
/// sample is delivered; a full buffer blocks the publisher).
pub fn safe_overflow(lockstep: bool) -> bool {
    !lockstep
}

fn open_pubsub<T: Debug + ZeroCopySend>(
    node: &StackNode,
    service: &'static str,
    qos: TopicQos,
) -> Result<PubSub<T>, IpcError> {
    let name = ServiceName::new(service).map_err(|e| name_err(service, e))?;
    retry_in_flux(
        || {
            node.service_builder(&name)
                .publish_subscribe::<T>()
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(MAX_NODES)
                .history_size(qos.history)
                .subscriber_max_buffer_size(qos.buffer)
                .subscriber_max_borrowed_samples(SUBSCRIBER_MAX_BORROWED)
                .enable_safe_overflow(safe_overflow(node.delivery == Delivery::Lossless))
                .open_or_create()
        },
        pubsub_in_flux,
    )
    .map_err(|source| IpcError::PubSub { service, source })
}

/// How long a service that another process of the stack is creating or removing at the same
/// moment is retried for. iceoryx2 gives up after `creation_timeout` (500 ms) with
/// `HangsInCreation`/`SystemInFlux`, or at once with `ServiceInCorruptedState` when it opens a
/// service whose creator has written only part of it (the notes' #1578: "retry"); on a loaded
/// 2-core machine a creator preempted for longer than that is normal. A service that is still in
/// that state after this long is reported.
pub const IN_FLUX_RETRY: std::time::Duration = std::time::Duration::from_secs(5);

/// `open` again while `in_flux(error)` and [`IN_FLUX_RETRY`] has not passed.
fn retry_in_flux<T, E>(mut open: impl FnMut() -> Result<T, E>, in_flux: impl Fn(&E) -> bool) -> Result<T, E> {
    let until = std::time::Instant::now() + IN_FLUX_RETRY;
    loop {
        match open() {
            Err(e) if in_flux(&e) && std::time::Instant::now() < until => {
                std::thread::sleep(std::time::Duration::from_millis(10))
            }
            other => return other,
        }
    }
}

/// The errors of a publish-subscribe service that another process is creating or removing.
fn pubsub_in_flux(e: &PublishSubscribeOpenOrCreateError) -> bool {
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
    };
    matches!(
        e,
        PublishSubscribeOpenOrCreateError::SystemInFlux
            | PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                O::HangsInCreation | O::ServiceInCorruptedState | O::IsMarkedForDestruction | O::DoesNotExist
            )
            | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
                C::HangsInCreation | C::ServiceInCorruptedState | C::IsBeingCreatedByAnotherInstance | C::AlreadyExists
            )
    )
}

/// The errors of an event service that another process is creating or removing.
fn event_in_flux(e: &EventOpenOrCreateError) -> bool {
    use iceoryx2::service::builder::event::{EventCreateError as C, EventOpenError as O};
    matches!(
        e,
        EventOpenOrCreateError::SystemInFlux
            | EventOpenOrCreateError::EventOpenError(
                O::HangsInCreation | O::ServiceInCorruptedState | O::IsMarkedForDestruction | O::DoesNotExist
            )
            | EventOpenOrCreateError::EventCreateError(
                C::ServiceInCorruptedState | C::IsBeingCreatedByAnotherInstance | C::AlreadyExists
            )
    )
}

fn open_event(node: &StackNode, service: &'static str) -> Result<EventService, IpcError> {
    let name = ServiceName::new(service).map_err(|e| name_err(service, e))?;
    retry_in_flux(
        || {
            node.service_builder(&name)
                .event()
                .max_notifiers(EVENT_PORTS)
                .max_listeners(EVENT_PORTS)
                .max_nodes(MAX_NODES)
                .open_or_create()
        },
        event_in_flux,
    )
    .map_err(|source| IpcError::Event { service, source })
}

// Two publishers on the sensor and command topics: the real one plus a test-only injector of bad
// samples (or a restarted process whose dead predecessor is not yet cleaned).
const LOGGED: TopicQos = TopicQos { max_publishers: 2, max_subscribers: 4, buffer: LOGGED_TOPIC_BUFFER, history: 0 };
const TIMING_QOS: TopicQos = TopicQos { max_publishers: 2, max_subscribers: 4, buffer: 16, history: 0 };
const EVENTS_QOS: TopicQos = TopicQos { max_publishers: 6, max_subscribers: 4, buffer: 64, history: 16 };
const PARAMETER_REQUEST_QOS: TopicQos = TopicQos { max_publishers: 4, max_subscribers: 2, buffer: 16, history: 0 };
const PARAMETER_REPLY_QOS: TopicQos = TopicQos { max_publishers: 2, max_subscribers: 4, buffer: 16, history: 0 };
const PARAMETER_STATE_QOS: TopicQos = TopicQos { max_publishers: 2, max_subscribers: 4, buffer: 16, history: 1 };

/// Every publish-subscribe service of an instance with its QoS: the one table the openers below
/// and `flexjoint contract` read.
pub const PUBSUB_SERVICES: [(&str, TopicQos); 9] = [
    (names::SENSOR, LOGGED),
    (names::COMMAND, LOGGED),
    (names::CONTROLLER_STATE, LOGGED),
    (names::PLANT_TRUTH, LOGGED),
    (names::CONTROLLER_TIMING, TIMING_QOS),
    (names::EVENTS, EVENTS_QOS),
    (names::PARAMETER_REQUEST, PARAMETER_REQUEST_QOS),
    (names::PARAMETER_REPLY, PARAMETER_REPLY_QOS),
    (names::PARAMETER_STATE, PARAMETER_STATE_QOS),
];

/// The QoS of the publish-subscribe service `name` (one of [`names`]).
pub fn topic_qos(name: &str) -> Option<TopicQos> {
    PUBSUB_SERVICES.iter().find(|(n, _)| *n == name).map(|(_, q)| *q)
}

/// Subscribers currently connected to a topic.
pub fn subscriber_count<T: Debug + ZeroCopySend>(svc: &PubSub<T>) -> usize {
    svc.dynamic_config().number_of_subscribers()
}

/// Publishers currently connected to a topic.
pub fn publisher_count<T: Debug + ZeroCopySend>(svc: &PubSub<T>) -> usize {
    svc.dynamic_config().number_of_publishers()
}

/// The processes that own a topic's publishers, for messages: `controller (pid 1234)` per
/// publisher (the node's name, `?` if unknown).
pub fn publisher_owners<T: Debug + ZeroCopySend>(node: &StackNode, svc: &PubSub<T>) -> Vec<String> {
    publisher_processes(node, svc)
        .into_iter()
        .map(|(name, pid)| match pid {
            Some(pid) => format!("{name} (pid {pid})"),
            None => name,
        })
        .collect()
}

/// The processes that own a topic's publishers: (node name, `?` if unknown; pid, if known), one
/// per publisher — how `launch --external-plant` finds the driver it supervises.
pub fn publisher_processes<T: Debug + ZeroCopySend>(node: &StackNode, svc: &PubSub<T>) -> Vec<(String, Option<u32>)> {
    use iceoryx2::node::NodeView;
    let mut ids = Vec::new();
    svc.dynamic_config().list_publishers(|p| {
        ids.push(p.node_id);
        CallbackProgression::Continue
    });
    let mut names = std::collections::HashMap::new();
    let _ = Node::<ipc::Service>::list(node.config(), |state| {
        if let NodeState::Alive(view) = state {
            let name = view.details().as_ref().map_or("?".to_owned(), |d| d.name().to_string());
            names.insert(*view.id(), name);
        }
        CallbackProgression::Continue
    });
    ids.iter()
        .map(|id| {
            let name = names.get(id).cloned().unwrap_or_else(|| "?".to_owned());
            (name, id.pid::<ipc::Service>().ok().map(|p| p.value() as u32))
        })
        .collect()
}

/// True if the publisher `publisher_id` (as in a sample's header) is still connected to `svc`.
pub fn has_publisher<T: Debug + ZeroCopySend>(svc: &PubSub<T>, publisher_id: u128) -> bool {
    let mut found = false;
    svc.dynamic_config().list_publishers(|p| {
        found = p.publisher_id.value() == publisher_id;
        if found { CallbackProgression::Stop } else { CallbackProgression::Continue }
    });
    found
}

/// The sensor topic.
pub fn open_sensor(node: &StackNode) -> Result<PubSub<JointSensorSample>, IpcError> {
    open_pubsub(node, names::SENSOR, LOGGED)
}

/// The motor command topic.
pub fn open_command(node: &StackNode) -> Result<PubSub<MotorCommand>, IpcError> {
    open_pubsub(node, names::COMMAND, LOGGED)
}

/// The controller state topic.
pub fn open_controller_state(node: &StackNode) -> Result<PubSub<ControllerState>, IpcError> {
    open_pubsub(node, names::CONTROLLER_STATE, LOGGED)
}

/// The plant ground-truth topic.
pub fn open_plant_truth(node: &StackNode) -> Result<PubSub<PlantTruth>, IpcError> {
    open_pubsub(node, names::PLANT_TRUTH, LOGGED)
}

/// The once-per-second timing summary topic.
pub fn open_controller_timing(node: &StackNode) -> Result<PubSub<TimingSummary>, IpcError> {
    open_pubsub(node, names::CONTROLLER_TIMING, TIMING_QOS)
}

/// The text-event topic. Every process may publish (plant, controller, logger, launcher, tools);
/// a subscriber that joins late gets the last 16 events (history).
pub fn open_events(node: &StackNode) -> Result<PubSub<LogEvent>, IpcError> {
    open_pubsub(node, names::EVENTS, EVENTS_QOS)
}

/// Parameter change requests: several tools may publish; the controller drains them every cycle.
pub fn open_parameter_requests(node: &StackNode) -> Result<PubSub<ParameterRequest>, IpcError> {
    open_pubsub(node, names::PARAMETER_REQUEST, PARAMETER_REQUEST_QOS)
}

/// Replies to parameter requests (each tool picks its own request id).
pub fn open_parameter_replies(node: &StackNode) -> Result<PubSub<ParameterReply>, IpcError> {
    open_pubsub(node, names::PARAMETER_REPLY, PARAMETER_REPLY_QOS)
}

/// The parameters in force; a subscriber that joins late gets the newest state (history 1).
pub fn open_parameter_state(node: &StackNode) -> Result<PubSub<ParameterState>, IpcError> {
    open_pubsub(node, names::PARAMETER_STATE, PARAMETER_STATE_QOS)
}

/// The "sensor sample published" event.
pub fn open_sensor_event(node: &StackNode) -> Result<EventService, IpcError> {
    open_event(node, names::SENSOR_EVENT)
}

/// The "command published" event.
pub fn open_command_event(node: &StackNode) -> Result<EventService, IpcError> {
    open_event(node, names::COMMAND_EVENT)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_msgs::samples::per_joint;

    #[test]
    fn a_service_in_flux_is_retried_and_any_other_error_returned_at_once() {
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as O;
        let flux = PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::HangsInCreation);
        let mut calls = 0;
        let r = retry_in_flux(
            || {
                calls += 1;
                if calls < 3 { Err(flux) } else { Ok(calls) }
            },
            pubsub_in_flux,
        );
        assert_eq!(r, Ok(3));
        let wrong = PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(O::IncompatibleTypes);
        let mut calls = 0;
        let r: Result<(), _> = retry_in_flux(
            || {
                calls += 1;
                Err(wrong)
            },
            pubsub_in_flux,
        );
        assert_eq!((r, calls), (Err(wrong), 1));
        assert!(pubsub_in_flux(&PublishSubscribeOpenOrCreateError::SystemInFlux));
        assert!(event_in_flux(&EventOpenOrCreateError::SystemInFlux));
    }

    #[test]
    fn instance_names_are_validated() {
        assert!(Instance::new("ok_name-1").is_ok());
        assert!(Instance::new("").is_err());
        assert!(Instance::new("../etc").is_err());
        assert!(Instance::new(&"x".repeat(33)).is_err());
        // A leading '-' would be read as an option by the processes launch starts.
        assert!(Instance::new("-x").is_err());
        assert!(Instance::new("--help").is_err());
        assert!(Instance::new("_x").is_err());
        assert!(Instance::new("x-").is_ok());
    }

    #[test]
    fn no_instance_prefix_is_a_prefix_of_another_instance_prefix() {
        let names = ["x", "x_y", "x-y", "xy", "x_", "x__y"];
        for a in names {
            for b in names.iter().filter(|b| **b != a) {
                let (pa, pb) = (Instance::new(a).unwrap().prefix(), Instance::new(b).unwrap().prefix());
                assert!(!pb.starts_with(&pa), "{pa:?} is a prefix of {pb:?}");
            }
        }
    }

    #[test]
    fn removing_one_instance_leaves_an_instance_whose_name_extends_it() {
        let short = Instance::new(&format!("u{}_p", std::process::id())).unwrap();
        let long = Instance::new(&format!("u{}_p_q", std::process::id())).unwrap();
        let node = long.create_node("unit").unwrap();
        let _svc = open_sensor(&node).unwrap();
        let before = long.shm_files();
        assert!(!before.is_empty());
        assert!(short.remove_leftovers().unwrap());
        assert_eq!(long.shm_files(), before, "removing {:?} touched {:?}", short.name(), long.name());
        assert!(long.root_path().exists());
        drop((_svc, node));
        assert!(long.remove_leftovers().unwrap());
    }

    /// Issue #25 item 6 as the red team did it: another user polls for the management segment
    /// while a node of the instance is created (three times); it never opens it, because the
    /// segment is owner-only from its creation. As root only (a second user is needed).
    #[test]
    fn another_user_polling_for_the_management_segment_never_opens_it() {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("skipped: running a second user needs root");
            return;
        }
        let inst = Instance::new(&format!("unit_race_{}", std::process::id())).unwrap();
        let segment = || inst.shm_files().into_iter().find(|n| n.ends_with(".global_mgmt"));
        let name = {
            let _node = inst.create_node("unit").unwrap();
            segment().expect("a management segment")
        };
        let path = std::ffi::CString::new(format!("/dev/shm/{name}")).unwrap();
        for attempt in 0..3 {
            assert!(inst.remove_leftovers().unwrap());
            assert!(segment().is_none(), "attempt {attempt}: the segment was not removed");
            let mut fds = [0i32; 2];
            // SAFETY: pipe, fork; the child makes only async-signal-safe calls, then _exit.
            assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
            let pid = unsafe { libc::fork() };
            assert!(pid >= 0);
            if pid == 0 {
                unsafe {
                    let mut opened: u32 = 0;
                    if libc::setgid(65534) != 0 || libc::setuid(65534) != 0 {
                        opened = u32::MAX;
                    } else {
                        let now = || {
                            let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
                            libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t);
                            t.tv_sec * 1_000_000_000 + t.tv_nsec
                        };
                        let end = now() + 1_500_000_000;
                        while now() < end {
                            for flags in [libc::O_RDWR, libc::O_RDONLY] {
                                let fd = libc::open(path.as_ptr(), flags | libc::O_CLOEXEC);
                                if fd >= 0 {
                                    opened += 1;
                                    libc::close(fd);
                                }
                            }
                        }
                    }
                    libc::write(fds[1], (&opened as *const u32).cast(), 4);
                    libc::_exit(0);
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
            let node = inst.create_node("unit").unwrap();
            let mut opened: u32 = 0;
            // SAFETY: reading 4 bytes into a u32; waiting for our child.
            unsafe {
                assert_eq!(libc::read(fds[0], (&mut opened as *mut u32).cast(), 4), 4);
                libc::waitpid(pid, std::ptr::null_mut(), 0);
                libc::close(fds[0]);
                libc::close(fds[1]);
            }
            assert_ne!(opened, u32::MAX, "the child could not become uid 65534");
            assert_eq!(opened, 0, "attempt {attempt}: another user opened the management segment {opened} times");
            drop(node);
        }
        assert!(inst.remove_leftovers().unwrap());
    }

    #[test]
    fn the_management_segment_is_owner_only() {
        use std::os::unix::fs::PermissionsExt;
        let inst = Instance::new(&format!("unit_mgmt_{}", std::process::id())).unwrap();
        let node = inst.create_node("unit").unwrap();
        let mgmt: Vec<String> = inst.shm_files().into_iter().filter(|n| n.ends_with(".global_mgmt")).collect();
        assert_eq!(mgmt.len(), 1, "{:?}", inst.shm_files());
        let mode = std::fs::metadata(format!("/dev/shm/{}", mgmt[0])).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{}", mgmt[0]);
        // A second node of the instance still opens it.
        let second = inst.create_node("unit2").unwrap();
        drop((second, node));
        assert!(inst.remove_leftovers().unwrap());
    }

    #[test]
    fn instances_get_distinct_prefixes_and_roots() {
        let a = Instance::new("a").unwrap();
        let b = Instance::new("b").unwrap();
        assert_ne!(a.prefix(), b.prefix());
        assert_ne!(a.root_path(), b.root_path());
        a.iceoryx_config().unwrap();
    }

    #[test]
    fn every_topic_opens_with_its_qos_and_reopens() {
        let inst = Instance::new(&format!("unit_{}", std::process::id())).unwrap();
        let node = inst.create_node("unit").unwrap();
        let s1 = open_sensor(&node).unwrap();
        let _s2 = open_sensor(&node).unwrap(); // second open agrees with the first
        open_command(&node).unwrap();
        open_controller_state(&node).unwrap();
        open_plant_truth(&node).unwrap();
        open_controller_timing(&node).unwrap();
        open_events(&node).unwrap();
        open_sensor_event(&node).unwrap();
        open_command_event(&node).unwrap();
        // A sample round-trips through the loan API.
        let publisher = s1.publisher_builder().create().unwrap();
        let subscriber = s1.subscriber_builder().buffer_size(4).create().unwrap();
        let sample = publisher.loan_uninit().unwrap();
        sample
            .write_payload(JointSensorSample {
                seq: 7,
                joint_count: 1,
                tau_nm: per_joint(&[1.5]),
                ..Default::default()
            })
            .send()
            .unwrap();
        let got = subscriber.receive().unwrap().expect("sample");
        assert_eq!((got.seq, got.tau_nm[0]), (7, 1.5));
        assert!(!inst.shm_files().is_empty());
        assert!(!inst.remove_leftovers().unwrap(), "must refuse while our node is alive");
        drop((got, subscriber, publisher, s1, _s2, node));
        assert_eq!(inst.alive_nodes().unwrap(), 0);
        assert!(inst.remove_leftovers().unwrap());
        assert!(inst.shm_files().is_empty(), "{:?}", inst.shm_files());
        assert!(!inst.root_path().exists());
    }
}
