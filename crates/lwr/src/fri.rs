//! KUKA Fast Research Interface 1.x datagrams, byte-exact (facts §1): little-endian,
//! IEEE-754 single precision, the 916-byte measurement (MSR, robot → remote) and the
//! 376-byte command (CMD, remote → robot). Encoding and decoding work on fixed byte arrays
//! and allocate nothing; every malformed datagram is a `Copy` error naming what was wrong.

/// Joints (`LBR_MNJ`).
pub const JOINTS: usize = 7;
/// KRL variables of each type (`FRI_USER_SIZE`).
pub const USER_SIZE: usize = 16;
/// Cartesian frame entries, 3×4 row-major (`FRI_CART_FRM_DIM`).
pub const CART_FRM_DIM: usize = 12;
/// Cartesian vector entries (`FRI_CART_VEC`).
pub const CART_VEC: usize = 6;
/// `FRI_MAJOR_VERSION`.
pub const MAJOR_VERSION: u32 = 1;
/// `FRI_SUB_VERSION`.
pub const SUB_VERSION: u32 = 0;
/// Header bytes.
pub const HEADER_SIZE: usize = 8;
/// KRL block bytes.
pub const KRL_DATA_SIZE: usize = 132;
/// Interface statistics bytes.
pub const INTF_STATISTICS_SIZE: usize = 20;
/// Interface state bytes (including statistics).
pub const INTF_STATE_SIZE: usize = 40;
/// Robot state bytes.
pub const ROBOT_STATE_SIZE: usize = 36;
/// Robot data bytes.
pub const ROBOT_DATA_SIZE: usize = 700;
/// Robot command bytes.
pub const ROBOT_COMMAND_SIZE: usize = 236;
/// Measurement datagram bytes.
pub const MSR_SIZE: usize = HEADER_SIZE + KRL_DATA_SIZE + INTF_STATE_SIZE + ROBOT_STATE_SIZE + ROBOT_DATA_SIZE;
/// Command datagram bytes.
pub const CMD_SIZE: usize = HEADER_SIZE + KRL_DATA_SIZE + ROBOT_COMMAND_SIZE;
/// Measurement datagram id.
pub const MSR_DATAGRAM_ID: u16 = 0x2006;
/// Command datagram id.
pub const CMD_DATAGRAM_ID: u16 = 0x1005;
/// Default UDP port of the remote side (`FRI_DEFAULT_SERVER_PORT`).
pub const DEFAULT_PORT: u16 = 49938;

pub mod handshake;

pub use handshake::{Handshake, Preset};

/// The request codes of reblend's own handshake ([`Preset::Reblend`]) in `$FRI_FRM_INT[1]`
/// (`Cmd::krl.int[0]`); other conventions are [`Handshake`]s.
pub mod request {
    /// No request.
    pub const NONE: i32 = 0;
    /// Ask for command mode (`friStart`).
    pub const CMD: i32 = 1;
    /// Ask for monitor mode (`friStop`).
    pub const MON: i32 = 2;
}

/// `cmdFlags` bits.
pub mod flags {
    /// Joint position.
    pub const JNTPOS: u32 = 0x0001;
    /// Joint velocity (not supported by FRI 1.x).
    pub const JNTVEL: u32 = 0x0002;
    /// Additional joint torque.
    pub const JNTTRQ: u32 = 0x0004;
    /// Joint stiffness.
    pub const JNTSTIFF: u32 = 0x0010;
    /// Joint damping.
    pub const JNTDAMP: u32 = 0x0020;
    /// Cartesian pose.
    pub const CARTPOS: u32 = 0x0100;
    /// Cartesian velocity (not supported by FRI 1.x).
    pub const CARTVEL: u32 = 0x0200;
    /// TCP force/torque.
    pub const TCPFT: u32 = 0x0400;
    /// Cartesian stiffness.
    pub const CARTSTIFF: u32 = 0x1000;
    /// Cartesian damping.
    pub const CARTDAMP: u32 = 0x2000;
}

/// `FRI_STATE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum FriState {
    /// No active interface.
    Off = 0,
    /// Monitor mode.
    Mon = 1,
    /// Command mode.
    Cmd = 2,
}

/// `FRI_QUALITY`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u16)]
pub enum Quality {
    /// Commanding not allowed.
    Unacceptable = 0,
    /// Bad.
    Bad = 1,
    /// OK.
    Ok = 2,
    /// Perfect.
    Perfect = 3,
}

/// `FRI_CTRL`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Control {
    /// Other.
    Other = 0,
    /// Joint position.
    Position = 1,
    /// Cartesian impedance.
    CartImp = 2,
    /// Joint impedance.
    JntImp = 3,
}

impl FriState {
    /// Decodes.
    pub fn from_u16(v: u16) -> Option<Self> {
        Some(match v {
            0 => Self::Off,
            1 => Self::Mon,
            2 => Self::Cmd,
            _ => return None,
        })
    }
}

impl Quality {
    /// Decodes.
    pub fn from_u16(v: u16) -> Option<Self> {
        Some(match v {
            0 => Self::Unacceptable,
            1 => Self::Bad,
            2 => Self::Ok,
            3 => Self::Perfect,
            _ => return None,
        })
    }
}

/// Why a datagram was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FriError {
    /// Not exactly the datagram's size.
    #[error("datagram has {got} bytes, expected {expected}")]
    WrongSize {
        /// Bytes received.
        got: usize,
        /// Bytes expected.
        expected: usize,
    },
    /// Another datagram id.
    #[error("datagram id {got:#06x}, expected {expected:#06x}")]
    WrongDatagramId {
        /// Id received.
        got: u16,
        /// Id expected.
        expected: u16,
    },
    /// The header's packetSize disagrees with the datagram's length.
    #[error("header packetSize {got}, expected {expected}")]
    WrongPacketSize {
        /// Field value.
        got: u16,
        /// Expected value.
        expected: u16,
    },
    /// A float field is NaN or infinite.
    #[error("field {field} holds a non-finite value")]
    NonFinite {
        /// The field's name.
        field: &'static str,
    },
    /// An enum field holds an unknown value.
    #[error("field {field} holds unknown value {value}")]
    BadEnum {
        /// The field's name.
        field: &'static str,
        /// Its value.
        value: u16,
    },
}

/// Header (both directions).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Header {
    /// Sender's own counter (wraps at 65535).
    pub send_seq: u16,
    /// The peer's `send_seq` of the last packet received.
    pub refl_seq: u16,
}

/// KRL exchange block.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Krl {
    /// `$FRI_TO_REA` / `$FRI_FRM_REA`.
    pub real: [f32; USER_SIZE],
    /// `$FRI_TO_INT` / `$FRI_FRM_INT`.
    pub int: [i32; USER_SIZE],
    /// `$FRI_TO_BOOL` / `$FRI_FRM_BOOL`, bit i ↔ KRL index i+1.
    pub bools: u16,
}

/// reblend's timing stamp in the KRL integer block: `int[STAMP_INT]` (low half) and
/// `int[STAMP_INT + 1]` (high half) hold the sender's `CLOCK_MONOTONIC` time \[ns\] when the
/// frame left (`$FRI_TO_INT[13..14]` in a measurement, `$FRI_FRM_INT[13..14]` in a command).
/// lwr-sim stamps its measurements and reblendd its commands, so both ends on one host can
/// time the hops; a real KRC leaves the measurement's pair 0 (or whatever its KRL program
/// writes), which [`Krl::stamp_age_ns`] treats as "no stamp" unless it is plausible.
pub const STAMP_INT: usize = 12;

/// reblend's motion flag in a command's KRL integers: `int[MOVING_INT]` (`$FRI_FRM_INT[15]`)
/// is 1 while the remote executes a movement (reblendd: Running), else 0. A KRL program may
/// read it; lwr-sim's pouring world starts its clock at the first command that sets it, so
/// the world's time is the movement's. It was `$FRI_FRM_INT[2]`, which is Centro Piaggio's
/// start/stop request ([`Preset::CentroPiaggio`]); 15 is free in every convention we know
/// (13..14 are [`STAMP_INT`]'s, 16 is Stanford's and Piaggio's own handshake slot).
pub const MOVING_INT: usize = 14;

impl Krl {
    /// Writes the send stamp `ns`.
    pub fn set_stamp(&mut self, ns: u64) {
        self.int[STAMP_INT] = ns as u32 as i32;
        self.int[STAMP_INT + 1] = (ns >> 32) as u32 as i32;
    }

    /// The send stamp (0 = none).
    pub fn stamp(&self) -> u64 {
        u64::from(self.int[STAMP_INT] as u32) | (u64::from(self.int[STAMP_INT + 1] as u32) << 32)
    }

    /// `now_ns − stamp` if the stamp is plausible on this host's clock: set, not in the
    /// future, and less than a second old. Anything else (another host, a KRL program's own
    /// use of these variables) is no stamp.
    pub fn stamp_age_ns(&self, now_ns: u64) -> Option<u64> {
        let s = self.stamp();
        let age = now_ns.checked_sub(s)?;
        (s != 0 && age < 1_000_000_000).then_some(age)
    }
}

/// Communication statistics over the last 100 packets.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Statistics {
    /// Answer rate (≈ 1).
    pub answer_rate: f32,
    /// Mean latency \[s\].
    pub latency: f32,
    /// Mean jitter \[s\].
    pub jitter: f32,
    /// Miss rate.
    pub miss_rate: f32,
    /// Missing answers since start.
    pub miss_counter: u32,
}

/// The measurement datagram (robot → remote).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Msr {
    /// Header.
    pub header: Header,
    /// KRL block.
    pub krl: Krl,
    /// Controller time \[s\].
    pub timestamp: f32,
    /// FRI state.
    pub state: FriState,
    /// Communication quality.
    pub quality: Quality,
    /// MSR period \[s\].
    pub desired_msr_sample_time: f32,
    /// CMD period \[s\].
    pub desired_cmd_sample_time: f32,
    /// Safety limits (undocumented).
    pub safety_limits: f32,
    /// Statistics.
    pub stat: Statistics,
    /// Drive power bits.
    pub power: u16,
    /// Control strategy.
    pub control: u16,
    /// Drive error bits.
    pub error: u16,
    /// Drive warning bits.
    pub warning: u16,
    /// Drive temperatures.
    pub temperature: [f32; JOINTS],
    /// Measured joint positions \[rad\].
    pub msr_jnt_pos: [f32; JOINTS],
    /// Measured TCP frame, 3×4 row-major \[m\].
    pub msr_cart_pos: [f32; CART_FRM_DIM],
    /// KRL-commanded joint positions \[rad\].
    pub cmd_jnt_pos: [f32; JOINTS],
    /// The part of the command FRI adds \[rad\].
    pub cmd_jnt_pos_fri_offset: [f32; JOINTS],
    /// Commanded frame before FRI.
    pub cmd_cart_pos: [f32; CART_FRM_DIM],
    /// Frame offset added by FRI.
    pub cmd_cart_pos_fri_offset: [f32; CART_FRM_DIM],
    /// Measured joint torques \[Nm\].
    pub msr_jnt_trq: [f32; JOINTS],
    /// Estimated external joint torques \[Nm\].
    pub est_ext_jnt_trq: [f32; JOINTS],
    /// Estimated TCP force/torque (Fx,Fy,Fz,Tz,Ty,Tx).
    pub est_ext_tcp_ft: [f32; CART_VEC],
    /// Jacobian 6×7 row-major (rows X,Y,Z,RZ,RY,RX).
    pub jacobian: [f32; 6 * JOINTS],
    /// Mass matrix 7×7.
    pub mass_matrix: [f32; JOINTS * JOINTS],
    /// Gravity torques per joint.
    pub gravity: [f32; JOINTS],
}

/// The command datagram (remote → robot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cmd {
    /// Header.
    pub header: Header,
    /// KRL block.
    pub krl: Krl,
    /// Which fields are valid ([`flags`]).
    pub cmd_flags: u32,
    /// Joint positions \[rad\].
    pub jnt_pos: [f32; JOINTS],
    /// Cartesian frame, 3×4 row-major.
    pub cart_pos: [f32; CART_FRM_DIM],
    /// Added joint torques \[Nm\].
    pub add_jnt_trq: [f32; JOINTS],
    /// TCP force/torque.
    pub add_tcp_ft: [f32; CART_VEC],
    /// Joint stiffness \[Nm/rad\].
    pub jnt_stiffness: [f32; JOINTS],
    /// Joint damping (normalised).
    pub jnt_damping: [f32; JOINTS],
    /// Cartesian stiffness.
    pub cart_stiffness: [f32; CART_VEC],
    /// Cartesian damping (normalised).
    pub cart_damping: [f32; CART_VEC],
}

impl Default for Msr {
    fn default() -> Self {
        Self {
            header: Header::default(),
            krl: Krl::default(),
            timestamp: 0.0,
            state: FriState::Off,
            quality: Quality::Unacceptable,
            desired_msr_sample_time: 0.001,
            desired_cmd_sample_time: 0.001,
            safety_limits: 0.0,
            stat: Statistics::default(),
            power: 0,
            control: Control::Position as u16,
            error: 0,
            warning: 0,
            temperature: [0.0; JOINTS],
            msr_jnt_pos: [0.0; JOINTS],
            msr_cart_pos: [0.0; CART_FRM_DIM],
            cmd_jnt_pos: [0.0; JOINTS],
            cmd_jnt_pos_fri_offset: [0.0; JOINTS],
            cmd_cart_pos: [0.0; CART_FRM_DIM],
            cmd_cart_pos_fri_offset: [0.0; CART_FRM_DIM],
            msr_jnt_trq: [0.0; JOINTS],
            est_ext_jnt_trq: [0.0; JOINTS],
            est_ext_tcp_ft: [0.0; CART_VEC],
            jacobian: [0.0; 6 * JOINTS],
            mass_matrix: [0.0; JOINTS * JOINTS],
            gravity: [0.0; JOINTS],
        }
    }
}

impl Default for Cmd {
    fn default() -> Self {
        Self {
            header: Header::default(),
            krl: Krl::default(),
            cmd_flags: flags::JNTPOS,
            jnt_pos: [0.0; JOINTS],
            cart_pos: [0.0; CART_FRM_DIM],
            add_jnt_trq: [0.0; JOINTS],
            add_tcp_ft: [0.0; CART_VEC],
            jnt_stiffness: [0.0; JOINTS],
            jnt_damping: [0.0; JOINTS],
            cart_stiffness: [0.0; CART_VEC],
            cart_damping: [0.0; CART_VEC],
        }
    }
}

/// Little-endian writer over a fixed buffer.
struct W<'a> {
    b: &'a mut [u8],
    at: usize,
}

impl W<'_> {
    fn u16(&mut self, v: u16) {
        self.b[self.at..self.at + 2].copy_from_slice(&v.to_le_bytes());
        self.at += 2;
    }
    fn u32(&mut self, v: u32) {
        self.b[self.at..self.at + 4].copy_from_slice(&v.to_le_bytes());
        self.at += 4;
    }
    fn i32(&mut self, v: i32) {
        self.u32(v as u32);
    }
    fn f32(&mut self, v: f32) {
        self.u32(v.to_bits());
    }
    fn f32s(&mut self, v: &[f32]) {
        for x in v {
            self.f32(*x);
        }
    }
}

/// Little-endian reader over a buffer of checked length.
struct R<'a> {
    b: &'a [u8],
    at: usize,
}

impl R<'_> {
    fn u16(&mut self) -> u16 {
        let v = u16::from_le_bytes([self.b[self.at], self.b[self.at + 1]]);
        self.at += 2;
        v
    }
    fn u32(&mut self) -> u32 {
        let v = u32::from_le_bytes([self.b[self.at], self.b[self.at + 1], self.b[self.at + 2], self.b[self.at + 3]]);
        self.at += 4;
        v
    }
    fn i32(&mut self) -> i32 {
        self.u32() as i32
    }
    fn f32(&mut self, field: &'static str) -> Result<f32, FriError> {
        let v = f32::from_bits(self.u32());
        if v.is_finite() { Ok(v) } else { Err(FriError::NonFinite { field }) }
    }
    fn f32s<const N: usize>(&mut self, field: &'static str) -> Result<[f32; N], FriError> {
        let mut out = [0.0; N];
        for o in &mut out {
            *o = self.f32(field)?;
        }
        Ok(out)
    }
}

fn write_header(w: &mut W, h: &Header, size: usize, id: u16) {
    w.u16(h.send_seq);
    w.u16(h.refl_seq);
    w.u16(size as u16);
    w.u16(id);
}

fn read_header(r: &mut R, size: usize, id: u16) -> Result<Header, FriError> {
    if r.b.len() != size {
        return Err(FriError::WrongSize { got: r.b.len(), expected: size });
    }
    let send_seq = r.u16();
    let refl_seq = r.u16();
    let packet_size = r.u16();
    let datagram_id = r.u16();
    if datagram_id != id {
        return Err(FriError::WrongDatagramId { got: datagram_id, expected: id });
    }
    if packet_size as usize != size {
        return Err(FriError::WrongPacketSize { got: packet_size, expected: size as u16 });
    }
    Ok(Header { send_seq, refl_seq })
}

fn write_krl(w: &mut W, k: &Krl) {
    w.f32s(&k.real);
    for v in k.int {
        w.i32(v);
    }
    w.u16(k.bools);
    w.u16(0); // fill
}

fn read_krl(r: &mut R) -> Result<Krl, FriError> {
    let real = r.f32s::<USER_SIZE>("krl.realData")?;
    let mut int = [0; USER_SIZE];
    for v in &mut int {
        *v = r.i32();
    }
    let bools = r.u16();
    let _fill = r.u16();
    Ok(Krl { real, int, bools })
}

impl Msr {
    /// Encodes into the 916-byte wire form.
    pub fn encode(&self, out: &mut [u8; MSR_SIZE]) {
        let mut w = W { b: out, at: 0 };
        write_header(&mut w, &self.header, MSR_SIZE, MSR_DATAGRAM_ID);
        write_krl(&mut w, &self.krl);
        w.f32(self.timestamp);
        w.u16(self.state as u16);
        w.u16(self.quality as u16);
        w.f32(self.desired_msr_sample_time);
        w.f32(self.desired_cmd_sample_time);
        w.f32(self.safety_limits);
        w.f32(self.stat.answer_rate);
        w.f32(self.stat.latency);
        w.f32(self.stat.jitter);
        w.f32(self.stat.miss_rate);
        w.u32(self.stat.miss_counter);
        w.u16(self.power);
        w.u16(self.control);
        w.u16(self.error);
        w.u16(self.warning);
        w.f32s(&self.temperature);
        w.f32s(&self.msr_jnt_pos);
        w.f32s(&self.msr_cart_pos);
        w.f32s(&self.cmd_jnt_pos);
        w.f32s(&self.cmd_jnt_pos_fri_offset);
        w.f32s(&self.cmd_cart_pos);
        w.f32s(&self.cmd_cart_pos_fri_offset);
        w.f32s(&self.msr_jnt_trq);
        w.f32s(&self.est_ext_jnt_trq);
        w.f32s(&self.est_ext_tcp_ft);
        w.f32s(&self.jacobian);
        w.f32s(&self.mass_matrix);
        w.f32s(&self.gravity);
        debug_assert_eq!(w.at, MSR_SIZE);
    }

    /// Decodes a received datagram: exact size, id, packetSize, finite floats, known enums.
    pub fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut r = R { b: bytes, at: 0 };
        let header = read_header(&mut r, MSR_SIZE, MSR_DATAGRAM_ID)?;
        let krl = read_krl(&mut r)?;
        let timestamp = r.f32("timestamp")?;
        let s = r.u16();
        let state = FriState::from_u16(s).ok_or(FriError::BadEnum { field: "state", value: s })?;
        let q = r.u16();
        let quality = Quality::from_u16(q).ok_or(FriError::BadEnum { field: "quality", value: q })?;
        Ok(Self {
            header,
            krl,
            timestamp,
            state,
            quality,
            desired_msr_sample_time: r.f32("desiredMsrSampleTime")?,
            desired_cmd_sample_time: r.f32("desiredCmdSampleTime")?,
            safety_limits: r.f32("safetyLimits")?,
            stat: Statistics {
                answer_rate: r.f32("stat.answerRate")?,
                latency: r.f32("stat.latency")?,
                jitter: r.f32("stat.jitter")?,
                miss_rate: r.f32("stat.missRate")?,
                miss_counter: r.u32(),
            },
            power: r.u16(),
            control: r.u16(),
            error: r.u16(),
            warning: r.u16(),
            temperature: r.f32s("temperature")?,
            msr_jnt_pos: r.f32s("msrJntPos")?,
            msr_cart_pos: r.f32s("msrCartPos")?,
            cmd_jnt_pos: r.f32s("cmdJntPos")?,
            cmd_jnt_pos_fri_offset: r.f32s("cmdJntPosFriOffset")?,
            cmd_cart_pos: r.f32s("cmdCartPos")?,
            cmd_cart_pos_fri_offset: r.f32s("cmdCartPosFriOffset")?,
            msr_jnt_trq: r.f32s("msrJntTrq")?,
            est_ext_jnt_trq: r.f32s("estExtJntTrq")?,
            est_ext_tcp_ft: r.f32s("estExtTcpFT")?,
            jacobian: r.f32s("jacobian")?,
            mass_matrix: r.f32s("massMatrix")?,
            gravity: r.f32s("gravity")?,
        })
    }
}

impl Cmd {
    /// Encodes into the 376-byte wire form.
    pub fn encode(&self, out: &mut [u8; CMD_SIZE]) {
        let mut w = W { b: out, at: 0 };
        write_header(&mut w, &self.header, CMD_SIZE, CMD_DATAGRAM_ID);
        write_krl(&mut w, &self.krl);
        w.u32(self.cmd_flags);
        w.f32s(&self.jnt_pos);
        w.f32s(&self.cart_pos);
        w.f32s(&self.add_jnt_trq);
        w.f32s(&self.add_tcp_ft);
        w.f32s(&self.jnt_stiffness);
        w.f32s(&self.jnt_damping);
        w.f32s(&self.cart_stiffness);
        w.f32s(&self.cart_damping);
        debug_assert_eq!(w.at, CMD_SIZE);
    }

    /// Decodes a received datagram: exact size, id, packetSize, finite floats.
    pub fn decode(bytes: &[u8]) -> Result<Self, FriError> {
        let mut r = R { b: bytes, at: 0 };
        let header = read_header(&mut r, CMD_SIZE, CMD_DATAGRAM_ID)?;
        let krl = read_krl(&mut r)?;
        Ok(Self {
            header,
            krl,
            cmd_flags: r.u32(),
            jnt_pos: r.f32s("jntPos")?,
            cart_pos: r.f32s("cartPos")?,
            add_jnt_trq: r.f32s("addJntTrq")?,
            add_tcp_ft: r.f32s("addTcpFT")?,
            jnt_stiffness: r.f32s("jntStiffness")?,
            jnt_damping: r.f32s("jntDamping")?,
            cart_stiffness: r.f32s("cartStiffness")?,
            cart_damping: r.f32s("cartDamping")?,
        })
    }
}

/// Counts of rejected datagrams by reason (what a receiver reports).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounts {
    /// Wrong size.
    pub wrong_size: u64,
    /// Wrong datagram id.
    pub wrong_id: u64,
    /// Wrong packetSize field.
    pub wrong_packet_size: u64,
    /// Non-finite float.
    pub non_finite: u64,
    /// Unknown enum value.
    pub bad_enum: u64,
}

impl RejectCounts {
    /// Counts one rejection.
    pub fn count(&mut self, e: FriError) {
        match e {
            FriError::WrongSize { .. } => self.wrong_size += 1,
            FriError::WrongDatagramId { .. } => self.wrong_id += 1,
            FriError::WrongPacketSize { .. } => self.wrong_packet_size += 1,
            FriError::NonFinite { .. } => self.non_finite += 1,
            FriError::BadEnum { .. } => self.bad_enum += 1,
        }
    }

    /// All rejections.
    pub fn total(&self) -> u64 {
        self.wrong_size + self.wrong_id + self.wrong_packet_size + self.non_finite + self.bad_enum
    }
}
