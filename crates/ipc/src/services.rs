//! Service names, every QoS value, and the builders of reblend's iceoryx2 services.
//! A client `open`s (no daemon: no service, and it says so); the daemon and both robot
//! peers `open_or_create`, with the same QoS, so either side may come up first.

use iceoryx2::prelude::*;

use super::payloads::{EnvUpdate, Reply, Request, Telemetry};

/// How a process comes to a service, as iceoryx2 names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Open {
    /// Open an existing service (a client: without a daemon there is none).
    Existing,
    /// Open the service, or create it if nobody has yet (the daemon, the robot peers).
    OrCreate,
}

/// `open()` or `open_or_create()` on any iceoryx2 service builder, errors naming `what`.
macro_rules! open_as {
    ($builder:expr, $how:expr, $what:expr) => {
        match $how {
            Open::Existing => $builder.open().map_err(|e| format!("{}: {e:?}", $what)),
            Open::OrCreate => $builder.open_or_create().map_err(|e| format!("{}: {e:?}", $what)),
        }
    };
}

/// Service names of one daemon instance.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    /// Environment updates, clients → daemon.
    pub env: String,
    /// Commands, request-response.
    pub command: String,
    /// Stop requests only, request-response: the daemon serves it before the command
    /// service, and clients connect to it only for the one request (see [`stop_service`]).
    pub stop: String,
    /// Telemetry, daemon → monitors.
    pub telemetry: String,
    /// Event: a client published env updates (wakes the daemon's ingest thread).
    pub env_ready: String,
    /// Event: a client sent a request (wakes the daemon's command thread).
    pub command_ready: String,
    /// Event: the daemon's env thread took updates off the env service and handed them to
    /// the control loop, which applies the newest at its next tick (lwr-sim in lockstep
    /// waits for it before its next measurement).
    pub env_taken: String,
    /// Outcomes of executions, request-response: clients ask the robot (lwr-sim).
    pub robot_outcome: String,
    /// The world around the robot, lwr-sim → viewers ([`crate::WorldView`]).
    pub robot_world: String,
    /// The blackboard link (`robot.link = "iceoryx2-board"`): the newest measurement…
    pub robot_msr_board: String,
    /// …the newest command…
    pub robot_cmd_board: String,
    /// …and their wake-up events.
    pub robot_msr_board_ready: String,
    /// See `robot_msr_board_ready`.
    pub robot_cmd_board_ready: String,
}

impl ServiceNames {
    /// Names under `reblend/<instance>/`.
    pub fn new(instance: &str) -> Self {
        let p = format!("reblend/{instance}");
        Self {
            env: format!("{p}/env"),
            command: format!("{p}/command"),
            stop: format!("{p}/stop"),
            telemetry: format!("{p}/telemetry"),
            env_ready: format!("{p}/env-ready"),
            command_ready: format!("{p}/command-ready"),
            env_taken: format!("{p}/env-taken"),
            robot_outcome: format!("{p}/robot/outcome"),
            robot_world: format!("{p}/robot/world"),
            robot_msr_board: format!("{p}/robot/msr-board"),
            robot_cmd_board: format!("{p}/robot/cmd-board"),
            robot_msr_board_ready: format!("{p}/robot/msr-board-ready"),
            robot_cmd_board_ready: format!("{p}/robot/cmd-board-ready"),
        }
    }
}

/// Every QoS value of every service, in one place, used identically by every process.
pub mod qos {
    /// env: publishers (clients) at most.
    pub const ENV_MAX_PUBLISHERS: usize = 16;
    /// env: the daemon is the one subscriber (+1 spare for diagnostics).
    pub const ENV_MAX_SUBSCRIBERS: usize = 2;
    /// env: nodes that may open the service.
    pub const ENV_MAX_NODES: usize = 20;
    /// env: updates buffered per publisher for the ingest thread: 100 ms of a 10 kHz client,
    /// so a stalled ingest thread loses nothing short of a 100 ms stall (iceoryx2's safe
    /// overflow would overwrite the oldest silently).
    pub const ENV_BUFFER: usize = 1024;
    /// telemetry: monitors at most.
    pub const TELEMETRY_MAX_SUBSCRIBERS: usize = 16;
    /// telemetry: the daemon publishes.
    pub const TELEMETRY_MAX_PUBLISHERS: usize = 1;
    /// telemetry: nodes.
    pub const TELEMETRY_MAX_NODES: usize = 20;
    /// telemetry: samples a monitor may lag behind before old ones are overwritten.
    pub const TELEMETRY_BUFFER: usize = 16;
    /// robot/world: viewers at most.
    pub const WORLD_MAX_SUBSCRIBERS: usize = 8;
    /// robot/world: samples a viewer may lag behind (older ones are overwritten).
    pub const WORLD_BUFFER: usize = 4;
    /// command: clients at most.
    pub const COMMAND_MAX_CLIENTS: usize = 16;
    /// command: nodes.
    pub const COMMAND_MAX_NODES: usize = 20;
    /// command: requests a client may have outstanding.
    pub const COMMAND_MAX_ACTIVE_PER_CLIENT: usize = 4;
    /// command: responses buffered per pending request.
    pub const COMMAND_RESPONSE_BUFFER: usize = 2;
    /// stop: clients at most. Each `reblend stop` holds its connection for one request
    /// (milliseconds), so this many stops at the same instant fit, whatever holds the
    /// command service's [`COMMAND_MAX_CLIENTS`].
    pub const STOP_MAX_CLIENTS: usize = 64;
    /// stop: nodes (the clients' and the daemon's).
    pub const STOP_MAX_NODES: usize = 72;
    /// wake events (env-ready, command-ready): one notifier per client port, at most
    /// those of the env or command service (16) and a margin for ports being replaced.
    pub const WAKE_MAX_NOTIFIERS: usize = 32;
    /// wake events: the daemon listens (+1 spare, so a restarted daemon can open before its
    /// dead predecessor's port is cleaned).
    pub const WAKE_MAX_LISTENERS: usize = 2;
    /// wake events: nodes.
    pub const WAKE_MAX_NODES: usize = 40;
    /// env-taken event: the daemon notifies (+1 spare for a restarted daemon).
    pub const TAKEN_MAX_NOTIFIERS: usize = 2;
    /// env-taken event: clients that wait for it (lwr-sim in lockstep, tests).
    pub const TAKEN_MAX_LISTENERS: usize = 8;
    /// env-taken event: nodes.
    pub const TAKEN_MAX_NODES: usize = 12;
    /// robot outcome: clients at most (learners, evaluators, a diagnostic tool).
    pub const OUTCOME_MAX_CLIENTS: usize = 8;
    /// robot outcome: nodes.
    pub const OUTCOME_MAX_NODES: usize = 12;
}

/// The iceoryx2 service type every reblend process uses (inter-process, not thread-safe).
pub type Iox = iceoryx2::service::ipc::Service;
/// A node of reblend's service type.
pub type IoxNode = Node<Iox>;
/// The env service.
pub type EnvService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Iox, EnvUpdate, ()>;
/// The telemetry service.
pub type TelemetryService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Iox, Telemetry, ()>;
/// The command service.
pub type CommandService = iceoryx2::service::port_factory::request_response::PortFactory<Iox, Request, (), Reply, ()>;

/// The robot's outcome service.
pub type OutcomeService = iceoryx2::service::port_factory::request_response::PortFactory<
    Iox,
    super::outcome::OutcomeRequest,
    (),
    super::outcome::Outcome,
    (),
>;

/// Opens the robot's outcome service (one server: lwr-sim).
pub fn outcome_service(node: &Node<Iox>, names: &ServiceNames, how: Open) -> Result<OutcomeService, String> {
    let b = node
        .service_builder(&service_name(&names.robot_outcome)?)
        .request_response::<super::outcome::OutcomeRequest, super::outcome::Outcome>()
        .max_servers(1)
        .max_clients(qos::OUTCOME_MAX_CLIENTS)
        .max_nodes(qos::OUTCOME_MAX_NODES)
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .max_loaned_requests(2)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .enable_fire_and_forget_requests(false);
    open_as!(b, how, names.robot_outcome)
}

/// A wake-up event service (env-ready, command-ready).
pub type WakeService = iceoryx2::service::port_factory::event::PortFactory<Iox>;

/// Opens a wake-up event service with reblend's QoS.
pub fn wake_service(node: &Node<Iox>, name: &str, how: Open) -> Result<WakeService, String> {
    event_service(node, name, how, [qos::WAKE_MAX_NOTIFIERS, qos::WAKE_MAX_LISTENERS, qos::WAKE_MAX_NODES])
}

/// The env-taken event service (see [`ServiceNames::env_taken`]).
pub fn taken_service(node: &Node<Iox>, name: &str, how: Open) -> Result<WakeService, String> {
    event_service(node, name, how, [qos::TAKEN_MAX_NOTIFIERS, qos::TAKEN_MAX_LISTENERS, qos::TAKEN_MAX_NODES])
}

/// An event service with at most `[notifiers, listeners, nodes]`.
fn event_service(node: &Node<Iox>, name: &str, how: Open, max: [usize; 3]) -> Result<WakeService, String> {
    let b = node
        .service_builder(&service_name(name)?)
        .event()
        .max_notifiers(max[0])
        .max_listeners(max[1])
        .max_nodes(max[2]);
    open_as!(b, how, name)
}

pub(crate) fn service_name(name: &str) -> Result<ServiceName, String> {
    name.try_into().map_err(|e| format!("service name {name:?}: {e:?}"))
}

/// Opens the env service with reblend's QoS.
pub fn env_service(node: &Node<Iox>, names: &ServiceNames, how: Open) -> Result<EnvService, String> {
    let b = node
        .service_builder(&service_name(&names.env)?)
        .publish_subscribe::<EnvUpdate>()
        .max_publishers(qos::ENV_MAX_PUBLISHERS)
        .max_subscribers(qos::ENV_MAX_SUBSCRIBERS)
        .max_nodes(qos::ENV_MAX_NODES)
        .subscriber_max_buffer_size(qos::ENV_BUFFER)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .enable_safe_overflow(true);
    open_as!(b, how, names.env)
}

/// The world service (`robot/world`).
pub type WorldService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Iox, crate::WorldView, ()>;

/// Opens the world service with reblend's QoS: one publisher (lwr-sim), the newest
/// snapshot kept for a viewer that connects, old ones overwritten for a slow one.
pub fn world_service(node: &Node<Iox>, names: &ServiceNames, how: Open) -> Result<WorldService, String> {
    let b = node
        .service_builder(&service_name(&names.robot_world)?)
        .publish_subscribe::<crate::WorldView>()
        .max_publishers(1)
        .max_subscribers(qos::WORLD_MAX_SUBSCRIBERS)
        .max_nodes(qos::WORLD_MAX_SUBSCRIBERS + 2)
        .subscriber_max_buffer_size(qos::WORLD_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .enable_safe_overflow(true);
    open_as!(b, how, names.robot_world)
}

/// Opens the telemetry service with reblend's QoS.
pub fn telemetry_service(node: &Node<Iox>, names: &ServiceNames, how: Open) -> Result<TelemetryService, String> {
    let b = node
        .service_builder(&service_name(&names.telemetry)?)
        .publish_subscribe::<Telemetry>()
        .max_publishers(qos::TELEMETRY_MAX_PUBLISHERS)
        .max_subscribers(qos::TELEMETRY_MAX_SUBSCRIBERS)
        .max_nodes(qos::TELEMETRY_MAX_NODES)
        .subscriber_max_buffer_size(qos::TELEMETRY_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .enable_safe_overflow(true);
    open_as!(b, how, names.telemetry)
}

/// Opens the stop service with reblend's QoS (one server: the daemon): the same `Request` →
/// `Reply` as the command service, for `stop` only. Why a service of its own: the command
/// service has [`qos::COMMAND_MAX_CLIENTS`] connections, and one process holding them all
/// (16 idle Python `Daemon` objects) made every other client's request fail with
/// ExceedsMaxSupportedClients, `stop` included. A stop must reach the arm whatever other
/// clients do, so it has a service no long-lived client connects to; the daemon serves
/// it before every command batch. (Raising the command service's limit instead would only
/// move the number a process has to hold, and iceoryx2 cannot drop an idle connection from
/// the server's side.)
pub fn stop_service(node: &Node<Iox>, names: &ServiceNames, how: Open) -> Result<CommandService, String> {
    request_service(node, &names.stop, qos::STOP_MAX_CLIENTS, qos::STOP_MAX_NODES, how)
}

/// Opens the command service with reblend's QoS (one server: the daemon).
pub fn command_service(node: &Node<Iox>, names: &ServiceNames, how: Open) -> Result<CommandService, String> {
    request_service(node, &names.command, qos::COMMAND_MAX_CLIENTS, qos::COMMAND_MAX_NODES, how)
}

/// A `Request` → `Reply` service with one server and the command service's per-client QoS.
fn request_service(
    node: &Node<Iox>,
    name: &str,
    max_clients: usize,
    max_nodes: usize,
    how: Open,
) -> Result<CommandService, String> {
    let b = node
        .service_builder(&service_name(name)?)
        .request_response::<Request, Reply>()
        .max_servers(1)
        .max_clients(max_clients)
        .max_nodes(max_nodes)
        .max_active_requests_per_client(qos::COMMAND_MAX_ACTIVE_PER_CLIENT)
        .max_response_buffer_size(qos::COMMAND_RESPONSE_BUFFER)
        .max_loaned_requests(qos::COMMAND_MAX_ACTIVE_PER_CLIENT)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .enable_fire_and_forget_requests(false);
    open_as!(b, how, name)
}
