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
//! | `/reblend/tick` | tick | the time step, the link's result, command mode, the drives on, measured joints, setpoint, state, phase, strongest weights and targets |
//! | `/tf`, `/reblend/weights`, `/reblend/joints` | 20 ms of ticks ([`FOXGLOVE_HZ`]) | `foxglove.FrameTransforms` of both arms, the strongest weights, the joints against the limits: what `reblend view` shows |
//! | `/reblend/log` | state change | a `foxglove.Log` line |
//!
//! `log_time` and `publish_time` are wall-clock nanoseconds since the Unix epoch: the
//! `CLOCK_REALTIME` at the recording's start (the session's `start_unix_ns`) plus the run's
//! time since then (the sum of the ticks' time steps), so Foxglove shows when the run was and
//! a plot's axis is the robot's time. Replay reads the ticks from the messages, never the
//! log times.
//!
//! The writer ends a chunk right after the header and again after the session and model
//! messages, so a file cut later (a daemon killed, a full disk) keeps a readable start; a
//! write that fails says why (`no space left on device`). [`read`] walks the file's records
//! itself (`scan`), checking every length against what is left, and reads a file cut short up
//! to its last whole record; [`recover`] writes such a file's records out as a complete MCAP
//! (summary, indexes, footer) that every MCAP reader opens. [`read_file`] refuses anything
//! but a regular file of at most [`MAX_FILE_BYTES`].
//!
//! [`replay`] re-executes a recording offline: a fresh [`Controller`] with the recorded
//! limits, filter and α_s, the recorded model, and per tick the recorded time step,
//! measurement and link state, every command at the tick boundary it was applied at and
//! every environment update at the tick that applied it. The same code on the same inputs
//! makes the same floating-point operations, so the setpoints are bit-identical to the
//! recorded ones when the recording began at a hold (the state a replay can reconstruct:
//! see [`Replayed::began_moving`]).
#![deny(missing_docs)]

pub mod foxglove;
mod read;
mod recover;
mod replay;
mod scan;

pub use read::*;
pub use recover::*;
pub use replay::*;

use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Seek, Write};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use serde::Serialize;
use serde_json::{Value, json};

use foxglove as fx;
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

/// The topics on Foxglove's schemas beside them, as `reblend view` serves them
/// ([`foxglove`]): the arm's frames, the strongest weights and the joints
/// against the session's limits at [`FOXGLOVE_HZ`], and a log line at each state change.
/// Replay does not read them.
pub const FOXGLOVE_TOPICS: [&str; 4] = ["/tf", "/reblend/weights", "/reblend/joints", "/reblend/log"];

/// The rate of the Foxglove topics' samples \[Hz\] (the view's telemetry rate).
pub const FOXGLOVE_HZ: f64 = 50.0;

/// Every channel, in the order they are created: [`TOPICS`], then [`FOXGLOVE_TOPICS`].
const CHANNELS: usize = TOPICS.len() + FOXGLOVE_TOPICS.len();

fn topic_name(k: usize) -> &'static str {
    if k < TOPICS.len() { TOPICS[k] } else { FOXGLOVE_TOPICS[k - TOPICS.len()] }
}

/// The channel index of `topic`, if a recording has it.
pub(crate) fn channel_of(topic: &str) -> Option<usize> {
    (0..CHANNELS).find(|&k| topic_name(k) == topic)
}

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
                "rate_hz": {"type": "number"}, "dofs": {"type": "integer"}, "start_unix_ns": {"type": "integer"},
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
                "commanding": {"type": "boolean"}, "drives_on": {"type": "boolean"}, "state": {"type": "string"}, "phase": {"type": "number"},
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

/// Messages written per channel, in [`TOPICS`] then [`FOXGLOVE_TOPICS`] order.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts(pub [u64; CHANNELS]);

impl Counts {
    /// Ticks recorded.
    pub fn ticks(&self) -> u64 {
        self.0[TICK]
    }
}

impl std::fmt::Display for Counts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Foxglove's topics as one sum: the daemon's reply text has 256 bytes.
        let parts: Vec<String> = TOPICS.iter().zip(self.0).map(|(t, n)| format!("{t} {n}")).collect();
        let foxglove: u64 = self.0[TOPICS.len()..].iter().sum();
        write!(f, "{}, Foxglove {foxglove}", parts.join(", "))
    }
}

/// Writes the events of one recording.
pub struct Recorder<W: Write + Seek> {
    /// `None` once a write failed: the file is left as it was then (mcap's writer would
    /// otherwise rewrite the open chunk's header on drop, claiming records the disk never got).
    w: Option<mcap::Writer<W>>,
    /// The message being encoded (one buffer, reused).
    buf: Vec<u8>,
    failed: Option<String>,
    channels: [u16; CHANNELS],
    counts: Counts,
    /// Ticks between the Foxglove topics' samples.
    foxglove_every: u64,
    /// The controller as the Foxglove messages show it (the last tick's).
    shown: Option<ipc::Telemetry>,
    sequence: u32,
    time_ns: u64,
    start_unix_ns: u64,
    info: SessionInfo,
    model: Option<LoadedModel>,
    began: bool,
    ended: bool,
}

/// A `/reblend/tick` message (its schema is [`schema`]'s).
#[derive(Serialize)]
struct TickMessage<'a> {
    tick: u64,
    dt: f64,
    link: u32,
    send: u32,
    commanding: bool,
    drives_on: bool,
    state: &'static str,
    phase: f64,
    measured: &'a [f64],
    setpoint: &'a [f64],
    weights: TopWeights<'a>,
}

/// A tick's strongest weights: the entries, their weights now and their targets.
#[derive(Serialize)]
struct TopWeights<'a> {
    index: &'a [u32; ipc::TOP_WEIGHTS],
    now: &'a [f64; ipc::TOP_WEIGHTS],
    target: &'a [f64; ipc::TOP_WEIGHTS],
}

impl<W: Write + Seek> Recorder<W> {
    /// A recording into `w` of a daemon described by `info`, whose model in force is `model`;
    /// its log times count from now (`CLOCK_REALTIME`).
    pub fn new(w: W, info: SessionInfo, model: Option<LoadedModel>) -> Result<Self, String> {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        Self::with_start(w, info, model, u64::try_from(now.as_nanos()).unwrap_or(u64::MAX))
    }

    /// As [`Recorder::new`], with the wall-clock time of the recording's start given \[ns since
    /// the Unix epoch\]. The header, schemas and channels are written out at once (a file that
    /// cannot be written fails here, saying why).
    pub fn with_start(w: W, info: SessionInfo, model: Option<LoadedModel>, start_unix_ns: u64) -> Result<Self, String> {
        let mut w = mcap::Writer::new(w).map_err(|e| mcap_error("MCAP", e))?;
        let setup = |w: &mut mcap::Writer<W>| -> Result<[u16; CHANNELS], String> {
            let mut channels = [0u16; CHANNELS];
            for (k, channel) in channels.iter_mut().enumerate() {
                let topic = topic_name(k);
                let (name, text) = if k < TOPICS.len() {
                    (format!("reblend.{}", &topic["/reblend/".len()..]), schema(k))
                } else {
                    let name = fx::TOPICS.iter().find(|t| t.0 == topic).map_or("", |t| t.1);
                    (name.to_string(), fx::schema(name).unwrap_or_default())
                };
                let schema = w
                    .add_schema(&name, "jsonschema", text.to_string().as_bytes())
                    .map_err(|e| mcap_error("MCAP schema", e))?;
                *channel = w
                    .add_channel(schema, topic, "json", &BTreeMap::new())
                    .map_err(|e| mcap_error("MCAP channel", e))?;
            }
            w.flush().map_err(|e| mcap_error("MCAP flush", e))?;
            Ok(channels)
        };
        let channels = match setup(&mut w) {
            Ok(c) => c,
            Err(e) => {
                drop(w.into_inner()); // as it is: no chunk header rewritten on drop
                return Err(e);
            }
        };
        Ok(Self {
            w: Some(w),
            buf: Vec::new(),
            failed: None,
            channels,
            counts: Counts::default(),
            foxglove_every: (info.rate_hz / FOXGLOVE_HZ).round().max(1.0) as u64,
            shown: None,
            sequence: 0,
            time_ns: 0,
            start_unix_ns,
            info,
            model,
            began: false,
            ended: false,
        })
    }

    fn put(&mut self, channel: usize, v: &impl Serialize) -> Result<(), String> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[channel],
            sequence: self.sequence,
            log_time: self.start_unix_ns.saturating_add(self.time_ns),
            publish_time: self.start_unix_ns.saturating_add(self.time_ns),
        };
        // One buffer for every message: a tick's costs no allocation.
        let mut data = std::mem::take(&mut self.buf);
        data.clear();
        let encoded = serde_json::to_writer(&mut data, v).map_err(|e| format!("encoding a message: {e}"));
        let written = encoded.and_then(|()| self.mcap("MCAP write", |w| w.write_to_known_channel(&header, &data)));
        self.buf = data;
        written?;
        self.counts.0[channel] += 1;
        Ok(())
    }

    /// The Foxglove topics at tick `now.tick` (the controller was `before` a tick earlier).
    fn put_foxglove(&mut self, before: &ipc::Telemetry, now: &ipc::Telemetry) -> Result<(), String> {
        let stamp = self.start_unix_ns.saturating_add(self.time_ns);
        let base = TOPICS.len();
        if now.tick.is_multiple_of(self.foxglove_every) {
            self.put(base, &fx::frame_transforms(now, stamp))?;
            self.put(base + 1, &fx::weights(now, stamp))?;
            let limits = self.info.limits;
            self.put(base + 2, &fx::joints(now, stamp, &limits))?;
        }
        if before.state != now.state {
            for line in fx::transitions(Some(before), now, stamp) {
                self.put(base + 3, &line)?;
            }
        }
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
                    "rate_hz": self.info.rate_hz, "dofs": d, "start_unix_ns": self.start_unix_ns,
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
                self.shown = Some(*status);
                self.began = true;
                // The session and model in a chunk of their own, on the disk now: a file cut
                // later still holds what a replay needs first.
                self.flush()?;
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
                if ok
                    && matches!(what, RecordedCommand::Swap | RecordedCommand::SetAlphaS)
                    && let Some(t) = &mut self.shown
                {
                    t.alpha_s = value;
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
                drives_on,
                ref measured,
                ref setpoint,
                state,
                phase,
                ref top_index,
                ref top_weight,
                ref top_target,
            } => {
                self.time_ns = self.time_ns.saturating_add((dt * 1e9).round() as u64);
                let d = self.info.dofs.min(MAX_DOF);
                let v = TickMessage {
                    tick,
                    dt,
                    link,
                    send,
                    commanding,
                    drives_on,
                    state: state_name(state),
                    phase,
                    measured: &measured[..d],
                    setpoint: &setpoint[..d],
                    weights: TopWeights { index: top_index, now: top_weight, target: top_target },
                };
                self.put(TICK, &v)?;
                if let Some(mut t) = self.shown {
                    let before = t;
                    (t.tick, t.dofs, t.measured, t.setpoint, t.state, t.phase) =
                        (tick, d as u32, *measured, *setpoint, state, phase);
                    // The command's velocity and its change, as the controller reports them.
                    let per_s = |x: f64| if dt > 0.0 { x / dt } else { 0.0 };
                    for (j, (v, a)) in t.velocity.iter_mut().zip(&mut t.acceleration).enumerate().take(d) {
                        *v = per_s(setpoint[j] - before.setpoint[j]);
                        *a = per_s(*v - before.velocity[j]);
                    }
                    (t.top_index, t.top_weight, t.top_target) = (*top_index, *top_weight, *top_target);
                    self.put_foxglove(&before, &t)?;
                    self.shown = Some(t);
                }
            }
            RecordEvent::End { .. } => self.ended = true,
        }
        Ok(())
    }

    /// Ends the current chunk and writes it out, so a daemon killed later loses only what
    /// came after (see [`FLUSH_EVERY`]).
    pub fn flush(&mut self) -> Result<(), String> {
        self.mcap("MCAP flush", |w| w.flush())
    }

    /// Runs `f` on the writer; after its first error the writer is let go of, untouched.
    fn mcap<T>(
        &mut self,
        what: &str,
        f: impl FnOnce(&mut mcap::Writer<W>) -> mcap::McapResult<T>,
    ) -> Result<T, String> {
        let Some(w) = self.w.as_mut() else {
            return Err(self.failed.clone().unwrap_or_else(|| "the recording failed earlier".into()));
        };
        f(w).map_err(|e| {
            let msg = mcap_error(what, e);
            self.failed = Some(msg.clone());
            if let Some(w) = self.w.take() {
                drop(w.into_inner());
            }
            msg
        })
    }

    /// Finishes the file (summary, indexes) and returns what it holds.
    pub fn finish(mut self) -> Result<Counts, String> {
        self.mcap("MCAP finish", |w| w.finish().map(|_| ()))?;
        Ok(self.counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    const START: u64 = 1_766_000_000_000_000_000;

    fn info(vel0: f64) -> SessionInfo {
        let mut limits = JointLimits::lwr4(1.0);
        limits.vel_max[0] = vel0;
        SessionInfo { instance: "unit".into(), rate_hz: 1000.0, dofs: 7, limits, start_blend_s: 0.5 }
    }

    fn status() -> ipc::Telemetry {
        let mut s = ipc::Telemetry::empty();
        s.alpha_s = 1.0;
        s.filter = WeightFilter::First.code();
        s.state = ControllerState::Ready as u32;
        s
    }

    /// The recording's own topics open in Foxglove too: its JSON-schema parser takes them.
    #[test]
    fn foxgloves_json_schema_parser_takes_the_recordings_own_schemas() {
        for (topic, name) in TOPICS.iter().enumerate() {
            crate::foxglove::tests::foxglove_parses(&schema(topic), name).unwrap();
        }
    }

    /// A recording of `ticks` ticks holding still, a chunk ended every `every` ticks, into `w`.
    fn write_into<W: Write + Seek>(w: W, vel0: f64, ticks: u64, every: u64) -> Result<Counts, String> {
        write_noting(w, vel0, ticks, every, &mut false)
    }

    /// As `write_into`, noting in `began` that the session was written.
    fn write_noting<W: Write + Seek>(
        w: W,
        vel0: f64,
        ticks: u64,
        every: u64,
        began: &mut bool,
    ) -> Result<Counts, String> {
        let mut r = Recorder::with_start(w, info(vel0), None, START)?;
        r.write(&RecordEvent::Begin { tick: 10, status: status() })?;
        *began = true;
        for k in 0..ticks {
            r.write(&RecordEvent::Tick {
                tick: 11 + k,
                dt: 0.001,
                link: 0,
                send: 0,
                commanding: true,
                drives_on: true,
                measured: [0.0; MAX_DOF],
                setpoint: [0.0; MAX_DOF],
                state: ControllerState::Ready as u32,
                phase: 0.0,
                top_index: [0; ipc::TOP_WEIGHTS],
                top_weight: [0.0; ipc::TOP_WEIGHTS],
                top_target: [0.0; ipc::TOP_WEIGHTS],
            })?;
            if (k + 1) % every == 0 {
                r.flush()?;
            }
        }
        r.write(&RecordEvent::End { tick: 11 + ticks })?;
        r.finish()
    }

    fn recording(ticks: u64) -> Vec<u8> {
        let mut c = Cursor::new(Vec::new());
        write_into(&mut c, 1.0, ticks, 100).unwrap();
        c.into_inner()
    }

    /// `read`, with panics left to fail the test (read catches them).
    fn read_raw(bytes: &[u8]) -> Result<Recording, String> {
        read_inner(bytes)
    }

    #[test]
    fn a_recording_reads_and_replays() {
        let rec = read(&recording(300)).unwrap();
        assert_eq!(rec.counts.ticks(), 300);
        assert!(rec.cut_short.is_none());
        assert_eq!(replay(&rec).unwrap().ticks.len(), 300);
    }

    /// Item 6: the log times are wall-clock (the start's CLOCK_REALTIME plus the run's time).
    #[test]
    fn the_foxglove_topics_are_written_beside_at_50_hz_on_foxgloves_schemas() {
        let bytes = recording(1000);
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let names: Vec<&str> =
            summary.channels.values().filter_map(|c| c.schema.as_ref().map(|s| s.name.as_str())).collect();
        for name in ["foxglove.FrameTransforms", "foxglove.Log", "reblend.Weights"] {
            assert!(names.contains(&name), "{names:?}");
        }
        let rec = read(&bytes).unwrap();
        // The ticks at 1 kHz, their frames every 20th.
        assert_eq!(rec.counts.ticks(), 1000);
        assert_eq!(rec.counts.0[TOPICS.len()], 50);
        assert_eq!(rec.counts.0[TOPICS.len() + 1], 50);
        assert_eq!(rec.counts.0[TOPICS.len() + 2], 50);
        let tf =
            mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).find(|m| m.channel.topic == "/tf").unwrap();
        let v: Value = serde_json::from_slice(&tf.data).unwrap();
        assert_eq!(v["transforms"].as_array().unwrap().len(), 2 * 9);
        assert_eq!(v["transforms"][0]["timestamp"], json!(fx::time(tf.log_time)));
        // Log times never go back, whichever topic.
        let times: Vec<u64> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap().log_time).collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn log_times_are_wall_clock_nanoseconds() {
        let bytes = recording(50);
        let times: Vec<u64> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap().log_time).collect();
        assert_eq!(times[0], START);
        assert_eq!(*times.last().unwrap(), START + 50 * 1_000_000);
        let rec = read(&bytes).unwrap();
        assert_eq!(rec.session["start_unix_ns"], START);
        // A recorder started now says so: within a minute of the clock.
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64;
        let mut c = Cursor::new(Vec::new());
        let mut r = Recorder::new(&mut c, info(1.0), None).unwrap();
        r.write(&RecordEvent::Begin { tick: 1, status: status() }).unwrap();
        r.finish().unwrap();
        let t = mcap::MessageStream::new(c.get_ref()).unwrap().next().unwrap().unwrap().log_time;
        assert!(t.abs_diff(now) < 60_000_000_000, "{t} vs {now}");
    }

    /// A disk that fills after `cap` bytes.
    struct Full {
        c: Cursor<Vec<u8>>,
        cap: u64,
    }
    impl Write for Full {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            let room = self.cap.saturating_sub(self.c.position()) as usize;
            if room == 0 {
                return Err(std::io::Error::from_raw_os_error(28));
            }
            self.c.write(&b[..b.len().min(room)])
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl Seek for Full {
        fn seek(&mut self, p: std::io::SeekFrom) -> std::io::Result<u64> {
            self.c.seek(p)
        }
    }

    /// Item 4: on a full disk the error says so, and what was written before reads back (the
    /// session's chunk was on the disk before the ticks).
    #[test]
    fn a_full_disk_is_named_and_leaves_a_readable_start() {
        let whole = {
            let mut c = Cursor::new(Vec::new());
            write_into(&mut c, 1.0, 3000, 1000).unwrap();
            c.into_inner().len() as u64
        };
        let mut kept = 0;
        for cap in [300, 3000, 6000, 20_000, 100_000, whole / 2, whole - 100] {
            let mut full = Full { c: Cursor::new(Vec::new()), cap };
            let mut begun = false;
            let e = write_noting(&mut full, 1.0, 3000, 1000, &mut begun).unwrap_err();
            assert!(e.contains("no space left on device"), "cap {cap}: {e}");
            let bytes = full.c.into_inner();
            match read_raw(&bytes) {
                Ok(rec) => {
                    match rec.cut_short.as_deref() {
                        Some(cut) => assert!(cut.contains("cut short"), "{cut}"),
                        // The disk filled in the summary, after the data end: all is there.
                        None => assert_eq!(rec.counts.ticks(), 3000, "cap {cap}"),
                    }
                    replay(&rec).unwrap();
                    kept += 1;
                }
                Err(e) => {
                    assert!(!begun, "cap {cap}: the session was on the disk, yet: {e}");
                    assert!(e.contains("cut short"), "cap {cap}: {e}");
                }
            }
        }
        assert!(kept >= 5, "{kept}");
    }

    /// Item 4: a file cut at any byte reads what it holds or says it is cut short; never a panic.
    #[test]
    fn a_file_cut_anywhere_reads_or_says_it_is_cut_short() {
        let bytes = recording(400);
        let session_end = {
            // The end of the chunk holding the session: every cut after it reads.
            let mut c = Cursor::new(Vec::new());
            let mut r = Recorder::with_start(&mut c, info(1.0), None, START).unwrap();
            r.write(&RecordEvent::Begin { tick: 10, status: status() }).unwrap();
            std::mem::forget(r);
            c.get_ref().len()
        };
        for at in (0..bytes.len()).step_by(37) {
            match read_raw(&bytes[..at]) {
                Ok(rec) => {
                    assert!(at >= session_end || rec.cut_short.is_some());
                    replay(&rec).unwrap();
                }
                Err(e) => {
                    assert!(at < session_end, "cut at {at}: {e}");
                    assert!(e.contains("cut short"), "cut at {at}: {e}");
                }
            }
        }
    }

    fn put_u64(b: &mut [u8], at: usize, v: u64) {
        b[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }

    /// The offsets of the file's top-level records.
    fn records(bytes: &[u8]) -> Vec<(usize, u8)> {
        let mut out = Vec::new();
        let mut pos = 8;
        while pos + 9 <= bytes.len() {
            out.push((pos, bytes[pos]));
            pos += 9 + u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        }
        out
    }

    /// Item 1: lengths near 2^64 (mcap 0.26 wrapped them and panicked) and other damage are
    /// errors.
    #[test]
    fn damaged_lengths_are_errors_not_panics() {
        let bytes = recording(400);
        let recs = records(&bytes);
        let mut n = 0;
        for &(pos, op) in &recs {
            for v in [u64::MAX - 8, u64::MAX - 30, 1 << 63, (1 << 62) + 5] {
                let mut b = bytes.clone();
                put_u64(&mut b, pos + 1, v);
                let r = read_raw(&b);
                if op == 0x06 {
                    assert!(r.is_err(), "chunk at {pos} with length {v}: read");
                }
                n += 1;
                // Inside the chunk: its records' lengths and sizes.
                if op == 0x06 {
                    for off in [9 + 16, 9 + 32, 9 + 40, 9 + 49] {
                        let mut b = bytes.clone();
                        put_u64(&mut b, pos + off, v);
                        let _ = read_raw(&b).err().unwrap_or_else(|| panic!("chunk at {pos}, +{off} = {v}: read"));
                    }
                }
            }
        }
        assert!(n > 10);
        // Every byte flipped somewhere in the first 4 KiB: an answer, never a panic.
        for at in 0..bytes.len().min(4096) {
            let mut b = bytes.clone();
            b[at] ^= 0xFF;
            if let Ok(rec) = read_raw(&b) {
                let _ = replay_inner(&rec);
            }
        }
    }

    /// Item 1: limits that would panic the limiter (f64::clamp) are refused when read.
    #[test]
    fn a_negative_velocity_limit_is_refused() {
        let mut c = Cursor::new(Vec::new());
        write_into(&mut c, -1.0, 10, 100).unwrap();
        let e = read_raw(c.get_ref()).unwrap_err();
        assert!(e.contains("vel_max[0]") && e.contains("positive"), "{e}");
        // And a hand-made recording is checked again by replay.
        let mut rec = read(&recording(10)).unwrap();
        rec.session["limits"]["acc_max"][3] = json!(-2.0);
        assert!(replay_inner(&rec).unwrap_err().contains("acc_max[3]"));
        rec.session["limits"]["acc_max"][3] = json!(1.0);
        rec.session["dofs"] = json!(1u64 << 40);
        assert!(replay_inner(&rec).unwrap_err().contains("dofs"));
    }

    /// Item 6: a cut file recovered is a complete MCAP: the summary-using reader opens it,
    /// and it replays as the cut file does.
    #[test]
    fn a_cut_file_recovers_into_a_complete_mcap() {
        let bytes = recording(3000);
        let cut = &bytes[..bytes.len() * 2 / 3];
        assert!(mcap::Summary::read(cut).is_err() || mcap::Summary::read(cut).unwrap().is_none());
        let rec = read(cut).unwrap();
        assert!(rec.cut_short.is_some());
        let mut out = Cursor::new(Vec::new());
        let r = recover(cut, &mut out).unwrap();
        assert_eq!(r.counts, rec.counts);
        let out = out.into_inner();
        let summary = mcap::Summary::read(&out).unwrap().expect("a summary");
        let stats = summary.stats.as_ref().expect("statistics");
        let total: u64 = rec.counts.0.iter().sum();
        assert_eq!(stats.message_count, total);
        let mut streamed = 0;
        for index in &summary.chunk_indexes {
            for m in summary.stream_chunk(&out, index).unwrap() {
                let m = m.unwrap();
                assert!(m.log_time >= START);
                streamed += 1;
            }
        }
        assert_eq!(streamed, total);
        let back = read(&out).unwrap();
        assert!(back.cut_short.is_none());
        let (a, b) = (replay(&rec).unwrap(), replay(&back).unwrap());
        assert_eq!(a.ticks, b.ticks);
    }

    /// The seed of the `recording` fuzz target: `REBLEND_FUZZ_SEED=DIR cargo test -p
    /// reblend-record -- --ignored write_fuzz_seeds`.
    #[test]
    #[ignore]
    fn write_fuzz_seeds() {
        let dir = std::path::PathBuf::from(std::env::var("REBLEND_FUZZ_SEED").unwrap());
        let bytes = recording(20);
        std::fs::write(dir.join("synthetic.mcap"), &bytes).unwrap();
        std::fs::write(dir.join("synthetic-cut.mcap"), &bytes[..bytes.len() * 3 / 4]).unwrap();
    }
}
