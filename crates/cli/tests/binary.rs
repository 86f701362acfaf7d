//! The reblend binary itself: the operator's verbs are its own, the research verbs are
//! named in its help, an unknown verb is a usage error. (Forwarding to reblend-lab is
//! tested at the workspace root, where both binaries are built.)

use std::process::Command;

fn reblend(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_reblend")).args(args).output().expect("running reblend")
}

#[test]
fn help_lists_the_operator_verbs_and_the_research_verbs() {
    let o = reblend(&["--help"]);
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for verb in ["status", "start", "stop", "record", "replay", "shutdown"] {
        assert!(help.contains(&format!("  {verb}")), "{verb} missing from:\n{help}");
    }
    for verb in reblend_cli::lab::VERBS {
        assert!(help.contains(&format!("  {verb} ")), "{verb} missing from:\n{help}");
    }
}

#[test]
fn an_unknown_verb_is_a_usage_error_and_is_not_forwarded() {
    let o = reblend(&["frobnicate"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unrecognized subcommand 'frobnicate'"));
}
