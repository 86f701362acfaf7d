//! The report of `reblend reproduce camera` (`camera_trial.rs`): results.json and tables.md.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use reblend_sim::camera::CameraSpec;
use reblend_sim::tasks::reach_target::TargetPath;
use serde::Serialize;

/// One executed path.
#[derive(Debug, Clone, Serialize)]
pub struct CameraRun {
    /// The path's number.
    pub path: usize,
    /// Ticks the limiter changed a moving setpoint (homing and movement).
    pub limited_ticks: u64,
    /// Σ_t Σ_i |w_i(t) − w_i(t−1)| over the movement.
    pub total_variation: f64,
    /// The part of it after the target stopped.
    pub tv_still: f64,
    /// The largest |re-computed − recorded| of the four strongest weights.
    pub weight_check: f64,
    /// The flange's distance to the true final target at Done \[mm\].
    pub final_error_mm: f64,
    /// How long the movement ran \[s\].
    pub movement_s: f64,
    /// Environment updates the daemon applied during the movement.
    pub updates: usize,
    /// The delay that best lines the applied states up with the truth \[ms\].
    pub lag_ms: f64,
    /// The RMS of applied − true at that delay, per coordinate \[mm\].
    pub noise_mm: f64,
    /// The largest |applied − true at the same tick| \[mm\].
    pub largest_error_mm: f64,
}

/// A camera's settings as written.
#[derive(Debug, Clone, Serialize)]
pub struct CameraJson {
    rate_hz: f64,
    noise_mm: f64,
    latency_ms: f64,
    drop_rate: f64,
    seed: u64,
}

impl From<CameraSpec> for CameraJson {
    fn from(c: CameraSpec) -> Self {
        Self {
            rate_hz: c.rate_hz,
            noise_mm: c.noise_m * 1e3,
            latency_ms: c.latency_s * 1e3,
            drop_rate: c.drop_rate,
            seed: c.seed,
        }
    }
}

/// One camera and its runs.
#[derive(Debug, Clone, Serialize)]
pub struct Condition {
    /// "noise-free" or "camera".
    pub name: String,
    /// Its settings.
    pub camera: CameraJson,
    /// Its runs, by path.
    pub runs: Vec<CameraRun>,
}

#[derive(Serialize)]
struct PathJson {
    from: [f64; 2],
    to: [f64; 2],
    move_s: f64,
}

#[derive(Serialize)]
struct Summary {
    name: String,
    limited_ticks_total: u64,
    total_variation_mean: f64,
    total_variation_max: f64,
    tv_moving_mean: f64,
    tv_still_mean: f64,
    movement_s_mean: f64,
    movement_s_max: f64,
    final_error_mm_mean: f64,
    final_error_mm_max: f64,
    lag_ms_mean: f64,
    noise_mm_mean: f64,
}

#[derive(Serialize)]
struct Results<'a> {
    command: &'static str,
    model: &'static str,
    path_seed: u64,
    paths: Vec<PathJson>,
    conditions: &'a [Condition],
    summary: Vec<Summary>,
    /// Per path: the camera's total variation over the noise-free one's.
    tv_ratio: Vec<f64>,
    seconds: f64,
}

/// The command that writes docs/results/camera.
pub const COMMAND: &str = "reblend reproduce camera --out-dir docs/results/camera";

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n.max(1) as f64
}

fn summarise(c: &Condition) -> Summary {
    let r = &c.runs;
    Summary {
        name: c.name.clone(),
        limited_ticks_total: r.iter().map(|x| x.limited_ticks).sum(),
        total_variation_mean: mean(r.iter().map(|x| x.total_variation)),
        total_variation_max: r.iter().map(|x| x.total_variation).fold(0.0, f64::max),
        tv_moving_mean: mean(r.iter().map(|x| x.total_variation - x.tv_still)),
        tv_still_mean: mean(r.iter().map(|x| x.tv_still)),
        movement_s_mean: mean(r.iter().map(|x| x.movement_s)),
        movement_s_max: r.iter().map(|x| x.movement_s).fold(0.0, f64::max),
        final_error_mm_mean: mean(r.iter().map(|x| x.final_error_mm)),
        final_error_mm_max: r.iter().map(|x| x.final_error_mm).fold(0.0, f64::max),
        lag_ms_mean: mean(r.iter().map(|x| x.lag_ms)),
        noise_mm_mean: mean(r.iter().map(|x| x.noise_mm)),
    }
}

/// Writes results.json and tables.md into `out`; `conditions` are the noise-free camera's
/// runs, then the camera's, over `paths`.
pub fn write_results(out: &Path, paths: &[TargetPath], conditions: &[Condition], seconds: f64) -> Result<()> {
    let summary: Vec<Summary> = conditions.iter().map(summarise).collect();
    let tv_ratio: Vec<f64> = match conditions {
        [a, b] => a.runs.iter().zip(&b.runs).map(|(x, y)| y.total_variation / x.total_variation).collect(),
        _ => vec![],
    };
    let results = Results {
        command: COMMAND,
        model: "docs/results/reaching/model.json",
        path_seed: crate::camera_trial::PATH_SEED,
        paths: paths.iter().map(|p| PathJson { from: p.from, to: p.to, move_s: p.move_s }).collect(),
        conditions,
        summary,
        tv_ratio,
        seconds,
    };
    std::fs::write(out.join("results.json"), serde_json::to_string_pretty(&results)? + "\n")?;
    std::fs::write(out.join("tables.md"), tables(&results))?;
    println!("wrote {} and {}", out.join("results.json").display(), out.join("tables.md").display());
    Ok(())
}

fn tables(r: &Results) -> String {
    let mut s = String::from("# A moving target seen through a camera (issue 36)\n\n");
    let _ = writeln!(
        s,
        "Written by `{}` ({:.0} s). The reaching model ({}) executed on lwr-sim's moving table target \
         (`--world reach-target`) through reblendd, in lockstep, while the target moves on {} seeded paths \
         (seed {}; each from one table position to another over 5-8 s, minimum jerk, then still; every \
         movement lasts longer than its target moves). The target reaches reblendd through lwr-sim's camera: \
         noise-free (every frame the truth at capture, delivered at once) and the default camera \
         (config/lwr-sim.toml `[camera]`), the same paths.\n",
        r.command,
        r.seconds,
        r.model,
        r.paths.len(),
        r.path_seed
    );
    s += "| camera | rate | noise | latency | dropped |\n|---|---|---|---|---|\n";
    for c in r.conditions {
        let k = &c.camera;
        let _ = writeln!(
            s,
            "| {} | {} Hz | {} mm | {} ms | {} % |",
            c.name,
            k.rate_hz,
            k.noise_mm,
            k.latency_ms,
            k.drop_rate * 100.0
        );
    }
    s += "\n## Summary\n\n| camera | limited ticks (all runs) | TV mean | TV max | TV while the target moves, mean | TV after it stopped, mean | movement mean / max [s] | final error mean / max [mm] | measured lag mean [ms] | measured noise mean [mm] |\n|---|---|---|---|---|---|---|---|---|---|\n";
    for m in &r.summary {
        let _ = writeln!(
            s,
            "| {} | {} | {:.4} | {:.4} | {:.4} | {:.4} | {:.1} / {:.1} | {:.2} / {:.2} | {:.1} | {:.2} |",
            m.name,
            m.limited_ticks_total,
            m.total_variation_mean,
            m.total_variation_max,
            m.tv_moving_mean,
            m.tv_still_mean,
            m.movement_s_mean,
            m.movement_s_max,
            m.final_error_mm_mean,
            m.final_error_mm_max,
            m.lag_ms_mean,
            m.noise_mm_mean
        );
    }
    s += "\nTV is the weights' total variation over the movement, Σ_t Σ_i |w_i(t) − w_i(t−1)| over all \
          15 entries and every tick; the weights are re-computed from the daemon's recording of the run (the \
          blend restarted at the start's state, each applied update at its tick) and checked against the four \
          strongest it recorded every tick (largest difference in the table below). The measured lag and \
          noise are the delay that best lines the states reblendd applied up with the true target, and the \
          RMS per coordinate left at that delay. \"While the target moves\" counts the ticks that see the \
          world before the path's end, \"after it stopped\" the rest. A movement ends (Done) when the DMPs are at \
          their blended goal and every weight within 1e-3 of its target (reblend_maths::blend::DONE_WEIGHT_TOL): \
          through the noisy camera each frame moves the targets again, so the movements run on, the weights \
          jittering about the held target, until frames happen to keep them within the tolerance.\n\n## Per path\n\n";
    s += "| path | from → to [m] | moves [s] | movement [s] (nf / cam) | TV noise-free | TV camera | ratio | TV while moving (nf / cam) | limited (nf / cam) | final error [mm] (nf / cam) | updates (nf / cam) | lag [ms] | noise [mm] | largest \\|applied − true\\| [mm] | weight check |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    if let [a, b] = r.conditions {
        for (k, (x, y)) in a.runs.iter().zip(&b.runs).enumerate() {
            let p = &r.paths[k];
            let _ = writeln!(
                s,
                "| {k} | ({:.3}, {:.3}) → ({:.3}, {:.3}) | {:.1} | {:.1} / {:.1} | {:.4} | {:.4} | {:.2} | {:.4} / {:.4} | {} / {} | {:.2} / {:.2} | {} / {} | {:.0} | {:.2} | {:.1} | {:.0e} |",
                p.from[0],
                p.from[1],
                p.to[0],
                p.to[1],
                p.move_s,
                x.movement_s,
                y.movement_s,
                x.total_variation,
                y.total_variation,
                y.total_variation / x.total_variation,
                x.total_variation - x.tv_still,
                y.total_variation - y.tv_still,
                x.limited_ticks,
                y.limited_ticks,
                x.final_error_mm,
                y.final_error_mm,
                x.updates,
                y.updates,
                y.lag_ms,
                y.noise_mm,
                y.largest_error_mm,
                x.weight_check.max(y.weight_check)
            );
        }
    }
    s
}
