//! What a client shows of the daemon's telemetry: the state, q, weights and limits, as
//! text (`reblend status`), as JSON (`--json`), and why an update was rejected.

use super::*;

/// The environment state's components in use (the length clamped).
pub fn state_q(t: &Telemetry) -> &[f64] {
    &t.q[..(t.q_dim as usize).min(ipc::MAX_Q)]
}

/// The joints (0-based) whose setpoint lies outside the position limits.
pub fn outside_limits(t: &Telemetry) -> Vec<usize> {
    (0..(t.dofs as usize).min(ipc::MAX_DOF)).filter(|j| t.outside_limits & (1 << j) != 0).collect()
}

/// The setpoint's joints in use (the length clamped).
pub(crate) fn setpoint(t: &Telemetry) -> &[f64] {
    joints(t, &t.setpoint)
}

/// The joints in use of one of the telemetry's per-joint arrays.
pub(crate) fn joints<'a>(t: &Telemetry, values: &'a [f64; ipc::MAX_DOF]) -> &'a [f64] {
    &values[..(t.dofs as usize).min(ipc::MAX_DOF)]
}

/// The strongest entries shown: (index, weight now, target weight).
pub fn top_weights(t: &Telemetry) -> impl Iterator<Item = (u32, f64, f64)> + '_ {
    t.top_index
        .iter()
        .zip(t.top_weight.iter().zip(&t.top_target))
        .filter(|(_, (w, target))| **w > 0.0 || **target > 0.0)
        .map(|(&i, (&w, &target))| (i, w, target))
}

/// The weight filter in force: `none`, `first` (eq. 12) or `second`.
pub fn filter_name(t: &Telemetry) -> &'static str {
    reblend_maths::blend::WeightFilter::from_code(t.filter).map_or("unknown", reblend_maths::blend::WeightFilter::name)
}

/// The telemetry as JSON, with the field names the Python client's `Status` has
/// (`reblend status --json`, `reblend monitor --json`).
pub fn status_json(t: &Telemetry) -> serde_json::Value {
    use reblend_ipc::FaultCode;
    let (q, setpoint) = (state_q(t), setpoint(t));
    let weights: Vec<serde_json::Value> =
        top_weights(t).map(|(i, w, target)| serde_json::json!({ "index": i, "weight": w, "target": target })).collect();
    let f = &t.last_fault;
    let fault_code = FaultCode::from_code(f.code);
    serde_json::json!({
        "state": state_name(t),
        "tick": t.tick,
        "phase": t.phase,
        "model_generation": t.model_generation,
        "wake_latency_ns": t.wake_latency_ns,
        "wake_latency_max_ns": t.wake_latency_max_ns,
        "compute_ns": t.compute_ns,
        "compute_max_ns": t.compute_max_ns,
        "missed_periods": t.missed_periods,
        "env_received": t.env_received,
        "env_applied": t.env_applied,
        "env_rejected": t.env_rejected,
        "env_superseded": t.env_superseded,
        "env_dropped": t.env_dropped,
        "last_reject": RejectReason::from_code(t.last_reject).map_or("unknown", RejectReason::describe),
        "q": q,
        "weights": weights,
        "setpoint": setpoint,
        "measured": joints(t, &t.measured),
        "velocity": joints(t, &t.velocity),
        "acceleration": joints(t, &t.acceleration),
        "rt_allocations": t.rt_allocations,
        "faults": t.faults,
        "limited_ticks": t.limited_ticks,
        "realtime_ok": t.realtime_ok != 0,
        "outside_limits": outside_limits(t),
        "alpha_s": t.alpha_s,
        "filter": filter_name(t),
        "recording": t.recording != 0,
        "last_fault": {
            "code": fault_code.map_or("unknown", |c| c.describe()),
            "index": (f.index != FaultCause::NO_INDEX).then_some(f.index),
            "tick": f.tick,
            "description": f.describe(),
        },
    })
}

/// Why the daemon rejected the last env update, from its telemetry `t`, with what it was
/// checked against: "wrong dimension (the model's state has 2 values; the last update sent
/// had 3)", "outside the model's state bounds (the model file's q_bounds)". `sent_dim`: the
/// values of the last update sent.
pub fn rejection(t: &Telemetry, sent_dim: usize) -> String {
    let reason = RejectReason::from_code(t.last_reject);
    let detail = match reason {
        // A q applied since the model loaded has the model's dimension.
        Some(RejectReason::Dim) if t.q_dim > 0 => {
            format!(" (the model's state has {} values; the last update sent had {sent_dim})", t.q_dim)
        }
        Some(RejectReason::Dim) => format!(" (the last update sent had {sent_dim} values)"),
        Some(RejectReason::OutOfBounds) => " (the model file's q_bounds)".to_string(),
        _ => String::new(),
    };
    format!("{}{detail}", reason.map_or("unknown reason", RejectReason::describe))
}

/// The state's lower-case name.
pub fn state_name(t: &Telemetry) -> &'static str {
    ControllerState::from_code(t.state).map_or("unknown", ControllerState::name)
}

/// One human-readable status block (what `reblend status` and `monitor` print).
pub fn describe(t: &Telemetry) -> String {
    let q: Vec<String> = state_q(t).iter().map(|v| format!("{v:.3}")).collect();
    let sp: Vec<String> = setpoint(t).iter().map(|v| format!("{v:.3}")).collect();
    let top: Vec<String> = top_weights(t)
        .map(
            |(i, w, target)| {
                if (w - target).abs() < 5e-4 { format!("#{i}:{w:.3}") } else { format!("#{i}:{w:.3}→{target:.3}") }
            },
        )
        .collect();
    let mut fault = if t.last_fault == FaultCause::NONE {
        String::new()
    } else {
        format!("\nlast fault: {}", t.last_fault.describe())
    };
    let outside = outside_limits(t);
    if !outside.is_empty() {
        let joints: Vec<String> = outside.iter().map(|j| j.to_string()).collect();
        fault += &format!(
            "\nOUTSIDE the position limits: joint(s) {} (held there or brought inside, never jumped; a homing brings them in)",
            joints.join(", ")
        );
    }
    format!(
        "state {}  tick {}  phase {:.3}  model generation {}\n\
         wake latency {:.1} µs (max {:.1})  compute {:.1} µs (max {:.1})  missed periods {}\n\
         env updates: {} received = {} applied + {} rejected + {} superseded (last rejection: {}); {} dropped unread\n\
         q = [{}]  weights (now→target) {}  α_s {:.4} 1/s ({} filter){}\n\
         setpoint [rad] = [{}]\n\
         RT allocations after warm-up: {}  faults: {}  limited ticks: {}  real-time settings: {}{fault}",
        state_name(t),
        t.tick,
        t.phase,
        t.model_generation,
        t.wake_latency_ns as f64 / 1e3,
        t.wake_latency_max_ns as f64 / 1e3,
        t.compute_ns as f64 / 1e3,
        t.compute_max_ns as f64 / 1e3,
        t.missed_periods,
        t.env_received,
        t.env_applied,
        t.env_rejected,
        t.env_superseded,
        RejectReason::from_code(t.last_reject).map_or("unknown", RejectReason::describe),
        t.env_dropped,
        q.join(", "),
        top.join(" "),
        t.alpha_s,
        filter_name(t),
        if t.recording != 0 { "  recording" } else { "" },
        sp.join(", "),
        t.rt_allocations,
        t.faults,
        t.limited_ticks,
        if t.realtime_ok != 0 { "as requested" } else { "DEGRADED (see the daemon's start-up log)" }
    )
}
