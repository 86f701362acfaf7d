//! The bridge's main thread: reblendd's telemetry out as ROS 2 topics, and the environment
//! state in from ROS 2 to the daemon. One loop, woken by DDS (an env sample) or by its
//! next publication's deadline; the services run on threads of their own
//! ([`crate::services`]), so nothing here waits on a command.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow};
use reblend_client::{Daemon, EnvPublisher, TelemetryStream};
use reblend_ipc::{self as ipc, ControllerState, EnvUpdate, FaultCause, RejectReason, Telemetry};
use reblend_sys::monotonic_ns;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::{MessageInfo, MessageTypeName, Name, Node, Publisher, QosProfile, Subscription, qos};

use crate::config::{Axis, Config};
use crate::msgs::*;

/// The LWR 4+'s joints that `/joint_states` names: the URDF's (`reblend_lwr::urdf`).
const JOINTS: usize = 7;

/// Telemetry older than this makes `/diagnostics` say STALE.
const STALE_AFTER: Duration = Duration::from_secs(1);

/// A DDS sample's source stamp older than this (or in the future) is not believed as the
/// update's measurement time: the update is stamped when the bridge took it.
const STAMP_PLAUSIBLE_NS: u64 = 1_000_000_000;

const ENV: Token = Token(0);
const ENV_POINT: Token = Token(1);

/// ROS 2's sensor-data profile (rmw_qos_profile_sensor_data): best effort, volatile,
/// the last 5.
pub fn sensor_data_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_best_effort()
        .durability(qos::Durability::Volatile)
        .history(qos::History::KeepLast { depth: 5 })
}

/// ROS 2's default profile: reliable, volatile, the last 10.
pub fn reliable_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(qos::WhenFull::DEFAULT)
        .durability(qos::Durability::Volatile)
        .history(qos::History::KeepLast { depth: 10 })
}

/// `~/name`: the node's own topic.
pub fn private(node_name: &str, name: &str) -> anyhow::Result<Name> {
    Name::new(&format!("/{node_name}"), name).map_err(|e| anyhow!("topic name ~/{name}: {e:?}"))
}

fn absolute(name: &str) -> anyhow::Result<Name> {
    Name::new("/", name).map_err(|e| anyhow!("topic name /{name}: {e:?}"))
}

fn publisher<M: serde::Serialize>(
    node: &mut Node,
    name: &Name,
    ty: (&str, &str),
    qos: &QosProfile,
) -> anyhow::Result<Publisher<M>> {
    let topic = node.create_topic(name, MessageTypeName::new(ty.0, ty.1), qos).map_err(|e| anyhow!("{e:?}"))?;
    node.create_publisher(&topic, None).map_err(|e| anyhow!("publisher {ty:?}: {e:?}"))
}

fn subscription<M: 'static>(
    node: &mut Node,
    name: &Name,
    ty: (&str, &str),
    qos: &QosProfile,
) -> anyhow::Result<Subscription<M>> {
    let topic = node.create_topic(name, MessageTypeName::new(ty.0, ty.1), qos).map_err(|e| anyhow!("{e:?}"))?;
    node.create_subscription(&topic, None).map_err(|e| anyhow!("subscription {ty:?}: {e:?}"))
}

/// The topics.
struct Topics {
    joint_states: Publisher<JointState>,
    setpoint: Publisher<JointState>,
    diagnostics: Publisher<DiagnosticArray>,
    weights: Publisher<Float64MultiArray>,
    env_state: Publisher<Float64MultiArray>,
    env_rejected: Publisher<StringMsg>,
    env: Subscription<Float64MultiArray>,
    env_point: Subscription<PointStamped>,
}

impl Topics {
    fn create(node: &mut Node, node_name: &str) -> anyhow::Result<Self> {
        let (sensor, reliable) = (sensor_data_qos(), reliable_qos());
        let joint_state = ("sensor_msgs", "JointState");
        let array = ("std_msgs", "Float64MultiArray");
        Ok(Self {
            joint_states: publisher(node, &absolute("joint_states")?, joint_state, &sensor)?,
            setpoint: publisher(node, &private(node_name, "setpoint")?, joint_state, &sensor)?,
            diagnostics: publisher(node, &absolute("diagnostics")?, ("diagnostic_msgs", "DiagnosticArray"), &reliable)?,
            weights: publisher(node, &private(node_name, "weights")?, array, &reliable)?,
            env_state: publisher(node, &private(node_name, "env_state")?, array, &reliable)?,
            env_rejected: publisher(node, &private(node_name, "env_rejected")?, ("std_msgs", "String"), &reliable)?,
            env: subscription(node, &private(node_name, "env")?, array, &reliable)?,
            env_point: subscription(
                node,
                &private(node_name, "env_point")?,
                ("geometry_msgs", "PointStamped"),
                &reliable,
            )?,
        })
    }
}

/// What the loop keeps between its wake-ups.
struct Bridge {
    cfg: Config,
    daemon: Daemon,
    telemetry: TelemetryStream,
    env: EnvPublisher,
    topics: Topics,
    /// The newest telemetry sample and when it came.
    latest: Option<(Telemetry, Instant)>,
    /// The tick of the last joint state published (each sample is published once).
    published_tick: Option<u64>,
    /// The daemon's rejected count when this bridge's account was last asked.
    rejected_seen: u64,
    /// This bridge's rejected updates, as its account last said.
    account_rejected: u64,
    /// Updates the bridge refused itself (never sent).
    refused: u64,
    /// Samples in (for the log at exit).
    taken: u64,
    /// Of the updates sent, those stamped with their sample's source time (the rest with
    /// the time the bridge took them).
    source_stamped: u64,
}

/// Runs the bridge until `stop` is set; the node must exist already (`main` made it and
/// the services on it).
pub fn run(cfg: Config, node: &mut Node, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let daemon = Daemon::connect(&cfg.instance)?;
    let telemetry = daemon.telemetry()?;
    let env = daemon.env_publisher()?;
    let mut topics = Topics::create(node, &cfg.node_name)?;
    let mut poll = Poll::new().context("mio poll")?;
    poll.registry().register(&mut topics.env, ENV, Interest::READABLE)?;
    poll.registry().register(&mut topics.env_point, ENV_POINT, Interest::READABLE)?;
    let rejected_seen = daemon.status()?.env_rejected;
    let mut b = Bridge {
        cfg,
        daemon,
        telemetry,
        env,
        topics,
        latest: None,
        published_tick: None,
        rejected_seen,
        account_rejected: 0,
        refused: 0,
        taken: 0,
        source_stamped: 0,
    };
    let joint_period = Duration::from_secs_f64(1.0 / b.cfg.joint_state_rate_hz);
    let status_period = Duration::from_secs_f64(1.0 / b.cfg.status_rate_hz);
    let (mut next_joint, mut next_status) = (Instant::now(), Instant::now());
    let mut events = Events::with_capacity(16);
    eprintln!(
        "reblend-ros2: node /{} on DDS domain {} bridging reblendd instance '{}': /joint_states at {} Hz",
        b.cfg.node_name, b.cfg.domain_id, b.cfg.instance, b.cfg.joint_state_rate_hz
    );
    while !stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        // At most 100 ms asleep, to see `stop`.
        let wake = next_joint.min(next_status).min(now + Duration::from_millis(100));
        match poll.poll(&mut events, Some(wake.saturating_duration_since(now))) {
            // A signal (SIGTERM, Ctrl-C) interrupts the wait: `stop` says what to do.
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            r => r.context("waiting for DDS")?,
        }
        // Edge-triggered: each readable source is drained, whatever woke the loop.
        b.take_env();
        let now = Instant::now();
        if now >= next_joint {
            b.publish_joints();
            b.check_rejections();
            next_joint = next_deadline(next_joint, joint_period, now);
        }
        if now >= next_status {
            b.publish_status();
            next_status = next_deadline(next_status, status_period, now);
        }
    }
    eprintln!(
        "reblend-ros2: stopped; {} env samples taken, {} updates sent ({} stamped with their source time), {} refused by the bridge, {} rejected by reblendd",
        b.taken,
        b.env.sent(),
        b.source_stamped,
        b.refused,
        b.account_rejected
    );
    Ok(())
}

/// The deadline after `last`: one period on, or one period from `now` after a stall (no
/// burst of catch-up publications).
fn next_deadline(last: Instant, period: Duration, now: Instant) -> Instant {
    let next = last + period;
    if next <= now { now + period } else { next }
}

/// The CLOCK_MONOTONIC time at which a sample with the wall-clock source stamp `source_ns`
/// was sent, when plausible (not in the future, under [`STAMP_PLAUSIBLE_NS`] old): both
/// clocks read now, the sample's age carried over. Otherwise (no stamp, clocks of hosts
/// apart) `mono_now`.
pub fn monotonic_stamp(source_ns: Option<i64>, wall_now_ns: i64, mono_now: u64) -> u64 {
    match source_ns {
        Some(s) if s <= wall_now_ns && (wall_now_ns - s) as u64 <= STAMP_PLAUSIBLE_NS => {
            mono_now.saturating_sub((wall_now_ns - s) as u64)
        }
        _ => mono_now,
    }
}

fn wall_ns() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

/// The q of a `Float64MultiArray` (its data from `data_offset` on), or why not.
pub fn array_q(m: &Float64MultiArray) -> Result<Vec<f64>, String> {
    let off = m.layout.data_offset as usize;
    if off > m.data.len() {
        return Err(format!("data_offset {off} is past the data's {} values", m.data.len()));
    }
    Ok(m.data[off..].to_vec())
}

/// The q of a `PointStamped` by the configured mapping, or why not.
pub fn point_q(m: &PointStamped, axes: &[Axis], frame: Option<&str>) -> Result<Vec<f64>, String> {
    if let Some(f) = frame
        && m.header.frame_id != f
    {
        return Err(format!("the point is in frame '{}', not the configured '{f}'", m.header.frame_id));
    }
    Ok(axes
        .iter()
        .map(|a| match a {
            Axis::X => m.point.x,
            Axis::Y => m.point.y,
            Axis::Z => m.point.z,
        })
        .collect())
}

impl Bridge {
    /// Every env sample pending on both subscriptions, forwarded in order of arrival per topic.
    fn take_env(&mut self) {
        loop {
            match self.topics.env.take() {
                Ok(Some((m, info))) => self.forward(array_q(&m), &info),
                Ok(None) => break,
                Err(e) => {
                    self.reject(&format!("an undecodable Float64MultiArray on ~/env: {e:?}"));
                }
            }
        }
        loop {
            match self.topics.env_point.take() {
                Ok(Some((m, info))) => {
                    let q = point_q(&m, &self.cfg.point_q, self.cfg.point_frame_id.as_deref());
                    self.forward(q, &info);
                }
                Ok(None) => break,
                Err(e) => self.reject(&format!("an undecodable PointStamped on ~/env_point: {e:?}")),
            }
        }
    }

    /// Sends `q` to the daemon, stamped with the sample's source time (see
    /// [`monotonic_stamp`]); what cannot be sent is reported on `~/env_rejected`.
    fn forward(&mut self, q: Result<Vec<f64>, String>, info: &MessageInfo) {
        self.taken += 1;
        let q = match q {
            Ok(q) if q.len() > ipc::MAX_Q => Err(format!("{} values: a state has at most {}", q.len(), ipc::MAX_Q)),
            other => other,
        };
        match q {
            Ok(q) => {
                let mono = monotonic_ns();
                let stamp = monotonic_stamp(info.source_timestamp().map(|t| t.to_nanos()), wall_ns(), mono);
                self.source_stamped += u64::from(stamp != mono);
                if let Err(e) = self.env.send_update(EnvUpdate::new(self.env.sent(), stamp, &q)) {
                    self.reject(&format!("not sent to reblendd: {e}"));
                }
            }
            Err(why) => self.reject(&why),
        }
    }

    /// Reports an update the bridge refused.
    fn reject(&mut self, why: &str) {
        self.refused += 1;
        let data = format!("rejected by the bridge: {why}");
        eprintln!("reblend-ros2: {data}");
        let _ = self.topics.env_rejected.publish(StringMsg { data });
    }

    /// The newest telemetry sample, and whether it is new.
    fn refresh(&mut self) -> bool {
        match self.telemetry.latest() {
            Ok(Some(t)) => {
                self.latest = Some((t, Instant::now()));
                true
            }
            _ => false,
        }
    }

    /// `/joint_states` (measured) and `~/setpoint` (commanded, with its velocity) of the
    /// newest sample, once per sample.
    fn publish_joints(&mut self) {
        self.refresh();
        let Some((t, _)) = self.latest else { return };
        if self.published_tick == Some(t.tick) {
            return;
        }
        self.published_tick = Some(t.tick);
        let n = (t.dofs as usize).min(JOINTS);
        let name: Vec<String> = reblend_lwr::urdf::JOINT_NAMES[..n].iter().map(|s| s.to_string()).collect();
        let header = Header::now();
        let measured = JointState {
            header: header.clone(),
            name: name.clone(),
            position: t.measured[..n].to_vec(),
            velocity: Vec::new(),
            effort: Vec::new(),
        };
        let setpoint = JointState {
            header,
            name,
            position: t.setpoint[..n].to_vec(),
            velocity: t.velocity[..n].to_vec(),
            effort: Vec::new(),
        };
        let _ = self.topics.joint_states.publish(measured);
        let _ = self.topics.setpoint.publish(setpoint);
    }

    /// `/diagnostics`, `~/weights`, `~/env_state`, and this bridge's rejected updates.
    fn publish_status(&mut self) {
        self.refresh();
        let Some((t, at)) = self.latest else {
            let _ = self.topics.diagnostics.publish(diagnostics(None, &self.cfg.instance));
            return;
        };
        let fresh = at.elapsed() < STALE_AFTER;
        let _ = self.topics.diagnostics.publish(diagnostics(fresh.then_some(&t), &self.cfg.instance));
        if !fresh {
            return;
        }
        let _ = self.topics.weights.publish(weights(&t));
        let _ = self.topics.env_state.publish(Float64MultiArray::vector("q", reblend_client::state_q(&t).to_vec()));
    }

    /// When the daemon's rejected count moved (anyone's updates) and this bridge has sent
    /// some: [`Bridge::report_rejections`].
    fn check_rejections(&mut self) {
        let Some((t, _)) = self.latest else { return };
        if t.env_rejected != self.rejected_seen && self.env.sent() > 0 {
            self.rejected_seen = t.env_rejected;
            self.report_rejections();
        }
    }

    /// Asks the daemon what it did with this bridge's updates; each new rejection is
    /// reported on `~/env_rejected` with the reason.
    fn report_rejections(&mut self) {
        let Ok(a) = self.daemon.env_account(&self.env) else { return };
        if a.rejected <= self.account_rejected {
            return;
        }
        let new = a.rejected - self.account_rejected;
        self.account_rejected = a.rejected;
        let reason = a.last_reject.map_or("unknown reason", RejectReason::describe);
        let detail = match a.last_reject {
            Some(RejectReason::Dim) if a.model_dim > 0 => format!(" (the model's state has {} values)", a.model_dim),
            _ => String::new(),
        };
        let data = format!(
            "rejected by reblendd: {reason}{detail} ({new} new; {} of the {} updates this bridge sent rejected so far)",
            a.rejected,
            self.env.sent()
        );
        eprintln!("reblend-ros2: {data}");
        let _ = self.topics.env_rejected.publish(StringMsg { data });
    }
}

/// `~/weights`: the strongest entries, one row each: index, weight now, target weight.
fn weights(t: &Telemetry) -> Float64MultiArray {
    let rows: Vec<[f64; 3]> = t
        .top_index
        .iter()
        .zip(t.top_weight.iter().zip(&t.top_target))
        .filter(|(_, (w, target))| **w > 0.0 || **target > 0.0)
        .map(|(&i, (&w, &target))| [f64::from(i), w, target])
        .collect();
    let n = rows.len() as u32;
    Float64MultiArray {
        layout: MultiArrayLayout {
            dim: vec![
                MultiArrayDimension { label: "entry".into(), size: n, stride: 3 * n },
                MultiArrayDimension { label: "index_weight_target".into(), size: 3, stride: 3 },
            ],
            data_offset: 0,
        },
        data: rows.concat(),
    }
}

/// `/diagnostics`: the controller's state, the last fault's cause, and every scalar of
/// the status (`reblend status --json`'s fields); STALE without a recent sample.
pub fn diagnostics(t: Option<&Telemetry>, instance: &str) -> DiagnosticArray {
    let hardware_id = format!("KUKA LWR 4+ (reblendd instance {instance})");
    let status = match t {
        None => DiagnosticStatus {
            level: STALE,
            name: "reblend: controller".into(),
            message: "no telemetry from reblendd".into(),
            hardware_id,
            values: Vec::new(),
        },
        Some(t) => {
            let state = ControllerState::from_code(t.state);
            let (level, message) = match state {
                Some(ControllerState::Fault) => (ERROR, format!("fault: {}", t.last_fault.describe())),
                _ if t.realtime_ok == 0 => {
                    (WARN, format!("{} (real-time settings degraded)", reblend_client::state_name(t)))
                }
                _ if t.outside_limits != 0 => {
                    (WARN, format!("{} (a joint outside its limits)", reblend_client::state_name(t)))
                }
                _ => (OK, reblend_client::state_name(t).to_string()),
            };
            let mut values = Vec::new();
            let json = reblend_client::status_json(t);
            for (k, v) in json.as_object().into_iter().flatten() {
                if v.is_object() || v.is_array() {
                    continue;
                }
                values
                    .push(KeyValue { key: k.clone(), value: v.as_str().map_or_else(|| v.to_string(), str::to_string) });
            }
            let last_fault =
                if t.last_fault == FaultCause::NONE { "none".to_string() } else { t.last_fault.describe() };
            values.push(KeyValue { key: "last_fault".into(), value: last_fault });
            DiagnosticStatus { level, name: "reblend: controller".into(), message, hardware_id, values }
        }
    };
    DiagnosticArray { header: Header::now(), status: vec![status] }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plausible_source_stamp_carries_its_age_over_to_the_monotonic_clock() {
        let (wall, mono) = (1_700_000_000_000_000_000i64, 5_000_000_000u64);
        assert_eq!(monotonic_stamp(Some(wall - 300_000), wall, mono), mono - 300_000);
        // In the future, too old, or none: the receipt time.
        assert_eq!(monotonic_stamp(Some(wall + 1), wall, mono), mono);
        assert_eq!(monotonic_stamp(Some(wall - 2_000_000_000), wall, mono), mono);
        assert_eq!(monotonic_stamp(None, wall, mono), mono);
    }

    #[test]
    fn a_point_maps_to_q_by_the_configured_axes_and_frame() {
        let m = PointStamped {
            header: Header { stamp: Time::default(), frame_id: "table".into() },
            point: Point { x: 1.0, y: 2.0, z: 3.0 },
        };
        assert_eq!(point_q(&m, &[Axis::Z, Axis::X], None).unwrap(), [3.0, 1.0]);
        assert_eq!(point_q(&m, &[Axis::X, Axis::Y], Some("table")).unwrap(), [1.0, 2.0]);
        let e = point_q(&m, &[Axis::X], Some("camera")).unwrap_err();
        assert!(e.contains("'table'") && e.contains("'camera'"), "{e}");
    }

    #[test]
    fn an_array_is_read_from_its_data_offset() {
        let mut m = Float64MultiArray::vector("q", vec![9.0, 0.5, 0.25]);
        m.layout.data_offset = 1;
        assert_eq!(array_q(&m).unwrap(), [0.5, 0.25]);
        m.layout.data_offset = 4;
        assert!(array_q(&m).unwrap_err().contains("data_offset 4"));
    }

    #[test]
    fn diagnostics_say_fault_as_an_error_and_silence_as_stale() {
        let mut t = Telemetry::empty();
        t.state = ControllerState::Fault as u32;
        t.realtime_ok = 1;
        let d = diagnostics(Some(&t), "x");
        assert_eq!(d.status[0].level, ERROR);
        assert!(d.status[0].values.iter().any(|kv| kv.key == "state" && kv.value == "fault"), "{d:?}");
        assert_eq!(diagnostics(None, "x").status[0].level, STALE);
    }
}
