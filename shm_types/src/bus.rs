//! The one gateway to iceoryx2: a node plus the namespace every service name lives under.

use crate::topics::{MAX_NODES, Topic};
use iceoryx2::node::{NodeView, NodeWaitFailure};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

/// iceoryx2 service flavour used everywhere: inter-process, single-threaded ports.
pub type Ipc = ipc::Service;

/// Environment variable that selects the namespace (lets tests run pipelines side by side).
pub const NAMESPACE_ENV: &str = "DINOBOT_NAMESPACE";
/// Namespace when the variable is unset.
pub const DEFAULT_NAMESPACE: &str = "dinobot";

/// Why talking to shared memory failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The node could not be created.
    #[error("cannot create iceoryx2 node `{name}`: {reason}")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// A service could not be opened or created.
    #[error("cannot open service `{service}`: {reason}")]
    Service {
        /// Full service name.
        service: String,
        /// iceoryx2's reason.
        reason: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("cannot create {port} on `{service}`: {reason}")]
    Port {
        /// Port kind.
        port: &'static str,
        /// Full service name.
        service: String,
        /// iceoryx2's reason.
        reason: String,
    },
}

/// A process's connection to the pipeline.
pub struct Bus {
    node: Node<Ipc>,
    namespace: String,
}

/// The subscribers of one topic (see [`Bus::audience`]).
pub struct Audience<T: Topic> {
    service: publish_subscribe::PortFactory<Ipc, T::Payload, ()>,
}

impl<T: Topic> Audience<T> {
    /// Subscribers connected now, in every process (a killed one counts until the next node
    /// created cleans it up).
    pub fn subscribers(&self) -> usize {
        use iceoryx2::service::port_factory::PortFactory as _;
        self.service.dynamic_config().number_of_subscribers()
    }
}

impl Bus {
    /// Creates a node called `name` in the namespace from [`NAMESPACE_ENV`].
    ///
    /// iceoryx2's own SIGINT/SIGTERM handling stays on unless `own_signals` is false, in which
    /// case the caller installs its own (e.g. `ctrlc`) and `Node::wait` no longer reports them.
    pub fn new(name: &str, own_signals: bool) -> Result<Self, BusError> {
        Self::with_namespace(name, &namespace_from_env(), own_signals)
    }

    /// Creates a node in an explicit namespace.
    pub fn with_namespace(
        name: &str,
        namespace: &str,
        own_signals: bool,
    ) -> Result<Self, BusError> {
        let node_err = |reason: String| BusError::Node {
            name: name.to_string(),
            reason,
        };
        let node_name = NodeName::new(name).map_err(|e| node_err(format!("{e:?}")))?;
        let mode = if own_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        // iceoryx2 warns on every start that no config file exists; defaults are what we want.
        set_log_level_from_env_or(LogLevel::Error);
        let config = iceoryx_config(namespace)?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(mode)
            .create::<Ipc>()
            .map_err(|e| node_err(format!("{e:?}")))?;
        Ok(Self {
            node,
            namespace: namespace.to_string(),
        })
    }

    /// The underlying node (for `wait` and clean-up).
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// Sleeps up to `timeout` on the node; `false` when the process was asked to stop
    /// (SIGTERM, or SIGINT). A different signal that cuts the sleep short is not a stop
    /// request: iceoryx2 reports every interrupted sleep as `Interrupt`, so without this check
    /// a SIGCONT after a SIGSTOP (an operator pausing a process) would end it.
    pub fn sleep(&self, timeout: std::time::Duration) -> bool {
        match self.node.wait(timeout) {
            Ok(()) => true,
            Err(NodeWaitFailure::TerminationRequest) => false,
            Err(NodeWaitFailure::Interrupt) => {
                !iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
            }
        }
    }

    /// The namespace all services live under.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// Full service name of topic `T`.
    pub fn service_name<T: Topic>(&self) -> String {
        format!("{}/{}", self.namespace, T::NAME)
    }

    fn service<T: Topic>(
        &self,
    ) -> Result<publish_subscribe::PortFactory<Ipc, T::Payload, ()>, BusError> {
        let full = self.service_name::<T>();
        let err = |reason: String| BusError::Service {
            service: full.clone(),
            reason,
        };
        let name = ServiceName::new(&full).map_err(|e| err(format!("{e:?}")))?;
        // Every QoS setting spelled out: an opener can only get them from the Topic.
        self.node
            .service_builder(&name)
            .publish_subscribe::<T::Payload>()
            .enable_safe_overflow(true)
            .history_size(T::HISTORY)
            .subscriber_max_buffer_size(T::BUFFER)
            .subscriber_max_borrowed_samples(T::MAX_BORROWED)
            .max_publishers(T::MAX_PUBLISHERS)
            .max_subscribers(T::MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| err(format!("{e:?}")))
    }

    fn event_service(&self, full: &str) -> Result<event::PortFactory<Ipc>, BusError> {
        let err = |reason: String| BusError::Service {
            service: full.to_string(),
            reason,
        };
        let name = ServiceName::new(full).map_err(|e| err(format!("{e:?}")))?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(MAX_NODES)
            .max_listeners(MAX_NODES)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| err(format!("{e:?}")))
    }

    /// A publisher on topic `T`.
    pub fn publisher<T: Topic>(&self) -> Result<Publisher<Ipc, T::Payload, ()>, BusError> {
        let service = self.service::<T>()?;
        service
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| self.port_err::<T>("publisher", format!("{e:?}")))
    }

    /// Who listens on topic `T`: a publisher whose output costs work asks it before doing
    /// the work.
    pub fn audience<T: Topic>(&self) -> Result<Audience<T>, BusError> {
        Ok(Audience {
            service: self.service::<T>()?,
        })
    }

    /// A subscriber on topic `T`.
    pub fn subscriber<T: Topic>(&self) -> Result<Subscriber<Ipc, T::Payload, ()>, BusError> {
        let service = self.service::<T>()?;
        service
            .subscriber_builder()
            .create()
            .map_err(|e| self.port_err::<T>("subscriber", format!("{e:?}")))
    }

    /// A notifier that wakes listeners of topic `T` (send it after publishing).
    pub fn notifier<T: Topic>(&self) -> Result<Notifier<Ipc>, BusError> {
        let full = self.service_name::<T>();
        self.event_service(&full)?
            .notifier_builder()
            .create()
            .map_err(|e| self.port_err::<T>("notifier", format!("{e:?}")))
    }

    /// A listener woken by publishers of topic `T`, for blocking waits.
    pub fn listener<T: Topic>(&self) -> Result<Listener<Ipc>, BusError> {
        let full = self.service_name::<T>();
        self.event_service(&full)?
            .listener_builder()
            .create()
            .map_err(|e| self.port_err::<T>("listener", format!("{e:?}")))
    }

    fn port_err<T: Topic>(&self, port: &'static str, reason: String) -> BusError {
        BusError::Port {
            port,
            service: self.service_name::<T>(),
            reason,
        }
    }
}

/// The iceoryx2 configuration of a namespace: its files carry the prefix `iox2_<namespace>_`,
/// so pipelines in different namespaces share no shared-memory file, node list or service,
/// and a leak check can look for exactly one pipeline's files.
pub fn iceoryx_config(namespace: &str) -> Result<Config, BusError> {
    let mut config = Config::global_config().clone();
    let prefix = shm_prefix(namespace);
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| BusError::Node {
        name: namespace.to_string(),
        reason: format!("namespace gives an invalid file prefix `{prefix}`: {e:?}"),
    })?;
    Ok(config)
}

/// File-name prefix of a namespace's iceoryx2 resources (in /dev/shm and the iceoryx2 folder).
pub fn shm_prefix(namespace: &str) -> String {
    format!("iox2_{namespace}_")
}

/// The namespace from [`NAMESPACE_ENV`], or the default.
pub fn namespace_from_env() -> String {
    std::env::var(NAMESPACE_ENV).unwrap_or_else(|_| DEFAULT_NAMESPACE.to_string())
}

/// Removes the resources of every dead iceoryx2 node of `namespace`, so that no publisher
/// waits on a subscriber that was killed. Returns how many dead nodes were cleaned.
pub fn clean_dead_nodes(namespace: &str) -> usize {
    let Ok(config) = iceoryx_config(namespace) else {
        return 0;
    };
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .filter(|view| view.clone().try_remove_stale_resources().is_ok())
        .count()
}

/// Pids of the alive iceoryx2 nodes of `namespace` whose name starts with `prefix`.
pub fn alive_node_pids(namespace: &str, prefix: &str) -> Vec<u32> {
    let Ok(config) = iceoryx_config(namespace) else {
        return Vec::new();
    };
    let mut pids = Vec::new();
    let _ = Node::<Ipc>::list(&config, |state| {
        if let NodeState::Alive(view) = &state
            && let Some(details) = view.details().as_ref()
            && details.name().as_str().starts_with(prefix)
        {
            pids.push(details.process_id().value() as u32);
        }
        CallbackProgression::Continue
    });
    pids
}

/// Removes the one file iceoryx2 keeps for a namespace after all its nodes are gone (a 16-byte
/// node counter that is persistent by design), so a stopped pipeline leaves nothing in
/// /dev/shm. Does nothing and returns false while any node of the namespace is alive.
pub fn remove_namespace_files(namespace: &str) -> bool {
    clean_dead_nodes(namespace);
    let Ok(config) = iceoryx_config(namespace) else {
        return false;
    };
    let mut any_node = false;
    let _ = Node::<Ipc>::list(&config, |_| {
        any_node = true;
        CallbackProgression::Stop
    });
    if any_node {
        return false;
    }
    // SAFETY: no node of this namespace exists (checked just above), so nobody uses the
    // segment; a node created right now would simply recreate it.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&config) }.unwrap_or(false)
}

/// Files of `namespace` in /dev/shm and under iceoryx2's folder (its node and service records
/// carry the namespace's prefix in their names, like its segments).
pub fn namespace_files(namespace: &str) -> Vec<std::path::PathBuf> {
    fn walk(dir: &std::path::Path, prefix: &str, found: &mut Vec<std::path::PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            // Links are not followed: nothing of ours lives behind one.
            if entry.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&path, prefix, found);
            } else if entry.file_name().to_string_lossy().starts_with(prefix) {
                found.push(path);
            }
        }
    }
    let prefix = shm_prefix(namespace);
    let mut found = Vec::new();
    walk(std::path::Path::new("/dev/shm"), &prefix, &mut found);
    if let Ok(config) = iceoryx_config(namespace) {
        let root = std::path::PathBuf::from(config.global.root_path().as_str());
        walk(&root, &prefix, &mut found);
    }
    found
}

/// Removes everything `namespace` left on this machine: its dead nodes' resources (cleaned
/// the way iceoryx2 does), then its [`namespace_files`], and the node folders that leaves
/// empty. For test harnesses, once every process of the namespace is stopped or killed and
/// reaped: a SIGKILLed node's files stay for good otherwise. It removes live nodes' files
/// too, so never call it on a running pipeline. Returns how many files and folders it removed.
pub fn purge_namespace(namespace: &str) -> usize {
    clean_dead_nodes(namespace);
    let mut removed = 0;
    for file in namespace_files(namespace) {
        if std::fs::remove_file(&file).is_ok() {
            removed += 1;
            // A node's folder holds only that node's records; `remove_dir` leaves one that
            // still holds another's (or `nodes/` itself, never empty while others run).
            if let Some(folder) = file
                .parent()
                .filter(|d| d.parent().is_some_and(|p| p.ends_with("nodes")))
            {
                removed += usize::from(std::fs::remove_dir(folder).is_ok());
            }
        }
    }
    removed
}

/// Purges its namespace ([`purge_namespace`]) when dropped: a test declares it before its
/// nodes and processes, so it runs after they are gone, on success and on a failed assertion.
pub struct PurgeOnDrop(pub String);

impl Drop for PurgeOnDrop {
    fn drop(&mut self) {
        purge_namespace(&self.0);
    }
}

/// [`purge_namespace`] once the namespace's nodes in other processes are gone, waiting up to
/// `wait` for them: a SIGKILLed supervisor's children die of their parent-death signal a
/// moment after it, and purging under them would pull their segments away.
pub fn purge_namespace_when_dead(namespace: &str, wait: std::time::Duration) -> usize {
    let end = std::time::Instant::now() + wait;
    let others_alive = || {
        alive_node_pids(namespace, "")
            .into_iter()
            .any(|pid| pid != std::process::id())
    };
    while others_alive() && std::time::Instant::now() < end {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    purge_namespace(namespace)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::topics::Heartbeats;

    #[test]
    fn namespaces_are_isolated_and_files_carry_the_prefix() {
        let ns = format!("unit{}", std::process::id());
        let a = Bus::with_namespace("a", &ns, false).unwrap();
        let publisher = a.publisher::<Heartbeats>().unwrap();
        let other = Bus::with_namespace("b", &format!("{ns}x"), false).unwrap();
        let sub_other = other.subscriber::<Heartbeats>().unwrap();
        let sub_same = a.subscriber::<Heartbeats>().unwrap();
        publisher.send_copy(crate::Heartbeat::default()).unwrap();
        assert!(sub_same.receive().unwrap().is_some());
        assert!(sub_other.receive().unwrap().is_none());
        let prefix = shm_prefix(&ns);
        let files: Vec<_> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .collect();
        assert!(!files.is_empty(), "no /dev/shm file with prefix {prefix}");
        assert_eq!(alive_node_pids(&ns, "a"), vec![std::process::id()]);
        assert!(
            !remove_namespace_files(&ns),
            "must refuse while a node is alive"
        );
        drop((publisher, sub_same, sub_other, a, other));
        assert!(remove_namespace_files(&ns));
        remove_namespace_files(&format!("{ns}x"));
        let left: Vec<_> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .collect();
        assert!(left.is_empty(), "left behind: {left:?}");
    }
}
