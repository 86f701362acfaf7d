//! `reblend bench-grains`: the physics pouring world's kernels, calibrated and timed — the
//! angle of repose of a poured heap, a silo's discharge against Beverloo's law, and one
//! physics pour (the scripted expert's demonstration) beside the surrogate's, with what a
//! physics step costs (kernels, µs per step, real-time factor).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use serde_json::json;

use reblend_sim::tasks::pour::dem::{MAIZE, SUBSTEP};
use reblend_sim::tasks::pour::{self, calibrate, physics};

/// Arguments of `reblend bench-grains`.
#[derive(Args, Debug)]
pub struct BenchGrainsArgs {
    /// Kernels in the heap.
    #[arg(long, default_value_t = 1000)]
    heap: usize,
    /// Kernels in the silo.
    #[arg(long, default_value_t = 2700)]
    silo: usize,
    /// The states (m,x) of the pours, each the expert's demonstration for it.
    #[arg(long, value_delimiter = ';', default_value = "0.1,1.1;0.2,1.1;0.3,1.0")]
    pours: Vec<String>,
    /// The seed of the heap, the silo and the fill.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write the figures as JSON here.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn state(s: &str) -> Result<[f64; 2]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--pours {s:?}: not m,x"))?;
    match v[..] {
        [m, x]
            if (pour::M_RANGE.0..=pour::M_RANGE.1).contains(&m) && (pour::X_RANGE.0..=pour::X_RANGE.1).contains(&x) =>
        {
            Ok([m, x])
        }
        _ => {
            anyhow::bail!("--pours {s:?}: expected m,x with m in {:?} kg and x in {:?} m", pour::M_RANGE, pour::X_RANGE)
        }
    }
}

/// Runs `reblend bench-grains`.
pub fn run(a: BenchGrainsArgs) -> Result<()> {
    let states: Vec<[f64; 2]> = a.pours.iter().map(|s| state(s)).collect::<Result<_>>()?;
    eprintln!("bench-grains: a heap of {} kernels…", a.heap);
    let heap = calibrate::heap(MAIZE, a.heap, a.seed);
    println!(
        "heap: {} kernels, flank {:.1}° (maize 23–30°), apex {:.1} mm; {} substeps at {:.0} µs",
        heap.kernels,
        heap.angle_deg,
        heap.height * 1e3,
        heap.steps,
        heap.step_s * 1e6
    );
    eprintln!("bench-grains: a silo of {} kernels…", a.silo);
    let silo = calibrate::silo(MAIZE, calibrate::SILO_RADIUS, calibrate::SILO_ORIFICE, a.silo, 3, 0.25, a.seed);
    println!(
        "silo: {} kernels, orifice {:.0} mm ({:.1} kernels), fill {:.0} mm at {:.0} kg/m³; rates {} kg/s against Beverloo's {:.3}; {} substeps at {:.0} µs",
        silo.kernels,
        silo.orifice * 1e3,
        silo.orifice / calibrate::grain_diameter(&MAIZE),
        silo.fill_height * 1e3,
        silo.bulk_density,
        silo.rates.iter().map(|r| format!("{r:.3}")).collect::<Vec<_>>().join(", "),
        silo.beverloo,
        silo.steps,
        silo.step_s * 1e6
    );
    eprintln!("bench-grains: settling cup A's fill ({} kernels)…", physics::kernel_count());
    let fill = physics::settle_fill(a.seed, physics::kernel_count());
    let mut pours = Vec::new();
    for q in &states {
        let (traj, _) = pour::demonstration(q).map_err(|e| anyhow::anyhow!(e))?;
        let surrogate = pour::pour_along(&traj, q[1]);
        let start = pour::start_pose().map_err(|e| anyhow::anyhow!(e))?;
        let mut w = physics::World::with_fill(pour::Scene::still(q[0], q[1]), a.seed, &start, fill.clone());
        w.go();
        let started = std::time::Instant::now();
        let steps = w.follow(&traj, 1.5);
        let step_s = started.elapsed().as_secs_f64() / steps as f64;
        let (m, c) = (w.masses(), w.census());
        println!(
            "pour m = {} kg at x = {} m: physics caught {:.4} kg, spilled {:.4}, left {:.4} ({} flying); the surrogate caught {:.4}; {} steps at {:.0} µs ({:.2}× real time)",
            q[0],
            q[1],
            m.caught,
            m.spilled,
            m.left,
            c.flying,
            surrogate.caught,
            steps,
            step_s * 1e6,
            physics::STEP / step_s
        );
        pours.push(json!({
            "m": q[0], "x": q[1], "physics": {"caught": m.caught, "spilled": m.spilled, "left": m.left, "flying": c.flying},
            "surrogate": {"caught": surrogate.caught, "spilled": surrogate.spilled, "left": surrogate.left},
            "steps": steps, "step_us": step_s * 1e6, "real_time_factor": physics::STEP / step_s,
        }));
    }
    if let Some(out) = &a.out {
        let v = json!({
            "kernels": physics::kernel_count(), "kernel_mean_mass_kg": MAIZE.mean_mass(), "step_s": physics::STEP, "substep_s": SUBSTEP,
            "heap": {"kernels": heap.kernels, "angle_deg": heap.angle_deg, "height_m": heap.height, "steps": heap.steps, "step_us": heap.step_s * 1e6},
            "silo": {"kernels": silo.kernels, "orifice_m": silo.orifice, "fill_height_m": silo.fill_height, "bulk_density": silo.bulk_density,
                     "rates_kg_s": silo.rates, "beverloo_kg_s": silo.beverloo, "steps": silo.steps, "step_us": silo.step_s * 1e6},
            "pours": pours,
        });
        std::fs::write(out, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("writing {}", out.display()))?;
        eprintln!("bench-grains: wrote {}", out.display());
    }
    Ok(())
}
