//! Task definitions on top of the maths and the robot: each gives ground truth or a reward,
//! and a database generator.
//!
//! - [`obstacle`]: the synthetic task of Sec. VI-A (eq. 14);
//! - [`pour`]: pouring corn into a moving cup (Sec. VI-C), the world lwr-sim simulates;
//! - [`reach`]: reaching table positions with the LWR 4+ (Sec. VI-B);
//! - [`reach_target`]: the moving table target of lwr-sim's `reach-target` world;
//! - [`reach_standin`]: an analytic 7-DoF fixture for tests and the loopback demo;
//! - [`generated`]: databases of any size, for benchmarks.

pub mod generated;
pub mod obstacle;
pub mod pour;
pub mod reach;
pub mod reach_standin;
pub mod reach_target;

/// Writes a 7-joint trajectory as a demonstration CSV (`t, a1, a2, e1, a3, a4, a5, a6`, the
/// LWR's joint names, in rad) to `path`: the files of config/reach/ and config/pour/.
pub fn write_joint_csv(path: &std::path::Path, demo: &reblend_maths::trajectory::Trajectory) -> Result<(), String> {
    let mut csv = String::from("t, a1, a2, e1, a3, a4, a5, a6\n");
    for (i, t) in demo.times().iter().enumerate() {
        csv += &format!("{t:.4}");
        for v in demo.sample(i) {
            csv += &format!(", {v:.9}");
        }
        csv += "\n";
    }
    std::fs::write(path, csv).map_err(|e| format!("writing {}: {e}", path.display()))
}
