//! Recording a run to MCAP, reading it back, and replaying it through the controller.
//!
//! A recording is an [MCAP](https://mcap.dev) file: JSON messages with a JSON Schema on
//! each channel, so Foxglove, the `mcap` command-line tool or Python's `mcap` package open
//! it without reblend. The channels:
//!
//! | topic | one message per | holds |
//! |---|---|---|
//! | `/reblend/session` | recording | format version, rate, DoF, joint limits, start fade, filter, α_s, the controller's state when recording began |
//! | `/reblend/model` | model in force (at the start and at each swap) | the model file's JSON and the α_s it runs with |
//! | `/reblend/command` | command applied | the tick it preceded, what it was (α_s, metric `Z`), accepted or not |
//! | `/reblend/env` | environment update applied | the tick that applied it, the client's seq and stamp, `q` |
//! | `/reblend/tick` | tick | the time step, the link's result, command mode, measured joints, setpoint, state, phase, strongest weights and targets |
//!
//! `log_time` is the run's time since the recording began \[ns\] (the sum of the ticks'
//! time steps), so a plot's axis is the robot's time.
//!
//! [`replay`] re-executes a recording offline: a fresh [`Controller`] with the recorded
//! limits, filter and α_s, the recorded model, and per tick the recorded time step,
//! measurement and link state, every command at the tick boundary it was applied at and
//! every environment update at the tick that applied it. The same code on the same inputs
//! makes the same floating-point operations, so the setpoints are bit-identical to the
//! recorded ones when the recording began at a hold (the state a replay can reconstruct:
//! see [`Replayed::began_moving`]).
#![deny(missing_docs)]

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};

use serde_json::{Value, json};

use reblend_ipc::{self as ipc, ControllerState, EnvUpdate, MAX_DOF};
use reblend_lwr::limits::JointLimits;
use reblend_maths::blend::{BlendParams, WeightFilter};
use reblend_maths::metric::Metric;
use reblend_maths::model::Model;
use reblend_rt::controller::{EnvSource, LinkError, RobotLink};
use reblend_rt::record::{RecordEvent, RecordedCommand, link_result};
use reblend_rt::{Controller, ControllerParams, PreparedPolicy, RtCommand};

/// `format` of the session message.
pub const FORMAT: &str = "reblend-recording";
/// `version` of the session message.
pub const VERSION: u32 = 1;

/// The topics, in the order the channels are created.
pub const TOPICS: [&str; 5] =
    ["/reblend/session", "/reblend/model", "/reblend/command", "/reblend/env", "/reblend/tick"];

const SESSION: usize = 0;
const MODEL: usize = 1;
const COMMAND: usize = 2;
const ENV: usize = 3;
const TICK: usize = 4;

fn schema(topic: usize) -> Value {
    let nums = json!({"type": "array", "items": {"type": "number"}});
    let ints = json!({"type": "array", "items": {"type": "integer"}});
    match topic {
        SESSION => json!({
            "type": "object",
            "properties": {
                "format": {"type": "string"}, "version": {"type": "integer"}, "instance": {"type": "string"},
                "rate_hz": {"type": "number"}, "dofs": {"type": "integer"},
                "limits": {"type": "object", "properties": {"pos_min": nums, "pos_max": nums, "vel_max": nums, "acc_max": nums}},
                "start_blend_s": {"type": "number"}, "filter": {"type": "string"}, "alpha_s": {"type": "number"},
                "begin": {"type": "object", "properties": {"tick": {"type": "integer"}, "state": {"type": "string"}, "q": nums, "setpoint": nums}}
            }
        }),
        MODEL => json!({
            "type": "object",
            "properties": {"tick": {"type": "integer"}, "path": {"type": "string"}, "alpha_s": {"type": "number"}, "model": {"type": "object"}}
        }),
        COMMAND => json!({
            "type": "object",
            "properties": {
                "tick": {"type": "integer"}, "command": {"type": "string"}, "value": {"type": "number"},
                "metric_dim": {"type": "integer"}, "metric_z": nums, "ok": {"type": "boolean"}
            }
        }),
        ENV => json!({
            "type": "object",
            "properties": {"tick": {"type": "integer"}, "seq": {"type": "integer"}, "stamp_ns": {"type": "integer"}, "q": nums}
        }),
        _ => json!({
            "type": "object",
            "properties": {
                "tick": {"type": "integer"}, "dt": {"type": "number"}, "link": {"type": "integer"}, "send": {"type": "integer"},
                "commanding": {"type": "boolean"}, "state": {"type": "string"}, "phase": {"type": "number"},
                "measured": nums, "setpoint": nums,
                "weights": {"type": "object", "properties": {"index": ints, "now": nums, "target": nums}}
            }
        }),
    }
}

fn command_name(c: RecordedCommand) -> &'static str {
    match c {
        RecordedCommand::Swap => "swap",
        RecordedCommand::Start => "start",
        RecordedCommand::Stop => "stop",
        RecordedCommand::Reset => "reset",
        RecordedCommand::Home => "home",
        RecordedCommand::SetAlphaS => "set-alpha-s",
        RecordedCommand::SetMetric => "set-metric",
    }
}

fn command_from_name(s: &str) -> Option<RecordedCommand> {
    Some(match s {
        "swap" => RecordedCommand::Swap,
        "start" => RecordedCommand::Start,
        "stop" => RecordedCommand::Stop,
        "reset" => RecordedCommand::Reset,
        "home" => RecordedCommand::Home,
        "set-alpha-s" => RecordedCommand::SetAlphaS,
        "set-metric" => RecordedCommand::SetMetric,
        _ => return None,
    })
}

fn state_name(code: u32) -> &'static str {
    ControllerState::from_code(code).map_or("unknown", ControllerState::name)
}

/// What the recording needs to know of the daemon (its configuration).
#[derive(Debug, Clone)]
pub struct SessionInfo {
    /// The daemon's instance.
    pub instance: String,
    /// Loop rate \[Hz\].
    pub rate_hz: f64,
    /// Joints.
    pub dofs: usize,
    /// Joint limits.
    pub limits: JointLimits,
    /// Start fade \[s\].
    pub start_blend_s: f64,
}

/// A model the daemon loaded: its file's path and the model as JSON.
#[derive(Debug, Clone)]
pub struct LoadedModel {
    /// Where it was loaded from.
    pub path: String,
    /// The model (as [`Model::save`] writes it).
    pub json: Value,
}

/// Messages written per channel, in [`TOPICS`] order.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts(pub [u64; 5]);

impl Counts {
    /// Ticks recorded.
    pub fn ticks(&self) -> u64 {
        self.0[TICK]
    }
}

impl std::fmt::Display for Counts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = TOPICS.iter().zip(self.0).map(|(t, n)| format!("{t} {n}")).collect();
        write!(f, "{}", parts.join(", "))
    }
}

/// Writes the events of one recording.
pub struct Recorder<W: Write + Seek> {
    w: mcap::Writer<W>,
    channels: [u16; 5],
    counts: Counts,
    sequence: u32,
    time_ns: u64,
    info: SessionInfo,
    model: Option<LoadedModel>,
    began: bool,
    ended: bool,
}

impl<W: Write + Seek> Recorder<W> {
    /// A recording into `w` of a daemon described by `info`, whose model in force is `model`.
    pub fn new(w: W, info: SessionInfo, model: Option<LoadedModel>) -> Result<Self, String> {
        let mut w = mcap::Writer::new(w).map_err(|e| format!("MCAP: {e}"))?;
        let mut channels = [0u16; 5];
        for (k, topic) in TOPICS.iter().enumerate() {
            let name = format!("reblend.{}", &topic["/reblend/".len()..]);
            let schema = w
                .add_schema(&name, "jsonschema", schema(k).to_string().as_bytes())
                .map_err(|e| format!("MCAP schema: {e}"))?;
            channels[k] =
                w.add_channel(schema, topic, "json", &BTreeMap::new()).map_err(|e| format!("MCAP channel: {e}"))?;
        }
        Ok(Self {
            w,
            channels,
            counts: Counts::default(),
            sequence: 0,
            time_ns: 0,
            info,
            model,
            began: false,
            ended: false,
        })
    }

    fn put(&mut self, channel: usize, v: &Value) -> Result<(), String> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[channel],
            sequence: self.sequence,
            log_time: self.time_ns,
            publish_time: self.time_ns,
        };
        self.w.write_to_known_channel(&header, v.to_string().as_bytes()).map_err(|e| format!("MCAP write: {e}"))?;
        self.counts.0[channel] += 1;
        Ok(())
    }

    fn put_model(&mut self, tick: u64, alpha_s: f64) -> Result<(), String> {
        if let Some(m) = &self.model {
            let v = json!({"tick": tick, "path": m.path, "alpha_s": alpha_s, "model": m.json});
            self.put(MODEL, &v)?;
        }
        Ok(())
    }

    /// The model the next swap brings in (the daemon loaded it).
    pub fn model_loaded(&mut self, model: LoadedModel) {
        self.model = Some(model);
    }

    /// True once the RT thread's End event was written.
    pub fn ended(&self) -> bool {
        self.ended
    }

    /// Writes one event.
    pub fn write(&mut self, e: &RecordEvent) -> Result<(), String> {
        match *e {
            RecordEvent::Begin { tick, ref status } => {
                let d = self.info.dofs.min(MAX_DOF);
                let l = &self.info.limits;
                let v = json!({
                    "format": FORMAT, "version": VERSION, "instance": self.info.instance,
                    "rate_hz": self.info.rate_hz, "dofs": d,
                    "limits": {"pos_min": &l.pos_min[..d], "pos_max": &l.pos_max[..d], "vel_max": &l.vel_max[..d], "acc_max": &l.acc_max[..d]},
                    "start_blend_s": self.info.start_blend_s,
                    "filter": reblend_client::filter_name(status), "alpha_s": status.alpha_s,
                    "begin": {
                        "tick": tick, "state": state_name(status.state),
                        "q": &status.q[..(status.q_dim as usize).min(ipc::MAX_Q)], "setpoint": &status.setpoint[..d]
                    }
                });
                self.put(SESSION, &v)?;
                self.put_model(tick, status.alpha_s)?;
                self.began = true;
            }
            RecordEvent::Command { tick, what, value, metric_dim, ref metric, ok } => {
                let n = (metric_dim as usize).min(ipc::MAX_Q);
                let v = json!({
                    "tick": tick, "command": command_name(what), "value": value,
                    "metric_dim": n, "metric_z": &metric[..n * n], "ok": ok
                });
                self.put(COMMAND, &v)?;
                if what == RecordedCommand::Swap && ok {
                    self.put_model(tick, value)?;
                }
            }
            RecordEvent::Env { tick, seq, stamp_ns, dim, ref q } => {
                let v =
                    json!({"tick": tick, "seq": seq, "stamp_ns": stamp_ns, "q": &q[..(dim as usize).min(ipc::MAX_Q)]});
                self.put(ENV, &v)?;
            }
            RecordEvent::Tick {
                tick,
                dt,
                link,
                send,
                commanding,
                ref measured,
                ref setpoint,
                state,
                phase,
                ref top_index,
                ref top_weight,
                ref top_target,
            } => {
                self.time_ns += (dt * 1e9).round() as u64;
                let d = self.info.dofs.min(MAX_DOF);
                let v = json!({
                    "tick": tick, "dt": dt, "link": link, "send": send, "commanding": commanding,
                    "state": state_name(state), "phase": phase,
                    "measured": &measured[..d], "setpoint": &setpoint[..d],
                    "weights": {"index": top_index, "now": top_weight, "target": top_target}
                });
                self.put(TICK, &v)?;
            }
            RecordEvent::End { .. } => self.ended = true,
        }
        Ok(())
    }

    /// Ends the current chunk and writes it out, so a daemon killed later loses only what
    /// came after (see [`FLUSH_EVERY`]).
    pub fn flush(&mut self) -> Result<(), String> {
        self.w.flush().map_err(|e| format!("MCAP flush: {e}"))
    }

    /// Finishes the file (summary, indexes) and returns what it holds.
    pub fn finish(mut self) -> Result<Counts, String> {
        self.w.finish().map_err(|e| format!("MCAP finish: {e}"))?;
        Ok(self.counts)
    }
}

/// One recorded event, read back.
#[derive(Debug, Clone)]
pub enum Recorded {
    /// A command applied before tick `tick`.
    Command {
        /// The tick it preceded.
        tick: u64,
        /// What.
        what: RecordedCommand,
        /// Its value (α_s).
        value: f64,
        /// Its metric (set-metric).
        metric: Option<Metric>,
    },
    /// A tick.
    Tick {
        /// Tick count after it.
        tick: u64,
        /// Time step \[s\].
        dt: f64,
        /// Link result code.
        link: u32,
        /// The send's result code (0: sent; absent in older recordings, read as 0).
        send: u32,
        /// Command mode.
        commanding: bool,
        /// Measured joints \[rad\].
        measured: Vec<f64>,
        /// Setpoint sent \[rad\].
        setpoint: Vec<f64>,
    },
}

/// A recording read back.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The session message.
    pub session: Value,
    /// The models, each with the tick it came in at and its α_s.
    pub models: Vec<(u64, f64, Model)>,
    /// Commands and ticks in the order they happened.
    pub events: Vec<Recorded>,
    /// Environment updates by the tick that applied them: (seq, q).
    pub env: HashMap<u64, (u64, Vec<f64>)>,
    /// Messages per channel.
    pub counts: Counts,
    /// Why the file ends early, if it does: a daemon killed while recording leaves a file
    /// without its end, and what it holds up to there is read (the daemon ends a chunk
    /// every [`FLUSH_EVERY`], so at most about that much of the run is lost).
    pub cut_short: Option<String>,
}

/// How often the daemon ends the recording's current chunk and writes it to the file.
pub const FLUSH_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

fn nums(v: &Value, what: &str) -> Result<Vec<f64>, String> {
    v.as_array()
        .ok_or_else(|| format!("{what} is not an array"))?
        .iter()
        .map(|x| x.as_f64().ok_or_else(|| format!("{what} holds a non-number")))
        .collect()
}

fn uint(v: &Value, what: &str) -> Result<u64, String> {
    v.as_u64().ok_or_else(|| format!("{what} is not a non-negative integer"))
}

/// Reads a recording (the whole file in memory). Errors name the message that was wrong.
/// A file that is cut short after its session message (the daemon was killed while
/// recording) reads up to the last whole chunk, with [`Recording::cut_short`] saying where.
pub fn read(bytes: &[u8]) -> Result<Recording, String> {
    let mut session = None;
    let (mut models, mut events, mut env) = (Vec::new(), Vec::new(), HashMap::new());
    let mut counts = Counts::default();
    let mut cut_short = None;
    for (k, m) in mcap::MessageStream::new(bytes).map_err(|e| format!("not an MCAP file: {e}"))?.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) if session.is_some() => {
                cut_short = Some(format!("MCAP message {k}: {e}"));
                break;
            }
            Err(e) => return Err(format!("MCAP message {k}: {e}")),
        };
        let Some(topic) = TOPICS.iter().position(|t| *t == m.channel.topic) else { continue };
        counts.0[topic] += 1;
        let v: Value = serde_json::from_slice(&m.data).map_err(|e| format!("{} message {k}: {e}", m.channel.topic))?;
        let at = |what: &str| format!("{} message {k}: {what}", TOPICS[topic]);
        match topic {
            SESSION => {
                if v["format"] != FORMAT || v["version"] != VERSION {
                    return Err(at(&format!("not a {FORMAT} version {VERSION} session")));
                }
                session = Some(v);
            }
            MODEL => {
                let model: Model =
                    serde_json::from_value(v["model"].clone()).map_err(|e| at(&format!("model: {e}")))?;
                model.validate().map_err(|e| at(&format!("model: {e}")))?;
                let alpha_s = v["alpha_s"].as_f64().ok_or_else(|| at("alpha_s"))?;
                models.push((uint(&v["tick"], &at("tick"))?, alpha_s, model));
            }
            COMMAND => {
                let what = v["command"].as_str().and_then(command_from_name).ok_or_else(|| at("unknown command"))?;
                if v["ok"] != true {
                    continue; // refused: it changed nothing
                }
                let metric = if what == RecordedCommand::SetMetric {
                    let n = uint(&v["metric_dim"], &at("metric_dim"))? as usize;
                    let z = nums(&v["metric_z"], &at("metric_z"))?;
                    Some(Metric::from_z(n, &z).map_err(|e| at(&format!("metric: {e}")))?)
                } else {
                    None
                };
                let value = v["value"].as_f64().ok_or_else(|| at("value"))?;
                events.push(Recorded::Command { tick: uint(&v["tick"], &at("tick"))?, what, value, metric });
            }
            ENV => {
                let q = nums(&v["q"], &at("q"))?;
                env.insert(uint(&v["tick"], &at("tick"))?, (uint(&v["seq"], &at("seq"))?, q));
            }
            _ => events.push(Recorded::Tick {
                tick: uint(&v["tick"], &at("tick"))?,
                dt: v["dt"].as_f64().ok_or_else(|| at("dt"))?,
                link: uint(&v["link"], &at("link"))? as u32,
                send: if v["send"].is_null() { 0 } else { uint(&v["send"], &at("send"))? as u32 },
                commanding: v["commanding"].as_bool().ok_or_else(|| at("commanding"))?,
                measured: nums(&v["measured"], &at("measured"))?,
                setpoint: nums(&v["setpoint"], &at("setpoint"))?,
            }),
        }
    }
    let session = session.ok_or("the recording has no /reblend/session message")?;
    Ok(Recording { session, models, events, env, counts, cut_short })
}

/// What a replay produced.
#[derive(Debug, Clone)]
pub struct Replayed {
    /// Per recorded tick: its tick number, the replayed setpoint and the recorded one.
    pub ticks: Vec<(u64, Vec<f64>, Vec<f64>)>,
    /// True if the recording began while the command may have moved (running, stopping,
    /// homing, or in Fault, whose brake moves it): its state before the recording (DMP
    /// states, weights, the command's velocity) is unknown, so the replay of that motion
    /// may differ. A recording that begins at a hold replays bit for bit.
    pub began_moving: bool,
}

impl Replayed {
    /// The largest |replayed − recorded| over every tick and joint \[rad\], and the first
    /// tick where they differ at all (bit for bit).
    pub fn compare(&self) -> (f64, Option<u64>) {
        let mut worst = 0.0f64;
        let mut first = None;
        for (tick, a, b) in &self.ticks {
            for (x, y) in a.iter().zip(b) {
                if x.to_bits() != y.to_bits() && first.is_none() {
                    first = Some(*tick);
                }
                worst = worst.max((x - y).abs());
            }
        }
        (worst, first)
    }
}

struct ReplayRobot {
    dofs: usize,
    measured: [f64; MAX_DOF],
    link: u32,
    send: u32,
    commanding: bool,
}

impl RobotLink for ReplayRobot {
    fn dofs(&self) -> usize {
        self.dofs
    }
    fn try_measure(&mut self, q: &mut [f64]) -> Result<(), LinkError> {
        let n = q.len().min(MAX_DOF);
        q.copy_from_slice(&self.measured[..n]);
        link_result(self.link)
    }
    fn try_send(&mut self, _setpoint: &[f64], _now_ns: u64) -> Result<(), LinkError> {
        link_result(self.send)
    }
    fn is_commanding(&self) -> bool {
        self.commanding
    }
}

struct ReplayEnv(Option<EnvUpdate>);

impl EnvSource for ReplayEnv {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.0.take()
    }
}

fn session_f64(s: &Value, path: &[&str]) -> Result<f64, String> {
    path.iter().fold(s, |v, k| &v[*k]).as_f64().ok_or_else(|| format!("session: {} missing", path.join(".")))
}

/// Re-executes a recording through the controller (see the module doc).
pub fn replay(rec: &Recording) -> Result<Replayed, String> {
    let s = &rec.session;
    let dofs = s["dofs"].as_u64().filter(|d| (1..=MAX_DOF as u64).contains(d)).ok_or("session: dofs")? as usize;
    let mut limits = JointLimits::lwr4(1.0);
    for (key, arr) in [
        ("pos_min", &mut limits.pos_min),
        ("pos_max", &mut limits.pos_max),
        ("vel_max", &mut limits.vel_max),
        ("acc_max", &mut limits.acc_max),
    ] {
        let v = nums(&s["limits"][key], &format!("session: limits.{key}"))?;
        if v.len() != dofs {
            return Err(format!("session: limits.{key} has {} values for {dofs} DoF", v.len()));
        }
        arr[..dofs].copy_from_slice(&v);
    }
    let filter: WeightFilter =
        s["filter"].as_str().ok_or("session: filter")?.parse().map_err(|e| format!("session: {e}"))?;
    let start_blend = session_f64(s, &["start_blend_s"])?;
    let mut ctl = Controller::new(dofs, ControllerParams { limits, start_blend, filter });
    let mut models = rec.models.iter();
    let mut swap = |ctl: &mut Controller, alpha_s: Option<f64>| -> Result<(), String> {
        let (_, a, m) = models.next().ok_or("a swap without its /reblend/model message")?;
        let params = BlendParams { alpha_s: alpha_s.unwrap_or(*a), ..m.blend_params(filter) };
        let p = PreparedPolicy::with_params(m, params)?;
        ctl.command(RtCommand::Swap(Box::new(p))).0.map(|_| ()).map_err(|e| format!("the recorded model: {e}"))
    };
    // The state at the start: the model in force, then one tick holding at the recorded
    // setpoint with the recorded q.
    let begin = &s["begin"];
    // A fault's brake (decision 42) moves the command too: its velocity is not recorded.
    let began_moving =
        matches!(begin["state"].as_str(), Some("running") | Some("stopping") | Some("homing") | Some("fault"));
    if rec.models.first().is_some_and(|(tick, ..)| Some(*tick) == begin["tick"].as_u64()) {
        swap(&mut ctl, None)?;
    }
    let setpoint = nums(&begin["setpoint"], "session: begin.setpoint")?;
    let mut robot = ReplayRobot { dofs, measured: [0.0; MAX_DOF], link: 0, send: 0, commanding: true };
    robot.measured[..dofs.min(setpoint.len())].copy_from_slice(&setpoint[..dofs.min(setpoint.len())]);
    let q0 = nums(&begin["q"], "session: begin.q")?;
    let mut env = ReplayEnv((!q0.is_empty()).then(|| EnvUpdate::new(0, 0, &q0)));
    let period = 1.0 / session_f64(s, &["rate_hz"])?;
    ctl.tick(period, 0, &mut env, &mut robot);

    let mut ticks = Vec::with_capacity(rec.counts.ticks() as usize);
    for e in &rec.events {
        match e {
            Recorded::Command { what, value, metric, .. } => {
                let cmd = match what {
                    RecordedCommand::Swap => {
                        swap(&mut ctl, Some(*value))?;
                        continue;
                    }
                    RecordedCommand::Start => RtCommand::Start,
                    RecordedCommand::Stop => RtCommand::Stop,
                    RecordedCommand::Reset => RtCommand::Reset,
                    RecordedCommand::Home => RtCommand::Home,
                    RecordedCommand::SetAlphaS => RtCommand::SetAlphaS(*value),
                    RecordedCommand::SetMetric => {
                        RtCommand::SetMetric(Box::new(metric.clone().ok_or("set-metric without its metric")?))
                    }
                };
                let _ = ctl.command(cmd);
            }
            Recorded::Tick { tick, dt, link, send, commanding, measured, setpoint } => {
                if measured.len() != dofs || setpoint.len() != dofs {
                    return Err(format!(
                        "tick {tick}: {} measured and {} setpoint values for {dofs} DoF",
                        measured.len(),
                        setpoint.len()
                    ));
                }
                robot.measured[..dofs].copy_from_slice(measured);
                robot.link = *link;
                robot.send = *send;
                robot.commanding = *commanding;
                env.0 = rec.env.get(tick).map(|(seq, q)| EnvUpdate::new(*seq, 0, q));
                ctl.tick(*dt, 0, &mut env, &mut robot);
                ticks.push((*tick, ctl.setpoint()[..dofs].to_vec(), setpoint.clone()));
            }
        }
    }
    Ok(Replayed { ticks, began_moving })
}
