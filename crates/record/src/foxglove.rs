//! The daemon's telemetry as Foxglove messages: JSON on Foxglove's well-known schemas
//! (`foxglove.FrameTransforms`, `foxglove.SceneUpdate`, `foxglove.Log`), which its 3D,
//! Log and Plot panels read, and reblend's own plot-friendly messages. `reblend view`
//! serves them live and `reblend record` writes them into recordings, so a recording opens
//! in Foxglove as the live view does (the same topics, schemas and message builders).
//!
//! The arm's frames follow the URDF in `docs/foxglove/lwr4plus.urdf`
//! ([`reblend_lwr::urdf`]): `world` → `lwr_link_0` → … → `lwr_link_7` → `lwr_flange`, from
//! the measured joints, and the same tree under `cmd/` from the commanded ones.

use serde::Serialize;
use serde_json::{Value, json};

use reblend_ipc::{self as ipc, Telemetry};
use reblend_lwr::kinematics::{self, JOINTS};
use reblend_lwr::urdf;

/// The topics and their schema names, in the order a viewer advertises them.
pub const TOPICS: [(&str, &str); 8] = [
    ("/tf", "foxglove.FrameTransforms"),
    ("/scene", "foxglove.SceneUpdate"),
    ("/reblend/world", "reblend.World"),
    ("/reblend/log", "foxglove.Log"),
    ("/reblend/joints", "reblend.Joints"),
    ("/reblend/weights", "reblend.Weights"),
    ("/reblend/loop", "reblend.Loop"),
    ("/reblend/env_state", "reblend.EnvState"),
];

/// The prefix of the commanded arm's frames.
pub const COMMANDED: &str = "cmd/";

/// A Foxglove `time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: u64,
    /// Nanoseconds past `sec`.
    pub nsec: u64,
}

/// A Foxglove `time` from nanoseconds since the Unix epoch.
pub fn time(ns: u64) -> Time {
    Time { sec: ns / 1_000_000_000, nsec: ns % 1_000_000_000 }
}

/// A Foxglove `Vector3`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

impl From<glam::DVec3> for Vector3 {
    fn from(v: glam::DVec3) -> Self {
        Self { x: v.x, y: v.y, z: v.z }
    }
}

/// A Foxglove `Quaternion`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

impl From<glam::DQuat> for Quaternion {
    fn from(q: glam::DQuat) -> Self {
        Self { x: q.x, y: q.y, z: q.z, w: q.w }
    }
}

/// A pose (position and orientation).
pub fn pose(position: glam::DVec3, orientation: glam::DQuat) -> Value {
    json!({ "position": Vector3::from(position), "orientation": Quaternion::from(orientation) })
}

/// A Foxglove `FrameTransform`: `child_frame_id`'s frame in `parent_frame_id`'s.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Transform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: &'static str,
    translation: Vector3,
    rotation: Quaternion,
}

/// The frames of the arm's tree, `world` first: the links, then the flange.
type Frames = [&'static str; JOINTS + 3];

/// The measured arm's frames.
const MEASURED_FRAMES: Frames = [
    "world",
    urdf::LINKS[0],
    urdf::LINKS[1],
    urdf::LINKS[2],
    urdf::LINKS[3],
    urdf::LINKS[4],
    urdf::LINKS[5],
    urdf::LINKS[6],
    urdf::LINKS[7],
    urdf::FLANGE,
];

/// The commanded arm's frames: the measured ones' names under [`COMMANDED`].
const COMMANDED_FRAMES: Frames = [
    "world",
    "cmd/lwr_link_0",
    "cmd/lwr_link_1",
    "cmd/lwr_link_2",
    "cmd/lwr_link_3",
    "cmd/lwr_link_4",
    "cmd/lwr_link_5",
    "cmd/lwr_link_6",
    "cmd/lwr_link_7",
    "cmd/lwr_flange",
];

/// Transforms per arm: `world` → link 0 → … → link 7 → flange.
const PER_ARM: usize = JOINTS + 2;

/// Transform `k` of the arm at `joints` whose frames are `frames` (0: `world` to the base;
/// 1 to 7: joint `k`; 8: the last link to the flange).
fn arm_transform(k: usize, joints: &[f64; JOINTS], frames: &Frames, timestamp: Time) -> Transform {
    let t = match k {
        1..=JOINTS => kinematics::link_transform(k - 1, joints[k - 1]),
        _ => glam::DAffine3::IDENTITY,
    };
    let (_, rotation, translation) = t.to_scale_rotation_translation();
    Transform {
        timestamp,
        parent_frame_id: frames[k],
        child_frame_id: frames[k + 1],
        translation: translation.into(),
        rotation: rotation.into(),
    }
}

/// The telemetry's 7 joints of `values` (zeros past the DoF in use).
fn seven(t: &Telemetry, values: &[f64; ipc::MAX_DOF]) -> [f64; JOINTS] {
    let n = (t.dofs as usize).min(JOINTS);
    let mut out = [0.0; JOINTS];
    out[..n].copy_from_slice(&values[..n]);
    out
}

/// The pose in `world` of `frame`, composed from a `/tf` message's transforms (each
/// frame's from its parent, walked up to `world`); `None` if the chain breaks or loops.
pub fn pose_in_world(tf: &Value, frame: &str) -> Option<glam::DAffine3> {
    let all = tf["transforms"].as_array()?;
    let (mut pose, mut frame) = (glam::DAffine3::IDENTITY, frame);
    for _ in 0..=all.len() {
        if frame == "world" {
            return Some(pose);
        }
        let t = all.iter().find(|t| t["child_frame_id"] == frame)?;
        let g = |v: &Value, k: &str| v[k].as_f64();
        let (p, r) = (&t["translation"], &t["rotation"]);
        let rotation = glam::DQuat::from_xyzw(g(r, "x")?, g(r, "y")?, g(r, "z")?, g(r, "w")?);
        let translation = glam::DVec3::new(g(p, "x")?, g(p, "y")?, g(p, "z")?);
        pose = glam::DAffine3::from_rotation_translation(rotation, translation) * pose;
        frame = t["parent_frame_id"].as_str()?;
    }
    None
}

/// `/tf` (`foxglove.FrameTransforms`): both arms, measured and commanded.
#[derive(Debug, Clone, Serialize)]
pub struct FrameTransforms {
    transforms: [Transform; 2 * PER_ARM],
}

/// `/tf`: both arms, measured and commanded, at `stamp_ns`.
pub fn frame_transforms(t: &Telemetry, stamp_ns: u64) -> FrameTransforms {
    let (measured, commanded, timestamp) = (seven(t, &t.measured), seven(t, &t.setpoint), time(stamp_ns));
    FrameTransforms {
        transforms: std::array::from_fn(|k| match k {
            0..PER_ARM => arm_transform(k, &measured, &MEASURED_FRAMES, timestamp),
            _ => arm_transform(k - PER_ARM, &commanded, &COMMANDED_FRAMES, timestamp),
        }),
    }
}

/// `/reblend/joints` (`reblend.Joints`).
#[derive(Debug, Clone, Serialize)]
pub struct Joints<'a> {
    timestamp: Time,
    tick: u64,
    name: &'static [&'static str],
    measured: &'a [f64],
    setpoint: &'a [f64],
    tracking_error: ErrorOf<'a>,
    velocity: &'a [f64],
    acceleration: &'a [f64],
    position_min: &'a [f64],
    position_max: &'a [f64],
    velocity_limit: &'a [f64],
    acceleration_limit: &'a [f64],
}

/// The tracking error, setpoint − measured, written as an array.
#[derive(Debug, Clone)]
struct ErrorOf<'a> {
    setpoint: &'a [f64],
    measured: &'a [f64],
}

impl Serialize for ErrorOf<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.setpoint.iter().zip(self.measured).map(|(c, m)| c - m))
    }
}

/// `/reblend/joints`: per joint, measured against commanded, and the command's velocity
/// and acceleration beside the daemon's `limits` (the URDF's joints; a DoF past them is
/// left out).
pub fn joints<'a>(t: &'a Telemetry, stamp_ns: u64, limits: &'a reblend_lwr::limits::JointLimits) -> Joints<'a> {
    let n = (t.dofs as usize).min(JOINTS);
    Joints {
        timestamp: time(stamp_ns),
        tick: t.tick,
        name: &urdf::JOINT_NAMES[..n],
        measured: &t.measured[..n],
        setpoint: &t.setpoint[..n],
        tracking_error: ErrorOf { setpoint: &t.setpoint[..n], measured: &t.measured[..n] },
        velocity: &t.velocity[..n],
        acceleration: &t.acceleration[..n],
        position_min: &limits.pos_min[..n],
        position_max: &limits.pos_max[..n],
        velocity_limit: &limits.vel_max[..n],
        acceleration_limit: &limits.acc_max[..n],
    }
}

/// `/reblend/weights` (`reblend.Weights`).
#[derive(Debug, Clone, Serialize)]
pub struct Weights {
    timestamp: Time,
    tick: u64,
    phase: f64,
    alpha_s: f64,
    filter: &'static str,
    index: Top<u32>,
    weight: Top<f64>,
    target: Top<f64>,
}

/// The first `n` of the strongest entries' values.
#[derive(Debug, Clone)]
struct Top<T> {
    values: [T; ipc::TOP_WEIGHTS],
    n: usize,
}

impl<T: Serialize> Serialize for Top<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(&self.values[..self.n])
    }
}

/// `/reblend/weights`: the strongest entries, their weights now and their targets.
pub fn weights(t: &Telemetry, stamp_ns: u64) -> Weights {
    let (mut index, mut weight, mut target) = ([0; ipc::TOP_WEIGHTS], [0.0; ipc::TOP_WEIGHTS], [0.0; ipc::TOP_WEIGHTS]);
    let mut n = 0;
    for (k, (i, w, g)) in reblend_client::top_weights(t).take(ipc::TOP_WEIGHTS).enumerate() {
        (index[k], weight[k], target[k], n) = (i, w, g, k + 1);
    }
    Weights {
        timestamp: time(stamp_ns),
        tick: t.tick,
        phase: t.phase,
        alpha_s: t.alpha_s,
        filter: reblend_client::filter_name(t),
        index: Top { values: index, n },
        weight: Top { values: weight, n },
        target: Top { values: target, n },
    }
}

/// `/reblend/loop`: the tick's wake-up latency, compute time and their sum (under robot
/// pacing: from the measurement's send to the command's), and the loop's counters;
/// `view_dropped` counts telemetry samples the consumer (the view) never saw.
pub fn loop_stats(t: &Telemetry, stamp_ns: u64, view_dropped: u64) -> Value {
    json!({
        "timestamp": time(stamp_ns), "tick": t.tick, "state": reblend_client::state_name(t),
        "wake_latency_us": t.wake_latency_ns as f64 / 1e3, "compute_us": t.compute_ns as f64 / 1e3,
        "round_trip_us": (t.wake_latency_ns as f64 + t.compute_ns as f64) / 1e3,
        "missed_periods": t.missed_periods, "rt_allocations": t.rt_allocations,
        "limited_ticks": t.limited_ticks, "faults": t.faults, "view_dropped": view_dropped,
    })
}

/// `/reblend/env_state`: the environment state in force and the env counters.
pub fn env_state(t: &Telemetry, stamp_ns: u64) -> Value {
    json!({
        "timestamp": time(stamp_ns), "tick": t.tick, "q": reblend_client::state_q(t),
        "received": t.env_received, "applied": t.env_applied, "rejected": t.env_rejected,
        "superseded": t.env_superseded, "dropped": t.env_dropped,
        "last_reject": ipc::RejectReason::from_code(t.last_reject).map_or("unknown", ipc::RejectReason::describe),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({ "r": r, "g": g, "b": b, "a": a })
}

fn entity(id: &str, frame: &str, stamp: Time, shapes: (&str, Value)) -> Value {
    let mut e = json!({
        "timestamp": stamp, "frame_id": frame, "id": id, "lifetime": { "sec": 1, "nsec": 0 },
        "frame_locked": true, "cubes": [], "cylinders": [], "spheres": [],
    });
    e[shapes.0] = json!([shapes.1]);
    e
}

fn cylinder(base: glam::DVec3, axis: glam::DVec3, radius: f64, height: f64, rgba: Value) -> Value {
    let axis = axis.normalize_or(glam::DVec3::Z);
    let orientation = glam::DQuat::from_rotation_arc(glam::DVec3::Z, axis);
    json!({
        "pose": pose(base + axis * (height / 2.0), orientation),
        "size": Vector3::from(glam::DVec3::new(2.0 * radius, 2.0 * radius, height)),
        "bottom_scale": 1.0, "top_scale": 1.0, "color": rgba,
    })
}

/// `/scene`: the table, the reaching target, cup A on the flange and cup B, from lwr-sim's
/// world (each entity lives 1 s unless renewed, so a world that ends leaves nothing behind).
pub fn scene(w: &ipc::WorldView, stamp_ns: u64) -> Value {
    let stamp = time(stamp_ns);
    let v = glam::DVec3::from_array;
    let id = glam::DQuat::IDENTITY;
    let table = json!({ "pose": pose(v(w.table_center), id), "size": Vector3::from(v(w.table_size)), "color": color(0.6, 0.45, 0.3, 1.0) });
    let mut entities = vec![entity("table", "world", stamp, ("cubes", table))];
    if w.target_valid == 1 {
        let size = Vector3::from(glam::DVec3::splat(0.03));
        let target = json!({ "pose": pose(v(w.target), id), "size": size, "color": color(0.9, 0.1, 0.1, 1.0) });
        entities.push(entity("target", "world", stamp, ("spheres", target)));
    }
    if w.cups_valid == 1 {
        let a = cylinder(v(w.cup_a_base), v(w.cup_a_axis), w.cup_a_radius, w.cup_a_height, color(0.9, 0.8, 0.2, 0.8));
        entities.push(entity("cup_a", urdf::FLANGE, stamp, ("cylinders", a)));
        let b = cylinder(v(w.cup_b_base), glam::DVec3::Z, w.cup_b_radius, w.cup_b_height, color(0.2, 0.4, 0.9, 0.6));
        entities.push(entity("cup_b", "world", stamp, ("cylinders", b)));
    }
    json!({ "deletions": [], "entities": entities })
}

/// `/reblend/world`: the world's clock and where the corn is (the balance as a client reads
/// it, and the truth beside it).
pub fn world(w: &ipc::WorldView, stamp_ns: u64) -> Value {
    let kind = match w.kind {
        1 => "reach-target",
        2 => "pour",
        _ => "none",
    };
    json!({
        "timestamp": time(stamp_ns), "kind": kind, "cycle": w.cycle, "world_time_s": w.world_time_s,
        "target": w.target, "cup_b": w.cup_b_base, "balance_kg": w.balance_kg, "left_kg": w.left_kg,
        "caught_kg": w.caught_kg, "spilled_kg": w.spilled_kg,
    })
}

/// Foxglove's log levels.
#[derive(Debug, Clone, Copy)]
pub enum Level {
    /// Information.
    Info = 2,
    /// A warning.
    Warning = 3,
    /// An error.
    Error = 4,
}

/// `/reblend/log`: one line.
pub fn log(level: Level, message: &str, stamp_ns: u64) -> Value {
    json!({ "timestamp": time(stamp_ns), "level": level as u32, "message": message, "name": "reblendd", "file": "", "line": 0 })
}

/// The log lines a change from `before` to `now` makes: a state transition, a new fault
/// (with its cause), a new rejected env update (with why).
pub fn transitions(before: Option<&Telemetry>, now: &Telemetry, stamp_ns: u64) -> Vec<Value> {
    let mut out = Vec::new();
    let Some(b) = before else {
        out.push(log(Level::Info, &format!("state {} (tick {})", reblend_client::state_name(now), now.tick), stamp_ns));
        return out;
    };
    if b.state != now.state {
        let text = format!(
            "state {} → {} (tick {})",
            reblend_client::state_name(b),
            reblend_client::state_name(now),
            now.tick
        );
        out.push(log(Level::Info, &text, stamp_ns));
    }
    if now.faults > b.faults {
        out.push(log(Level::Error, &format!("fault: {}", now.last_fault.describe()), stamp_ns));
    }
    if now.env_rejected > b.env_rejected {
        out.push(log(
            Level::Warning,
            &format!(
                "env update rejected: {}",
                ipc::RejectReason::from_code(now.last_reject).map_or("unknown", ipc::RejectReason::describe)
            ),
            stamp_ns,
        ));
    }
    out
}

/// A JSON Schema's text for each topic's schema name (Foxglove's well-known schemas for
/// the fields reblend writes; its panels go by the name).
pub fn schema(name: &str) -> Option<Value> {
    let num = json!({ "type": "number" });
    let int = json!({ "type": "integer" });
    let text = json!({ "type": "string" });
    let nums = json!({ "type": "array", "items": num });
    let t = json!({ "type": "object", "properties": { "sec": int, "nsec": int } });
    let v3 = json!({ "type": "object", "properties": { "x": num, "y": num, "z": num } });
    let q4 = json!({ "type": "object", "properties": { "x": num, "y": num, "z": num, "w": num } });
    let pose = json!({ "type": "object", "properties": { "position": v3, "orientation": q4 } });
    let color = json!({ "type": "object", "properties": { "r": num, "g": num, "b": num, "a": num } });
    let object = |title: &str, properties: Value| json!({ "title": title, "type": "object", "properties": properties });
    Some(match name {
        "foxglove.FrameTransforms" => object(
            name,
            json!({ "transforms": { "type": "array", "items": {
            "type": "object", "properties": { "timestamp": t, "parent_frame_id": text, "child_frame_id": text,
                "translation": v3, "rotation": q4 } } } }),
        ),
        "foxglove.SceneUpdate" => {
            let shape = json!({ "type": "array", "items": { "type": "object", "properties": {
                "pose": pose, "size": v3, "color": color, "bottom_scale": num, "top_scale": num } } });
            let entity = json!({ "type": "object", "properties": { "timestamp": t, "frame_id": text, "id": text,
                "lifetime": t, "frame_locked": { "type": "boolean" }, "cubes": shape, "cylinders": shape, "spheres": shape } });
            // foxglove.SceneEntityDeletion; Foxglove's parser needs every array's items typed.
            let deletion = json!({ "type": "object", "properties": { "timestamp": t, "type": int, "id": text } });
            let deletions = json!({ "type": "array", "items": deletion });
            object(name, json!({ "deletions": deletions, "entities": { "type": "array", "items": entity } }))
        }
        "foxglove.Log" => object(
            name,
            json!({ "timestamp": t, "level": int, "message": text, "name": text, "file": text, "line": int }),
        ),
        "reblend.World" => object(
            name,
            json!({ "timestamp": t, "kind": text, "cycle": int, "world_time_s": num,
            "target": nums, "cup_b": nums, "balance_kg": num, "left_kg": num, "caught_kg": num, "spilled_kg": num }),
        ),
        "reblend.Joints" => object(
            name,
            json!({ "timestamp": t, "tick": int, "name": { "type": "array", "items": text },
            "measured": nums, "setpoint": nums, "tracking_error": nums, "velocity": nums, "acceleration": nums,
            "position_min": nums, "position_max": nums, "velocity_limit": nums, "acceleration_limit": nums }),
        ),
        "reblend.Weights" => object(
            name,
            json!({ "timestamp": t, "tick": int, "phase": num, "alpha_s": num,
            "filter": text, "index": { "type": "array", "items": int }, "weight": nums, "target": nums }),
        ),
        "reblend.Loop" => object(
            name,
            json!({ "timestamp": t, "tick": int, "state": text, "wake_latency_us": num,
            "compute_us": num, "round_trip_us": num, "missed_periods": int, "rt_allocations": int,
            "limited_ticks": int, "faults": int, "view_dropped": int }),
        ),
        "reblend.EnvState" => object(
            name,
            json!({ "timestamp": t, "tick": int, "q": nums, "received": int,
            "applied": int, "rejected": int, "superseded": int, "dropped": int, "last_reject": text }),
        ),
        _ => return None,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Composing `/tf`'s transforms from `world` to the flange gives the forward kinematics
    /// of the same joints, for both trees.
    #[test]
    fn the_transform_chain_composes_to_the_forward_kinematics() {
        let mut t = Telemetry::empty();
        t.dofs = 7;
        let q = [0.3, -0.7, 1.1, 1.4, -0.2, 0.9, 2.0];
        t.measured[..7].copy_from_slice(&q);
        t.setpoint[..7].copy_from_slice(&[0.0; 7]);
        let msg = serde_json::to_value(frame_transforms(&t, 1_700_000_000_123_456_789)).unwrap();
        assert_eq!(msg["transforms"].as_array().unwrap().len(), 2 * PER_ARM);
        for t in msg["transforms"].as_array().unwrap() {
            assert_eq!(t["timestamp"], json!({"sec": 1_700_000_000u64, "nsec": 123_456_789u64}));
        }
        for (prefix, joints) in [("", q), (COMMANDED, [0.0; 7])] {
            let pose = pose_in_world(&msg, &format!("{prefix}{}", urdf::FLANGE)).unwrap();
            let fk = kinematics::forward(&joints);
            assert!((pose.translation - fk.translation).length() < 1e-12, "{prefix}");
            assert!(pose.matrix3.abs_diff_eq(fk.matrix3, 1e-12), "{prefix}");
        }
    }

    #[test]
    fn the_commanded_frames_are_the_measured_ones_under_cmd() {
        assert_eq!(MEASURED_FRAMES[1..=JOINTS + 1], urdf::LINKS);
        assert_eq!(MEASURED_FRAMES[JOINTS + 2], urdf::FLANGE);
        assert_eq!((MEASURED_FRAMES[0], COMMANDED_FRAMES[0]), ("world", "world"));
        for (m, c) in MEASURED_FRAMES.iter().zip(&COMMANDED_FRAMES).skip(1) {
            assert_eq!(*c, format!("{COMMANDED}{m}"));
        }
    }

    /// What Foxglove's (and Lichtblick's) JSON-schema parser for a channel accepts
    /// (`parseJsonSchema` in their mcap-support package): an object at the top; every
    /// property a boolean, string, number, integer, object or array; every array's items one
    /// of those but an array. A channel it cannot parse shows nothing, with only an alert.
    pub(crate) fn foxglove_parses(schema: &Value, path: &str) -> Result<(), String> {
        if schema["type"] != "object" {
            return Err(format!("{path}: not an object"));
        }
        for (field, s) in schema["properties"].as_object().into_iter().flatten() {
            let at = format!("{path}.{field}");
            match s["type"].as_str() {
                Some("boolean" | "string" | "number" | "integer") => {}
                Some("object") => foxglove_parses(s, &at)?,
                Some("array") => match s["items"]["type"].as_str() {
                    Some("boolean" | "string" | "number" | "integer") => {}
                    Some("object") => foxglove_parses(&s["items"], &at)?,
                    other => return Err(format!("{at}: array items of type {other:?}")),
                },
                other => return Err(format!("{at}: type {other:?}")),
            }
        }
        Ok(())
    }

    #[test]
    fn foxgloves_json_schema_parser_takes_every_topics_schema() {
        for (topic, name) in TOPICS {
            foxglove_parses(&schema(name).unwrap(), topic).unwrap();
        }
        // The rule catches what it is for: an array without typed items.
        let bad = json!({ "type": "object", "properties": { "deletions": { "type": "array" } } });
        assert!(foxglove_parses(&bad, "/scene").is_err());
    }

    #[test]
    fn every_topic_has_a_schema() {
        for (_, name) in TOPICS {
            assert_eq!(schema(name).unwrap()["title"], name);
        }
        assert!(schema("foxglove.Nothing").is_none());
    }
}
