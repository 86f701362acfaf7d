//! The reblend-lab binary itself: it answers the research verbs `reblend` forwards to it.

use std::process::Command;

#[test]
fn help_lists_every_research_verb() {
    let o = Command::new(env!("CARGO_BIN_EXE_reblend-lab")).arg("--help").output().expect("running reblend-lab");
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for verb in reblend_cli::lab::VERBS {
        assert!(help.lines().any(|l| l.trim_start().starts_with(verb)), "{verb} missing from:\n{help}");
    }
}
