//! The iceoryx2 transport of one process: its node, its publisher and wake listener, and a
//! subscriber and wake notifier for each of its two peers. Waits are timed: while waiting, the
//! endpoint watches for dead or vanished peers and for termination signals, so a crashed
//! participant is reported within about half a second.

use crate::wire::{Command, Header, PROTOCOL_VERSION, Role, ServiceNames, Status, settings};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::collections::VecDeque;
use std::fmt;
use std::time::{Duration, Instant};

type Ipc = ipc::Service;
/// A received message: header and `[f64]` payload, zero-copy in shared memory.
pub type Received = Sample<Ipc, [f64], Header>;

/// What can go wrong on the wire.
#[derive(Debug, Clone, PartialEq)]
pub enum TransportError {
    /// Creating or opening an iceoryx2 resource failed.
    Setup { what: String, detail: String },
    /// A peer did not connect within the start-up timeout.
    StartupTimeout { missing: Vec<Role>, seconds: f64 },
    /// A peer's process is gone (crashed, killed or exited). `also` are the other peers
    /// found gone at the same check, `absent` those that had not connected yet (at start-up
    /// one lost peer may have left because another had died before this process saw it).
    PeerLost {
        peer: Role,
        also: Vec<Role>,
        absent: Vec<Role>,
    },
    /// A live peer did not answer within the reply timeout.
    PeerHung { peer: Role, seconds: f64 },
    /// A peer aborted the run.
    Aborted {
        by: Role,
        status: Status,
        text: String,
    },
    /// SIGINT or SIGTERM.
    Interrupted,
    /// Sending failed.
    Send { detail: String },
    /// A message broke the contract.
    Protocol { detail: String },
}

impl fmt::Display for TransportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TransportError::Setup { what, detail } => write!(f, "cannot set up {what}: {detail}"),
            TransportError::StartupTimeout { missing, seconds } => {
                let names: Vec<_> = missing.iter().map(|r| r.name()).collect();
                write!(
                    f,
                    "participant(s) {} did not connect within {seconds} s",
                    names.join(", ")
                )
            }
            TransportError::PeerLost { peer, also, absent } => {
                if also.is_empty() {
                    write!(f, "lost participant `{}`: its process is gone", peer.name())?;
                } else {
                    let others: Vec<_> = also.iter().map(|r| format!("`{}`", r.name())).collect();
                    write!(
                        f,
                        "lost participants `{}` and {}: their processes are gone",
                        peer.name(),
                        others.join(" and ")
                    )?;
                }
                for r in absent {
                    write!(f, "; `{}` had not connected yet", r.name())?;
                }
                Ok(())
            }
            TransportError::PeerHung { peer, seconds } => {
                write!(
                    f,
                    "participant `{}` did not answer within {seconds} s",
                    peer.name()
                )
            }
            TransportError::Aborted { by, status, text } => {
                write!(f, "run aborted by `{}` ({status:?}): {text}", by.name())
            }
            TransportError::Interrupted => write!(f, "interrupted by a signal"),
            TransportError::Send { detail } => write!(f, "send failed: {detail}"),
            TransportError::Protocol { detail } => write!(f, "protocol error: {detail}"),
        }
    }
}

impl std::error::Error for TransportError {}

impl TransportError {
    /// The status code to put in an Abort message caused by this error.
    pub fn status(&self) -> Status {
        match self {
            TransportError::PeerLost { .. } | TransportError::PeerHung { .. } => Status::PeerLost,
            TransportError::StartupTimeout { .. } => Status::PeerLost,
            TransportError::Aborted { status, .. } => *status,
            TransportError::Interrupted => Status::Interrupted,
            _ => Status::ProtocolError,
        }
    }
}

fn setup<E: fmt::Debug>(what: impl Into<String>) -> impl FnOnce(E) -> TransportError {
    let what = what.into();
    move |e| TransportError::Setup {
        what,
        detail: format!("{e:?}"),
    }
}

/// How long to wait for what.
#[derive(Debug, Clone, Copy)]
pub struct Timeouts {
    /// For all peers to connect.
    pub startup: Duration,
    /// For one reply of a live peer.
    pub reply: Duration,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            startup: Duration::from_secs(60),
            reply: Duration::from_secs(600),
        }
    }
}

impl From<&crate::scene::coupling::Timeouts> for Timeouts {
    fn from(t: &crate::scene::coupling::Timeouts) -> Self {
        Self {
            startup: Duration::from_secs_f64(t.startup),
            reply: Duration::from_secs_f64(t.reply),
        }
    }
}

/// Longest stay after a last message, waiting for its readers to leave.
pub const LINGER: Duration = Duration::from_secs(2);
/// Opening a run's node and services longer than this is logged (normally milliseconds).
const SLOW_OPENING: Duration = Duration::from_millis(500);
/// Interval of the liveness checks during a wait.
const POLL: Duration = Duration::from_millis(100);
/// Dead nodes are looked for every this many polls.
const CLEANUP_EVERY: u32 = 3;
/// Messages kept per peer while waiting for another one (below the borrow limit).
const STASH_LIMIT: usize = settings::SUBSCRIBER_BORROWED - 2;

struct Peer {
    role: Role,
    data: publish_subscribe::PortFactory<Ipc, [f64], Header>,
    subscriber: Subscriber<Ipc, [f64], Header>,
    _wake: event::PortFactory<Ipc>,
    notifier: Notifier<Ipc>,
    /// Set once the peer has said Finish or Abort: its departure is then expected.
    departed: bool,
    /// Set once the peer has sent Abort: it stays only until its readers are done, so
    /// [`Endpoint::linger`] does not wait for it.
    aborted: bool,
    /// Messages received while waiting for something else, kept for a later `receive`.
    stash: VecDeque<Received>,
}

impl Peer {
    /// The one place where messages are taken from a peer's subscriber: the next message
    /// that has arrived, if any. An Abort marks the peer departed and aborted and comes back
    /// as [`TransportError::Aborted`]; a Finish marks it departed.
    fn next(&mut self) -> Result<Option<Received>, TransportError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| TransportError::Protocol {
                detail: format!("receive from {}: {e:?}", self.role.name()),
            })?;
        let Some(sample) = sample else {
            return Ok(None);
        };
        let header = *sample.user_header();
        match header.command() {
            Some(Command::Abort) => {
                self.departed = true;
                self.aborted = true;
                Err(TransportError::Aborted {
                    by: self.role,
                    status: header.status(),
                    text: header.text(),
                })
            }
            Some(Command::Finish) => {
                self.departed = true;
                Ok(Some(sample))
            }
            _ => Ok(Some(sample)),
        }
    }

    /// Keeps a message that arrived before it was wanted, unless `ignore` says the role
    /// never reads it; more than [`STASH_LIMIT`] kept messages break the protocol.
    fn keep(
        &mut self,
        sample: Received,
        ignore: fn(Role, &Header) -> bool,
    ) -> Result<(), TransportError> {
        let header = *sample.user_header();
        if ignore(self.role, &header) {
            return Ok(());
        }
        if self.stash.len() >= STASH_LIMIT {
            return Err(TransportError::Protocol {
                detail: format!(
                    "more than {STASH_LIMIT} unexpected messages from {} (last: command {}, step {}, iteration {})",
                    self.role.name(),
                    header.command,
                    header.step,
                    header.iteration
                ),
            });
        }
        self.stash.push_back(sample);
        Ok(())
    }
}

/// The transport of one process.
pub struct Endpoint {
    role: Role,
    names: ServiceNames,
    timeouts: Timeouts,
    peers: Vec<Peer>,
    publisher: Publisher<Ipc, [f64], Header>,
    own_data: publish_subscribe::PortFactory<Ipc, [f64], Header>,
    listener: Listener<Ipc>,
    _own_wake: event::PortFactory<Ipc>,
    // Dropped last: ports first, then the node.
    node: Node<Ipc>,
    /// Version written into every header (only tests change it, to check refusal).
    version: u32,
    /// Messages this role never reads (dropped on arrival instead of being kept).
    ignore: fn(Role, &Header) -> bool,
}

impl fmt::Debug for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Endpoint")
            .field("role", &self.role)
            .field("run", &self.names.run_id())
            .finish()
    }
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(setup(format!("service name {name}")))
}

fn open_data(
    node: &Node<Ipc>,
    name: &str,
) -> Result<publish_subscribe::PortFactory<Ipc, [f64], Header>, TransportError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[f64]>()
        .user_header::<Header>()
        .max_publishers(settings::MAX_PUBLISHERS)
        .max_subscribers(settings::MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(settings::SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(settings::SUBSCRIBER_BORROWED)
        .history_size(0)
        .max_nodes(settings::MAX_NODES)
        .open_or_create()
        .map_err(setup(format!("service {name}")))
}

fn open_wake(node: &Node<Ipc>, name: &str) -> Result<event::PortFactory<Ipc>, TransportError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(settings::MAX_NOTIFIERS)
        .max_listeners(settings::MAX_LISTENERS)
        .max_nodes(settings::MAX_NODES)
        .open_or_create()
        .map_err(setup(format!("service {name}")))
}

/// Name given to a dead node without details (its process was killed while iceoryx2 created
/// it); such a node cannot be attributed to a run.
const UNNAMED_NODE: &str = "a node killed while it was created";

/// The dead iceoryx2 nodes of run `run_id` (`fsi-<run>-<role>`), with their names; with
/// `unnamed`, also the dead nodes without a name.
fn dead_nodes(run_id: &str, unnamed: bool) -> Vec<(String, iceoryx2::node::DeadNodeView<Ipc>)> {
    use iceoryx2::node::NodeView;
    let prefix = format!("fsi-{run_id}-");
    let of_run = |name: &str| {
        name.strip_prefix(&prefix)
            .is_some_and(|role| Role::ALL.iter().any(|r| r.name() == role))
    };
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            match view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string())
            {
                Some(name) if of_run(&name) => dead.push((name, view)),
                None if unnamed => dead.push((UNNAMED_NODE.to_string(), view)),
                _ => {}
            }
        }
        CallbackProgression::Continue
    });
    dead
}

/// Names of the dead iceoryx2 nodes of run `run_id`.
fn dead_nodes_of_run(run_id: &str) -> Vec<String> {
    dead_nodes(run_id, false)
        .into_iter()
        .map(|(name, _)| name)
        .collect()
}

/// Shared-memory segments (`/dev/shm/iox2_*`) of zero size older than this were left by a
/// process killed between creating the segment and sizing it.
const ABORTED_SEGMENT_AGE: Duration = Duration::from_millis(500);

/// Removes the empty iceoryx2 segments that a process killed inside iceoryx2's creation of
/// a port left behind. iceoryx2 0.10's cleanup of the dead node opens each of its segments
/// and, for one of size zero, waits without end for the creator to size it (measured: the
/// coupler hung in `try_cleanup_dead_nodes` after the structure was killed 0.2 s into its
/// start-up, in `dynamic_storage::posix_shared_memory::open`). A live creator sizes its
/// segment right after creating it, so an empty one older than half a second is dead in any
/// run. Called before every cleanup of dead nodes. Returns how many were removed.
pub fn remove_aborted_segments() -> usize {
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return 0;
    };
    let now = std::time::SystemTime::now();
    let mut removed = 0;
    for entry in entries.flatten() {
        if !entry.file_name().to_string_lossy().starts_with("iox2_") {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        let old = meta
            .modified()
            .ok()
            .and_then(|m| now.duration_since(m).ok())
            .is_some_and(|age| age > ABORTED_SEGMENT_AGE);
        if meta.len() == 0 && old && std::fs::remove_file(entry.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// Removes the stale resources (shared memory, node files) of the dead nodes of run
/// `run_id`, as a launcher does after its processes have exited: a process killed after its
/// peers had left has nobody to clean up after it. A dead node without a name (a process
/// killed while iceoryx2 was creating its node) cannot be told apart by run and is removed
/// too: dead is dead. Returns the names removed and those that could not be (e.g. missing
/// permissions).
///
/// Then, if no process of the run is alive, the run's services that are still there are
/// removed as well: a process killed while it closed the last handle of a service (after
/// iceoryx2 0.10 deregistered its node from the service, before it removed the service's
/// files) leaves a service that no node is registered with, so no cleanup of dead nodes
/// finds it (seen once in about 300 kills: the fluid's wake service, its static config and
/// its `….dynamic` segment). Services are named after the run (`fsi/<run>/…`), so only this
/// run's are touched.
pub fn remove_stale_nodes_of_run(run_id: &str) -> (Vec<String>, Vec<String>) {
    quiet_iceoryx();
    let (mut removed, mut failed) = (Vec::new(), Vec::new());
    remove_aborted_segments();
    for (name, view) in dead_nodes(run_id, true) {
        match view.try_remove_stale_resources() {
            Ok(()) => removed.push(name),
            Err(_) => failed.push(name),
        }
    }
    if !any_node_of_run_alive(run_id) {
        let (services, unremovable) = remove_orphaned_services_of_run(run_id);
        removed.extend(services);
        failed.extend(unremovable);
    }
    (removed, failed)
}

/// Whether a node of run `run_id` is alive (or cannot be told dead).
fn any_node_of_run_alive(run_id: &str) -> bool {
    use iceoryx2::node::NodeView;
    let prefix = format!("fsi-{run_id}-");
    let mut alive = false;
    let _ = Node::<Ipc>::list(Config::global_config(), |state| {
        let name = match &state {
            NodeState::Alive(view) => view.details().as_ref().map(|d| d.name().to_string()),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => None,
            NodeState::Dead(_) => return CallbackProgression::Continue,
        };
        // A node whose name cannot be read might be this run's: keep its services.
        alive |= name.is_none_or(|n| n.starts_with(&prefix));
        CallbackProgression::Continue
    });
    alive
}

/// Removes the services named after run `run_id` (`fsi/<run>/…`). Only to be called when
/// no process of the run is alive. Returns the services removed and those that could not be.
fn remove_orphaned_services_of_run(run_id: &str) -> (Vec<String>, Vec<String>) {
    let prefix = format!("fsi/{run_id}/");
    let mut services = Vec::new();
    let _ = <ipc::Service as iceoryx2::service::Service>::list(Config::global_config(), |s| {
        let name = s.static_details.name();
        if name.as_str().starts_with(&prefix) {
            use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as Static;
            let pattern = match s.static_details.messaging_pattern() {
                Static::PublishSubscribe(_) => MessagingPattern::PublishSubscribe,
                Static::Event(_) => MessagingPattern::Event,
                Static::RequestResponse(_) => MessagingPattern::RequestResponse,
                Static::Blackboard(_) => MessagingPattern::Blackboard,
                _ => return CallbackProgression::Continue,
            };
            services.push((name.clone(), pattern));
        }
        CallbackProgression::Continue
    });
    let (mut removed, mut failed) = (Vec::new(), Vec::new());
    if services.is_empty() {
        return (removed, failed);
    }
    let mut config = Config::global_config().clone();
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    let Ok(node) = NodeBuilder::new().config(&config).create::<Ipc>() else {
        failed.extend(services.iter().map(|(n, _)| format!("service {n}")));
        return (removed, failed);
    };
    for (name, pattern) in services {
        // SAFETY: no process of the run is alive (checked by the caller), and the service
        // names carry the run id, so no other process uses these services.
        match unsafe { node.force_remove_service(&name, pattern) } {
            Ok(_) => removed.push(format!("service {name}")),
            Err(_) => failed.push(format!("service {name}")),
        }
    }
    (removed, failed)
}

/// Silences iceoryx2's own logging below errors ("no config file loaded" and the like).
fn quiet_iceoryx() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level(LogLevel::Error));
}

impl Endpoint {
    /// Creates the node and all ports of `role` for run `run_id`, then waits until both peers
    /// have connected theirs (or the start-up timeout passes).
    pub fn connect(
        role: Role,
        run_id: &str,
        timeouts: Timeouts,
    ) -> Result<Endpoint, TransportError> {
        // The start-up timeout counts from here, not from the barrier: opening the run's
        // services can itself take seconds when a peer was killed while it created them
        // (iceoryx2 waits up to its creation timeout, 1 s, in such an open; in one
        // fault-soak trial about 3 s passed between the structure's model being built and
        // the barrier's start), and a peer that never comes must still be reported within
        // the timeout of this process's start.
        let started = Instant::now();
        quiet_iceoryx();
        let names = ServiceNames::new(run_id).map_err(|detail| TransportError::Setup {
            what: "run id".into(),
            detail,
        })?;
        // A run of this id that ended without cleaning up (a machine crash, every process
        // killed) leaves dead nodes whose ports still hold the services' slots: the id would
        // look in use. They are listed before this process's node exists (iceoryx2 may remove
        // dead nodes as soon as a node opens a service), removed once it does, and reported.
        let stale = dead_nodes_of_run(names.run_id());
        let node_name = names.node(role);
        let node = NodeBuilder::new()
            .name(&NodeName::new(&node_name).map_err(setup(format!("node name {node_name}")))?)
            .create::<Ipc>()
            .map_err(setup(format!("node {node_name}")))?;
        // Installs iceoryx2's SIGINT/SIGTERM handler now, so that a signal is seen in waits.
        let _ = node.wait(Duration::ZERO);
        if !stale.is_empty() {
            remove_aborted_segments();
            let _ = node.try_cleanup_dead_nodes();
            let left = dead_nodes_of_run(names.run_id());
            tracing::warn!(
                "run `{}`: found {} dead process(es) of an earlier run with this id, left by a \
                 crash ({}); {}",
                names.run_id(),
                stale.len(),
                stale.join(", "),
                if left.is_empty() {
                    "their stale shared memory is removed".to_string()
                } else {
                    format!("could not remove the resources of {}", left.join(", "))
                }
            );
        }

        let own_data = open_data(&node, &names.data(role))?;
        let publisher = own_data
            .publisher_builder()
            .initial_max_slice_len(settings::INITIAL_SLICE_LEN)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| {
                // Each role has one publisher per run: a second one means the run id is taken.
                let detail = format!("{e:?}");
                if detail.contains("ExceedsMaxSupportedPublishers") {
                    TransportError::Setup {
                        what: format!("the {} of run `{run_id}`", role.name()),
                        detail: format!(
                            "the run id `{run_id}` is in use: a {} of that run is alive; give \
                             another run id (scripts/run makes a fresh one unless --run-id is \
                             given) or stop that run first",
                            role.name()
                        ),
                    }
                } else {
                    setup(format!("publisher of {}", names.data(role)))(e)
                }
            })?;
        let own_wake = open_wake(&node, &names.wake(role))?;
        let listener = own_wake
            .listener_builder()
            .create()
            .map_err(setup(format!("listener of {}", names.wake(role))))?;

        let mut peers = Vec::new();
        for peer in role.peers() {
            let data = open_data(&node, &names.data(peer))?;
            let subscriber = data
                .subscriber_builder()
                .buffer_size(settings::SUBSCRIBER_BUFFER)
                .create()
                .map_err(setup(format!("subscriber of {}", names.data(peer))))?;
            let wake = open_wake(&node, &names.wake(peer))?;
            let notifier = wake
                .notifier_builder()
                .create()
                .map_err(setup(format!("notifier of {}", names.wake(peer))))?;
            peers.push(Peer {
                role: peer,
                data,
                subscriber,
                _wake: wake,
                notifier,
                departed: false,
                aborted: false,
                stash: VecDeque::new(),
            });
        }
        let mut endpoint = Endpoint {
            role,
            names,
            timeouts,
            peers,
            publisher,
            own_data,
            listener,
            _own_wake: own_wake,
            node,
            version: PROTOCOL_VERSION,
            ignore: |_, _| false,
        };
        let opening = started.elapsed();
        if opening > SLOW_OPENING {
            tracing::warn!(
                "opening the services of run `{}` took {:.2} s of the {:.1} s start-up timeout",
                endpoint.run_id(),
                opening.as_secs_f64(),
                timeouts.startup.as_secs_f64()
            );
        }
        if let Err(e) = endpoint.wait_for_peers(started) {
            // A peer that did come learns why the run does not start (instead of seeing this
            // process vanish); one that was already aborted has nothing to learn.
            if !matches!(e, TransportError::Aborted { .. }) {
                endpoint.abort(e.status(), &e.to_string());
            }
            return Err(e);
        }
        Ok(endpoint)
    }

    pub fn role(&self) -> Role {
        self.role
    }

    pub fn run_id(&self) -> &str {
        self.names.run_id()
    }

    pub fn timeouts(&self) -> Timeouts {
        self.timeouts
    }

    /// Sets which messages this role never reads: they are dropped on arrival. Every other
    /// message that arrives while waiting for something else is kept for a later `receive`.
    pub fn set_ignore(&mut self, ignore: fn(Role, &Header) -> bool) {
        self.ignore = ignore;
    }

    /// Overrides the protocol version written into headers. Only for testing refusal.
    pub fn set_protocol_version(&mut self, version: u32) {
        self.version = version;
    }

    /// Start-up barrier: both peers have a publisher on their data service and subscribe to
    /// ours. Without it a message could be published before its reader exists and be lost.
    /// The start-up timeout runs from `start`, when [`Endpoint::connect`] began.
    fn wait_for_peers(&mut self, start: Instant) -> Result<(), TransportError> {
        let mut seen = [false; 2];
        loop {
            let mut missing = Vec::new();
            for (peer, seen) in self.peers.iter().zip(seen.iter_mut()) {
                if peer.data.dynamic_config().number_of_publishers() < 1 {
                    missing.push(peer.role);
                } else {
                    *seen = true;
                }
            }
            let subscribers = self.own_data.dynamic_config().number_of_subscribers();
            if missing.is_empty() && subscribers >= 2 {
                return Ok(());
            }
            // The peers may already have met, refused the run and left: their Abort is read
            // here (anything else that arrived early is kept for later).
            self.take_early_messages()?;
            let gone: Vec<Role> = self
                .peers
                .iter()
                .zip(seen)
                .filter(|(p, seen)| *seen && missing.contains(&p.role))
                .map(|(p, _)| p.role)
                .collect();
            if let Some((&peer, also)) = gone.split_first() {
                let absent = missing
                    .iter()
                    .filter(|r| !gone.contains(r))
                    .copied()
                    .collect();
                return Err(TransportError::PeerLost {
                    peer,
                    also: also.to_vec(),
                    absent,
                });
            }
            if start.elapsed() > self.timeouts.startup {
                let missing = if missing.is_empty() {
                    self.role.peers().to_vec()
                } else {
                    missing
                };
                return Err(TransportError::StartupTimeout {
                    missing,
                    seconds: self.timeouts.startup.as_secs_f64(),
                });
            }
            self.check_signal()?;
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits (at most `max`) until the processes of `peers` have left or have aborted
    /// themselves. A message is readable only while its publisher exists, so a process that
    /// sends a last message (an Abort, or the acknowledgement of Finish) stays until its
    /// readers are done.
    pub fn linger(&mut self, peers: &[Role], max: Duration) {
        let start = Instant::now();
        let mut polls = 0u32;
        while start.elapsed() < max {
            let mut present = false;
            for peer in self.peers.iter_mut().filter(|p| peers.contains(&p.role)) {
                // Everything is read and dropped; an Abort (an error here) marks the peer.
                while let Ok(Some(_)) = peer.next() {}
                present |= !peer.aborted && peer.data.dynamic_config().number_of_publishers() > 0;
            }
            if !present {
                return;
            }
            polls += 1;
            if polls.is_multiple_of(10) {
                remove_aborted_segments();
                let _ = self.node.try_cleanup_dead_nodes();
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Reads what has already arrived: an Abort becomes an error, other messages are kept.
    /// During the start-up barrier a peer's ports may come and go (it may die while it
    /// creates them): a failed read or a full stash is left to the barrier's own checks,
    /// only an Abort ends the wait.
    fn take_early_messages(&mut self) -> Result<(), TransportError> {
        for peer in &mut self.peers {
            loop {
                match peer.next() {
                    Ok(Some(sample)) => {
                        let _ = peer.keep(sample, self.ignore);
                    }
                    Err(e @ TransportError::Aborted { .. }) => return Err(e),
                    Ok(None) | Err(_) => break,
                }
            }
        }
        Ok(())
    }

    fn check_signal(&self) -> Result<(), TransportError> {
        match self.node.wait(Duration::ZERO) {
            Ok(()) => Ok(()),
            Err(_) => Err(TransportError::Interrupted),
        }
    }

    /// A header for a message of this endpoint.
    pub fn header(&self, command: Command) -> Header {
        Header {
            protocol_version: self.version,
            sender: self.role as u32,
            command: command as u32,
            ..Header::default()
        }
    }

    /// Sends a message whose payload of `len` values is written by `fill` straight into shared
    /// memory, then wakes both peers. `fill` may fail; then nothing is sent.
    pub fn send_with<E>(
        &self,
        mut header: Header,
        len: usize,
        fill: impl FnOnce(&mut [f64], &mut Header) -> Result<(), E>,
    ) -> Result<Result<(), E>, TransportError> {
        let mut sample = self
            .publisher
            .loan_slice(len)
            .map_err(|e| TransportError::Send {
                detail: format!("loan of {len} values: {e:?}"),
            })?;
        if let Err(e) = fill(sample.payload_mut(), &mut header) {
            return Ok(Err(e));
        }
        *sample.user_header_mut() = header;
        sample.send().map_err(|e| TransportError::Send {
            detail: format!("{e:?}"),
        })?;
        // Only the peers that read the message are woken: on a machine with fewer cores than
        // processes a needless wake-up takes a core from the one that has work (the other
        // still finds the sample when it next looks, and drops it).
        match header.command() {
            Some(command) => self.wake(command.readers(self.role)),
            None => self.wake(&self.role.peers()),
        }
        Ok(Ok(()))
    }

    /// Sends a message with a copied payload.
    pub fn send(&self, header: Header, payload: &[f64]) -> Result<(), TransportError> {
        self.send_with::<()>(header, payload.len(), |buf, _| {
            buf.copy_from_slice(payload);
            Ok(())
        })?
        .expect("copy cannot fail");
        Ok(())
    }

    fn wake(&self, roles: &[Role]) {
        for peer in self.peers.iter().filter(|p| roles.contains(&p.role)) {
            // A peer that has gone cannot be woken; its loss is detected by the liveness check.
            let _ = peer.notifier.notify();
        }
    }

    /// Sends an Abort with `status` and `text` to both peers and stays until both have left
    /// or aborted themselves (at most [`LINGER`]).
    pub fn abort(&mut self, status: Status, text: &str) {
        let mut header = self.header(Command::Abort);
        header.status = status as u32;
        header.set_text(text);
        let _ = self.send(header, &[]);
        let peers = self.role.peers();
        self.linger(&peers, LINGER);
    }

    /// Marks a peer as departed after its Finish, so that its exit is not reported as a loss.
    pub fn mark_departed(&mut self, peer: Role) {
        if let Some(p) = self.peers.iter_mut().find(|p| p.role == peer) {
            p.departed = true;
        }
    }

    /// Waits for the next message that `accept(sender, header)` selects; other messages from
    /// either peer are dropped, except an Abort, which becomes [`TransportError::Aborted`].
    /// Fails when a peer that has not departed is gone, when nothing arrives within the reply
    /// timeout (reported as `expected` hanging), or on a signal.
    pub fn receive(
        &mut self,
        expected: Role,
        accept: impl Fn(Role, &Header) -> bool,
    ) -> Result<(Role, Received), TransportError> {
        self.receive_within(expected, accept, self.timeouts.reply)
    }

    /// As [`Endpoint::receive`], with an explicit timeout.
    pub fn receive_within(
        &mut self,
        expected: Role,
        accept: impl Fn(Role, &Header) -> bool,
        timeout: Duration,
    ) -> Result<(Role, Received), TransportError> {
        let start = Instant::now();
        let mut polls = 0u32;
        for peer in &mut self.peers {
            if let Some(i) = peer
                .stash
                .iter()
                .position(|s| accept(peer.role, s.user_header()))
            {
                let sample = peer.stash.remove(i).expect("index just found");
                return Ok((peer.role, sample));
            }
        }
        // A peer found gone: reported after one more pass over the subscribers, so that
        // messages it sent before leaving (e.g. a Finish) are still read.
        let mut lost: Option<TransportError> = None;
        loop {
            for peer in &mut self.peers {
                while let Some(sample) = peer.next()? {
                    if accept(peer.role, sample.user_header()) {
                        return Ok((peer.role, sample));
                    }
                    peer.keep(sample, self.ignore)?;
                }
            }
            if let Some(error) = lost {
                return Err(error);
            }
            // Nothing yet: sleep until woken or the poll interval passes.
            let _ = self.listener.timed_wait(|_| {}, POLL);
            self.check_signal()?;
            polls += 1;
            if polls.is_multiple_of(CLEANUP_EVERY) {
                lost = self.check_peers().err();
            }
            if start.elapsed() > timeout {
                return Err(TransportError::PeerHung {
                    peer: expected,
                    seconds: timeout.as_secs_f64(),
                });
            }
        }
    }

    /// Reports the peers whose processes are gone. Dead nodes are cleaned up on the way, which also
    /// removes their stale shared memory.
    pub fn check_peers(&self) -> Result<(), TransportError> {
        remove_aborted_segments();
        let _ = self.node.try_cleanup_dead_nodes();
        let gone: Vec<Role> = self
            .peers
            .iter()
            .filter(|p| !p.departed && p.data.dynamic_config().number_of_publishers() == 0)
            .map(|p| p.role)
            .collect();
        match gone.split_first() {
            Some((&peer, also)) => Err(TransportError::PeerLost {
                peer,
                also: also.to_vec(),
                absent: Vec::new(),
            }),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A loss report names every peer found gone and every one not yet connected, so that
    /// a cascade at start-up (a peer that left because another had died) still names the
    /// one that died.
    #[test]
    fn a_loss_names_every_peer_gone_and_every_one_absent() {
        let one = TransportError::PeerLost {
            peer: Role::Fluid,
            also: Vec::new(),
            absent: Vec::new(),
        };
        assert_eq!(
            one.to_string(),
            "lost participant `fluid`: its process is gone"
        );
        let cascade = TransportError::PeerLost {
            peer: Role::Fluid,
            also: Vec::new(),
            absent: vec![Role::Coupler],
        };
        assert_eq!(
            cascade.to_string(),
            "lost participant `fluid`: its process is gone; `coupler` had not connected yet"
        );
        let both = TransportError::PeerLost {
            peer: Role::Coupler,
            also: vec![Role::Fluid],
            absent: Vec::new(),
        };
        assert_eq!(
            both.to_string(),
            "lost participants `coupler` and `fluid`: their processes are gone"
        );
        assert_eq!(both.status(), Status::PeerLost);
    }
}
