//! The reblendd binary itself (the workspace's tests in tests/ drive it at length): its help
//! and its refusal of a bad configuration, before it opens anything.

use std::process::Command;

fn reblendd(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_reblendd")).args(args).output().expect("running reblendd")
}

#[test]
fn help_names_the_options_a_service_needs() {
    let o = reblendd(&["--help"]);
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for opt in ["--config", "--instance", "--model"] {
        assert!(help.contains(opt), "{opt} missing from:\n{help}");
    }
}

#[test]
fn the_removed_publish_subscribe_link_is_refused_naming_what_to_use() {
    let dir = std::env::temp_dir().join(format!("reblendd-bin-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("reblendd.toml");
    std::fs::write(&cfg, "[loop]\npacing = \"robot\"\n[robot]\nlink = \"iceoryx2\"\n").unwrap();
    let o = reblendd(&["--config", cfg.to_str().unwrap(), "--instance", &format!("bin-{}", std::process::id())]);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("robot.link = \"iceoryx2\"") && err.contains("was removed") && err.contains("iceoryx2-board"),
        "{err}"
    );
}
