//! A camera between a task world and reblendd: what lwr-sim's environment publisher sends
//! instead of the world's exact state. In simulated time, a [`Camera`] captures a frame
//! every `1 / rate_hz` — the true state at that instant plus Gaussian noise on the
//! coordinates it sees — and delivers it `latency` later, unless the frame is dropped
//! (probability `drop_rate`, independently per frame). Seeded: the same seed, the same
//! frames; [`Camera::restart`] starts a movement's clock and draws its frames from
//! `seed + k`, so the `k`-th movement sees the same noise and drops whatever came before.
//!
//! **The defaults** ([`CameraSpec::DEFAULT`]) are those of a 30 Hz RGB-D camera about 1 m
//! from the table with a fiducial marker on the object (the reasoning, not a datasheet):
//! a frame is exposed and read out over about one frame time (33 ms), transferred over USB
//! and decoded (about 10 ms), and the marker found and its pose estimated (10–30 ms), then
//! published: 50–100 ms from the instant it shows to the moment the pose is sent, so
//! 80 ms. A structured-light or stereo depth camera at 1 m resolves depth to about 1–3 mm
//! and a marker's centre to a fraction of a pixel (about 0.5 mm at 1 m), so 2 mm per
//! coordinate. Marker detection loses a frame now and then (motion blur, a reflection,
//! the arm's shadow over the marker): 5 %. The latency is one fixed value: a camera's
//! pipeline delay jitters by a few ms, small against 80 ms and against the 1 s the
//! weights glide over, so a fixed delay keeps the model simple and its frames in order.

use reblend_maths::rng::Rng;

/// The largest state a camera sees (the IPC's `MAX_Q`).
pub const MAX_DIM: usize = reblend_ipc::MAX_Q;

/// A camera's settings (`[camera]` of config/lwr-sim.toml).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSpec {
    /// Frames per second \[Hz\].
    pub rate_hz: f64,
    /// Standard deviation of the noise on each coordinate it sees \[m\].
    pub noise_m: f64,
    /// From a frame's capture to its delivery \[s\].
    pub latency_s: f64,
    /// Probability that a frame is lost.
    pub drop_rate: f64,
    /// Seed of the noise and the drops.
    pub seed: u64,
}

impl CameraSpec {
    /// A 30 Hz RGB-D camera with marker detection (see the module doc).
    pub const DEFAULT: Self = Self { rate_hz: 30.0, noise_m: 0.002, latency_s: 0.08, drop_rate: 0.05, seed: 1 };

    /// The same rate without noise, latency or drops: every frame is the true state at its
    /// capture, delivered at once.
    pub fn noise_free(self) -> Self {
        Self { noise_m: 0.0, latency_s: 0.0, drop_rate: 0.0, ..self }
    }
}

/// One frame: the state the camera saw when it was captured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Capture time on the movement's clock \[s\].
    pub captured_s: f64,
    /// When it is delivered \[s\].
    pub due_s: f64,
    /// The state seen (first `dim` components).
    pub q: [f64; MAX_DIM],
    /// Its dimension.
    pub dim: usize,
}

impl Frame {
    /// The state seen.
    pub fn q(&self) -> &[f64] {
        &self.q[..self.dim]
    }
}

/// Frames in flight: at most this many (a 1 s latency at 100 Hz). A camera whose latency
/// holds more is refused by the configuration (see [`CameraSpec`] checks in `config`).
pub const QUEUE: usize = 128;

/// A seeded camera in simulated time (see the module doc).
#[derive(Debug, Clone)]
pub struct Camera {
    spec: CameraSpec,
    /// Which coordinates it sees (the others pass exactly: cup B's amount is told, not seen).
    seen: [bool; MAX_DIM],
    rng: Rng,
    /// The next capture's index: frame `k` is captured at the first step at or after `k / rate_hz`.
    next: u64,
    /// Frames captured and not yet delivered, oldest first (a ring of [`QUEUE`]).
    queue: [Option<Frame>; QUEUE],
    head: usize,
    len: usize,
    /// Frames captured, dropped and delivered since the camera was made.
    pub captured: u64,
    /// See `captured`.
    pub dropped: u64,
    /// See `captured`.
    pub delivered: u64,
}

impl Camera {
    /// A camera with `spec` that sees the coordinates marked in `seen` (at most
    /// [`MAX_DIM`]; unmarked ones pass without noise), its clock at 0, its frames drawn from
    /// `spec.seed`.
    pub fn new(spec: CameraSpec, seen: &[bool]) -> Self {
        let mut s = [false; MAX_DIM];
        for (a, b) in s.iter_mut().zip(seen) {
            *a = *b;
        }
        Self {
            spec,
            seen: s,
            rng: Rng::new(spec.seed),
            next: 0,
            queue: [None; QUEUE],
            head: 0,
            len: 0,
            captured: 0,
            dropped: 0,
            delivered: 0,
        }
    }

    /// The settings.
    pub fn spec(&self) -> &CameraSpec {
        &self.spec
    }

    /// Starts a movement's clock at 0 with nothing in flight, its frames drawn from
    /// `seed + k` (the counters go on).
    pub fn restart(&mut self, k: u64) {
        self.rng = Rng::new(self.spec.seed.wrapping_add(k));
        (self.next, self.head, self.len) = (0, 0, 0);
    }

    /// One step at time `t` \[s\] on the movement's clock, the true state being `truth`:
    /// captures the frame due by `t` (if any; one per call, so call it at least `rate_hz`
    /// times a second), and returns the newest frame whose delivery is due by `t`.
    pub fn step(&mut self, t: f64, truth: &[f64]) -> Option<Frame> {
        // 1e-9 s of slack: a capture at k / rate lands on the step at that time, not one
        // later for a rounding error.
        if t + 1e-9 >= self.next as f64 / self.spec.rate_hz {
            self.next += 1;
            self.capture(t, truth);
        }
        let mut out = None;
        while self.len > 0 {
            let f = self.queue[self.head].expect("a queued frame");
            if f.due_s > t + 1e-9 {
                break;
            }
            self.head = (self.head + 1) % QUEUE;
            self.len -= 1;
            self.delivered += 1;
            out = Some(f);
        }
        out
    }

    fn capture(&mut self, t: f64, truth: &[f64]) {
        self.captured += 1;
        let dim = truth.len().min(MAX_DIM);
        let mut q = [0.0; MAX_DIM];
        for (i, v) in q.iter_mut().enumerate().take(dim) {
            // Drawn whatever the noise's size, so a seed's drops do not depend on it.
            let n = if self.seen[i] { self.rng.normal() } else { 0.0 };
            *v = truth[i] + self.spec.noise_m * n;
        }
        // A frame is lost at capture (the detector found no marker in it).
        if self.rng.uniform() < self.spec.drop_rate {
            self.dropped += 1;
            return;
        }
        if self.len == QUEUE {
            // Only a latency beyond the configuration's bound fills it: the oldest goes.
            self.head = (self.head + 1) % QUEUE;
            self.len -= 1;
            self.dropped += 1;
        }
        let frame = Frame { captured_s: t, due_s: t + self.spec.latency_s, q, dim };
        self.queue[(self.head + self.len) % QUEUE] = Some(frame);
        self.len += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `camera` at 1 kHz for `seconds` on `truth(t)`; the delivered frames with the
    /// time each was delivered.
    fn run(camera: &mut Camera, seconds: f64, truth: impl Fn(f64) -> [f64; 2]) -> Vec<(f64, Frame)> {
        let steps = (seconds * 1000.0).round() as u64;
        (0..steps)
            .filter_map(|k| {
                let t = k as f64 * 1e-3;
                camera.step(t, &truth(t)).map(|f| (t, f))
            })
            .collect()
    }

    fn moving(t: f64) -> [f64; 2] {
        [0.7 + 0.05 * t, 0.6 - 0.02 * t]
    }

    #[test]
    fn frames_come_at_the_rate_and_late_by_the_latency() {
        for rate in [10.0, 25.0, 30.0] {
            let spec = CameraSpec { rate_hz: rate, noise_m: 0.0, latency_s: 0.1, drop_rate: 0.0, seed: 3 };
            let mut c = Camera::new(spec, &[true, true]);
            let frames = run(&mut c, 20.0, moving);
            // Captures at k / rate for k = 0.. over 20 s; those captured in the last 0.1 s
            // are still in flight.
            let expected = (20.0 * rate).ceil() as usize - (0.1 * rate).ceil() as usize;
            assert!(frames.len().abs_diff(expected) <= 1, "{rate} Hz: {} frames, {expected} expected", frames.len());
            for (k, (at, f)) in frames.iter().enumerate() {
                assert!((f.captured_s - k as f64 / rate).abs() < 1.0001e-3, "frame {k} captured at {}", f.captured_s);
                assert!(
                    (at - f.captured_s - 0.1).abs() < 1e-9,
                    "frame {k} delivered {} after capture",
                    at - f.captured_s
                );
                assert_eq!(f.q(), moving(f.captured_s), "no noise: the truth at capture");
            }
        }
    }

    #[test]
    fn the_noise_has_the_configured_spread_on_the_coordinates_seen_only() {
        let spec = CameraSpec { rate_hz: 100.0, noise_m: 0.002, latency_s: 0.05, drop_rate: 0.0, seed: 11 };
        let mut c = Camera::new(spec, &[false, true]);
        let frames = run(&mut c, 200.0, moving);
        let n = frames.len() as f64;
        assert!(n > 19_000.0);
        let err: Vec<f64> = frames.iter().map(|(_, f)| f.q[1] - moving(f.captured_s)[1]).collect();
        let mean = err.iter().sum::<f64>() / n;
        let sd = (err.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
        // The sample sd of n normal draws is within 5 of its standard errors (σ/√(2n)) of σ,
        // the mean within 5 of σ/√n of 0.
        assert!((sd - 0.002).abs() < 5.0 * 0.002 / (2.0 * n).sqrt(), "sd {sd}");
        assert!(mean.abs() < 5.0 * 0.002 / n.sqrt(), "mean {mean}");
        assert!(frames.iter().all(|(_, f)| f.q[0] == moving(f.captured_s)[0]), "the unseen coordinate is exact");
    }

    #[test]
    fn frames_are_dropped_at_the_configured_rate() {
        let spec = CameraSpec { rate_hz: 30.0, noise_m: 0.002, latency_s: 0.0, drop_rate: 0.2, seed: 5 };
        let mut c = Camera::new(spec, &[true, true]);
        let frames = run(&mut c, 600.0, moving);
        let captured = c.captured as f64;
        let share = c.dropped as f64 / captured;
        // Binomial: within 5 standard deviations of 0.2.
        assert!((share - 0.2).abs() < 5.0 * (0.2 * 0.8 / captured).sqrt(), "{share} of {captured} dropped");
        assert_eq!(frames.len() as u64, c.captured - c.dropped);
        assert_eq!(c.delivered, frames.len() as u64);
    }

    #[test]
    fn a_seed_gives_the_same_frames_and_a_restart_the_frames_of_its_number() {
        let spec = CameraSpec::DEFAULT;
        let a = run(&mut Camera::new(spec, &[true, true]), 5.0, moving);
        let b = run(&mut Camera::new(spec, &[true, true]), 5.0, moving);
        assert_eq!(a, b);
        let other = run(&mut Camera::new(CameraSpec { seed: 2, ..spec }, &[true, true]), 5.0, moving);
        assert_ne!(a, other);
        // The third movement of a camera sees what a fresh camera seeded seed + 3 sees.
        let mut c = Camera::new(spec, &[true, true]);
        for k in 1..=3 {
            c.restart(k);
            run(&mut c, 2.0 + k as f64, moving);
        }
        c.restart(3);
        let third = run(&mut c, 5.0, moving);
        assert_eq!(
            third,
            run(&mut Camera::new(CameraSpec { seed: spec.seed + 3, ..spec }, &[true, true]), 5.0, moving)
        );
        assert!(c.captured > c.delivered, "the counters go on over restarts");
    }

    #[test]
    fn the_noise_free_camera_delivers_the_truth_at_once() {
        let spec = CameraSpec::DEFAULT.noise_free();
        let mut c = Camera::new(spec, &[true, true]);
        let frames = run(&mut c, 10.0, moving);
        assert_eq!(frames.len(), 300);
        for (at, f) in &frames {
            assert_eq!(*at, f.captured_s);
            assert_eq!(f.q(), moving(*at));
        }
        assert_eq!(c.dropped, 0);
    }

    #[test]
    fn the_defaults_are_a_30_hz_camera_80_ms_late_with_2_mm_of_noise() {
        let d = CameraSpec::DEFAULT;
        assert_eq!((d.rate_hz, d.noise_m, d.latency_s, d.drop_rate), (30.0, 0.002, 0.08, 0.05));
        // Latency × rate frames in flight fit the queue.
        assert!(d.latency_s * d.rate_hz < QUEUE as f64);
    }
}
