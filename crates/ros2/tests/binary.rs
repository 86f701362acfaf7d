//! The reblend-ros2 binary itself: its configuration is checked before anything runs, and
//! without a daemon it fails at once, before any DDS traffic. (The bridge across network
//! namespaces is tested at the workspace root: tests/online/ros2.rs.)

use std::process::Command;

fn bridge(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_reblend-ros2")).args(args).output().expect("running reblend-ros2")
}

#[test]
fn a_bad_rate_is_a_configuration_error() {
    let o = bridge(&["--rate", "5000", "--check-config"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("outside 1 to 1000 Hz"));
}

#[test]
fn without_a_daemon_it_fails_before_any_dds_traffic() {
    let instance = format!("ros2-binary-{}", std::process::id());
    let o = bridge(&["--instance", &instance]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&instance), "{err}");
}
