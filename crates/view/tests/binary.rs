//! The reblend-view binary itself: it writes the URDF the library generates, refuses bad
//! arguments with the reason, and never needs a daemon to start. (Its end-to-end test,
//! with Foxglove's own client, is at the workspace root: tests/online/view.rs.)

use std::process::Command;

fn view(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_reblend-view")).args(args).output().expect("running reblend-view")
}

#[test]
fn urdf_writes_the_generated_urdf() {
    let o = view(&["--urdf", "-"]);
    assert!(o.status.success());
    assert_eq!(String::from_utf8(o.stdout).unwrap(), reblend_lwr::urdf::urdf());
}

#[test]
fn bad_arguments_are_refused_with_the_reason() {
    for (args, why) in [
        (&["--backlog", "3"][..], "--backlog must be from 16 to 65536"),
        (&["--seconds=-1"][..], "--seconds must be positive"),
        (&["--instance", "a/b"][..], "--instance must be"),
        (&["--config", "/nonexistent/reblendd.toml"][..], "/nonexistent/reblendd.toml"),
    ] {
        let o = view(args);
        assert!(!o.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(why), "{args:?}: {err}");
    }
}
