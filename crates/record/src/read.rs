//! Reading a recording back: the file's bounds, the MCAP records walked by [`crate::scan`],
//! every value a replay takes checked.

use super::*;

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
        /// The drives were on (absent in older recordings, read as on).
        drives_on: bool,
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

pub(crate) fn nums(v: &Value, what: &str) -> Result<Vec<f64>, String> {
    v.as_array()
        .ok_or_else(|| format!("{what} is not an array"))?
        .iter()
        .map(|x| x.as_f64().ok_or_else(|| format!("{what} holds a non-number")))
        .collect()
}

pub(crate) fn uint(v: &Value, what: &str) -> Result<u64, String> {
    v.as_u64().ok_or_else(|| format!("{what} is not a non-negative integer"))
}

/// The largest recording [`read_file`] reads \[bytes\] (4 GiB: about two hours at 1 kHz).
pub const MAX_FILE_BYTES: u64 = 4 << 30;

/// The largest time step a tick may have recorded \[s\].
pub(crate) const MAX_DT: f64 = 10.0;

pub(crate) fn io_error(e: &std::io::Error) -> String {
    if e.raw_os_error() == Some(28) || e.kind() == std::io::ErrorKind::StorageFull {
        format!("no space left on device (the disk is full): {e}")
    } else {
        e.to_string()
    }
}

/// An MCAP writer's error, with the I/O error under it named (`no space left on device`).
pub(crate) fn mcap_error(what: &str, e: mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => format!("{what}: {}", io_error(&io)),
        e => format!("{what}: {e}"),
    }
}

/// Reads the recording at `path`: a regular file (not a device, FIFO or directory) of at
/// most [`MAX_FILE_BYTES`]; the file is read into memory as it is at the call.
pub fn read_file_bytes(path: &Path) -> Result<Vec<u8>, String> {
    let f = std::fs::File::open(path).map_err(|e| format!("{}: {}", path.display(), io_error(&e)))?;
    let m = f.metadata().map_err(|e| format!("{}: {}", path.display(), io_error(&e)))?;
    if !m.is_file() {
        return Err(format!(
            "{}: not a regular file (a device, FIFO or directory): a recording is a file `reblend record` wrote",
            path.display()
        ));
    }
    if m.len() > MAX_FILE_BYTES {
        return Err(format!(
            "{}: {} bytes, more than the {} GiB a recording may have",
            path.display(),
            m.len(),
            MAX_FILE_BYTES >> 30
        ));
    }
    let mut bytes = Vec::with_capacity(m.len() as usize);
    f.take(MAX_FILE_BYTES + 1).read_to_end(&mut bytes).map_err(|e| format!("{}: {}", path.display(), io_error(&e)))?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(format!("{}: grew past the {} GiB a recording may have", path.display(), MAX_FILE_BYTES >> 30));
    }
    Ok(bytes)
}

/// [`read`] of [`read_file_bytes`].
pub fn read_file(path: &Path) -> Result<Recording, String> {
    read(&read_file_bytes(path)?)
}

pub(crate) fn finite(v: f64, what: &str) -> Result<f64, String> {
    if v.is_finite() { Ok(v) } else { Err(format!("{what} is not finite")) }
}

pub(crate) fn u32_of(v: &Value, what: &str) -> Result<u32, String> {
    u32::try_from(uint(v, what)?).map_err(|_| format!("{what} is out of range"))
}

/// The session's DoF, checked.
pub(crate) fn session_dofs(s: &Value) -> Result<usize, String> {
    s["dofs"]
        .as_u64()
        .filter(|d| (1..=MAX_DOF as u64).contains(d))
        .map(|d| d as usize)
        .ok_or_else(|| format!("session: dofs must be an integer from 1 to {MAX_DOF}"))
}

/// Checks what a replay takes from the session message: DoF within [`MAX_DOF`], limits
/// finite with `pos_min < pos_max` and positive velocity and acceleration limits, a rate,
/// fade, α_s and filter that make sense, and the start state's sizes.
pub(crate) fn check_session(s: &Value) -> Result<(), String> {
    let dofs = session_dofs(s)?;
    let mut l = BTreeMap::new();
    for key in ["pos_min", "pos_max", "vel_max", "acc_max"] {
        let v = nums(&s["limits"][key], &format!("session: limits.{key}"))?;
        if v.len() != dofs {
            return Err(format!("session: limits.{key} has {} values for {dofs} DoF", v.len()));
        }
        for (j, x) in v.iter().enumerate() {
            finite(*x, &format!("session: limits.{key}[{j}]"))?;
            if key.ends_with("_max") && key != "pos_max" && *x <= 0.0 {
                return Err(format!("session: limits.{key}[{j}] = {x}: a limit must be positive"));
            }
        }
        l.insert(key, v);
    }
    for (j, (lo, hi)) in l["pos_min"].iter().zip(&l["pos_max"]).enumerate() {
        if lo >= hi {
            return Err(format!("session: joint {j}'s position limits [{lo}, {hi}] are empty"));
        }
    }
    let rate = session_f64(s, &["rate_hz"])?;
    if !(1.0..=100_000.0).contains(&rate) {
        return Err(format!("session: rate_hz = {rate}: must be from 1 to 100000"));
    }
    let fade = session_f64(s, &["start_blend_s"])?;
    if !(0.0..=3600.0).contains(&fade) {
        return Err(format!("session: start_blend_s = {fade}: must be from 0 to 3600"));
    }
    let alpha = session_f64(s, &["alpha_s"])?;
    if alpha.is_nan() || alpha <= 0.0 || alpha.is_infinite() {
        return Err(format!("session: alpha_s = {alpha}: must be positive"));
    }
    s["filter"].as_str().ok_or("session: filter")?.parse::<WeightFilter>().map_err(|e| format!("session: {e}"))?;
    let q = nums(&s["begin"]["q"], "session: begin.q")?;
    if q.len() > ipc::MAX_Q {
        return Err(format!("session: begin.q has {} values, at most {}", q.len(), ipc::MAX_Q));
    }
    let sp = nums(&s["begin"]["setpoint"], "session: begin.setpoint")?;
    if sp.len() != dofs {
        return Err(format!("session: begin.setpoint has {} values for {dofs} DoF", sp.len()));
    }
    Ok(())
}

pub(crate) fn cut_message(c: &scan::Cut) -> String {
    format!(
        "the recording is cut short: {}; {} bytes in all, {} whole chunks in its first {} bytes",
        c.why, c.len, c.chunks, c.read
    )
}

/// Reads a recording (the whole file in memory). Errors name the message that was wrong,
/// and every value a replay takes is checked here (sizes within [`MAX_DOF`] and
/// [`ipc::MAX_Q`], limits finite and positive). A file that is cut short after its session
/// message (the daemon was killed while recording, the disk was full) reads up to its last
/// whole record, with [`Recording::cut_short`] saying where; one cut before it is an error
/// that says it is cut short and how much it holds.
pub fn read(bytes: &[u8]) -> Result<Recording, String> {
    catch_unwind(|| read_inner(bytes))
        .unwrap_or_else(|_| Err("the recording could not be read (a reader bug: report it)".into()))
}

pub(crate) fn read_inner(bytes: &[u8]) -> Result<Recording, String> {
    let scan = scan::scan(bytes)?;
    let (mut session, mut dofs): (Option<Value>, usize) = (None, 0);
    let (mut models, mut events, mut env) = (Vec::new(), Vec::new(), HashMap::new());
    let mut counts = Counts::default();
    let mut topics: HashMap<u16, Option<usize>> = HashMap::new();
    let mut k = 0usize;
    for item in &scan.items {
        let m = match item {
            scan::Item::Channel(c) => {
                topics.insert(c.id, crate::channel_of(c.topic));
                continue;
            }
            scan::Item::Schema(_) => continue,
            scan::Item::Message(m) => m,
        };
        k += 1;
        let Some(&found) = topics.get(&m.channel_id) else {
            return Err(format!("MCAP message {k}: on channel {} that no channel record defines", m.channel_id));
        };
        let Some(topic) = found else { continue };
        counts.0[topic] += 1;
        if topic >= TOPICS.len() {
            continue; // a Foxglove topic: for viewers, not for replay
        }
        let v: Value = serde_json::from_slice(m.data).map_err(|e| format!("{} message {k}: {e}", TOPICS[topic]))?;
        let at = |what: &str| format!("{} message {k}: {what}", TOPICS[topic]);
        if topic != SESSION && session.is_none() {
            return Err(at("before the /reblend/session message"));
        }
        match topic {
            SESSION => {
                if v["format"] != FORMAT || v["version"] != VERSION {
                    return Err(at(&format!("not a {FORMAT} version {VERSION} session")));
                }
                if session.is_some() {
                    return Err(at("a second session message"));
                }
                check_session(&v)?;
                dofs = session_dofs(&v)?;
                session = Some(v);
            }
            MODEL => {
                let model: Model =
                    serde_json::from_value(v["model"].clone()).map_err(|e| at(&format!("model: {e}")))?;
                model.validate().map_err(|e| at(&format!("model: {e}")))?;
                let alpha_s =
                    v["alpha_s"].as_f64().filter(|a| a.is_finite() && *a > 0.0).ok_or_else(|| at("alpha_s"))?;
                models.push((uint(&v["tick"], &at("tick"))?, alpha_s, model));
            }
            COMMAND => {
                let what = v["command"].as_str().and_then(command_from_name).ok_or_else(|| at("unknown command"))?;
                if v["ok"] != true {
                    continue; // refused: it changed nothing
                }
                let metric = if what == RecordedCommand::SetMetric {
                    let n = uint(&v["metric_dim"], &at("metric_dim"))?;
                    if !(1..=ipc::MAX_Q as u64).contains(&n) {
                        return Err(at(&format!("metric_dim {n}: must be from 1 to {}", ipc::MAX_Q)));
                    }
                    let z = nums(&v["metric_z"], &at("metric_z"))?;
                    Some(Metric::from_z(n as usize, &z).map_err(|e| at(&format!("metric: {e}")))?)
                } else {
                    None
                };
                let value = v["value"].as_f64().ok_or_else(|| at("value"))?;
                if matches!(what, RecordedCommand::Swap | RecordedCommand::SetAlphaS)
                    && !(value.is_finite() && value > 0.0)
                {
                    return Err(at(&format!("value {value}: α_s must be positive")));
                }
                events.push(Recorded::Command { tick: uint(&v["tick"], &at("tick"))?, what, value, metric });
            }
            ENV => {
                let q = nums(&v["q"], &at("q"))?;
                if q.is_empty() || q.len() > ipc::MAX_Q {
                    return Err(at(&format!("q has {} values: 1 to {}", q.len(), ipc::MAX_Q)));
                }
                env.insert(uint(&v["tick"], &at("tick"))?, (uint(&v["seq"], &at("seq"))?, q));
            }
            _ => {
                let dt = v["dt"].as_f64().ok_or_else(|| at("dt"))?;
                if !(0.0..=MAX_DT).contains(&dt) {
                    return Err(at(&format!("dt = {dt} s: must be from 0 to {MAX_DT}")));
                }
                let measured = nums(&v["measured"], &at("measured"))?;
                let setpoint = nums(&v["setpoint"], &at("setpoint"))?;
                if measured.len() != dofs || setpoint.len() != dofs {
                    return Err(at(&format!(
                        "{} measured and {} setpoint values for {dofs} DoF",
                        measured.len(),
                        setpoint.len()
                    )));
                }
                events.push(Recorded::Tick {
                    tick: uint(&v["tick"], &at("tick"))?,
                    dt,
                    link: u32_of(&v["link"], &at("link"))?,
                    send: if v["send"].is_null() { 0 } else { u32_of(&v["send"], &at("send"))? },
                    commanding: v["commanding"].as_bool().ok_or_else(|| at("commanding"))?,
                    drives_on: if v["drives_on"].is_null() {
                        true
                    } else {
                        v["drives_on"].as_bool().ok_or_else(|| at("drives_on"))?
                    },
                    measured,
                    setpoint,
                })
            }
        }
    }
    let cut_short = scan.cut.as_ref().map(cut_message);
    let Some(session) = session else {
        return Err(match &cut_short {
            Some(c) => format!("{c}; it holds no /reblend/session message ({k} messages): nothing to replay"),
            None => "the recording has no /reblend/session message".into(),
        });
    };
    Ok(Recording { session, models, events, env, counts, cut_short })
}
