//! The results of `reblend reproduce reaching` ([`crate::reproduce_reach`]): what
//! `results.json` holds, `states.csv`, `tables.md` and the figures.

use std::fmt::Write as _;

use crate::reproduce_reach::{Q_RL_CANDIDATES, ReachSettings, VALIDATION};
use anyhow::Result;
use reblend_maths::learn::init::InitMethod;
use reblend_sim::tasks::reach;
use serde::Serialize;

#[derive(Serialize, Clone, Copy)]
pub(crate) struct Stats {
    pub(crate) mean_mm: f64,
    pub(crate) sd_mm: f64,
    pub(crate) max_mm: f64,
}

/// Mean, standard deviation and largest of `errors_m` \[m\], in mm.
pub(crate) fn stats(errors_m: &[f64]) -> Stats {
    let (mean, sd, max) = crate::robot_task::mean_sd_max(errors_m);
    Stats { mean_mm: 1e3 * mean, sd_mm: 1e3 * sd, max_mm: 1e3 * max }
}

#[derive(Serialize)]
pub(crate) struct Candidate {
    pub(crate) init: InitMethod,
    pub(crate) sigma: f64,
    /// The learning states: one (the paper's way), or the first k candidates, the reward
    /// of a roll-out then the mean over them.
    pub(crate) q_rl: Vec<[f64; 2]>,
    pub(crate) validation: Stats,
}

/// The states as `(x, y)` pairs with three decimals.
pub(crate) fn fmt_states(states: &[[f64; 2]]) -> String {
    states.iter().map(|q| format!("({:.3}, {:.3})", q[0], q[1])).collect::<Vec<_>>().join(" ")
}

#[derive(Serialize)]
pub(crate) struct Method {
    pub(crate) name: &'static str,
    pub(crate) executed: Stats,
    pub(crate) kinematic: Stats,
    /// Largest |executed − kinematic| over the states \[mm\].
    pub(crate) max_abs_difference_mm: f64,
    pub(crate) mean_difference_mm: f64,
}

#[derive(Serialize)]
pub(crate) struct StateRow {
    pub(crate) q: [f64; 2],
    /// Executed error per method \[m\], in the order of `methods`.
    pub(crate) executed_m: Vec<f64>,
    /// Kinematic error per method \[m\].
    pub(crate) kinematic_m: Vec<f64>,
}

#[derive(Serialize)]
pub(crate) struct Curve {
    pub(crate) update: usize,
    pub(crate) offline: f64,
    pub(crate) online: f64,
}

#[derive(Serialize)]
pub(crate) struct Results {
    pub(crate) demonstrations: usize,
    pub(crate) basis: usize,
    pub(crate) demo_seconds: [f64; 2],
    pub(crate) updates: usize,
    pub(crate) rollouts: usize,
    pub(crate) n_best: usize,
    pub(crate) seed: u64,
    pub(crate) candidates: Vec<Candidate>,
    pub(crate) chosen: usize,
    pub(crate) tuned_identity_alpha: f64,
    pub(crate) tuned_identity_validation: Stats,
    pub(crate) curve: Vec<Curve>,
    pub(crate) curve_max_abs_difference: f64,
    pub(crate) learned_m: Vec<Vec<f64>>,
    pub(crate) learned_alpha_m: f64,
    /// `α_m M / (α_m M)_11`, the paper's eq. 15 normalisation.
    pub(crate) learned_m_normalised: Vec<Vec<f64>>,
    pub(crate) methods: Vec<Method>,
    pub(crate) nearest_over_learned: f64,
    pub(crate) held_out: Vec<StateRow>,
    pub(crate) executions: usize,
    /// Roll-outs executed again after a fault cut them short, with the causes.
    pub(crate) retried: Vec<String>,
    pub(crate) limited_ticks: u64,
    pub(crate) execution_wall_s: f64,
    pub(crate) sim_summary: String,
    pub(crate) seconds: f64,
}

/// Writes `states.csv`, `results.json`, `tables.md` and the figures, and prints the summary.
pub(crate) fn write_outputs(a: &ReachSettings, results: &Results, sets: &[(&str, &[[f64; 2]]); 3]) -> Result<()> {
    let mut states_csv = String::from("set,x,y\n");
    for (set, states) in sets {
        for q in states.iter() {
            let _ = writeln!(states_csv, "{set},{},{}", q[0], q[1]);
        }
    }
    std::fs::write(a.out_dir.join("states.csv"), states_csv)?;
    std::fs::write(a.out_dir.join("results.json"), serde_json::to_string_pretty(results)? + "\n")?;
    std::fs::write(a.out_dir.join("tables.md"), tables_md(results))?;
    let points = |i: usize| results.held_out.iter().map(|r| (r.q, 1e3 * r.executed_m[i])).collect::<Vec<_>>();
    crate::plot::reach_errors(
        &a.out_dir,
        &[("learned metric (online), executed", points(0)), ("nearest neighbour, executed", points(1))],
        &reach::demo_states(),
    )?;
    crate::plot::reach_learning(
        &a.out_dir,
        &results
            .curve
            .iter()
            .map(|c| (c.update as f64, -1e3 * c.offline.ln(), -1e3 * c.online.ln()))
            .collect::<Vec<_>>(),
    )?;
    println!("{}", summary_line(results));
    println!(
        "wrote tables.md, results.json, states.csv, model.json, rollouts_*.csv and figures to {}",
        a.out_dir.display()
    );
    Ok(())
}

/// The held-out results in one line.
fn summary_line(r: &Results) -> String {
    format!(
        "held-out, executed ({} states): learned {:.2} ± {:.2} mm, nearest neighbour {:.2} ± {:.2} mm ({:.1}×), identity {:.1} mm, initial {:.1} mm; {:.0} s",
        r.held_out.len(),
        r.methods[0].executed.mean_mm,
        r.methods[0].executed.sd_mm,
        r.methods[1].executed.mean_mm,
        r.methods[1].executed.sd_mm,
        r.nearest_over_learned,
        r.methods[2].executed.mean_mm,
        r.methods[3].executed.mean_mm,
        r.seconds
    )
}

/// The text of `tables.md`.
fn tables_md(r: &Results) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Reaching (Sec. VI-B), executed on the simulated LWR 4+ through reblendd\n");
    let _ = writeln!(
        s,
        "Written by `reblend reproduce reaching --out-dir docs/results/reaching` in {:.0} s ({} executions on lwr-sim in lockstep, {:.0} s of them). \
         {} demonstrations (IK reaches through a via-point {} m above the target, {}–{} s), {} basis functions. PoWER: {} updates × {} roll-outs, \
         n_best = {}, log α_m learned, seed {}. Reward `1/exp‖e‖` on the final flange position; errors below are ‖e‖ in mm.\n",
        r.seconds,
        r.executions,
        r.execution_wall_s,
        r.demonstrations,
        reach::VIA_HEIGHT,
        r.demo_seconds[0],
        r.demo_seconds[1],
        r.basis,
        r.updates,
        r.rollouts,
        r.n_best,
        r.seed
    );
    let _ = writeln!(s, "{}\n", summary_line(r));
    let _ = writeln!(
        s,
        "## Held-out evaluation ({} seeded random table positions, no choice tuned on them)\n\n| method | executed error | kinematic error, same metric | max \\|executed − kinematic\\| |\n|---|---|---|---|",
        r.held_out.len()
    );
    for m in &r.methods {
        let _ = writeln!(
            s,
            "| {} | **{:.2} ± {:.2} mm** (max {:.1}) | {:.2} ± {:.2} mm | {:.3} mm |",
            m.name,
            m.executed.mean_mm,
            m.executed.sd_mm,
            m.executed.max_mm,
            m.kinematic.mean_mm,
            m.kinematic.sd_mm,
            m.max_abs_difference_mm
        );
    }
    let _ = writeln!(
        s,
        "\nPaper (real robot, 83 states): learned 13 ± 9 mm, nearest neighbour 36 ± 17 mm (2.8×). Here: nearest neighbour / learned = **{:.1}×**. \
         Limited ticks over all {} executions (homing included): {}. Roll-outs executed again because the daemon faulted during them: {}{}.\n",
        r.nearest_over_learned,
        r.executions,
        r.limited_ticks,
        r.retried.len(),
        if r.retried.is_empty() { String::new() } else { format!(" ({})", r.retried.join("; ")) }
    );
    let m = &r.learned_m;
    let n = &r.learned_m_normalised;
    let deviation = n[0][1].abs().max((n[1][1] - 1.0).abs());
    let verdict = if deviation <= 0.25 {
        format!(
            "within {deviation:.2} of the identity entry by entry: close to a multiple of the identity, as the paper found"
        )
    } else {
        format!("{deviation:.2} away from the identity in its largest entry: not a multiple of the identity")
    };
    let _ = writeln!(
        s,
        "## Learned metric\n\nM = [[{:.3}, {:.3}], [{:.3}, {:.3}]], α_m = {:.2}; normalised like eq. 15 (÷ M₁₁): **[[1, {:.3}], [{:.3}, {:.3}]]** \
         (paper: [[1, −0.17], [−0.17, 1.17]]) — {verdict}.\n",
        m[0][0], m[0][1], m[1][0], m[1][1], r.learned_alpha_m, n[0][1], n[1][0], n[1][1]
    );
    learning_md(&mut s, r);
    choices_md(&mut s, r);
    s
}

/// The learning section of `tables.md`: the offline and the executed reward curve.
fn learning_md(s: &mut String, r: &Results) {
    let _ = writeln!(
        s,
        "## Learning: offline shortcut vs executed, same seed\n\nReward of the mean parameters after each update (with several learning states, the mean of their rewards; \"error\" is −ln of it, in mm). Largest difference: {:.2e}.\n\n| update | offline | online (executed) |\n|---|---|---|",
        r.curve_max_abs_difference
    );
    for c in &r.curve {
        let _ = writeln!(
            s,
            "| {} | {:.6} ({:.3} mm) | {:.6} ({:.3} mm) |",
            c.update,
            c.offline,
            -1e3 * c.offline.ln(),
            c.online,
            -1e3 * c.online.ln()
        );
    }
}

/// The sections of `tables.md` on the choices made on the validation set, and the files.
fn choices_md(s: &mut String, r: &Results) {
    let c = &r.candidates[r.chosen];
    let _ = writeln!(
        s,
        "\n## Choices, made on {} validation states (kinematic shortcut)\n\nCandidates: MDS or least-squares initialisation × σ × the learning states — each of {} seeded candidate states alone (the paper's way), or the first k of them together, a roll-out's reward then the mean over the k executions (beyond the paper). \
         Chosen: **{:?}** initialisation, **σ = {}**, learning at **{}**: {:.2} ± {:.2} mm on the validation set. \
         For comparison, the identity with the best α_m of a sweep on the validation set (α_m = {:.0} m⁻²) gives {:.2} ± {:.2} mm there.\n\n| init | σ | learning states | validation error |\n|---|---|---|---|",
        VALIDATION,
        Q_RL_CANDIDATES,
        c.init,
        c.sigma,
        fmt_states(&c.q_rl),
        c.validation.mean_mm,
        c.validation.sd_mm,
        r.tuned_identity_alpha,
        r.tuned_identity_validation.mean_mm,
        r.tuned_identity_validation.sd_mm
    );
    for c in &r.candidates {
        let _ = writeln!(
            s,
            "| {:?} | {} | {} | {:.2} ± {:.2} mm |",
            c.init,
            c.sigma,
            fmt_states(&c.q_rl),
            c.validation.mean_mm,
            c.validation.sd_mm
        );
    }
    let _ = writeln!(
        s,
        "\n## Files\n\n- `states.csv` — the learning-state candidates, the validation and the held-out states (seeds 7, 2024, 2015).\n\
         - `rollouts_offline.csv`, `rollouts_online.csv` — every roll-out: update, roll-out (0 = the mean parameters), θ, reward.\n\
         - `model.json` — the online-learned model.\n\
         - `reach_errors.svg`/`.png` — executed error over the table, learned vs nearest neighbour (crosses: demonstrations).\n\
         - `reach_learning.svg`/`.png` — the offline and the executed learning curve.\n\
         - `results.json` — everything above, and each held-out state's errors."
    );
}
