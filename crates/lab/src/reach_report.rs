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
    /// The kinematic shortcut's error at the true state.
    pub(crate) kinematic: Stats,
    /// The kinematic shortcut's error (to the true target) of the blend at the state the
    /// camera reported: what the robot was asked to reach.
    pub(crate) kinematic_seen: Stats,
    /// Largest |executed − kinematic| over the states \[mm\].
    pub(crate) max_abs_difference_mm: f64,
    pub(crate) mean_difference_mm: f64,
    /// Largest |executed − kinematic at the seen state| \[mm\]: the robot's share.
    pub(crate) max_abs_robot_mm: f64,
}

#[derive(Serialize, Default)]
pub(crate) struct StateRow {
    pub(crate) q: [f64; 2],
    /// Executed error per method \[m\], in the order of `methods`.
    pub(crate) executed_m: Vec<f64>,
    /// Kinematic error per method \[m\], at the true state.
    pub(crate) kinematic_m: Vec<f64>,
    /// Kinematic error per method \[m\] of the blend at the state the camera reported.
    pub(crate) kinematic_seen_m: Vec<f64>,
    /// The state the daemon was given, per method.
    pub(crate) q_seen: Vec<[f64; 2]>,
}

/// One demonstration: where it was aimed, where it ended (its database state), and how it
/// varied.
#[derive(Serialize)]
pub(crate) struct DemoRow {
    pub(crate) intended: [f64; 2],
    pub(crate) q: [f64; 2],
    pub(crate) seconds: f64,
    pub(crate) speed: f64,
    pub(crate) skew: f64,
    pub(crate) via_offset_mm: [f64; 3],
    pub(crate) endpoint_offset_mm: [f64; 3],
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
    pub(crate) demos: Vec<DemoRow>,
    pub(crate) basis: usize,
    /// The camera's noise on the target given to the daemon, per coordinate \[mm\].
    pub(crate) camera_noise_mm: f64,
    pub(crate) updates: usize,
    pub(crate) rollouts: usize,
    pub(crate) n_best: usize,
    pub(crate) seed: u64,
    pub(crate) candidates: Vec<Candidate>,
    pub(crate) chosen: usize,
    /// The baselines tuned on the validation set (kinematic shortcut).
    pub(crate) baselines: Vec<crate::baselines::TunedRow>,
    /// The α_m = 1 metrics on the held-out states, kinematic only.
    pub(crate) strawmen: Vec<(&'static str, Stats)>,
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
    let rest: Vec<String> = r.methods[2..].iter().map(|m| format!("{} {:.2} mm", m.name, m.executed.mean_mm)).collect();
    format!(
        "held-out, executed ({} states, camera noise {} mm): learned {:.2} ± {:.2} mm, nearest neighbour {:.2} ± {:.2} mm ({:.1}×), {}; {:.0} s",
        r.held_out.len(),
        r.camera_noise_mm,
        r.methods[0].executed.mean_mm,
        r.methods[0].executed.sd_mm,
        r.methods[1].executed.mean_mm,
        r.methods[1].executed.sd_mm,
        r.nearest_over_learned,
        rest.join(", "),
        r.seconds
    )
}

/// The learned metric against the best tuned baseline (by executed mean), paired over the
/// same held-out states, in words.
pub(crate) fn verdict(r: &Results) -> String {
    let Some((k, best)) =
        r.methods.iter().enumerate().skip(2).min_by(|a, b| a.1.executed.mean_mm.total_cmp(&b.1.executed.mean_mm))
    else {
        return String::new();
    };
    let d: Vec<f64> = r.held_out.iter().map(|row| 1e3 * (row.executed_m[0] - row.executed_m[k])).collect();
    let n = d.len().max(1) as f64;
    let mean = d.iter().sum::<f64>() / n;
    let se = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt() / n.sqrt();
    let wins = d.iter().filter(|x| **x < 0.0).count();
    let (l, b) = (r.methods[0].executed.mean_mm, best.executed.mean_mm);
    let relative = 100.0 * (l - b) / b;
    let paired = format!(
        "paired over the same {} states, learned − {} = {mean:+.2} ± {se:.2} mm (mean ± standard error; the learned metric lower at {wins} of them)",
        d.len(),
        best.name
    );
    let ratio = r.baselines.last().map_or(f64::NAN, |b| b.alpha_m_times_m[1][1] / b.alpha_m_times_m[0][0]);
    let finding = if mean.abs() < 2.0 * se || relative.abs() < 10.0 {
        format!(
            "**Learning does not beat a tuned baseline here by any margin that matters**: the learned metric reaches {l:.2} mm executed, the best \
             tuned baseline ({}) {b:.2} mm ({relative:+.0} %); {paired}. The learned metric is close to a multiple of the identity (below), as the \
             paper found, and the diagonal search on the validation set ends at b/a = {ratio:.2}: on this task what matters is the \
             metric's scale, which PoWER learns and a one-parameter sweep on the validation set finds too.",
            best.name
        )
    } else if mean < 0.0 {
        format!(
            "The learned metric ({l:.2} mm executed) beats the best tuned baseline, {} ({b:.2} mm): {paired}.",
            best.name
        )
    } else {
        format!(
            "**Learning does not beat a tuned baseline here**: the best, {}, reaches {b:.2} mm executed against the learned metric's {l:.2} mm; {paired}.",
            best.name
        )
    };
    let c = &r.candidates[r.chosen];
    let v = r.baselines.iter().map(|b| format!("{} {:.2} mm", b.name, 1e3 * b.validation_loss)).collect::<Vec<_>>();
    format!(
        "{finding} On the validation set (kinematic) the chosen learning candidate scored {:.2} mm; the baselines {}.",
        c.validation.mean_mm,
        v.join(", ")
    )
}

/// The text of `tables.md`.
fn tables_md(r: &Results) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Reaching (Sec. VI-B), executed on the simulated LWR 4+ through reblendd\n");
    let secs = r.demos.iter().map(|d| d.seconds);
    let (lo, hi) = (secs.clone().fold(f64::MAX, f64::min), secs.fold(0.0, f64::max));
    let _ = writeln!(
        s,
        "Written by `reblend reproduce reaching --out-dir docs/results/reaching` in {:.0} s ({} executions on lwr-sim in lockstep, {:.0} s of them). \
         {} demonstrations like a teacher's (IK reaches through a via-point about {} m above the target, {lo:.1}–{hi:.1} s, speed, path and endpoint \
         varied; seed {}), each indexed by the table position it reached; {} basis functions. PoWER: {} updates × {} roll-outs, \
         n_best = {}, log α_m learned, seed {}. Reward `1/exp‖e‖` on the final flange position; errors below are ‖e‖ in mm, to the true target.\n",
        r.seconds,
        r.executions,
        r.execution_wall_s,
        r.demonstrations,
        reach::VIA_HEIGHT,
        reach::DEMO_SEED,
        r.basis,
        r.updates,
        r.rollouts,
        r.n_best,
        r.seed
    );
    let _ = writeln!(s, "{}\n", summary_line(r));
    held_out_md(&mut s, r);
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
    demos_md(&mut s, r);
    learning_md(&mut s, r);
    choices_md(&mut s, r);
    s
}

/// The held-out section of `tables.md`: every method executed, the kinematic errors, what
/// separates them, the tuned baselines and the verdict.
fn held_out_md(s: &mut String, r: &Results) {
    let _ = writeln!(
        s,
        "## Held-out evaluation ({} seeded random table positions, no choice tuned on them)\n\n\
         **Perception.** Every executed roll-out (learning and evaluation) gave the daemon the target as a camera would see it: the true (x, y) plus \
         Gaussian noise of {} mm per coordinate, one draw per roll-out (seed {}); every error is measured to the **true** target.\n\n\
         | method | executed error | kinematic error, same metric, true q | kinematic error at the q the camera reported | max \\|executed − kinematic\\| | max \\|executed − kinematic at the reported q\\| |\n|---|---|---|---|---|---|",
        r.held_out.len(),
        r.camera_noise_mm,
        crate::reproduce_reach::CAMERA_SEED
    );
    for m in &r.methods {
        let _ = writeln!(
            s,
            "| {} | **{:.2} ± {:.2} mm** (max {:.1}) | {:.2} ± {:.2} mm (max {:.1}) | {:.2} ± {:.2} mm | {:.3} mm | {:.3} mm |",
            m.name,
            m.executed.mean_mm,
            m.executed.sd_mm,
            m.executed.max_mm,
            m.kinematic.mean_mm,
            m.kinematic.sd_mm,
            m.kinematic.max_mm,
            m.kinematic_seen.mean_mm,
            m.kinematic_seen.sd_mm,
            m.max_abs_difference_mm,
            m.max_abs_robot_mm
        );
    }
    let robot = r.methods.iter().map(|m| m.max_abs_robot_mm).fold(0.0, f64::max);
    let perception = r.methods.iter().map(|m| m.kinematic_seen.mean_mm - m.kinematic.mean_mm).fold(0.0, f64::max);
    let sharpest = r.methods[2..]
        .iter()
        .max_by(|a, b| a.max_abs_difference_mm.total_cmp(&b.max_abs_difference_mm))
        .and_then(|m| r.baselines.iter().find(|b| b.name == m.name).map(|b| (m, b)))
        .map_or(String::new(), |(m, b)| {
            let a = &b.alpha_m_times_m;
            format!(
                "{} (up to {:.1} mm), whose α_m M = [[{:.0}, {:.0}], [{:.0}, {:.0}]] m⁻² is the sharpest: the sharper a metric along an axis, \
                 the more the camera's noise along it moves the blend",
                m.name, m.max_abs_difference_mm, a[0][0], a[0][1], a[1][0], a[1][1]
            )
        });
    let _ = writeln!(
        s,
        "\n**Why executed and kinematic differ.** The kinematic shortcut is the forward kinematics of the blend's settled goal pose `Σ w_i g_i` at the \
         true q. Two things stand between it and the executed error. (1) *Perception*: the daemon blends for the q the camera reported, not the \
         true one, and the blend's goal moves with it; the kinematic error at the reported q is up to {perception:.2} mm larger on average than at \
         the true q (per method, columns 3 and 4). (2) *The robot*: lwr-sim scores the arm's true pose when the daemon reports Done, and its arm \
         tracks the setpoints through a second-order loop with a transport delay (decision 54): Done says the *setpoint* has converged (within \
         1e-4 rad and 1e-3 rad/s), not that the arm has settled on it, so what the arm still lags or overshoots is in the executed error. Its \
         encoders' quantisation and noise enter only what the daemon measures (the setpoints are the open-loop blend), not the \
         scored pose. Measured, the largest |executed − kinematic at the reported q| over every method and state is \
         {robot:.3} mm: the robot's share is tiny, because a blended movement ends in its demonstrations' final rest, \
         while the DMP creeps onto its goal, which is time enough for the joint loop to settle onto the converged setpoint. The executed error's \
         difference from the kinematic one at the true q is then the perception's; it is largest for {sharpest}.\n"
    );
    let _ = writeln!(
        s,
        "Paper (real robot, 83 states): learned 13 ± 9 mm, nearest neighbour 36 ± 17 mm (2.8×). Here: nearest neighbour / learned = **{:.1}×**. \
         Limited ticks over all {} executions (homing included): {}. Roll-outs executed again because the daemon faulted during them: {}{}.\n",
        r.nearest_over_learned,
        r.executions,
        r.limited_ticks,
        r.retried.len(),
        if r.retried.is_empty() { String::new() } else { format!(" ({})", r.retried.join("; ")) }
    );
    let _ = writeln!(s, "{}\n", verdict(r));
    let _ = writeln!(
        s,
        "### The baselines, tuned on the {VALIDATION} validation states (kinematic shortcut, mean final error)\n\n\
         The method's choices (initialisation × σ × learning states) scored {} candidates on the validation set, each a full PoWER run of {} \
         roll-outs per learning state. Each baseline got its own budget of validation-set evaluations: a scale sweep of {} values of α_m \
         (20 per decade, α_m m² = 0.01–1000 for the database's median nearest-neighbour distance m); the diagonal metric a pattern search over \
         log a, log b from the tuned identity, steps of ½ to 1/32 of a decade.\n\n\
         | baseline | α_m M | validation error | validation evaluations |\n|---|---|---|---|",
        r.candidates.len(),
        1 + r.updates * (r.rollouts + 1),
        crate::baselines::SWEEP
    );
    for b in &r.baselines {
        let _ = writeln!(
            s,
            "| {} | {} m⁻² | {:.2} mm | {} |",
            b.name,
            crate::reproduce::fmt_2x2(&b.alpha_m_times_m, 1),
            1e3 * b.validation_loss,
            b.evaluations
        );
    }
    let _ = writeln!(
        s,
        "\nThe α_m = 1 strawmen the earlier report compared against, on the same held-out states (kinematic only, not executed): {}.\n",
        r.strawmen
            .iter()
            .map(|(n, st)| format!("{n} {:.2} ± {:.2} mm", st.mean_mm, st.sd_mm))
            .collect::<Vec<_>>()
            .join("; ")
    );
}

/// The demonstrations section of `tables.md`.
fn demos_md(s: &mut String, r: &Results) {
    let _ = writeln!(
        s,
        "## Demonstrations: a teacher's, indexed by where they ended\n\n\
         Each entry's q is the table position its last pose reached (forward kinematics), not the grid point it was aimed at \
         (docs/decisions/0056 argues the magnitudes).\n\n\
         | aimed at | q (reached) | endpoint offset (x, y, z) | duration | speed | skew | via-point offset (x, y, z) |\n|---|---|---|---|---|---|---|"
    );
    for d in &r.demos {
        let (e, v) = (d.endpoint_offset_mm, d.via_offset_mm);
        let _ = writeln!(
            s,
            "| ({:.1}, {:.1}) | ({:.4}, {:.4}) | ({:.1}, {:.1}, {:.1}) mm | {:.2} s | ×{:.2} | {:.2} | ({:.0}, {:.0}, {:.0}) mm |",
            d.intended[0],
            d.intended[1],
            d.q[0],
            d.q[1],
            e[0],
            e[1],
            e[2],
            d.seconds,
            d.speed,
            d.skew,
            v[0],
            v[1],
            v[2]
        );
    }
    let _ = writeln!(s);
}

/// The learning section of `tables.md`: the offline and the executed reward curve.
fn learning_md(s: &mut String, r: &Results) {
    let _ = writeln!(
        s,
        "## Learning: offline shortcut vs executed, same seed\n\nReward of the mean parameters after each update (with several learning states, the mean of their rewards; \"error\" is −ln of it, in mm). Largest difference: {:.2e}. The executed roll-outs gave the daemon the camera's view of the learning states (the offline ones the true states), so the two curves differ by what that noise does to the reward, not only by execution.\n\n| update | offline | online (executed) |\n|---|---|---|",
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
         Chosen: **{:?}** initialisation, **σ = {}**, learning at **{}**: {:.2} ± {:.2} mm on the validation set \
         (the tuned baselines' validation errors are in the table above).\n\n| init | σ | learning states | validation error |\n|---|---|---|---|",
        VALIDATION,
        Q_RL_CANDIDATES,
        c.init,
        c.sigma,
        fmt_states(&c.q_rl),
        c.validation.mean_mm,
        c.validation.sd_mm,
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
         - `executions.jsonl` — every execution as it ended: phase, true q, the q the daemon was given, metric, error.\n\
         - `rollouts_offline.csv`, `rollouts_online.csv` — every roll-out: update, roll-out (0 = the mean parameters), θ, reward.\n\
         - `model.json` — the online-learned model.\n\
         - `reach_errors.svg`/`.png` — executed error over the table, learned vs nearest neighbour (crosses: demonstrations).\n\
         - `reach_learning.svg`/`.png` — the offline and the executed learning curve.\n\
         - `results.json` — everything above, and each held-out state's errors."
    );
}
