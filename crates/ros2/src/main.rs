//! `reblend-ros2` (`reblend ros2`): a ROS 2 node that bridges one reblendd instance to DDS,
//! with a pure-Rust stack (ros2-client on RustDDS; no ROS install). It is a client of the
//! daemon like any other, over iceoryx2, so it runs on the daemon's host; ROS 2 nodes
//! anywhere on the network reach it by DDS discovery.
//!
//! | ROS 2 name | type | QoS | what |
//! |---|---|---|---|
//! | `/joint_states` | `sensor_msgs/msg/JointState` | sensor data | the measured joints, at `joint_state_rate_hz` |
//! | `~/setpoint` | `sensor_msgs/msg/JointState` | sensor data | the commanded joints and their velocity |
//! | `/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | reliable | state, last fault, counters |
//! | `~/weights` | `std_msgs/msg/Float64MultiArray` | reliable | the strongest entries: index, weight, target |
//! | `~/env_state` | `std_msgs/msg/Float64MultiArray` | reliable | the environment state q in force |
//! | `~/env` | `std_msgs/msg/Float64MultiArray` (subscribed) | reliable | a new q |
//! | `~/env_point` | `geometry_msgs/msg/PointStamped` (subscribed) | reliable | a new q from a point (`[point]`) |
//! | `~/env_rejected` | `std_msgs/msg/String` | reliable | each rejected update, with the reason |
//! | `~/start`, `~/stop`, `~/home`, `~/reset` | `std_srvs/srv/Trigger` | reliable | the commands |
//! | parameter `model` | string | | set to a path: the daemon loads that model |

mod bridge;
mod config;
mod msgs;
mod services;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::anyhow;
use clap::Parser;
use ros2_client::parameters::ParameterValue;
use ros2_client::{Context, ContextOptions, NodeName, NodeOptions};

use crate::config::{Config, Overrides};

/// A ROS 2 bridge to reblendd: /joint_states, /diagnostics, ~/env, Trigger services.
#[derive(Parser)]
#[command(name = "reblend-ros2", version)]
struct Args {
    /// The reblendd instance [default: default]
    #[arg(long)]
    instance: Option<String>,
    /// The DDS domain (ROS_DOMAIN_ID) [default: 0]
    #[arg(long)]
    domain_id: Option<u16>,
    /// The ROS 2 node's name [default: reblend]
    #[arg(long)]
    node_name: Option<String>,
    /// /joint_states per second, 1 to 1000 [default: 100]
    #[arg(long)]
    rate: Option<f64>,
    /// The services' wire mapping: enhanced (Fast DDS, ROS 2's default) or cyclone
    #[arg(long)]
    service_mapping: Option<String>,
    /// A TOML configuration (config/reblend-ros2.toml documents every key); flags win
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the validated configuration and exit
    #[arg(long)]
    check_config: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let over = Overrides {
        instance: args.instance,
        domain_id: args.domain_id,
        node_name: args.node_name,
        joint_state_rate_hz: args.rate,
        service_mapping: args.service_mapping,
    };
    let cfg = match Config::load(args.config.as_deref(), over) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("reblend-ros2: configuration: {e}");
            return ExitCode::from(2);
        }
    };
    if args.check_config {
        println!("{cfg:#?}");
        return ExitCode::SUCCESS;
    }
    match run(cfg) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("reblend-ros2: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cfg: Config) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))?;
    // Fails early, before any DDS traffic, when there is no daemon.
    reblend_client::Daemon::connect(&cfg.instance)?;
    let context = Context::with_options(ContextOptions::new().domain_id(cfg.domain_id))
        .map_err(|e| anyhow!("DDS participant on domain {}: {e:?}", cfg.domain_id))?;
    let options = NodeOptions::new()
        .declare_parameter("model", ParameterValue::String(String::new()))
        .parameter_validator(services::parameter_validator(cfg.instance.clone()));
    let mut node = context
        .new_node(NodeName::new("/", &cfg.node_name).map_err(|e| anyhow!("node name: {e:?}"))?, options)
        .map_err(|e| anyhow!("ROS 2 node: {e:?}"))?;
    // The spinner serves the parameter services and the ROS graph's bookkeeping.
    let spinner = node.spinner().map_err(|e| anyhow!("node spinner: {e:?}"))?;
    std::thread::Builder::new().name("ros2-spinner".into()).spawn(move || {
        if let Err(e) = futures::executor::block_on(spinner.spin()) {
            eprintln!("reblend-ros2: the node's spinner ended: {e:?}");
        }
    })?;
    let threads = services::spawn(&mut node, &cfg, &stop)?;
    let r = bridge::run(cfg, &mut node, stop.clone());
    stop.store(true, Ordering::SeqCst);
    for t in threads {
        let _ = t.join();
    }
    r
}
