//! The ROS 2 messages the bridge speaks, field for field as their `.msg` files (CDR
//! serialises a struct's fields in order, so the order is the wire format), and their DDS
//! type names (`sensor_msgs::msg::dds_::JointState_`, built by ros2-client from the
//! package and type given here).

use ros2_client::Message;
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The wall clock now (ROS time without a simulated clock).
    pub fn now() -> Self {
        let d = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        Self { sec: d.as_secs() as i32, nanosec: d.subsec_nanos() }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Header {
    /// When the data were taken.
    pub stamp: Time,
    /// The frame they are in.
    pub frame_id: String,
}

impl Header {
    /// Stamped now, in no frame.
    pub fn now() -> Self {
        Self { stamp: Time::now(), frame_id: String::new() }
    }
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// The joints' names.
    pub name: Vec<String>,
    /// \[rad\].
    pub position: Vec<f64>,
    /// \[rad/s\] (empty when not known).
    pub velocity: Vec<f64>,
    /// \[N m\] (empty when not known).
    pub effort: Vec<f64>,
}
impl Message for JointState {}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct MultiArrayDimension {
    /// What the dimension is.
    pub label: String,
    /// Its length.
    pub size: u32,
    /// Its stride in the data.
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct MultiArrayLayout {
    /// The dimensions, outermost first.
    pub dim: Vec<MultiArrayDimension>,
    /// Padding elements at the start of the data.
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Float64MultiArray {
    /// How `data` is laid out (the bridge reads `data` from `data_offset` on).
    pub layout: MultiArrayLayout,
    /// The values.
    pub data: Vec<f64>,
}
impl Message for Float64MultiArray {}

impl Float64MultiArray {
    /// A flat array of `data`, its one dimension labelled `label`.
    pub fn vector(label: &str, data: Vec<f64>) -> Self {
        let n = data.len() as u32;
        Self {
            layout: MultiArrayLayout {
                dim: vec![MultiArrayDimension { label: label.into(), size: n, stride: n }],
                data_offset: 0,
            },
            data,
        }
    }
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct Point {
    /// \[m\].
    pub x: f64,
    /// \[m\].
    pub y: f64,
    /// \[m\].
    pub z: f64,
}

/// `geometry_msgs/msg/PointStamped`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct PointStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The point.
    pub point: Point,
}
impl Message for PointStamped {}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}
impl Message for StringMsg {}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct KeyValue {
    /// The key.
    pub key: String,
    /// The value, as text.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct DiagnosticStatus {
    /// [`OK`], [`WARN`], [`ERROR`] or [`STALE`].
    pub level: u8,
    /// What is reported on (`reblend: controller`).
    pub name: String,
    /// The state in words.
    pub message: String,
    /// The hardware it is about.
    pub hardware_id: String,
    /// Every value reported.
    pub values: Vec<KeyValue>,
}

/// `DiagnosticStatus.level`: all is well.
pub const OK: u8 = 0;
/// `DiagnosticStatus.level`: a warning.
pub const WARN: u8 = 1;
/// `DiagnosticStatus.level`: an error.
pub const ERROR: u8 = 2;
/// `DiagnosticStatus.level`: no news.
pub const STALE: u8 = 3;

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct DiagnosticArray {
    /// Stamp.
    pub header: Header,
    /// One status per component.
    pub status: Vec<DiagnosticStatus>,
}
impl Message for DiagnosticArray {}

/// `std_srvs/srv/Trigger`'s request: no field, so IDL's placeholder member.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct TriggerRequest {
    /// Always 0.
    pub structure_needs_at_least_one_member: u8,
}
impl Message for TriggerRequest {}

/// `std_srvs/srv/Trigger`'s response.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct TriggerResponse {
    /// Whether the daemon did it.
    pub success: bool,
    /// The daemon's message, or why not.
    pub message: String,
}
impl Message for TriggerResponse {}
