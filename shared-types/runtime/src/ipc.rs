//! The one place that builds the iceoryx2 config and opens a robot's streams.
//!
//! Every stream is a publish-subscribe service (the data) plus an event service of the same
//! name and a [`SendCount`] beside it (the wake-ups): a sender publishes, adds one to the
//! count (waking receivers asleep on it) and notifies the event service. A receiver's process
//! polls the counts (one load from shared memory each, instead of asking iceoryx2's
//! subscriber), blocks in one futex wait on them or in a WaitSet on the listeners (see
//! [`phototaxis_types::config::WaitMode`] and [`phototaxis_types::config::Wake`]), and drains the subscriber when
//! there is something. Sizes of every stream are set here, once, so that all processes open
//! each service with the same settings.
//!
//! A stock iceoryx2 client (one that publishes and notifies, as iceoryx2's own examples do)
//! does not know the send counts. The set's publishers are named [`COUNTED_PORT`]; while a
//! stream has a publisher of any other name, its receivers also ask the subscriber whether
//! samples wait, and a futex-woken loop waits on the listeners instead (see
//! [`Wakeable::uncounted`]).
//!
//! Hot path (per step): [`Outbox::send`] and [`Inbox::drain`] allocate nothing.
//!
//! The module is longer than most on purpose: every stream's sizes, ports and owner checks
//! stay in this one place, so that no process opens a service with other settings.

use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::path::Path as StdPath;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};

use crate::send_count::SendCount;
use phototaxis_types::config::MAX_IN_FLIGHT;
use phototaxis_types::names::{self, Role, Stream};
use phototaxis_types::payloads::Message;

/// An iceoryx2 operation failed; the message says which and on what.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {detail}")]
pub struct IpcError {
    pub what: String,
    pub detail: String,
}

pub(crate) fn ipc_error(what: impl Into<String>, detail: impl core::fmt::Debug) -> IpcError {
    let mut detail = format!("{detail:?}");
    if detail.contains("InsufficientPermissions") {
        detail.push_str(
            " (permission denied: the robot's iceoryx2 files belong to another user; a robot \
             is only reached by the user who runs it)",
        );
    }
    IpcError {
        what: what.into(),
        detail,
    }
}

/// How a stream's services are sized.
#[derive(Debug, Clone, Copy)]
pub struct StreamSettings {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub buffer_size: usize,
    pub history_size: usize,
}

/// Sizes of every stream. Lockstep keeps one sample per run in flight on a stream of the
/// loop, and now and then one more (a frame sent again, the actuator's stop besides its
/// answer): buffers of twice [`MAX_IN_FLIGHT`] leave room for as many again; real-time keeps
/// the newest. Learner-side streams allow several publishers because a learner hand-over
/// has two learners alive at once.
pub fn stream_settings(stream: Stream) -> StreamSettings {
    const LOOP: usize = 2 * MAX_IN_FLIGHT as usize;
    let (max_publishers, buffer_size, history_size) = match stream {
        Stream::Frame | Stream::Sample | Stream::Motor | Stream::Episode => (4, LOOP, 0),
        Stream::Action | Stream::LearnerState => (8, LOOP, 0),
        Stream::Safety | Stream::Status => (4, 8, 1),
        Stream::Handover | Stream::AdminRequest | Stream::AdminReply => (8, 16, 0),
        Stream::Summary => (4, 256, 0),
        Stream::Control => (4, 16, 1),
        Stream::Lifecycle => (32, 64, 0),
        // Every learner of a fleet on the host and its gateways publish; a burst is one
        // round of every lane of every robot. A history of many rounds: a learner whose
        // set starts late still gets the rounds its peers sent before it subscribed (and a
        // joining one each peer's newest weights).
        Stream::FleetLearning => (32, 512, 256),
    };
    StreamSettings {
        max_publishers,
        max_subscribers: if stream == Stream::FleetLearning {
            32
        } else {
            16
        },
        buffer_size,
        history_size,
    }
}

/// How many samples a recorder's inbox holds.
pub const RECORDING_BUFFER: usize = 1024;

const MAX_NODES: usize = 64;

/// The port name of every publisher that keeps its stream's send count.
pub const COUNTED_PORT: &str = "phototaxis.counted";
const MAX_EVENT_PORTS: usize = 32;
const EVENT_ID_MAX: usize = 1;

/// The iceoryx2 config of a robot: defaults (not the machine's global config file, so every
/// run behaves alike) with the robot's file prefix.
pub fn iceoryx_config(prefix: &str) -> Result<Config, IpcError> {
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes())
        .map_err(|e| ipc_error(format!("invalid iceoryx2 prefix {prefix:?}"), e))?;
    Ok(config)
}

/// iceoryx2 creates its node counter (`/dev/shm/<prefix>node.<version>.global_mgmt`) for
/// every user to write; a robot's prefix is its owner's alone, so its counter is made so too.
fn restrict_node_counter(prefix: &str) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    let me = rustix::process::geteuid().as_raw();
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(prefix) && name.ends_with(".global_mgmt")) {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        if meta.uid() == me && meta.mode() & 0o077 != 0 {
            let _ = std::fs::set_permissions(entry.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}

/// Refuses `prefix` when the iceoryx2 root or a file of the prefix belongs to another user
/// (see [`crate::owner`]).
pub fn check_owners(robot: &str, prefix: &str) -> Result<(), IpcError> {
    let refused = crate::owner::check_iceoryx_root()
        .err()
        .or_else(|| crate::owner::foreign_file_of_prefix(prefix));
    match refused {
        Some(foreign) => Err(IpcError {
            what: format!("robot {robot:?}"),
            detail: foreign.to_string(),
        }),
        None => Ok(()),
    }
}

/// One process's connection to its robot's services.
#[derive(Debug)]
pub struct RobotIpc {
    robot: String,
    prefix: String,
    /// Taken only when a tool's node is dropped (see [`Drop`]).
    node: Option<Node<ipc::Service>>,
    /// A tool's node: the last node of the prefix to go removes the robot's files.
    tool: bool,
}

impl RobotIpc {
    /// Creates this process's node (which also cleans up nodes of dead processes).
    pub fn open(robot: &str, prefix: &str, role: Role) -> Result<Self, IpcError> {
        Self::with_node_name(robot, prefix, &names::node_name(robot, role), false)
    }

    /// A second node of `role`'s process, for a thread of its own that sends (iceoryx2 ports
    /// stay in the thread that made them). It is not taken for a process of the set.
    pub fn open_helper(
        robot: &str,
        prefix: &str,
        role: Role,
        what: &str,
    ) -> Result<Self, IpcError> {
        let node_name = format!("{}-{what}", names::node_name(robot, role));
        Self::with_node_name(robot, prefix, &node_name, false)
    }

    /// A node for a command-line tool looking at `robot` (not counted as part of the set).
    ///
    /// A set that ends while a tool looks at it leaves its files to the tool (its launcher
    /// removes them only when no process uses the prefix any more), and a tool that opens a
    /// stream after the set removed them creates them anew: so a tool's node, when it goes,
    /// removes whatever the prefix still holds if it was the last node there.
    ///
    /// Under a prefix with a file of another user's, or an iceoryx2 root another user
    /// controls, it is refused: the tool would show that user's data as the robot's, or
    /// send commands where that user reads them.
    ///
    /// SIGINT and SIGTERM are caught from here on (the loops of the tools ask for them): a
    /// tool ended by the default action while making a port could leave a connection's
    /// shared memory created but still empty, and iceoryx2 (0.10) waits without a bound for
    /// such a file to be initialized when a later process cleans up after the dead.
    pub fn open_tool(robot: &str, prefix: &str, tool: &str) -> Result<Self, IpcError> {
        crate::wait::catch_end_signals();
        check_owners(robot, prefix)?;
        let node_name = format!("phototaxis-tool/{robot}/{tool}-{}", std::process::id());
        Self::with_node_name(robot, prefix, &node_name, true)
    }

    fn with_node_name(
        robot: &str,
        prefix: &str,
        node_name: &str,
        tool: bool,
    ) -> Result<Self, IpcError> {
        let config = iceoryx_config(prefix)?;
        let name = NodeName::new(node_name)
            .map_err(|e| ipc_error(format!("invalid node name {node_name:?}"), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .create::<ipc::Service>()
            .map_err(|e| ipc_error(format!("cannot create node {node_name:?}"), e))?;
        restrict_node_counter(prefix);
        Ok(Self {
            robot: robot.to_owned(),
            prefix: prefix.to_owned(),
            node: Some(node),
            tool,
        })
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        self.node.as_ref().expect("present until dropped")
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    fn service_name(&self, stream: Stream) -> Result<ServiceName, IpcError> {
        let name = names::service_name(&self.robot, stream);
        ServiceName::new(&name).map_err(|e| ipc_error(format!("invalid service name {name:?}"), e))
    }

    fn pubsub<T: Message>(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        IpcError,
    > {
        let s = stream_settings(T::STREAM);
        self.node()
            .service_builder(&self.service_name(T::STREAM)?)
            .publish_subscribe::<T>()
            .max_publishers(s.max_publishers)
            .max_subscribers(s.max_subscribers)
            // The set's own subscribers keep `buffer_size`; a recorder may hold more.
            .subscriber_max_buffer_size(s.buffer_size.max(RECORDING_BUFFER))
            .history_size(s.history_size)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| {
                ipc_error(
                    format!(
                        "cannot open stream {:?}",
                        names::service_name(&self.robot, T::STREAM)
                    ),
                    e,
                )
            })
    }

    fn event(
        &self,
        stream: Stream,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
        self.node()
            .service_builder(&self.service_name(stream)?)
            .event()
            // One event id is used (the default, 0); a listener drains a counter per id.
            .event_id_max_value(EVENT_ID_MAX)
            .max_notifiers(MAX_EVENT_PORTS)
            .max_listeners(MAX_EVENT_PORTS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| {
                ipc_error(
                    format!(
                        "cannot open event {:?}",
                        names::service_name(&self.robot, stream)
                    ),
                    e,
                )
            })
    }

    /// The sending end of the stream of `T`.
    pub fn outbox<T: Message>(&self) -> Result<Outbox<T>, IpcError> {
        let what = || format!("{} publisher", T::STREAM.as_str());
        let counted = PortName::new(COUNTED_PORT).map_err(|e| ipc_error(what(), e))?;
        let publisher = self
            .pubsub::<T>()?
            .publisher_builder()
            .name(&counted)
            .create()
            .map_err(|e| ipc_error(what(), e))?;
        let notifier = self
            .event(T::STREAM)?
            .notifier_builder()
            .create()
            .map_err(|e| ipc_error(what(), e))?;
        Ok(Outbox {
            publisher,
            notifier,
            sent: self.send_count(T::STREAM)?,
        })
    }

    pub(crate) fn subscriber<T: Message>(
        &self,
    ) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
        self.subscriber_with_buffer(stream_settings(T::STREAM).buffer_size)
    }

    pub(crate) fn subscriber_with_buffer<T: Message>(
        &self,
        buffer: usize,
    ) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
        self.pubsub::<T>()?
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| ipc_error(format!("{} subscriber", T::STREAM.as_str()), e))
    }

    /// The receiving end of the stream of `T`.
    pub fn inbox<T: Message>(&self) -> Result<Inbox<T>, IpcError> {
        self.inbox_with_buffer(stream_settings(T::STREAM).buffer_size)
    }

    /// An inbox that holds [`RECORDING_BUFFER`] samples, for a recorder that must not lose
    /// any while it writes (a lockstep set runs tens of thousands of steps a second).
    pub fn recording_inbox<T: Message>(&self) -> Result<Inbox<T>, IpcError> {
        self.inbox_with_buffer(RECORDING_BUFFER)
    }

    fn inbox_with_buffer<T: Message>(&self, buffer: usize) -> Result<Inbox<T>, IpcError> {
        let what = || format!("{} subscriber", T::STREAM.as_str());
        let stream = self.pubsub::<T>()?;
        let subscriber = stream
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| ipc_error(what(), e))?;
        let listener = self
            .event(T::STREAM)?
            .listener_builder()
            .create()
            .map_err(|e| ipc_error(what(), e))?;
        let sent = self.send_count(T::STREAM)?;
        // Samples sent before this inbox existed (its history) count as not yet seen. The
        // count is read first: a sample sent after it changes it.
        let count = sent.read();
        let waiting = subscriber.has_samples().unwrap_or(true);
        let seen = AtomicU32::new(if waiting {
            count.wrapping_sub(1)
        } else {
            count
        });
        Ok(Inbox {
            subscriber,
            listener,
            sent,
            seen,
            publishers: Publishers::of(stream),
        })
    }

    fn send_count(&self, stream: Stream) -> Result<SendCount, IpcError> {
        SendCount::open(&names::send_count_name(&self.prefix, &self.robot, stream))
    }

    /// Has a tool's node go without removing what dead processes left: for a tool that must
    /// end at once (a recorder whose launcher died: every child of a dead launcher is gone
    /// within a second). The next run of the robot, or the next tool to go, removes it.
    pub fn leave_the_cleanup(&mut self) {
        self.tool = false;
    }
}

impl Drop for RobotIpc {
    fn drop(&mut self) {
        drop(self.node.take());
        if self.tool {
            clean_up_after_dead(&self.prefix);
        }
    }
}

/// Publishes samples of one stream and wakes its receivers.
#[derive(Debug)]
pub struct Outbox<T: Message> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    sent: SendCount,
}

impl<T: Message> Outbox<T> {
    /// Hands the stream's newest samples (its history) to receivers that came since the
    /// last send, without sending: on a stream sent only when something changes, a new tap
    /// would otherwise wait for the next change.
    pub fn connect_new_receivers(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.publisher.update_connections();
    }

    pub fn send(&self, value: T) -> Result<(), IpcError> {
        self.publisher
            .send_copy(value)
            .map_err(|e| ipc_error(format!("send on {}", T::STREAM.as_str()), e))?;
        // Counted after the sample is out, so a receiver that sees the count finds it.
        self.sent.add_one();
        self.notifier
            .notify()
            .map_err(|e| ipc_error(format!("notify on {}", T::STREAM.as_str()), e))?;
        Ok(())
    }
}

/// Receives samples of one stream; its listener is what a WaitSet waits on.
#[derive(Debug)]
pub struct Inbox<T: Message> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    sent: SendCount,
    /// The stream's send count when this inbox last began to drain.
    seen: AtomicU32,
    publishers: Publishers<T>,
}

/// Whether a stream has a publisher that does not keep its send count, looked at anew only
/// when the number of its publishers changes.
#[derive(Debug)]
struct Publishers<T: Message> {
    stream: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    /// The number of publishers when last looked at (`usize::MAX`: never).
    count: AtomicUsize,
    uncounted: AtomicBool,
    /// Polls since the number was last read.
    polls: AtomicU32,
}

/// A polling receiver reads the number of publishers on every this many looks: reading it
/// costs about 8 ns, a look at the send count 2 ns. A stock publisher that joins is noticed
/// within as many looks (microseconds while polling); a receiver about to block reads it
/// every time.
const PUBLISHERS_EVERY_POLLS: u32 = 64;

impl<T: Message> Publishers<T> {
    fn of(
        stream: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            ipc::Service,
            T,
            (),
        >,
    ) -> Self {
        Self {
            stream,
            count: AtomicUsize::new(usize::MAX),
            uncounted: AtomicBool::new(false),
            polls: AtomicU32::new(0),
        }
    }

    /// [`Publishers::any_uncounted`] on every [`PUBLISHERS_EVERY_POLLS`]th call, else as
    /// it was last (one receiving thread: no read-modify-write needed).
    fn any_uncounted_when_polled(&self) -> bool {
        let polls = self.polls.load(Ordering::Relaxed);
        if polls + 1 >= PUBLISHERS_EVERY_POLLS {
            self.polls.store(0, Ordering::Relaxed);
            return self.any_uncounted();
        }
        self.polls.store(polls + 1, Ordering::Relaxed);
        self.uncounted.load(Ordering::Relaxed)
    }

    fn any_uncounted(&self) -> bool {
        let config = self.stream.dynamic_config();
        let count = config.number_of_publishers();
        if count != self.count.load(Ordering::Relaxed) {
            let mut uncounted = false;
            config.list_publishers(|publisher| {
                uncounted |= publisher.publisher_name.as_str() != COUNTED_PORT;
                CallbackProgression::Continue
            });
            self.uncounted.store(uncounted, Ordering::Relaxed);
            self.count.store(count, Ordering::Relaxed);
        }
        self.uncounted.load(Ordering::Relaxed)
    }
}

/// What a wait loop watches: a listener or a send count to block on, and the send count to
/// poll.
///
/// A listener's wake-ups are consumed only by a loop about to block on it or just woken
/// ([`Wakeable::consume_wakeups`]). While a receiver polls (or sleeps on futexes), its
/// listener stays notified, and iceoryx2 then skips the notifier's system call: senders wake
/// only a receiver that may be blocked.
pub trait Wakeable {
    fn listener(&self) -> &Listener<ipc::Service>;
    /// True when a sample waits (or the check failed: the next drain reports why).
    fn has_pending(&self) -> bool;
    /// True while the stream has a publisher that does not keep the send count (a stock
    /// iceoryx2 client): a futex wait would not see its samples, its listener does.
    fn uncounted(&self) -> bool;
    /// Consumes the listener's wake-ups (a system call when it holds any).
    fn consume_wakeups(&self) -> Result<(), IpcError>;
    /// The stream's send count and the value this inbox read before its last drain: a
    /// futex wait sleeps until they differ.
    fn send_count(&self) -> (&SendCount, u32);
    /// False while a sample here alone should not wake the loop ([`Lazy`]).
    fn wanted(&self) -> bool {
        true
    }
    /// True when [`Wakeable::wanted`] can be false: the loop keeps a wait without it.
    fn is_lazy(&self) -> bool {
        false
    }
}

/// An inbox that wakes its loop only while it is wanted, for a stream whose samples usually
/// come before the one the loop really waits for: they are taken when that one wakes it.
/// While unwanted its wake-ups are left unconsumed, so its senders skip the notifier's
/// system call as well.
#[derive(Debug)]
pub struct Lazy<T: Message> {
    inbox: Inbox<T>,
    wanted: std::cell::Cell<bool>,
}

impl<T: Message> Lazy<T> {
    /// Wanted until [`Lazy::set_wanted`] says otherwise.
    pub fn new(inbox: Inbox<T>) -> Self {
        Self {
            inbox,
            wanted: std::cell::Cell::new(true),
        }
    }

    pub fn set_wanted(&self, wanted: bool) {
        self.wanted.set(wanted);
    }
}

impl<T: Message> std::ops::Deref for Lazy<T> {
    type Target = Inbox<T>;
    fn deref(&self) -> &Inbox<T> {
        &self.inbox
    }
}

impl<T: Message> Wakeable for Lazy<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        self.inbox.listener()
    }
    fn has_pending(&self) -> bool {
        self.inbox.has_pending()
    }
    fn uncounted(&self) -> bool {
        self.inbox.uncounted()
    }
    fn consume_wakeups(&self) -> Result<(), IpcError> {
        self.inbox.consume_wakeups()
    }
    fn send_count(&self) -> (&SendCount, u32) {
        self.inbox.send_count()
    }
    fn wanted(&self) -> bool {
        self.wanted.get()
    }
    fn is_lazy(&self) -> bool {
        true
    }
}

impl<T: Message> Wakeable for Inbox<T> {
    fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    fn has_pending(&self) -> bool {
        self.sent.read() != self.seen.load(Ordering::Relaxed)
            || (self.publishers.any_uncounted_when_polled()
                && self.subscriber.has_samples().unwrap_or(true))
    }

    fn uncounted(&self) -> bool {
        self.publishers.any_uncounted()
    }

    fn consume_wakeups(&self) -> Result<(), IpcError> {
        self.listener
            .try_wait(|_| {})
            .map(|_| ())
            .map_err(|e| ipc_error(format!("wake-up on {}", T::STREAM.as_str()), e))
    }

    fn send_count(&self) -> (&SendCount, u32) {
        (&self.sent, self.seen.load(Ordering::Relaxed))
    }
}

impl Inbox<phototaxis_types::payloads::ControlCommand> {
    /// Drains the launcher's commands; true when one of them was `Stop`.
    pub fn stop_requested(&self) -> Result<bool, IpcError> {
        use phototaxis_types::payloads::ControlKind;
        let mut stop = false;
        self.drain(|c| stop |= ControlKind::from_u32(c.kind) == Some(ControlKind::Stop))?;
        Ok(stop)
    }
}

impl<T: Message> Inbox<T> {
    /// Hands every received sample, oldest first, to `on_sample`; returns how many there were.
    pub fn drain(&self, mut on_sample: impl FnMut(&T)) -> Result<usize, IpcError> {
        // Read before receiving: a sample sent meanwhile changes the count again.
        self.seen.store(self.sent.read(), Ordering::Relaxed);
        let mut count = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| ipc_error(format!("receive on {}", T::STREAM.as_str()), e))?
        {
            count += 1;
            on_sample(&sample);
        }
        Ok(count)
    }
}

/// Removes every file of `prefix` that iceoryx2 left in `/dev/shm` or its root folder:
/// the last step of a shutdown, after every process of the robot has ended. Returns the
/// paths removed.
pub fn remove_leftover_files(prefix: &str) -> Vec<std::path::PathBuf> {
    leftover_files(prefix)
        .into_iter()
        .filter(|path| std::fs::remove_file(path).is_ok())
        .collect()
}

/// Files of `prefix` that are still present (for tests and for `status`).
pub fn leftover_files(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    let root = Config::default().global.root_path().to_string();
    for dir in ["/dev/shm".to_string(), root] {
        collect_matching(StdPath::new(&dir), prefix, &mut found);
    }
    found
}

fn collect_matching(dir: &StdPath, prefix: &str, found: &mut Vec<std::path::PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if is_dir {
            collect_matching(&path, prefix, found);
        } else if entry.file_name().to_string_lossy().starts_with(prefix) {
            found.push(path);
        }
    }
}

/// One iceoryx2 node of a robot, as `Node::list` sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotNode {
    pub name: String,
    /// The set's role, when the node is one of the set's processes.
    pub role: Option<Role>,
    pub pid: u32,
    pub alive: bool,
}

/// Every node of `robot` under `prefix`, alive or dead.
pub fn robot_nodes(robot: &str, prefix: &str) -> Result<Vec<RobotNode>, IpcError> {
    use iceoryx2::node::NodeView;
    let config = iceoryx_config(prefix)?;
    let wanted = format!("phototaxis/{robot}/");
    let mut nodes = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        let (view_details, alive) = match &state {
            NodeState::Alive(view) => (view.details().clone(), true),
            NodeState::Dead(view) => (view.details().clone(), false),
            _ => (None, false),
        };
        if let Some(details) = view_details {
            let name = details.name().as_str().to_string();
            if let Some(role) = name.strip_prefix(&wanted) {
                nodes.push(RobotNode {
                    role: role.parse().ok(),
                    name,
                    pid: details.process_id().value() as u32,
                    alive,
                });
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ipc_error("cannot list iceoryx2 nodes", e))?;
    Ok(nodes)
}

/// The name and pid of each of the robot's nodes that is alive.
pub fn alive_nodes(robot: &str, prefix: &str) -> Result<Vec<(String, u32)>, IpcError> {
    Ok(robot_nodes(robot, prefix)?
        .into_iter()
        .filter(|n| n.alive)
        .map(|n| (n.name, n.pid))
        .collect())
}

/// Names of the alive nodes under `prefix`, whatever they are (set processes or tools).
pub fn alive_node_names(prefix: &str) -> Result<Vec<String>, IpcError> {
    use iceoryx2::node::NodeView;
    let config = iceoryx_config(prefix)?;
    let mut names = Vec::new();
    Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(view) = &state {
            names.push(
                view.details()
                    .as_ref()
                    .map_or(String::new(), |d| d.name().as_str().to_string()),
            );
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ipc_error("cannot list iceoryx2 nodes", e))?;
    Ok(names)
}

/// Removes what dead processes of `prefix` left: their nodes through iceoryx2 and then any
/// file of the prefix — the latter only when no process at all uses the prefix any more, so
/// a tool looking at the robot is never pulled from under its feet. Returns the files removed.
pub fn clean_up_after_dead(prefix: &str) -> Vec<std::path::PathBuf> {
    if let Ok(config) = iceoryx_config(prefix) {
        let _ = Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Dead(view) = state {
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        });
    }
    match alive_node_names(prefix) {
        Ok(alive) if alive.is_empty() => remove_leftover_files(prefix),
        _ => Vec::new(),
    }
}
