//! What the integration tests share: where the workspace's binaries are.
//!
//! Cargo gives `CARGO_BIN_EXE_<name>` only to the tests of the package that owns the
//! binary; these tests drive the binaries of six packages (reblendd, reblend-cli,
//! reblend-sim, reblend-lab, reblend-view and reblend-ros2), which `cargo test` at the
//! workspace root builds into the same target directory as the test executables — because
//! each of those packages has an integration test of its own (`tests/binary.rs`): cargo
//! builds a package's binaries only for its integration tests.

use std::path::PathBuf;

/// The path of the workspace binary `name` (`reblendd`, `reblend`, `lwr-sim`,
/// `reblend-lab`), beside the running test executable's directory. Panics, saying how to
/// build it, when it is not there.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    // target/<profile>/deps/<test>-<hash> → target/<profile>/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("the target directory");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: run the tests from the workspace root (`cargo test --release`), which builds every binary",
        path.display()
    );
    path
}
