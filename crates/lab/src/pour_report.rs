//! The results of `reblend reproduce pouring` ([`crate::reproduce_pour`]): what `results.json`
//! holds, the trials' traces with the daemon's weights, `tables.md` and the figures' input.

use std::fmt::Write as _;

use crate::reproduce_pour::{MOVE_AT, MOVING_M, NN_CANDIDATES, PourSettings, Q_RL_CANDIDATES, SINGLE_CANDIDATES};
use crate::robot::PourExecution;
use anyhow::Result;
use reblend_maths::learn::init::InitMethod;
use reblend_sim::tasks::pour;
use serde::Serialize;

#[derive(Serialize, Clone, Copy)]
pub(crate) struct Stats {
    pub(crate) mean_kg: f64,
    pub(crate) sd_kg: f64,
    pub(crate) max_kg: f64,
}

/// Mean, standard deviation and largest of `errors` \[kg\].
pub(crate) fn stats(errors: &[f64]) -> Stats {
    let (mean_kg, sd_kg, max_kg) = crate::robot_task::mean_sd_max(errors);
    Stats { mean_kg, sd_kg, max_kg }
}

#[derive(Serialize)]
pub(crate) struct Candidate {
    pub(crate) init: InitMethod,
    pub(crate) sigma: f64,
    pub(crate) q_rl: Vec<[f64; 2]>,
    pub(crate) validation: Stats,
    pub(crate) validation_max_spill_kg: f64,
}

#[derive(Serialize)]
pub(crate) struct HeldOutRow {
    pub(crate) q: [f64; 2],
    pub(crate) learned_balance: f64,
    pub(crate) learned_caught: f64,
    pub(crate) learned_spilled: f64,
    /// The same pour in-process, same noise seed.
    pub(crate) inprocess_balance: f64,
    pub(crate) inprocess_caught: f64,
    /// The nearest-neighbour candidates: entry, its state, the balance, spilled.
    pub(crate) nn: Vec<(usize, [f64; 2], f64, f64)>,
    pub(crate) nn_best: usize,
}

#[derive(Serialize)]
pub(crate) struct Trial {
    pub(crate) name: String,
    pub(crate) scene: [f64; 8],
    pub(crate) balance: f64,
    pub(crate) caught: f64,
    pub(crate) spilled: f64,
    pub(crate) error_kg: f64,
    pub(crate) limited_ticks: u64,
    pub(crate) rt_allocations: u64,
    pub(crate) inprocess_caught: f64,
    pub(crate) trace_csv: String,
}

#[derive(Serialize)]
pub(crate) struct Results {
    pub(crate) demonstrations: Vec<[f64; 2]>,
    pub(crate) demo_seconds: [f64; 2],
    pub(crate) basis: usize,
    pub(crate) updates: usize,
    pub(crate) rollouts: usize,
    pub(crate) seed: u64,
    pub(crate) candidates: Vec<Candidate>,
    pub(crate) chosen: usize,
    pub(crate) tuned_identity_alpha: f64,
    pub(crate) tuned_identity_validation: Stats,
    pub(crate) learned_m: Vec<Vec<f64>>,
    pub(crate) learned_alpha_m: f64,
    pub(crate) learned_m_normalised: Vec<Vec<f64>>,
    pub(crate) learning_curve: Vec<f64>,
    pub(crate) held_out: Vec<HeldOutRow>,
    pub(crate) learned: Stats,
    pub(crate) learned_max_spilled_kg: f64,
    pub(crate) nearest: Stats,
    pub(crate) nearest_max_spilled_kg: f64,
    pub(crate) nearest_over_learned: f64,
    pub(crate) inprocess_max_abs_caught_difference_kg: f64,
    pub(crate) inprocess_balance_mismatches: usize,
    pub(crate) alpha_s: f64,
    /// α_s candidates on the moving validation scenes: α_s, error, ticks over the velocity limits.
    pub(crate) glide_validation: Vec<(f64, Stats, u64)>,
    /// Each initial metric's α_m from the sweep and its validation error.
    pub(crate) initial_alpha: Vec<(InitMethod, f64, f64)>,
    pub(crate) trials: Vec<Trial>,
    pub(crate) executions: usize,
    /// Pours executed again after a fault cut them short, with the causes.
    pub(crate) retried: Vec<String>,
    pub(crate) limited_ticks: u64,
    pub(crate) rt_allocations: u64,
    pub(crate) execution_wall_s: f64,
    pub(crate) sim_summary: String,
    pub(crate) seconds: f64,
}

/// Writes `results.json`, `tables.md` and the figures to the output directory.
pub(crate) fn write(results: &Results, a: &PourSettings) -> Result<()> {
    std::fs::write(a.out_dir.join("results.json"), serde_json::to_string_pretty(results)?)?;
    std::fs::write(a.out_dir.join("tables.md"), tables(results, a))?;
    crate::plot::pour_figures(&a.out_dir, &plot_input(results, &a.out_dir)?)?;
    println!("wrote {} in {:.0} s", a.out_dir.display(), results.seconds);
    Ok(())
}

/// lwr-sim's trace of a pour with the daemon's weights (every entry, from the top ones it
/// reports) joined on the time since the start.
pub(crate) fn merge_weights(trace: &str, x: &PourExecution, entries: usize) -> String {
    let mut out = String::new();
    let mut lines = trace.lines();
    let header = lines.next().unwrap_or("");
    let _ = write!(out, "{header}");
    for i in 0..entries {
        let _ = write!(out, ", w{i}");
    }
    out.push('\n');
    let mut k = 0;
    for line in lines {
        let t: f64 = line.split(',').next().and_then(|v| v.trim().parse().ok()).unwrap_or(0.0);
        let tick = (t * 1e3).round() as u64;
        while k + 1 < x.weights.len() && x.weights[k + 1].tick <= tick {
            k += 1;
        }
        let _ = write!(out, "{line}");
        let mut w = vec![0.0; entries];
        if let Some(s) = x.weights.get(k) {
            for (i, v) in s.top_index.iter().zip(&s.top_weight) {
                if (*i as usize) < entries {
                    w[*i as usize] = *v;
                }
            }
        }
        for v in w {
            let _ = write!(out, ", {v:.4}");
        }
        out.push('\n');
    }
    out
}

/// The figures' data: the held-out balances and the trials' traces read back.
fn plot_input(r: &Results, dir: &std::path::Path) -> Result<crate::plot::PourPlot> {
    let learned = r.held_out.iter().map(|h| (h.q[0], h.learned_balance)).collect();
    let nearest = r.held_out.iter().map(|h| (h.q[0], h.nn[h.nn_best].2)).collect();
    let mut trials = Vec::new();
    for t in &r.trials {
        let text = std::fs::read_to_string(dir.join(&t.trace_csv))?;
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').filter_map(|v| v.trim().parse().ok()).collect())
            .filter(|v: &Vec<f64>| v.len() >= 7)
            .collect();
        trials.push((t.name.clone(), rows));
    }
    Ok(crate::plot::PourPlot { learned, nearest, trials, moving_m: MOVING_M })
}

/// The text of `tables.md`.
fn tables(r: &Results, a: &PourSettings) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Pouring (Sec. VI-C), executed on lwr-sim through reblendd\n");
    let _ = writeln!(
        s,
        "Regenerate: `reblend reproduce pouring --out-dir {} --held-out {} --updates {} --validation {} --link {}` \
         ({:.0} s; {} executions, {:.0} s of them).\n",
        a.out_dir.display(),
        a.held_out,
        a.updates,
        a.validation,
        a.link.name(),
        r.seconds,
        r.executions,
        r.execution_wall_s
    );
    let _ = writeln!(
        s,
        "12 demonstrations by the scripted expert (crates/sim/src/tasks/pour/), {:.1}–{:.1} s, 74 basis functions. \
         Cup A holds {} kg of corn at the start of every pour. Errors are `|m_des − m_balance|`, the balance read at Done.\n",
        r.demo_seconds[0],
        r.demo_seconds[1],
        pour::INITIAL_MASS
    );
    held_out_md(&mut s, r);
    moving_md(&mut s, r);
    choices_md(&mut s, r, a);
    s
}

/// The held-out section of `tables.md`: the learned metric against the nearest neighbour.
fn held_out_md(s: &mut String, r: &Results) {
    let _ = writeln!(s, "## Held-out states ({}, seed 2015; no choice was tuned on them)\n", r.held_out.len());
    let _ = writeln!(s, "| method | mean error [kg] | sd | max | most spilled [kg] |");
    let _ = writeln!(s, "|---|---|---|---|---|");
    let _ = writeln!(
        s,
        "| learned metric | **{:.4}** | {:.4} | {:.4} | {:.4} |",
        r.learned.mean_kg, r.learned.sd_kg, r.learned.max_kg, r.learned_max_spilled_kg
    );
    let _ = writeln!(
        s,
        "| nearest neighbour, best of {NN_CANDIDATES} executed | {:.4} | {:.4} | {:.4} | {:.4} |",
        r.nearest.mean_kg, r.nearest.sd_kg, r.nearest.max_kg, r.nearest_max_spilled_kg
    );
    let _ = writeln!(s, "| paper: learned (real robot, 17 states) | 0.0216 | 0.0171 | | 0.003 |");
    let _ = writeln!(s, "| paper: nearest neighbour | 0.0425 | 0.401 | | |\n");
    let _ = writeln!(s, "Nearest neighbour / learned: **{:.1}×**.\n", r.nearest_over_learned);
    let _ = writeln!(
        s,
        "Each learned pour was also run in-process with the same noise seed: caught mass within {:.2e} kg of the executed one; \
         balance readings differ in {} of {} pours.\n",
        r.inprocess_max_abs_caught_difference_kg,
        r.inprocess_balance_mismatches,
        r.held_out.len()
    );
    let _ = writeln!(
        s,
        "| m [kg] | x [m] | learned [kg] | spilled | nearest neighbour candidates (entry: poured, spilled) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for h in &r.held_out {
        let nn: Vec<String> =
            h.nn.iter()
                .enumerate()
                .map(|(i, c)| {
                    let t = format!("{}: {:.3}, {:.3}", c.0, c.2, c.3);
                    if i == h.nn_best { format!("**{t}**") } else { t }
                })
                .collect();
        let _ = writeln!(
            s,
            "| {:.3} | {:.3} | {:.3} | {:.3} | {} |",
            h.q[0],
            h.q[1],
            h.learned_balance,
            h.learned_spilled,
            nn.join("; ")
        );
    }
}

/// The moving-cup section of `tables.md`: the executed trials and the α_s candidates.
fn moving_md(s: &mut String, r: &Results) {
    let _ = writeln!(
        s,
        "\n## The moving cup and a changed amount (executed, α_s = {:.2} 1/s, chosen on moving validation scenes)\n",
        r.alpha_s
    );
    let _ = writeln!(s, "| trial | poured [kg] | error [kg] | spilled [kg] | limited ticks | RT allocations | trace |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for t in &r.trials {
        let _ = writeln!(
            s,
            "| {} | {:.3} | {:.4} | {:.4} | {} | {} | {} |",
            t.name, t.balance, t.error_kg, t.spilled, t.limited_ticks, t.rt_allocations, t.trace_csv
        );
    }
    let _ = writeln!(
        s,
        "\nCup B starts moving at {MOVE_AT} s, as the tilt begins; its position reaches reblendd from lwr-sim every 100 ms. \
         The paper (3 trials, 0.3 kg, speeds not given): 0.291, 0.295, 0.300 kg.\n"
    );
    let _ = writeln!(
        s,
        "α_s candidates on the moving validation scenes (in-process; error, ticks over the velocity limits):\n"
    );
    let _ = writeln!(s, "| α_s [1/s] | mean error [kg] | max | over-limit ticks |");
    let _ = writeln!(s, "|---|---|---|---|");
    for (a_s, st, over) in &r.glide_validation {
        let _ = writeln!(s, "| {a_s} | {:.4} | {:.4} | {over} |", st.mean_kg, st.max_kg);
    }
    let _ = writeln!(s);
}

/// The section of `tables.md` on how the metric was chosen and learned, and the executions.
fn choices_md(s: &mut String, r: &Results, a: &PourSettings) {
    let _ = writeln!(s, "## How the metric was chosen and learned\n");
    let c = &r.candidates[r.chosen];
    let _ = writeln!(
        s,
        "Candidates (in-process pours, {} validation states, seed 2024; {} updates × {} roll-outs, PoWER seed {}): \
         initialisation (each at the α_m of a sweep best on the validation set) × σ × learning states: one state alone \
         (the paper's way; the first {SINGLE_CANDIDATES} of {Q_RL_CANDIDATES} seeded candidates, seed 7), or all {Q_RL_CANDIDATES} at once, \
         a roll-out's reward then `1/mean |m_des − m_mes|` over them (beyond the paper).\n",
        a.validation, r.updates, r.rollouts, r.seed
    );
    let _ = writeln!(s, "| # | init | σ | learning states | validation mean [kg] | sd | most spilled |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for (i, c) in r.candidates.iter().enumerate() {
        let mark = if i == r.chosen { " **(chosen)**" } else { "" };
        let _ = writeln!(
            s,
            "| {}{mark} | {:?} | {} | {:?} | {:.4} | {:.4} | {:.4} |",
            i + 1,
            c.init,
            c.sigma,
            c.q_rl,
            c.validation.mean_kg,
            c.validation.sd_kg,
            c.validation_max_spill_kg
        );
    }
    let _ = writeln!(
        s,
        "\nChosen: {:?}, σ = {}. The identity metric with the best α_m of a sweep (α_m = {:.0}) scores {:.4} kg on the same validation states. \
         Initial α_m per initialisation (sweep on the validation set): {}.\n",
        c.init,
        c.sigma,
        r.tuned_identity_alpha,
        r.tuned_identity_validation.mean_kg,
        r.initial_alpha.iter().map(|(m, a, v)| format!("{m:?} {a:.1} ({v:.4} kg)")).collect::<Vec<_>>().join(", ")
    );
    let m = &r.learned_m;
    let _ = writeln!(
        s,
        "Learned α_m M = [[{:.1}, {:.1}], [{:.1}, {:.1}]] (q = (m [kg], x [m])); normalised ÷ M₁₁: [[1, {:.4}], [{:.4}, {:.4}]]. \
         Reward of the mean parameters (`1/max(|m_des − m_mes|, 0.001 kg)`) per update: {}.\n",
        m[0][0] * r.learned_alpha_m,
        m[0][1] * r.learned_alpha_m,
        m[1][0] * r.learned_alpha_m,
        m[1][1] * r.learned_alpha_m,
        r.learned_m_normalised[0][1],
        r.learned_m_normalised[1][0],
        r.learned_m_normalised[1][1],
        r.learning_curve.iter().map(|v| format!("{v:.1}")).collect::<Vec<_>>().join(", ")
    );
    let _ = writeln!(
        s,
        "Executions: {} ({} executed again after a daemon fault{}), limited ticks over all of them: {}, RT allocations at the end: {}. lwr-sim: {}",
        r.executions,
        r.retried.len(),
        if r.retried.is_empty() { String::new() } else { format!(": {}", r.retried.join("; ")) },
        r.limited_ticks,
        r.rt_allocations,
        r.sim_summary
    );
}
