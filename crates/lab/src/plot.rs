//! Figures 1–3 of the synthetic experiment, drawn once per backend (SVG and PNG).
//! Text uses DejaVu Sans embedded in the binary, so no system fonts are needed.

use std::path::PathBuf;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use reblend_sim::tasks::obstacle;

const FONT: &str = "sans-serif";
const GT: RGBColor = RGBColor(214, 39, 40);
const INIT: RGBColor = RGBColor(44, 160, 44);
const LEARNED: RGBColor = RGBColor(31, 119, 180);

pub(crate) fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .map_err(|_| anyhow!("the embedded DejaVu font could not be registered"));
    });
    result
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

/// Every 10th sample of the 4001-sample time base, as (t, y) points.
fn series(y: &[f64]) -> Vec<(f64, f64)> {
    y.iter().enumerate().step_by(10).map(|(k, v)| (k as f64 * obstacle::DT, *v)).collect()
}

fn y_range<'a>(ys: impl IntoIterator<Item = &'a [f64]>) -> std::ops::Range<f64> {
    let (lo, hi) =
        ys.into_iter().flatten().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(*v), h.max(*v)));
    let pad = 0.05 * (hi - lo).max(1e-9);
    (lo - pad)..(hi + pad)
}

/// One curve: points, colour, stroke width, legend label ("" for none).
pub type Line = (Vec<(f64, f64)>, RGBColor, u32, &'static str);

/// Fig. 1 panel: state, ground truth, initial-metric blend, learned-metric blend (4001 samples each).
pub struct Fig1Row {
    pub q: [f64; 2],
    pub ground_truth: Vec<f64>,
    pub initial: Vec<f64>,
    pub learned: Vec<f64>,
}

/// Fig. 3 panel: label, blend at q1, blend at q2, the executed switched blend.
pub struct SwitchRow {
    pub label: &'static str,
    pub q1: Vec<f64>,
    pub q2: Vec<f64>,
    pub executed: Vec<f64>,
}

/// Where figures go.
pub struct Figures {
    pub dir: PathBuf,
}

impl Figures {
    fn both(
        &self,
        name: &str,
        size: (u32, u32),
        draw: impl Fn(&mut dyn FnMut(Panel) -> Result<()>) -> Result<()>,
    ) -> Result<()> {
        register_font()?;
        let svg = self.dir.join(format!("{name}.svg"));
        let png = self.dir.join(format!("{name}.png"));
        {
            let root = SVGBackend::new(&svg, size).into_drawing_area();
            root.fill(&WHITE).map_err(err)?;
            draw(&mut |p| p.draw(&root))?;
            root.present().map_err(err)?;
        }
        {
            let root = BitMapBackend::new(&png, size).into_drawing_area();
            root.fill(&WHITE).map_err(err)?;
            draw(&mut |p| p.draw(&root))?;
            root.present().map_err(err)?;
        }
        Ok(())
    }

    /// Fig. 1: ground truth (red), initial metric (green), after RL (blue) at each state.
    pub fn fig1(&self, rows: &[Fig1Row]) -> Result<()> {
        self.both("fig1", (1200, 720), |emit| {
            emit(Panel::Title("Fig. 1 — ground truth (red), initial metric (green), after RL (blue)".into()))?;
            for (i, Fig1Row { q, ground_truth: gt, initial: init, learned: after }) in rows.iter().enumerate() {
                emit(Panel::Lines {
                    grid: (2, 3, i),
                    caption: format!("q = ({}, {})", q[0], q[1]),
                    x: (0.0..obstacle::DURATION, "t [s]"),
                    y: (y_range([gt.as_slice(), init, after]), "y"),
                    lines: vec![
                        (series(gt), GT, 2, "ground truth"),
                        (series(init), INIT, 2, "initial"),
                        (series(after), LEARNED, 2, "after RL"),
                    ],
                    vline: None,
                    hline: None,
                })?;
            }
            Ok(())
        })
    }

    /// Fig. 2 at (1.9, 3.1): left, as the paper draws it, the trajectory before RL and
    /// after the first updates against the ground truth; right, the reward of the mean
    /// parameters per update, every seed (thin) and their mean (thick), the paper's final
    /// reward dashed.
    pub fn fig2(
        &self,
        seeds: &[Vec<f64>],
        paper_final: f64,
        ground_truth: &[f64],
        trajectories: &[(&'static str, Vec<f64>)],
    ) -> Result<()> {
        let n = seeds.first().map_or(0, Vec::len);
        let mean: Vec<(f64, f64)> =
            (0..n).map(|u| (u as f64, seeds.iter().map(|s| s[u]).sum::<f64>() / seeds.len() as f64)).collect();
        let mut lines: Vec<Line> = seeds
            .iter()
            .map(|s| (s.iter().enumerate().map(|(u, r)| (u as f64, *r)).collect(), RGBColor(170, 190, 215), 1, ""))
            .collect();
        lines.push((mean, LEARNED, 3, "mean of seeds"));
        let lowest = seeds.iter().flatten().copied().fold(paper_final, f64::min);
        let y_lo = (lowest - 0.1 * (1.0 - lowest)).clamp(0.0, 0.99);
        let shades = [INIT, RGBColor(255, 160, 60), RGBColor(140, 86, 75), RGBColor(148, 103, 189), LEARNED];
        let mut traj: Vec<Line> = vec![(series(ground_truth), GT, 3, "ground truth")];
        for (k, (label, y)) in trajectories.iter().enumerate() {
            traj.push((series(y), shades[k % shades.len()], 2, label));
        }
        let all: Vec<&[f64]> =
            std::iter::once(ground_truth).chain(trajectories.iter().map(|t| t.1.as_slice())).collect();
        self.both("fig2", (1300, 560), |emit| {
            emit(Panel::Title(
                "Fig. 2 — PoWER at q = (1.9, 3.1): the trajectory over the updates, and the reward".into(),
            ))?;
            emit(Panel::Lines {
                grid: (1, 2, 0),
                caption: "trajectory: ground truth, before RL, after 1, 3, 10, 30 updates (seed 1)".into(),
                x: (0.0..obstacle::DURATION, "t [s]"),
                y: (y_range(all.iter().copied()), "y"),
                lines: traj.clone(),
                vline: None,
                hline: None,
            })?;
            emit(Panel::Lines {
                grid: (1, 2, 1),
                caption: format!(
                    "reward of the mean parameters per update ({} seeds); dashed: paper's final {paper_final}",
                    seeds.len()
                ),
                x: (0.0..(n.max(2) - 1) as f64, "update"),
                y: (y_lo..1.0, "reward"),
                lines: lines.clone(),
                vline: None,
                hline: Some(paper_final),
            })
        })
    }

    /// Fig. 3: switching from q1 (green) to q2 (blue) at 1.5 s; the executed blend in red.
    pub fn fig3(&self, rows: &[SwitchRow]) -> Result<()> {
        self.both("fig3", (1200, 420), |emit| {
            emit(Panel::Title(
                "Fig. 3 — switching (1.4, 6.0) → (1.4, 7.0) at 1.5 s: green q1, blue q2, red executed".into(),
            ))?;
            for (i, SwitchRow { label, q1: a, q2: b, executed: sw }) in rows.iter().enumerate() {
                emit(Panel::Lines {
                    grid: (1, 3, i),
                    caption: label.to_string(),
                    x: (0.0..obstacle::DURATION, "t [s]"),
                    y: (y_range([a.as_slice(), b, sw]), "y"),
                    lines: vec![
                        (series(a), INIT, 1, "q1"),
                        (series(b), LEARNED, 1, "q2"),
                        (series(sw), GT, 2, "executed"),
                    ],
                    vline: Some(1.5),
                    hline: None,
                })?;
            }
            Ok(())
        })
    }
}

/// Points of a scatter: the points, their colour, the legend label.
pub type DotSet = (Vec<(f64, f64)>, RGBColor, &'static str);

/// One drawing instruction, replayed on each backend.
pub enum Panel {
    Title(String),
    Lines {
        grid: (usize, usize, usize),
        caption: String,
        x: (std::ops::Range<f64>, &'static str),
        y: (std::ops::Range<f64>, &'static str),
        lines: Vec<Line>,
        vline: Option<f64>,
        hline: Option<f64>,
    },
    /// A square scatter over `range` on both axes with the diagonal.
    Dots {
        caption: String,
        range: std::ops::Range<f64>,
        sets: Vec<DotSet>,
    },
}

impl Panel {
    fn draw<DB: DrawingBackend>(self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        match self {
            Panel::Title(t) => {
                root.draw(&Text::new(t, (20, 8), (FONT, 20).into_font())).map_err(err)?;
            }
            Panel::Dots { caption, range, sets } => {
                let body = root.margin(36, 6, 6, 6);
                let mut chart = ChartBuilder::on(&body)
                    .caption(caption, (FONT, 16))
                    .margin(8)
                    .x_label_area_size(40)
                    .y_label_area_size(52)
                    .build_cartesian_2d(range.clone(), range.clone())
                    .map_err(err)?;
                chart
                    .configure_mesh()
                    .x_desc("desired m [kg]")
                    .y_desc("poured [kg]")
                    .label_style((FONT, 13))
                    .light_line_style(RGBColor(235, 235, 235))
                    .draw()
                    .map_err(err)?;
                chart
                    .draw_series(LineSeries::new([(range.start, range.start), (range.end, range.end)], BLACK.mix(0.4)))
                    .map_err(err)?;
                for (pts, color, label) in sets {
                    chart
                        .draw_series(pts.into_iter().map(|p| Circle::new(p, 4, color.filled())))
                        .map_err(err)?
                        .label(label)
                        .legend(move |(lx, ly)| Circle::new((lx + 8, ly), 4, color.filled()));
                }
                chart
                    .configure_series_labels()
                    .label_font((FONT, 13))
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK.mix(0.3))
                    .position(SeriesLabelPosition::UpperLeft)
                    .draw()
                    .map_err(err)?;
            }
            Panel::Lines { grid: (rows, cols, i), caption, x, y, lines, vline, hline } => {
                let body = root.margin(36, 6, 6, 6);
                let cells = body.split_evenly((rows, cols));
                let cell = &cells[i];
                let mut chart = ChartBuilder::on(cell)
                    .caption(caption, (FONT, 16))
                    .margin(8)
                    .x_label_area_size(36)
                    .y_label_area_size(48)
                    .build_cartesian_2d(x.0.clone(), y.0.clone())
                    .map_err(err)?;
                chart
                    .configure_mesh()
                    .x_desc(x.1)
                    .y_desc(y.1)
                    .label_style((FONT, 13))
                    .light_line_style(RGBColor(235, 235, 235))
                    .draw()
                    .map_err(err)?;
                if let Some(v) = vline {
                    chart
                        .draw_series(LineSeries::new([(v, y.0.start), (v, y.0.end)], BLACK.mix(0.4).stroke_width(1)))
                        .map_err(err)?;
                }
                if let Some(h) = hline {
                    let dashes: Vec<_> = (0..40)
                        .filter(|k| k % 2 == 0)
                        .map(|k| {
                            let w = (x.0.end - x.0.start) / 40.0;
                            let a = x.0.start + k as f64 * w;
                            PathElement::new(vec![(a, h), (a + w, h)], BLACK.stroke_width(1))
                        })
                        .collect();
                    chart.draw_series(dashes).map_err(err)?;
                }
                let mut labelled = false;
                for (pts, color, width, label) in lines {
                    let s = chart.draw_series(LineSeries::new(pts, color.stroke_width(width))).map_err(err)?;
                    if !label.is_empty() {
                        labelled = true;
                        s.label(label).legend(move |(lx, ly)| {
                            PathElement::new(vec![(lx, ly), (lx + 18, ly)], color.stroke_width(2))
                        });
                    }
                }
                if labelled {
                    chart
                        .configure_series_labels()
                        .label_font((FONT, 13))
                        .background_style(WHITE.mix(0.8))
                        .border_style(BLACK.mix(0.3))
                        .position(SeriesLabelPosition::LowerRight)
                        .draw()
                        .map_err(err)?;
                }
            }
        }
        Ok(())
    }
}

/// A colour for `v` in `[0, max]`: blue (small) through yellow to red (large).
fn heat(v: f64, max: f64) -> RGBColor {
    let u = (v / max.max(1e-12)).clamp(0.0, 1.0);
    let lerp = |a: u8, b: u8, t: f64| (a as f64 + (b as f64 - a as f64) * t).round() as u8;
    let (c0, c1, t) = if u < 0.5 {
        ((49, 54, 149), (255, 230, 110), u / 0.5)
    } else {
        ((255, 230, 110), (200, 30, 30), (u - 0.5) / 0.5)
    };
    RGBColor(lerp(c0.0, c1.0, t), lerp(c0.1, c1.1, t), lerp(c0.2, c1.2, t))
}

/// One panel of the reaching figure: its title and (table position, error \[mm\]) points.
pub type ErrorPanel<'a> = (&'a str, Vec<([f64; 2], f64)>);

/// The reaching figure: one panel per method, each state a dot coloured by its error
/// \[mm\] on one shared scale, the demonstrations as crosses.
pub fn reach_errors(dir: &std::path::Path, panels: &[ErrorPanel], demos: &[[f64; 2]]) -> Result<()> {
    register_font()?;
    let max = panels.iter().flat_map(|p| p.1.iter().map(|x| x.1)).fold(0.0f64, f64::max);
    fn draw<DB: DrawingBackend>(
        root: &DrawingArea<DB, Shift>,
        panels: &[ErrorPanel],
        demos: &[[f64; 2]],
        max: f64,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(err)?;
        let (title, body) = root.split_vertically(40);
        title
            .draw(&Text::new(
                format!("Reaching, executed on lwr-sim: final error over the table (colour: 0 … {max:.0} mm)"),
                (20, 10),
                (FONT, 18).into_font(),
            ))
            .map_err(err)?;
        let cells = body.split_evenly((1, panels.len()));
        for ((name, pts), cell) in panels.iter().zip(&cells) {
            let mean = pts.iter().map(|p| p.1).sum::<f64>() / pts.len().max(1) as f64;
            let mut chart = ChartBuilder::on(cell)
                .caption(format!("{name}: mean {mean:.1} mm"), (FONT, 15))
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(48)
                .build_cartesian_2d(0.58..1.02, 0.49..0.71)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("x [m]")
                .y_desc("y [m]")
                .label_style((FONT, 12))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(err)?;
            chart
                .draw_series(pts.iter().map(|(q, e)| Circle::new((q[0], q[1]), 5, heat(*e, max).filled())))
                .map_err(err)?;
            chart.draw_series(demos.iter().map(|q| Cross::new((q[0], q[1]), 6, BLACK.stroke_width(2)))).map_err(err)?;
        }
        Ok(())
    }
    {
        let path = dir.join("reach_errors.svg");
        let root = SVGBackend::new(&path, (1200, 520)).into_drawing_area();
        draw(&root, panels, demos, max)?;
        root.present().map_err(err)?;
    }
    {
        let path = dir.join("reach_errors.png");
        let root = BitMapBackend::new(&path, (1200, 520)).into_drawing_area();
        draw(&root, panels, demos, max)?;
        root.present().map_err(err)?;
    }
    Ok(())
}

/// The reaching learning curves: final error \[mm\] at q_rl of the mean parameters per
/// update, offline (shortcut) and online (executed).
pub fn reach_learning(dir: &std::path::Path, curve: &[(f64, f64, f64)]) -> Result<()> {
    let figs = Figures { dir: dir.to_path_buf() };
    let hi = curve.iter().map(|c| c.1.max(c.2)).fold(0.0f64, f64::max);
    let n = curve.last().map_or(1.0, |c| c.0).max(1.0);
    figs.both("reach_learning", (900, 520), |emit| {
        emit(Panel::Title("Reaching: PoWER at q_rl, offline shortcut vs executed on lwr-sim (same seed)".into()))?;
        emit(Panel::Lines {
            grid: (1, 1, 0),
            caption: "final error of the mean parameters per update".into(),
            x: (0.0..n, "update"),
            y: (0.0..hi * 1.05, "error [mm]"),
            lines: vec![
                (curve.iter().map(|c| (c.0, c.1)).collect(), INIT, 4, "offline (kinematic shortcut)"),
                (curve.iter().map(|c| (c.0, c.2)).collect(), LEARNED, 2, "online (executed)"),
            ],
            vline: None,
            hline: None,
        })
    })
}

/// What the pouring figures draw.
pub struct PourPlot {
    /// Held-out `(m_des, m_poured)` of the learned metric.
    pub learned: Vec<(f64, f64)>,
    /// The same for the nearest neighbour (best of its candidates).
    pub nearest: Vec<(f64, f64)>,
    /// The executed trials: name and trace rows (t, cup B x, spout x, tilt°, caught,
    /// spilled, balance, w0 … w11).
    pub trials: Vec<(String, Vec<Vec<f64>>)>,
    /// The amount the moving-cup trials pour.
    pub moving_m: f64,
}

const NN: RGBColor = RGBColor(255, 127, 14);

/// `pour_accuracy` (poured vs desired) and `pour_moving` (one column per trial: cup B's and
/// the spout's x, the weights, the poured mass over time).
pub fn pour_figures(dir: &std::path::Path, p: &PourPlot) -> Result<()> {
    let figs = Figures { dir: dir.to_path_buf() };
    figs.both("pour_accuracy", (760, 640), |emit| {
        emit(Panel::Title("Pouring, held-out states, executed on lwr-sim: poured vs desired".into()))?;
        emit(Panel::Dots {
            caption: "balance reading at Done [kg] (diagonal: exact)".into(),
            range: 0.0..0.42,
            sets: vec![
                (p.nearest.clone(), NN, "nearest neighbour (best of 3)"),
                (p.learned.clone(), LEARNED, "learned metric"),
            ],
        })
    })?;
    let n = p.trials.len().max(1);
    figs.both("pour_moving", (420 * n as u32, 900), |emit| {
        emit(Panel::Title(
            "Pouring while cup B moves (and the amount changes), executed on lwr-sim through reblendd".into(),
        ))?;
        for (i, (name, rows)) in p.trials.iter().enumerate() {
            let t_end = rows.last().map_or(1.0, |r| r[0]).max(1.0);
            let col = |k: usize| rows.iter().map(|r| (r[0], r[k])).collect::<Vec<_>>();
            emit(Panel::Lines {
                grid: (3, n, i),
                caption: name.clone(),
                x: (0.0..t_end, "t [s]"),
                y: (0.85..1.35, "x on the line [m]"),
                lines: vec![(col(1), GT, 2, "cup B"), (col(2), LEARNED, 2, "spout")],
                vline: None,
                hline: None,
            })?;
            let entries = rows.first().map_or(0, |r| r.len().saturating_sub(7));
            let palette = [LEARNED, GT, INIT, NN, RGBColor(148, 103, 189), RGBColor(140, 86, 75)];
            let lines: Vec<Line> = (0..entries)
                .filter(|e| rows.iter().any(|r| r[7 + e] > 0.02))
                .map(|e| (col(7 + e), palette[e % palette.len()], 2, ""))
                .collect();
            emit(Panel::Lines {
                grid: (3, n, n + i),
                caption: "weights (the daemon's top 4, others shown as 0)".into(),
                x: (0.0..t_end, "t [s]"),
                y: (0.0..1.02, "weight"),
                lines,
                vline: None,
                hline: None,
            })?;
            emit(Panel::Lines {
                grid: (3, n, 2 * n + i),
                caption: "corn [kg]".into(),
                x: (0.0..t_end, "t [s]"),
                y: (0.0..0.45, "kg"),
                lines: vec![(col(6), LEARNED, 2, "balance"), (col(5), GT, 2, "spilled")],
                vline: None,
                hline: Some(p.moving_m),
            })?;
        }
        Ok(())
    })
}
