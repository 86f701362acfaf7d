//! The services: `~/stop` on a thread of its own, which reaches the arm through the
//! daemon's stop socket ([`reblend_client::stop`]) whatever else the bridge does (a model
//! load waiting 25 s, every command connection held by other clients); `~/start`,
//! `~/home` and `~/reset` on another, each a `std_srvs/srv/Trigger`; and the load as the
//! node's parameter `model` (a path the daemon can read): setting it loads the model, and
//! a refusal is the parameter service's answer, with the daemon's reason.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::anyhow;
use reblend_client::{ClientError, Daemon};
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::parameters::ParameterValue;
use ros2_client::{Node, Server, ServiceMapping, ServiceTypeName};

use crate::bridge::{private, reliable_qos};
use crate::config::{Config, Mapping};
use crate::msgs::{TriggerRequest, TriggerResponse};

type Trigger = Server<TriggerRequest, TriggerResponse>;

/// What ros2-client calls to check a parameter's new value.
type Validator = Box<dyn Fn(&str, &ParameterValue) -> Result<(), String> + Send + Sync>;

/// The verbs served as Trigger services.
#[derive(Debug, Clone, Copy)]
enum Verb {
    Stop,
    Start,
    Home,
    Reset,
}

impl Verb {
    fn name(self) -> &'static str {
        match self {
            Verb::Stop => "stop",
            Verb::Start => "start",
            Verb::Home => "home",
            Verb::Reset => "reset",
        }
    }
}

fn trigger(node: &mut Node, cfg: &Config, verb: Verb) -> anyhow::Result<Trigger> {
    let mapping = match cfg.service_mapping {
        Mapping::Enhanced => ServiceMapping::Enhanced,
        Mapping::Cyclone => ServiceMapping::Cyclone,
    };
    node.create_server(
        mapping,
        &private(&cfg.node_name, verb.name())?,
        &ServiceTypeName::new("std_srvs", "Trigger"),
        reliable_qos(),
        reliable_qos(),
    )
    .map_err(|e| anyhow!("service ~/{}: {e:?}", verb.name()))
}

/// Creates the four services and starts their two threads; they end when `stop` is set.
pub fn spawn(node: &mut Node, cfg: &Config, stop: &Arc<AtomicBool>) -> anyhow::Result<Vec<JoinHandle<()>>> {
    let stop_server = trigger(node, cfg, Verb::Stop)?;
    let others = vec![
        (trigger(node, cfg, Verb::Start)?, Verb::Start),
        (trigger(node, cfg, Verb::Home)?, Verb::Home),
        (trigger(node, cfg, Verb::Reset)?, Verb::Reset),
    ];
    let (instance, flag) = (cfg.instance.clone(), stop.clone());
    let stopper = std::thread::Builder::new()
        .name("ros2-stop".into())
        .spawn(move || serve(vec![(stop_server, Verb::Stop)], &instance, &flag))?;
    let (instance, flag) = (cfg.instance.clone(), stop.clone());
    let commands =
        std::thread::Builder::new().name("ros2-commands".into()).spawn(move || serve(others, &instance, &flag))?;
    Ok(vec![stopper, commands])
}

/// Answers every request on `servers` until `stop` is set.
fn serve(mut servers: Vec<(Trigger, Verb)>, instance: &str, stop: &AtomicBool) {
    let Ok(mut poll) = Poll::new() else {
        eprintln!("reblend-ros2: no poll for the services: they are not served");
        return;
    };
    for (i, (s, _)) in servers.iter_mut().enumerate() {
        if let Err(e) = poll.registry().register(s, Token(i), Interest::READABLE) {
            eprintln!("reblend-ros2: registering a service: {e}");
        }
    }
    let mut events = Events::with_capacity(8);
    // One connection, made again after a failure (a daemon that restarted).
    let mut daemon: Option<Daemon> = None;
    while !stop.load(Ordering::SeqCst) {
        if poll.poll(&mut events, Some(Duration::from_millis(100))).is_err() {
            continue;
        }
        // Edge-triggered: every server is drained at each wake-up.
        for (server, verb) in &servers {
            while let Ok(Some((id, _req))) = server.receive_request() {
                let resp = match call(*verb, instance, &mut daemon) {
                    Ok(message) => TriggerResponse { success: true, message },
                    Err(e) => TriggerResponse { success: false, message: e.to_string() },
                };
                eprintln!("reblend-ros2: ~/{}: {}", verb.name(), resp.message);
                if let Err(e) = server.send_response(id, resp) {
                    eprintln!("reblend-ros2: answering ~/{}: {e:?}", verb.name());
                }
            }
        }
    }
}

fn call(verb: Verb, instance: &str, daemon: &mut Option<Daemon>) -> Result<String, ClientError> {
    if let Verb::Stop = verb {
        return reblend_client::stop(instance);
    }
    let d = match daemon.take() {
        Some(d) => d,
        None => Daemon::connect(instance)?,
    };
    let r = match verb {
        Verb::Start => d.start(),
        Verb::Home => d.home(),
        Verb::Reset => d.reset(),
        Verb::Stop => unreachable!("answered above"),
    };
    // A connection that did not answer is made anew next time.
    if !matches!(r, Err(ClientError::NotAnswering { .. } | ClientError::NotRunning { .. } | ClientError::Ipc(_))) {
        *daemon = Some(d);
    }
    r
}

/// The validator of the node's parameters: `model` set to a path loads that model (the
/// answer waits for the load, up to the client's load timeout); the empty path is the
/// start value, accepted without a load. Other parameters are left to ros2-client.
pub fn parameter_validator(instance: String) -> Validator {
    Box::new(move |name, value| {
        if name != "model" {
            return Ok(());
        }
        match value {
            ParameterValue::String(p) if p.is_empty() => Ok(()),
            ParameterValue::String(p) => {
                let d = Daemon::connect(&instance).map_err(|e| e.to_string())?;
                let msg = d.load(p).map_err(|e| e.to_string())?;
                eprintln!("reblend-ros2: model {p}: {msg}");
                Ok(())
            }
            other => Err(format!("model: a path (a string) is needed, not {other:?}")),
        }
    })
}
