//! The IPC contract as data, for clients in other languages: every payload's fields with
//! their offsets and sizes (taken from the Rust definitions by `offset_of!` and `size_of`),
//! the type names iceoryx2 matches, every code, and every QoS value. `reblend schema
//! --python` writes the Python client's ctypes module from it; CI regenerates that module
//! and fails if the checked-in one differs, so a layout change can never drift silently.
//! A test checks that the fields of each payload cover it exactly: a field added to a
//! payload and not here fails it.

use std::fmt::Write as _;

use super::payloads::{
    CommandCode, ControllerState, EnvUpdate, FaultCause, FaultCode, RejectReason, Reply, ReplyCode, Request, Telemetry,
    Text,
};
use super::{MAX_DOF, MAX_METRIC, MAX_Q, SCHEMA, TEXT, TOP_WEIGHTS, qos};

/// A scalar field type (arrays are `count` of one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    /// `u8`.
    U8,
    /// `u32`.
    U32,
    /// `u64`.
    U64,
    /// `i64`.
    I64,
    /// `f64`.
    F64,
}

impl Scalar {
    #[cfg(test)]
    fn size(self) -> usize {
        match self {
            Scalar::U8 => 1,
            Scalar::U32 => 4,
            Scalar::U64 | Scalar::I64 | Scalar::F64 => 8,
        }
    }

    fn ctypes(self) -> &'static str {
        match self {
            Scalar::U8 => "ctypes.c_uint8",
            Scalar::U32 => "ctypes.c_uint32",
            Scalar::U64 => "ctypes.c_uint64",
            Scalar::I64 => "ctypes.c_int64",
            Scalar::F64 => "ctypes.c_double",
        }
    }
}

/// What a field holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `count` scalars (1: a plain scalar).
    Scalar(Scalar, usize),
    /// Another payload, by its index in [`payloads`].
    Nested(&'static str),
}

/// One field of a payload.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    /// The Rust field name.
    pub name: &'static str,
    /// Byte offset (`offset_of!`).
    pub offset: usize,
    /// Byte size (`size_of` of the field's type).
    pub size: usize,
    /// Its type.
    pub kind: Kind,
}

/// One payload.
#[derive(Debug, Clone)]
pub struct Payload {
    /// The Rust type's name (and the Python class's).
    pub name: &'static str,
    /// The type name iceoryx2 matches (`#[type_name]`).
    pub type_name: &'static str,
    /// `size_of`.
    pub size: usize,
    /// `align_of`.
    pub align: usize,
    /// Every field, in order.
    pub fields: Vec<Field>,
}

fn size_of_field<S, T>(_: fn(&S) -> &T) -> usize {
    std::mem::size_of::<T>()
}

macro_rules! field {
    ($S:ty, $f:ident, $kind:expr) => {
        Field {
            name: stringify!($f),
            offset: std::mem::offset_of!($S, $f),
            size: size_of_field(|s: &$S| &s.$f),
            kind: $kind,
        }
    };
}

macro_rules! payload {
    ($S:ident, $type_name:expr, [$($f:ident: $kind:expr),* $(,)?]) => {
        Payload {
            name: stringify!($S),
            type_name: $type_name,
            size: std::mem::size_of::<$S>(),
            align: std::mem::align_of::<$S>(),
            fields: vec![$(field!($S, $f, $kind)),*],
        }
    };
}

/// Every payload a client sends or receives, dependencies first.
pub fn payloads() -> Vec<Payload> {
    use Kind::{Nested, Scalar as S};
    use Scalar::*;
    vec![
        payload!(Text, "reblend::Text", [len: S(U32, 1), bytes: S(U8, TEXT)]),
        payload!(FaultCause, "reblend::FaultCause", [code: S(U32, 1), index: S(U32, 1), tick: S(U64, 1)]),
        payload!(EnvUpdate, "reblend::EnvUpdate", [
            schema: S(U32, 1), dim: S(U32, 1), seq: S(U64, 1), stamp_ns: S(U64, 1), q: S(F64, MAX_Q),
        ]),
        payload!(Telemetry, "reblend::Telemetry", [
            schema: S(U32, 1), state: S(U32, 1), tick: S(U64, 1),
            wake_latency_ns: S(I64, 1), wake_latency_max_ns: S(I64, 1),
            compute_ns: S(U64, 1), compute_max_ns: S(U64, 1), missed_periods: S(U64, 1),
            env_received: S(U64, 1), env_rejected: S(U64, 1), env_applied: S(U64, 1),
            env_superseded: S(U64, 1), env_dropped: S(U64, 1), last_reject: S(U32, 1), q_dim: S(U32, 1),
            q: S(F64, MAX_Q), top_index: S(U32, TOP_WEIGHTS), top_weight: S(F64, TOP_WEIGHTS), top_target: S(F64, TOP_WEIGHTS),
            dofs: S(U32, 1), phase: S(F64, 1), setpoint: S(F64, MAX_DOF),
            measured: S(F64, MAX_DOF), velocity: S(F64, MAX_DOF), acceleration: S(F64, MAX_DOF),
            rt_allocations: S(U64, 1), model_generation: S(U64, 1), faults: S(U64, 1),
            limited_ticks: S(U64, 1), alpha_s: S(F64, 1), filter: S(U32, 1), recording: S(U32, 1),
            realtime_ok: S(U32, 1), outside_limits: S(U32, 1), last_fault: Nested("FaultCause"),
        ]),
        payload!(Request, "reblend::Request", [
            schema: S(U32, 1), code: S(U32, 1), id: S(U64, 1), value: S(F64, 1), text: Nested("Text"),
            metric_dim: S(U32, 1), metric: S(F64, MAX_METRIC),
        ]),
        payload!(Reply, "reblend::Reply", [
            schema: S(U32, 1), code: S(U32, 1), id: S(U64, 1), message: Nested("Text"), status: Nested("Telemetry"),
        ]),
    ]
}

/// Every code table: (Python enum name, [(member, value)]).
pub fn codes() -> Vec<(&'static str, Vec<(String, u32)>)> {
    fn table<T: Copy>(decode: fn(u32) -> Option<T>, name: fn(T) -> String, code: fn(T) -> u32) -> Vec<(String, u32)> {
        (0..64).filter_map(decode).map(|v| (name(v), code(v))).collect()
    }
    vec![
        ("State", table(ControllerState::from_code, |s| s.name().to_uppercase(), |s| s as u32)),
        ("CommandCode", table(CommandCode::from_code, |c| screaming(&format!("{c:?}")), |c| c as u32)),
        ("ReplyCode", table(ReplyCode::from_code, |c| screaming(&format!("{c:?}")), |c| c as u32)),
        ("RejectReason", table(RejectReason::from_code, |c| screaming(&format!("{c:?}")), |c| c as u32)),
        ("FaultCode", table(FaultCode::from_code, |c| screaming(&format!("{c:?}")), |c| c as u32)),
    ]
}

/// `LoadModel` → `LOAD_MODEL`.
fn screaming(camel: &str) -> String {
    let mut out = String::new();
    for (i, c) in camel.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
}

/// Descriptions of the codes that have them (for messages).
fn descriptions() -> Vec<(&'static str, Vec<(u32, &'static str)>)> {
    vec![
        ("REJECT_REASONS", (0..64).filter_map(RejectReason::from_code).map(|r| (r as u32, r.describe())).collect()),
        ("FAULT_CODES", (0..64).filter_map(FaultCode::from_code).map(|f| (f as u32, f.describe())).collect()),
    ]
}

/// Every QoS value of [`qos`], by name.
pub fn qos_values() -> Vec<(&'static str, usize)> {
    vec![
        ("ENV_MAX_PUBLISHERS", qos::ENV_MAX_PUBLISHERS),
        ("ENV_MAX_SUBSCRIBERS", qos::ENV_MAX_SUBSCRIBERS),
        ("ENV_MAX_NODES", qos::ENV_MAX_NODES),
        ("ENV_BUFFER", qos::ENV_BUFFER),
        ("TELEMETRY_MAX_SUBSCRIBERS", qos::TELEMETRY_MAX_SUBSCRIBERS),
        ("TELEMETRY_MAX_PUBLISHERS", qos::TELEMETRY_MAX_PUBLISHERS),
        ("TELEMETRY_MAX_NODES", qos::TELEMETRY_MAX_NODES),
        ("TELEMETRY_BUFFER", qos::TELEMETRY_BUFFER),
        ("COMMAND_MAX_CLIENTS", qos::COMMAND_MAX_CLIENTS),
        ("COMMAND_MAX_NODES", qos::COMMAND_MAX_NODES),
        ("COMMAND_MAX_ACTIVE_PER_CLIENT", qos::COMMAND_MAX_ACTIVE_PER_CLIENT),
        ("COMMAND_RESPONSE_BUFFER", qos::COMMAND_RESPONSE_BUFFER),
        ("WAKE_MAX_NOTIFIERS", qos::WAKE_MAX_NOTIFIERS),
        ("WAKE_MAX_LISTENERS", qos::WAKE_MAX_LISTENERS),
        ("WAKE_MAX_NODES", qos::WAKE_MAX_NODES),
    ]
}

/// The Python module (ctypes) of the whole contract: what `reblend schema --python` writes.
pub fn python() -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Generated by `reblend schema --python` from reblend's Rust definitions (crates/ipc). Do not edit:"
    );
    let _ = writeln!(s, "# CI regenerates this file and fails if it differs.");
    let _ =
        writeln!(s, "\"\"\"reblend's IPC contract: payload layouts, type names, codes and QoS (generated).\"\"\"\n");
    let _ = writeln!(s, "import ctypes");
    let _ = writeln!(s, "import enum\n");
    for (name, value) in [
        ("SCHEMA", SCHEMA as usize),
        ("MAX_Q", MAX_Q),
        ("MAX_DOF", MAX_DOF),
        ("MAX_METRIC", MAX_METRIC),
        ("TEXT", TEXT),
        ("TOP_WEIGHTS", TOP_WEIGHTS),
    ] {
        let _ = writeln!(s, "{name} = {value}");
    }
    let _ = writeln!(s, "\n# Every QoS value of every service, as the daemon sets it.");
    for (name, value) in qos_values() {
        let _ = writeln!(s, "QOS_{name} = {value}");
    }
    for (name, members) in codes() {
        let _ = writeln!(s, "\n\nclass {name}(enum.IntEnum):");
        // The Python name of the controller's states is `State`, as before the Rust type
        // became `ControllerState`.
        let rust = if name == "State" { "ControllerState" } else { name };
        let _ = writeln!(s, "    \"\"\"`reblend_ipc::{rust}` codes.\"\"\"\n");
        for (member, value) in members {
            let _ = writeln!(s, "    {member} = {value}");
        }
    }
    for (name, entries) in descriptions() {
        let _ = writeln!(s, "\n\n{name} = {{");
        for (code, text) in entries {
            let _ = writeln!(s, "    {code}: {text:?},");
        }
        let _ = writeln!(s, "}}");
    }
    for p in payloads() {
        let _ = writeln!(s, "\n\nclass {}(ctypes.Structure):", p.name);
        let _ = writeln!(s, "    \"\"\"`reblend_ipc::{}`: {} bytes, aligned to {}.\"\"\"\n", p.name, p.size, p.align);
        let _ = writeln!(s, "    _fields_ = [");
        for f in &p.fields {
            let ty = match f.kind {
                Kind::Scalar(t, 1) => t.ctypes().to_string(),
                Kind::Scalar(t, n) => format!("{} * {n}", t.ctypes()),
                Kind::Nested(n) => n.to_string(),
            };
            let _ = writeln!(s, "        ({:?}, {ty}),", f.name);
        }
        let _ = writeln!(s, "    ]");
        let _ = writeln!(s, "\n    SIZE = {}", p.size);
        let _ = writeln!(s, "    ALIGN = {}", p.align);
        let offsets: Vec<String> = p.fields.iter().map(|f| format!("{:?}: {}", f.name, f.offset)).collect();
        let _ = writeln!(s, "    OFFSETS = {{{}}}", offsets.join(", "));
        let _ = writeln!(s, "\n    @staticmethod");
        let _ = writeln!(s, "    def type_name() -> str:");
        let _ = writeln!(s, "        \"\"\"The type name iceoryx2 matches.\"\"\"");
        let _ = writeln!(s, "        return {:?}", p.type_name);
    }
    let _ = writeln!(s, "\n\nPAYLOADS = [{}]", payloads().iter().map(|p| p.name).collect::<Vec<_>>().join(", "));
    let _ = writeln!(s, "\n\ndef check_layouts() -> None:");
    let _ = writeln!(s, "    \"\"\"Fails if ctypes laid a payload out other than Rust did.\"\"\"");
    let _ = writeln!(s, "    for p in PAYLOADS:");
    let _ = writeln!(s, "        got = (ctypes.sizeof(p), ctypes.alignment(p))");
    let _ = writeln!(
        s,
        "        assert got == (p.SIZE, p.ALIGN), f\"{{p.__name__}}: size, alignment {{got}} != {{(p.SIZE, p.ALIGN)}}\""
    );
    let _ = writeln!(s, "        for name, offset in p.OFFSETS.items():");
    let _ = writeln!(s, "            assert getattr(p, name).offset == offset, f\"{{p.__name__}}.{{name}}: offset\"");
    let _ = writeln!(s, "\n\ncheck_layouts()");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Laid out by C's rules from the declared fields alone, each payload comes out exactly
    /// as Rust laid it out: a field missing here, or declared with another type, moves an
    /// offset or the size.
    #[test]
    fn the_declared_fields_reproduce_every_payloads_layout() {
        let all = payloads();
        let find = |n: &str| all.iter().find(|p| p.name == n).expect("a nested payload");
        let up = |x: usize, a: usize| x.div_ceil(a) * a;
        for p in &all {
            let mut end = 0;
            for f in &p.fields {
                let (size, align) = match f.kind {
                    Kind::Scalar(t, n) => (t.size() * n, t.size()),
                    Kind::Nested(n) => (find(n).size, find(n).align),
                };
                assert_eq!(size, f.size, "{}.{}: the declared type's size", p.name, f.name);
                assert_eq!(f.offset, up(end, align), "{}.{}: offset", p.name, f.name);
                end = f.offset + f.size;
            }
            assert_eq!(p.size, up(end, p.align), "{}: size", p.name);
        }
        assert!(python().contains("class Telemetry(ctypes.Structure):"));
    }
}
