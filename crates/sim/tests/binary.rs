//! The lwr-sim binary itself (tests/ at the workspace root drive it against reblendd).

use std::process::Command;

#[test]
fn the_removed_publish_subscribe_link_is_refused_naming_what_to_use() {
    let o = Command::new(env!("CARGO_BIN_EXE_lwr-sim"))
        .args(["--link", "iceoryx2", "--instance", &format!("sim-bin-{}", std::process::id())])
        .output()
        .expect("running lwr-sim");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("was removed") && err.contains("fri-udp"), "{err}");
}
