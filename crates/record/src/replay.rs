//! Re-executing a recording through the controller, bit for bit.

use super::*;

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

pub(crate) struct ReplayRobot {
    dofs: usize,
    measured: [f64; MAX_DOF],
    link: u32,
    send: u32,
    commanding: bool,
    drives_on: bool,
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
    fn drives_on(&self) -> bool {
        self.drives_on
    }
}

pub(crate) struct ReplayEnv(Option<EnvUpdate>);

impl EnvSource for ReplayEnv {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.0.take()
    }
}

pub(crate) fn session_f64(s: &Value, path: &[&str]) -> Result<f64, String> {
    path.iter().fold(s, |v, k| &v[*k]).as_f64().ok_or_else(|| format!("session: {} missing", path.join(".")))
}

/// Re-executes a recording through the controller (see the module doc). The session is
/// checked again (a [`Recording`] may be built by hand).
pub fn replay(rec: &Recording) -> Result<Replayed, String> {
    catch_unwind(AssertUnwindSafe(|| replay_inner(rec)))
        .unwrap_or_else(|_| Err("the replay failed (a replay bug: report it)".into()))
}

pub(crate) fn replay_inner(rec: &Recording) -> Result<Replayed, String> {
    let s = &rec.session;
    check_session(s)?;
    let dofs = session_dofs(s)?;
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
    let mut robot = ReplayRobot { dofs, measured: [0.0; MAX_DOF], link: 0, send: 0, commanding: true, drives_on: true };
    robot.measured[..dofs.min(setpoint.len())].copy_from_slice(&setpoint[..dofs.min(setpoint.len())]);
    let q0 = nums(&begin["q"], "session: begin.q")?;
    let mut env = ReplayEnv((!q0.is_empty()).then(|| EnvUpdate::new(0, 0, &q0)));
    let period = 1.0 / session_f64(s, &["rate_hz"])?;
    ctl.tick(period, 0, &mut env, &mut robot);

    let mut ticks = Vec::with_capacity((rec.counts.ticks() as usize).min(rec.events.len()));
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
            Recorded::Tick { tick, dt, link, send, commanding, drives_on, measured, setpoint } => {
                if !(0.0..=MAX_DT).contains(dt) {
                    return Err(format!("tick {tick}: dt = {dt} s: must be from 0 to {MAX_DT}"));
                }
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
                robot.drives_on = *drives_on;
                env.0 = rec.env.get(tick).map(|(seq, q)| EnvUpdate::new(*seq, 0, q));
                ctl.tick(*dt, 0, &mut env, &mut robot);
                ticks.push((*tick, ctl.setpoint()[..dofs].to_vec(), setpoint.clone()));
            }
        }
    }
    Ok(Replayed { ticks, began_moving })
}
