//! The moving table target of lwr-sim's `reach-target` world: the reaching task's state
//! `q = (x, y)` (a table position \[m\], [`super::reach::target`]) moving along a path a
//! client sets through the outcome service, which lwr-sim's camera streams to reblendd.
//!
//! A [`TargetPath`] goes from `(x0, y0)` to `(x1, y1)` over `move_s` seconds on a
//! minimum-jerk profile, then holds at `(x1, y1)`; its clock starts with the movement, the
//! way the pouring world's does.

use reblend_maths::trajectory::min_jerk;

/// The table positions a path may visit \[m\]: the reaching demonstrations' square
/// ([`super::reach::demo_states`]), inside the reaching model's state bounds with room for a
/// camera's noise.
pub const X_RANGE: (f64, f64) = (0.6, 1.0);
/// See [`X_RANGE`].
pub const Y_RANGE: (f64, f64) = (0.5, 0.7);
/// The longest a path may move \[s\].
pub const MAX_MOVE_S: f64 = 600.0;

/// A target moving from `(x0, y0)` to `(x1, y1)` over `move_s` \[s\], then still.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPath {
    /// Start \[m\].
    pub from: [f64; 2],
    /// End \[m\].
    pub to: [f64; 2],
    /// How long it moves \[s\] (0: it stands at `to`).
    pub move_s: f64,
}

impl TargetPath {
    /// A still target at `q`.
    pub fn still(q: [f64; 2]) -> Self {
        Self { from: q, to: q, move_s: 0.0 }
    }

    /// The target at time `t` \[s\] since the movement began.
    pub fn at(&self, t: f64) -> [f64; 2] {
        let s = if self.move_s > 0.0 { min_jerk((t / self.move_s).clamp(0.0, 1.0)) } else { 1.0 };
        [self.from[0] + s * (self.to[0] - self.from[0]), self.from[1] + s * (self.to[1] - self.from[1])]
    }

    /// As sent in an outcome request: `x0, y0, x1, y1, move_s`.
    pub fn encode(&self) -> [f64; 5] {
        [self.from[0], self.from[1], self.to[0], self.to[1], self.move_s]
    }

    /// Reads and validates an encoded path (errors name the value).
    pub fn decode(v: &[f64]) -> Result<Self, String> {
        let [x0, y0, x1, y1, move_s] = v else {
            return Err(format!("a target path has 5 values (x0, y0, x1, y1, move_s), got {}", v.len()));
        };
        for (name, value, (lo, hi)) in
            [("x0", x0, X_RANGE), ("y0", y0, Y_RANGE), ("x1", x1, X_RANGE), ("y1", y1, Y_RANGE)]
        {
            if !(lo..=hi).contains(value) {
                return Err(format!("{name} = {value}: must be in [{lo}, {hi}] m"));
            }
        }
        if !(0.0..=MAX_MOVE_S).contains(move_s) {
            return Err(format!("move_s = {move_s}: must be in [0, {MAX_MOVE_S}] s"));
        }
        Ok(Self { from: [*x0, *y0], to: [*x1, *y1], move_s: *move_s })
    }
}

/// The world: the path, and its clock, which waits for the movement.
#[derive(Debug, Clone)]
pub struct World {
    path: TargetPath,
    t: f64,
    armed: bool,
    runs: u64,
}

impl World {
    /// A still target at the middle of the table, no movement armed.
    pub fn new() -> Self {
        Self { path: TargetPath::still([0.8, 0.6]), t: 0.0, armed: false, runs: 0 }
    }

    /// Sets `path` and arms its clock at 0 (it runs from the movement's first command):
    /// the `k`-th path set ([`runs`](Self::runs)).
    pub fn set_path(&mut self, path: TargetPath) {
        self.path = path;
        self.t = 0.0;
        self.armed = true;
        self.runs += 1;
    }

    /// The path.
    pub fn path(&self) -> &TargetPath {
        &self.path
    }

    /// Whether a path was set (and its target is streamed while the arm moves).
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Paths set so far.
    pub fn runs(&self) -> u64 {
        self.runs
    }

    /// Time since the movement began \[s\].
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The true target now.
    pub fn q(&self) -> [f64; 2] {
        self.path.at(self.t)
    }

    /// Advances the clock by `dt`.
    pub fn step(&mut self, dt: f64) {
        self.t += dt;
    }
}

impl Default for World {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_moves_smoothly_from_its_start_to_its_end_and_holds() {
        let p = TargetPath { from: [0.7, 0.55], to: [0.9, 0.65], move_s: 4.0 };
        assert_eq!(p.at(0.0), [0.7, 0.55]);
        assert_eq!(p.at(4.0), [0.9, 0.65]);
        assert_eq!(p.at(9.0), [0.9, 0.65]);
        let mid = p.at(2.0);
        assert!((mid[0] - 0.8).abs() < 1e-12 && (mid[1] - 0.6).abs() < 1e-12);
        assert_eq!(TargetPath::decode(&p.encode()), Ok(p));
        assert_eq!(TargetPath::still([0.8, 0.6]).at(1.0), [0.8, 0.6]);
    }

    #[test]
    fn a_path_outside_the_table_or_of_the_wrong_shape_is_refused_naming_the_value() {
        for (bad, says) in [
            (vec![0.7, 0.6, 0.9], "5 values"),
            (vec![0.5, 0.6, 0.9, 0.6, 3.0], "x0 = 0.5"),
            (vec![0.7, 0.6, 0.9, 0.75, 3.0], "y1 = 0.75"),
            (vec![0.7, 0.6, 0.9, 0.6, -1.0], "move_s = -1"),
            (vec![0.7, 0.6, 0.9, 0.6, f64::INFINITY], "move_s = inf"),
            (vec![f64::NAN, 0.6, 0.9, 0.6, 1.0], "x0 = NaN"),
        ] {
            let e = TargetPath::decode(&bad).unwrap_err();
            assert!(e.contains(says), "{bad:?}: {e}");
        }
    }

    #[test]
    fn the_clock_starts_at_each_path_and_counts_them() {
        let mut w = World::new();
        assert!(!w.armed());
        w.set_path(TargetPath { from: [0.7, 0.6], to: [0.9, 0.6], move_s: 1.0 });
        for _ in 0..500 {
            w.step(1e-3);
        }
        assert!((w.time() - 0.5).abs() < 1e-9 && (w.q()[0] - 0.8).abs() < 1e-9);
        w.set_path(TargetPath::still([0.75, 0.55]));
        assert_eq!((w.time(), w.q(), w.runs()), (0.0, [0.75, 0.55], 2));
    }
}
