//! The bridge's configuration: a TOML file (every key optional, unknown keys refused) and
//! the command-line flags, which win over the file. `config/reblend-ros2.toml` documents
//! every key.

use std::path::Path;

use serde::Deserialize;

/// The joint-state rate when none is given \[Hz\].
pub const DEFAULT_RATE_HZ: f64 = 100.0;
/// The highest joint-state rate \[Hz\]: the daemon's loop rate.
pub const MAX_RATE_HZ: f64 = 1000.0;
/// The diagnostics', weights' and environment state's rate when none is given \[Hz\].
pub const DEFAULT_STATUS_RATE_HZ: f64 = 10.0;
/// The highest DDS domain id (RTPS port 7400 + 250 × id must fit in 16 bits).
pub const MAX_DOMAIN_ID: u16 = 232;

/// The file as written; every key optional.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    instance: Option<String>,
    domain_id: Option<u16>,
    node_name: Option<String>,
    joint_state_rate_hz: Option<f64>,
    status_rate_hz: Option<f64>,
    service_mapping: Option<String>,
    point: Option<RawPoint>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPoint {
    q: Option<Vec<String>>,
    frame_id: Option<String>,
}

/// How a service request and its reply are told apart on the wire: rmw_fastrtps's way
/// (the RPC-over-DDS "enhanced" mapping, ROS 2's default middleware) or rmw_cyclonedds's
/// (a request header in the payload).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mapping {
    /// rmw_fastrtps_cpp, rmw_connextdds.
    Enhanced,
    /// rmw_cyclonedds_cpp.
    Cyclone,
}

/// One coordinate of a `geometry_msgs/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// `point.x`.
    X,
    /// `point.y`.
    Y,
    /// `point.z`.
    Z,
}

/// The validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The reblendd instance to bridge.
    pub instance: String,
    /// The DDS domain (ROS_DOMAIN_ID).
    pub domain_id: u16,
    /// The ROS 2 node's name (its topics `~/x` are `/<node_name>/x`).
    pub node_name: String,
    /// `/joint_states` and `~/setpoint` per second.
    pub joint_state_rate_hz: f64,
    /// `/diagnostics`, `~/weights` and `~/env_state` per second.
    pub status_rate_hz: f64,
    /// The services' wire mapping.
    pub service_mapping: Mapping,
    /// `~/env_point`: which coordinates make q, in order.
    pub point_q: Vec<Axis>,
    /// `~/env_point`: the frame a point must be in (`None`: any).
    pub point_frame_id: Option<String>,
}

/// What the command line sets (each `None` leaves the file's value or the default).
#[derive(Debug, Default)]
pub struct Overrides {
    /// `--instance`.
    pub instance: Option<String>,
    /// `--domain-id`.
    pub domain_id: Option<u16>,
    /// `--node-name`.
    pub node_name: Option<String>,
    /// `--rate`.
    pub joint_state_rate_hz: Option<f64>,
    /// `--service-mapping`.
    pub service_mapping: Option<String>,
}

impl Config {
    /// Reads `path` (if given), applies `over`, validates; the error names the key.
    pub fn load(path: Option<&Path>, over: Overrides) -> Result<Self, String> {
        let raw = match path {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| format!("reading {}: {e}", p.display()))?;
                toml::from_str::<RawConfig>(&text).map_err(|e| format!("{}: {e}", p.display()))?
            }
            None => RawConfig::default(),
        };
        Self::from_raw(raw, over)
    }

    /// Parses TOML text.
    #[cfg(test)]
    pub fn from_toml(text: &str, over: Overrides) -> Result<Self, String> {
        Self::from_raw(toml::from_str(text).map_err(|e| e.to_string())?, over)
    }

    fn from_raw(raw: RawConfig, over: Overrides) -> Result<Self, String> {
        let instance = over.instance.or(raw.instance).unwrap_or_else(|| "default".into());
        reblend_ipc::check_instance(&instance).map_err(|e| format!("instance: {e}"))?;
        let domain_id = over.domain_id.or(raw.domain_id).unwrap_or(0);
        if domain_id > MAX_DOMAIN_ID {
            return Err(format!("domain_id: {domain_id} is not a DDS domain (0 to {MAX_DOMAIN_ID})"));
        }
        let node_name = over.node_name.or(raw.node_name).unwrap_or_else(|| "reblend".into());
        check_ros_name(&node_name).map_err(|e| format!("node_name: '{node_name}' {e}"))?;
        let joint_state_rate_hz = over.joint_state_rate_hz.or(raw.joint_state_rate_hz).unwrap_or(DEFAULT_RATE_HZ);
        check_rate(joint_state_rate_hz, MAX_RATE_HZ).map_err(|e| format!("joint_state_rate_hz (--rate): {e}"))?;
        let status_rate_hz = raw.status_rate_hz.unwrap_or(DEFAULT_STATUS_RATE_HZ);
        check_rate(status_rate_hz, 100.0).map_err(|e| format!("status_rate_hz: {e}"))?;
        let service_mapping = match over.service_mapping.or(raw.service_mapping).as_deref() {
            None | Some("enhanced") => Mapping::Enhanced,
            Some("cyclone") => Mapping::Cyclone,
            Some(other) => {
                return Err(format!("service_mapping: '{other}' is not \"enhanced\" (Fast DDS) or \"cyclone\""));
            }
        };
        let point = raw.point.unwrap_or_default();
        let point_q =
            parse_axes(point.q.as_deref().unwrap_or(&["x".into(), "y".into()])).map_err(|e| format!("point.q: {e}"))?;
        let point_frame_id = point.frame_id.filter(|f| !f.is_empty());
        Ok(Self {
            instance,
            domain_id,
            node_name,
            joint_state_rate_hz,
            status_rate_hz,
            service_mapping,
            point_q,
            point_frame_id,
        })
    }
}

fn check_rate(hz: f64, max: f64) -> Result<(), String> {
    if hz.is_finite() && (1.0..=max).contains(&hz) { Ok(()) } else { Err(format!("{hz} Hz is outside 1 to {max} Hz")) }
}

/// A ROS 2 base name: a letter or `_` first, then letters, digits and single `_`s.
fn check_ros_name(name: &str) -> Result<(), &'static str> {
    let mut chars = name.chars();
    match chars.next() {
        None => return Err("is empty"),
        Some(c) if !(c.is_ascii_alphabetic() || c == '_') => return Err("must start with a letter or '_'"),
        _ => {}
    }
    if !chars.all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err("may hold only letters, digits and '_'");
    }
    if name.contains("__") {
        return Err("may not hold '__'");
    }
    Ok(())
}

fn parse_axes(names: &[String]) -> Result<Vec<Axis>, String> {
    if names.is_empty() || names.len() > 3 {
        return Err(format!("{} coordinates: name 1 to 3 of \"x\", \"y\", \"z\"", names.len()));
    }
    let mut axes = Vec::new();
    for n in names {
        let a = match n.as_str() {
            "x" => Axis::X,
            "y" => Axis::Y,
            "z" => Axis::Z,
            _ => return Err(format!("'{n}' is not \"x\", \"y\" or \"z\"")),
        };
        if axes.contains(&a) {
            return Err(format!("'{n}' is named twice"));
        }
        axes.push(a);
    }
    Ok(axes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_documented_ones() {
        let c = Config::from_toml("", Overrides::default()).unwrap();
        assert_eq!(c.instance, "default");
        assert_eq!(c.domain_id, 0);
        assert_eq!(c.node_name, "reblend");
        assert_eq!(c.joint_state_rate_hz, 100.0);
        assert_eq!(c.status_rate_hz, 10.0);
        assert_eq!(c.service_mapping, Mapping::Enhanced);
        assert_eq!(c.point_q, [Axis::X, Axis::Y]);
        assert_eq!(c.point_frame_id, None);
    }

    #[test]
    fn the_shipped_file_is_valid_and_says_the_defaults() {
        let text = include_str!("../../../config/reblend-ros2.toml");
        assert_eq!(
            Config::from_toml(text, Overrides::default()).unwrap(),
            Config::from_toml("", Overrides::default()).unwrap()
        );
    }

    #[test]
    fn flags_win_over_the_file() {
        let over = Overrides {
            domain_id: Some(7),
            joint_state_rate_hz: Some(1000.0),
            service_mapping: Some("cyclone".into()),
            ..Default::default()
        };
        let c = Config::from_toml("domain_id = 3\njoint_state_rate_hz = 50.0\n", over).unwrap();
        assert_eq!((c.domain_id, c.joint_state_rate_hz, c.service_mapping), (7, 1000.0, Mapping::Cyclone));
    }

    #[test]
    fn each_bad_value_is_refused_naming_its_key() {
        for (text, key) in [
            ("colour = 1", "colour"),
            ("domain_id = 233", "domain_id"),
            ("node_name = \"2x\"", "node_name"),
            ("node_name = \"a__b\"", "node_name"),
            ("node_name = \"a/b\"", "node_name"),
            ("joint_state_rate_hz = 1001.0", "joint_state_rate_hz"),
            ("joint_state_rate_hz = 0.0", "joint_state_rate_hz"),
            ("joint_state_rate_hz = nan", "joint_state_rate_hz"),
            ("status_rate_hz = 1000.0", "status_rate_hz"),
            ("service_mapping = \"zenoh\"", "service_mapping"),
            ("[point]\nq = [\"x\", \"x\"]", "point.q"),
            ("[point]\nq = [\"w\"]", "point.q"),
            ("[point]\nq = []", "point.q"),
            ("[point]\nframe = \"t\"", "frame"),
            ("instance = \"a b\"", "instance"),
        ] {
            let e = Config::from_toml(text, Overrides::default()).unwrap_err();
            assert!(e.contains(key), "{text}: {e}");
        }
    }
}
