//! lwr-sim's camera end to end (issue 36): `reblend reproduce camera` on one path — the
//! moving target streamed by lwr-sim's `reach-target` world reaches reblendd exactly
//! through the noise-free camera, and late and noisy by the configured amounts through
//! the default one, and neither needs the limiter.

use std::time::Duration;

use crate::util::{TempDir, reblend, stderr, stdout};

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"))
}

#[test]
fn the_camera_stream_reaches_reblendd_late_and_noisy_by_what_is_configured() {
    let _one = crate::fri_e2e::one_robot_at_a_time();
    let d = TempDir::new("camera");
    let o = reblend(d.path(), &["reproduce", "camera", "--paths", "1", "--out-dir", "out"], Duration::from_secs(300));
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/results.json")).unwrap()).unwrap();
    let c = r["conditions"].as_array().unwrap();
    let names: Vec<&str> = c.iter().map(|x| x["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["noise-free", "camera"]);
    let move_s = num(&r["paths"][0], "move_s");
    let (exact, cam) = (&c[0]["runs"][0], &c[1]["runs"][0]);
    for run in [exact, cam] {
        assert_eq!(run["limited_ticks"].as_u64(), Some(0), "{run}");
        // The weights re-computed from the recording are the daemon's, tick by tick.
        assert!(num(run, "weight_check") <= 1e-9, "{run}");
        assert!(num(run, "movement_s") > move_s, "the target stopped only after the movement: {run}");
        assert!(num(run, "total_variation") > 0.0, "{run}");
    }
    // Noise-free: every applied state is the true target, at once, 30 times a second.
    assert_eq!(num(exact, "lag_ms"), 0.0, "{exact}");
    assert!(num(exact, "largest_error_mm") < 1e-6, "{exact}");
    let rate = |run: &serde_json::Value| num(run, "updates") / num(run, "movement_s");
    assert!((rate(exact) - 30.0).abs() < 0.5, "{exact}");
    // The camera: 80 ms late, 2 mm of noise per coordinate, 5 % of the 30 frames a
    // second lost (the estimates, from one path, within a few standard errors).
    assert!((65.0..=95.0).contains(&num(cam, "lag_ms")), "{cam}");
    assert!((1.6..=2.4).contains(&num(cam, "noise_mm")), "{cam}");
    assert!(num(cam, "largest_error_mm") > 4.0, "what reblendd applied is not where the target was: {cam}");
    assert!((26.0..=30.0).contains(&rate(cam)), "{cam}");
    let tables = std::fs::read_to_string(d.join("out/tables.md")).unwrap();
    assert!(tables.contains("| camera | 30 Hz | 2 mm | 80 ms | 5 % |"), "{tables}");
}
