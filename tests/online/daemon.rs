//! reblendd end to end: real binaries, a unique instance and directory per test, a
//! deadline on every wait.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::util::{
    Collector, Daemon, Raw, TempDir, counters_add_up, model_file, status, stderr, streaming_client, wait_for,
};
use reblend_ipc::{self as ipc, CommandCode, ControllerState, EnvUpdate, ReplyCode, Request, Telemetry};
use reblend_lwr::limits::JointLimits;
use reblend_maths::blend::WeightFilter;
use reblend_maths::model::Model;
use reblend_sim::tasks::generated;
use reblend_sys::monotonic_ns;

/// Telemetry at the full loop rate, so tests see every tick.
const CONFIG: &str = "[telemetry]\nrate_hz = 1000\n";

/// Offline reference: the blend of `model` at `q`, stepped at 1 ms: (phase, positions) per step.
fn offline(model: &Path, q: &[f64], steps: usize) -> Vec<(f64, Vec<f64>)> {
    let m = Model::load(model).unwrap();
    let mut p = m.policy(None, WeightFilter::First).unwrap();
    p.restart(q).unwrap();
    let mut out = p.output();
    (0..steps)
        .map(|_| {
            p.step(1e-3, &mut out).unwrap();
            (p.phase(), out.y.clone())
        })
        .collect()
}

/// A run that switches q from (0.75, 0.55) to (0.95, 0.68) 1.5 s into the movement and
/// waits for Done: the running samples, the largest |v|/v_max and |a|/a_max of the
/// setpoints (finite differences over consecutive ticks), and the final status.
struct Switch {
    run: Vec<Telemetry>,
    v_ratio: f64,
    a_ratio: f64,
    status: Telemetry,
}

const Q1: [f64; 2] = [0.75, 0.55];
const Q2: [f64; 2] = [0.95, 0.68];

fn switch_run(name: &str, model: &Path, config: &str) -> Switch {
    let d = Daemon::start(name, config, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.75,0.55"]);
    let col = Collector::start(&d.instance);
    d.ok(&["start"]);
    std::thread::sleep(Duration::from_millis(1500));
    d.ok(&["state", "0.95,0.68"]);
    wait_for(&d, "done", Duration::from_secs(60), |s| s.state == ControllerState::Done as u32);
    std::thread::sleep(Duration::from_millis(100));
    let tel = col.finish();
    let run: Vec<Telemetry> = tel
        .into_iter()
        .filter(|t| t.state == ControllerState::Running as u32 || t.state == ControllerState::Done as u32)
        .collect();
    assert!(run.len() > 500, "saw {} running samples", run.len());
    let lim = JointLimits::lwr4(300f64.to_radians());
    let (mut v_ratio, mut a_ratio) = (0.0f64, 0.0f64);
    for w in run.windows(3) {
        if w[1].tick != w[0].tick + 1 || w[2].tick != w[1].tick + 1 {
            continue;
        }
        // A tick after missed periods spans (1 + missed) periods: that is the dt it used.
        let dt1 = 1e-3 * (1 + w[1].missed_periods - w[0].missed_periods) as f64;
        let dt2 = 1e-3 * (1 + w[2].missed_periods - w[1].missed_periods) as f64;
        for j in 0..7 {
            assert!(w[2].setpoint[j].is_finite());
            let v1 = (w[1].setpoint[j] - w[0].setpoint[j]) / dt1;
            let v2 = (w[2].setpoint[j] - w[1].setpoint[j]) / dt2;
            v_ratio = v_ratio.max(v2.abs() / lim.vel_max[j]);
            // The two mean velocities hold at their steps' midpoints, (dt1 + dt2)/2 apart.
            a_ratio = a_ratio.max(((v2 - v1) / (0.5 * (dt1 + dt2))).abs() / lim.acc_max[j]);
        }
    }
    let status = status(&d);
    counters_add_up(&status);
    assert_eq!(status.rt_allocations, 0);
    println!("{name}: largest |v|/v_max {v_ratio:.3}, |a|/a_max {a_ratio:.3}, limited ticks {}", status.limited_ticks);
    Switch { run, v_ratio, a_ratio, status }
}

#[test]
fn setpoints_follow_the_offline_blend_and_react_smoothly_within_limits() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let sw = switch_run("follow", &model, CONFIG);

    // 1. Before the switch: equal to the offline blend at the same phase.
    let reference = offline(&model, &Q1, 6000);
    let h = reference[0].0;
    let before: Vec<&Telemetry> = sw.run.iter().filter(|t| t.q[..2] == Q1).collect();
    assert!(before.len() > 200, "{} samples before the switch", before.len());
    let mut worst = 0.0f64;
    for t in &before {
        let k = ((t.phase / h).round() as usize).max(1) - 1;
        for j in 0..7 {
            worst = worst.max((t.setpoint[j] - reference[k].1[j]).abs());
        }
    }
    println!("largest |daemon − offline blend| before the switch: {worst:.2e} rad over {} ticks", before.len());
    assert!(worst < 1e-6, "setpoints differ from the offline blend by {worst} rad");

    // 2. Across the switch, with the defaults: well inside the limits the limiter enforces
    //    (within blend.limit_margin of them), so the limiter never acts.
    let margin = reblend_config::daemon::DEFAULT_LIMIT_MARGIN;
    assert!(sw.v_ratio <= margin && sw.a_ratio <= margin, "the default reaction left the margin {margin}");
    assert_eq!(sw.status.limited_ticks, 0);

    // 3. It reacted, and it ends where the static blend at the new q ends: Done waits for
    //    the weights to settle.
    let last = sw.run.last().unwrap();
    assert_eq!(last.q[..2], Q2);
    let end_q1 = &reference.iter().rev().find(|r| r.0 <= last.phase).unwrap().1;
    let moved = (0..7).map(|j| (last.setpoint[j] - end_q1[j]).abs()).fold(0.0, f64::max);
    assert!(moved > 0.05, "the motion did not react to the new q (differs by {moved} rad)");
    let settled = offline(&model, &Q2, 30_000).pop().unwrap().1;
    let off = (0..7).map(|j| (last.setpoint[j] - settled[j]).abs()).fold(0.0, f64::max);
    println!("final pose vs the static blend at the new q: {off:.2e} rad");
    assert!(off < 2e-4, "Done {off} rad away from the static blend at the final q");
}

#[test]
fn a_hard_switch_fails_the_smoothness_bound_the_default_meets() {
    // The bound of the test above is not vacuous: the same switch without a filter leaves it.
    let models = TempDir::new("models");
    let model = model_file(&models);
    let sw = switch_run("hard", &model, &format!("{CONFIG}[blend]\nfilter = \"none\"\n"));
    let margin = reblend_config::daemon::DEFAULT_LIMIT_MARGIN;
    assert!(sw.v_ratio > margin || sw.a_ratio > margin, "a hard switch stayed within {margin} of the limits");
    assert!(sw.status.limited_ticks > 0, "a hard switch needs the limiter");
}

#[test]
fn bad_updates_and_commands_are_refused_counted_and_the_run_goes_on() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("bad", CONFIG, &["--model", model.to_str().unwrap()]);
    let raw = Raw::new(&d.instance);
    let mut bad_schema = EnvUpdate::new(1, monotonic_ns(), &[0.8, 0.6]);
    bad_schema.schema = 77;
    let mut bad_dim = EnvUpdate::new(2, monotonic_ns(), &[0.8, 0.6]);
    bad_dim.dim = 200; // more than MAX_Q: must not index out of bounds
    raw.send_env(&[
        EnvUpdate::new(0, monotonic_ns(), &[0.8, f64::NAN]),
        EnvUpdate::new(0, monotonic_ns(), &[0.8]),
        EnvUpdate::new(0, monotonic_ns(), &[50.0, 0.6]),
        bad_schema,
        bad_dim,
        EnvUpdate::new(3, monotonic_ns(), &[0.8, 0.6]),
        EnvUpdate::new(4, monotonic_ns(), &[0.85, 0.62]),
    ]);
    let s = wait_for(&d, "7 updates", Duration::from_secs(5), |s| s.env_received >= 7);
    assert_eq!((s.env_received, s.env_rejected), (7, 5), "{s:?}");
    counters_add_up(&s);
    assert_eq!(&s.q[..2], &[0.85, 0.62], "the newest valid update applies");

    // Commands: unknown code, bad schema, bad arguments, wrong state — every one answered.
    let mut r = Request::new(CommandCode::Status);
    r.code = 999;
    assert_eq!(raw.request(r).code, ReplyCode::BadRequest as u32);
    let mut r = Request::new(CommandCode::Status);
    r.schema = 0;
    assert_eq!(raw.request(r).code, ReplyCode::BadRequest as u32);
    for v in [f64::NAN, -1.0, 0.0, f64::INFINITY] {
        let mut r = Request::new(CommandCode::SetAlphaS);
        r.value = v;
        assert_eq!(raw.request(r).code, ReplyCode::BadRequest as u32, "alpha_s {v}");
    }
    let mut r = Request::new(CommandCode::SetMetric);
    r.metric_dim = 3;
    let reply = raw.request(r);
    assert_eq!(reply.code, ReplyCode::Refused as u32, "a 3-D metric for a 2-D model");
    let said = reply.message.get().unwrap_or_default();
    assert!(said.contains("metric dimension differs from the model's state"), "{said:?}");
    let mut r = Request::new(CommandCode::SetMetric);
    r.metric_dim = 2;
    r.metric[0] = f64::NAN;
    assert_eq!(raw.request(r).code, ReplyCode::BadRequest as u32);
    let mut r = Request::new(CommandCode::LoadModel);
    r.text.len = 9999;
    r.text.bytes[0] = 0xff;
    assert_eq!(raw.request(r).code, ReplyCode::BadRequest as u32, "non-UTF-8 path");
    let mut r = Request::new(CommandCode::LoadModel);
    r.text = ipc::Text::new("/nonexistent/model.json");
    let reply = raw.request(r);
    assert_eq!(reply.code, ReplyCode::Failed as u32);
    assert!(reply.message.get().unwrap().contains("nonexistent"), "{:?}", reply.message.get());
    assert_eq!(raw.request(Request::new(CommandCode::Reset)).code, ReplyCode::Ok as u32);
    assert_eq!(raw.request(Request::new(CommandCode::Stop)).code, ReplyCode::Refused as u32, "stop while not running");

    // The CLI prints the daemon's message and exits non-zero.
    let o = d.cli(&["state", "50,0.6"]);
    assert!(!o.status.success() && stderr(&o).contains("outside the model's state bounds"), "{}", stderr(&o));
    assert!(stderr(&o).contains("q_bounds"), "where the bounds are: {}", stderr(&o));
    let o = d.cli(&["state", "0.8,0.6,0.1"]);
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("the model's state has 2 values; the last update sent had 3"), "{e}");
    let o = d.cli(&["stop"]);
    assert!(!o.status.success() && stderr(&o).contains("not running"), "{}", stderr(&o));

    // And the run goes on.
    d.ok(&["start"]);
    let s = wait_for(&d, "running", Duration::from_secs(5), |s| s.state == ControllerState::Running as u32);
    let o = d.cli(&["start"]);
    assert!(!o.status.success() && stderr(&o).contains("already running"));
    d.ok(&["set-alpha-s", "0.8"]);
    let later = wait_for(&d, "ticks", Duration::from_secs(5), |t| t.tick > s.tick + 200);
    counters_add_up(&later);
    assert_eq!(later.rt_allocations, 0);
}

#[test]
fn killing_a_client_mid_stream_leaves_the_daemon_running() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("kill-client", CONFIG, &["--model", model.to_str().unwrap()]);
    let rows: String = (0..2000).map(|k| format!("{:.4},0.6\n", 0.7 + 0.1 * (k as f64 * 0.01).sin())).collect();
    let q = d.dir.write("q.csv", &rows);
    d.ok(&["state", "0.7,0.6"]);
    d.ok(&["start"]);
    let mut client = streaming_client(&d, &q, "200", "1");
    let before = wait_for(&d, "streamed updates", Duration::from_secs(10), |s| s.env_received > 50);
    client.kill().unwrap(); // SIGKILL
    let _ = client.wait();
    let after = wait_for(&d, "ticks after the kill", Duration::from_secs(5), |s| s.tick > before.tick + 500);
    assert_ne!(after.state, ControllerState::Fault as u32);
    counters_add_up(&after);
    assert_eq!(after.rt_allocations, 0);
    // A new client can still talk to it.
    d.ok(&["state", "0.8,0.6"]);
}

/// `--stats-dir ""` writes no statistics, as the config's `stats.dir = ""` does (the flag
/// was refused by the argument parser as a missing value).
#[test]
fn an_empty_stats_dir_flag_writes_no_statistics() {
    let mut d = Daemon::start("nostats", CONFIG, &["--stats-dir", ""]);
    let st = d.signal_and_wait("-TERM", Duration::from_secs(10));
    assert!(st.success(), "exit status {st}: {}", d.log());
    assert!(!d.dir.join("stats").exists(), "{}", d.log());
    assert!(d.log().contains("shutting down: stopping, holding\n"), "{}", d.log());
}

#[test]
fn sigterm_stops_and_exits_zero_with_parseable_statistics() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let mut d = Daemon::start("sigterm", CONFIG, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.8,0.6"]);
    d.ok(&["start"]);
    std::thread::sleep(Duration::from_millis(500));
    let st = d.signal_and_wait("-TERM", Duration::from_secs(10));
    assert!(st.success(), "exit status {st}: {}", d.log());
    for name in [
        "wake_latency",
        "wake_latency_corrected",
        "compute",
        "compute_corrected",
        "env_to_setpoint",
        "env_to_setpoint_corrected",
        "env_to_ingest",
    ] {
        let text = std::fs::read_to_string(d.dir.join(&format!("stats/{name}.hgrm"))).unwrap();
        let rows = reblend_stats::hgrm::parse(&text).unwrap();
        if !name.starts_with("env_to_") {
            assert!(rows.len() > 10 && rows.last().unwrap().2 > 400, "{name}: {} rows", rows.len());
            assert_eq!(rows.last().unwrap().1, 1.0);
        }
        if name == "env_to_ingest" {
            // The update sent was stamped: its hop to the ingest thread is recorded.
            assert!(rows.last().map_or(0, |r| r.2) >= 1, "{name}: no samples");
        }
    }
    assert!(d.log().contains("0 RT allocations after warm-up"), "{}", d.log());
    // The instance is free again: a new client says nobody is running.
    let o = crate::util::reblend(d.dir.path(), &["status", "--instance", &d.instance], Duration::from_secs(30));
    assert!(!o.status.success() && stderr(&o).contains("is running"), "{}", stderr(&o));
}

#[test]
fn no_allocations_on_the_rt_thread_over_ten_seconds_of_updates_and_commands() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("alloc", CONFIG, &["--model", model.to_str().unwrap()]);
    let rows: String = (0..1000)
        .map(|k| format!("{:.4},{:.4}\n", 0.8 + 0.15 * (k as f64 * 0.02).sin(), 0.6 + 0.05 * (k as f64 * 0.03).cos()))
        .collect();
    let q = d.dir.write("q.csv", &rows);
    d.ok(&["state", "0.8,0.6"]);
    let t0 = Instant::now();
    let streamer = std::process::Command::new(reblend_tests::bin("reblend"))
        .args(["state", "--from", q.to_str().unwrap(), "--rate", "100", "--repeat", "2", "--instance", &d.instance])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut streamer = ChildGuard(streamer);
    let mut k = 0;
    while t0.elapsed() < Duration::from_secs(11) {
        let s = status(&d);
        match s.state {
            x if x == ControllerState::Ready as u32 || x == ControllerState::Done as u32 => {
                let _ = d.cli(&["start"]);
            }
            _ if k % 7 == 3 => {
                let _ = d.cli(&["stop"]);
            }
            _ => {
                let _ = d.cli(&["set-alpha-s", if k % 2 == 0 { "0.8" } else { "1.3" }]);
            }
        }
        k += 1;
        std::thread::sleep(Duration::from_millis(200));
    }
    let s = status(&d);
    let _ = streamer.0.kill();
    println!(
        "{} ticks, {} env updates, {k} command rounds, {} RT allocations",
        s.tick, s.env_received, s.rt_allocations
    );
    assert!(s.tick + s.missed_periods >= 10_000, "ran {} ticks (+{} missed periods)", s.tick, s.missed_periods);
    assert!(s.env_received >= 900, "{} env updates", s.env_received);
    assert_eq!(s.rt_allocations, 0, "the RT thread allocated after warm-up");
    counters_add_up(&s);
}

struct ChildGuard(std::process::Child);
impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn loading_a_model_while_running_does_not_stall_the_rt_thread() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    // A big model: parsing and building it takes far longer than a period.
    let mut big = Model::new(generated::database(2000, 7, 30, 2, 5).unwrap(), None);
    big.q_bounds = reblend_maths::model::StateBounds { lo: vec![-10.0; 2], hi: vec![10.0; 2] };
    let big_path = models.join("big.json");
    big.save(&big_path).unwrap();
    let t_parse = Instant::now();
    let _ = reblend_rt::PreparedPolicy::from_model(&Model::load(&big_path).unwrap(), WeightFilter::First).unwrap();
    let parse = t_parse.elapsed();

    // SCHED_FIFO where permitted (not enforced), as in production.
    // (A model this large needs the caps raised: this test is about the swap, not the caps.)
    let cfg = format!("{CONFIG}[realtime]\nfifo_priority = 60\n[models]\nmax_entries = 2000\ntick_budget = 1.0\n");
    let d = Daemon::start("load", &cfg, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.8,0.6"]);
    d.ok(&["start"]);
    let col = Collector::start(&d.instance);
    std::thread::sleep(Duration::from_millis(300));
    let before = status(&d);
    let t0 = Instant::now();
    d.ok(&["load", big_path.to_str().unwrap()]);
    let load_time = t0.elapsed();
    let after = status(&d);
    std::thread::sleep(Duration::from_millis(300));
    let tel = col.finish();
    let s = status(&d);
    assert_eq!(s.model_generation, 2);
    let ticks: Vec<u64> = tel.iter().map(|t| t.tick).collect();
    let gaps = ticks.windows(2).filter(|w| w[1] != w[0] + 1).count();
    let max_compute = tel.iter().map(|t| t.compute_ns).max().unwrap();
    let missed = after.missed_periods - before.missed_periods;
    println!(
        "load took {load_time:?} (parse + build alone {parse:?}); {} ticks and {missed} missed periods meanwhile; \
         {} telemetry samples, {gaps} gaps; max tick compute {} µs",
        after.tick - before.tick,
        ticks.len(),
        max_compute / 1000
    );
    // Had the RT thread parsed and built the model, one tick would have lasted the whole
    // parse, however busy the machine. (Missed periods are printed, not asserted: with 8
    // daemons on 2 cores in CI, a parser at the RT thread's priority starves it of CPU;
    // in production the RT thread is SCHED_FIFO and preempts the parser.)
    assert!(
        (max_compute as u128) < parse.as_nanos() / 2,
        "a tick took {} µs: comparable to the {parse:?} parse, so the load ran on the RT thread",
        max_compute / 1000
    );
    // The swap while running stops the motion smoothly and the new model is ready.
    let s = wait_for(&d, "ready", Duration::from_secs(10), |s| s.state == ControllerState::Ready as u32);
    assert_eq!(s.rt_allocations, 0);
}

#[test]
fn bad_configs_name_the_file_key_and_reason_and_no_daemon_is_a_clear_error() {
    let dir = TempDir::new("cfg");
    for (text, needles) in [
        ("[loop]\nrate_hz = 0\n", &["bad.toml", "loop.rate_hz", "between 1 and 10000"][..]),
        ("[loop]\nspeed = 3\n", &["bad.toml", "speed"]),
        ("[blend]\nstart_blend = \"1 parsec\"\n", &["bad.toml", "blend.start_blend", "unit"]),
        ("[limits]\nvelocity_deg_s = [1.0, 2.0]\n", &["limits.velocity_deg_s", "7 joints"]),
        ("[realtime]\nfifo_priority = 200\n", &["realtime.fifo_priority"]),
        ("[robot]\nlink = \"carrier-pigeon\"\n", &["robot.link"]),
        ("instance = \"a/b\"\n", &["instance"]),
        ("not toml at all [", &["bad.toml"]),
    ] {
        dir.write("bad.toml", text);
        let o = std::process::Command::new(reblend_tests::bin("reblendd"))
            .args([
                "--config",
                dir.join("bad.toml").to_str().unwrap(),
                "--instance",
                &crate::util::unique_instance("cfg"),
            ])
            .output()
            .unwrap();
        let err = stderr(&o);
        assert!(!o.status.success(), "{text:?} was accepted");
        for n in needles {
            assert!(err.contains(n), "{text:?}: stderr lacks {n:?}: {err}");
        }
    }
    // The shipped config parses and equals the defaults' behaviour (it starts).
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/reblendd.toml");
    let text = std::fs::read_to_string(&shipped).unwrap();
    let mut d = Daemon::start("shipped", &text, &[]);
    assert_eq!(status(&d).state, ControllerState::Idle as u32);
    assert!(d.signal_and_wait("-INT", Duration::from_secs(10)).success());

    let o = crate::util::reblend(
        dir.path(),
        &["status", "--instance", &crate::util::unique_instance("nobody")],
        Duration::from_secs(30),
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no reblendd instance"), "{}", stderr(&o));
}

#[test]
fn a_killed_daemon_restarts_on_the_same_instance_and_clients_reconnect() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let mut d = Daemon::start("restart", CONFIG, &["--model", model.to_str().unwrap()]);
    d.ok(&["state", "0.8,0.6"]);
    let st = d.signal_and_wait("-KILL", Duration::from_secs(10));
    assert!(!st.success());
    // Same instance, same directory: stale iceoryx2 resources of the dead node are cleaned.
    let instance = d.instance.clone();
    let log = std::fs::File::create(d.dir.join("reblendd2.log")).unwrap();
    let child = std::process::Command::new(reblend_tests::bin("reblendd"))
        .args(["--instance", &instance, "--model", model.to_str().unwrap(), "--stats-dir"])
        .arg(d.dir.join("stats"))
        .current_dir(d.dir.path())
        .stdin(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    d.child = Some(child);
    let t0 = Instant::now();
    loop {
        if d.cli(&["status"]).status.success() {
            break;
        }
        let log = std::fs::read_to_string(d.dir.join("reblendd2.log")).unwrap_or_default();
        assert!(t0.elapsed() < Duration::from_secs(20), "restart failed: {log}");
        std::thread::sleep(Duration::from_millis(100));
    }
    d.ok(&["state", "0.85,0.62"]);
    d.ok(&["start"]);
    let s = wait_for(&d, "running", Duration::from_secs(5), |s| s.state == ControllerState::Running as u32);
    counters_add_up(&s);
    // set-metric through the CLI: the model's own metric is accepted.
    d.ok(&["set-metric", "--model", model.to_str().unwrap()]);
    // A file's α_m goes with its metric when the running model's α_m is given: M/4 at
    // 4 α_m weighs exactly as the running model does. Without it only M/4 goes, and the
    // command says that the file's α_m was not sent.
    let mut quarter = Model::load(&model).unwrap();
    let alpha = quarter.alpha_m;
    quarter.metric = quarter.metric.scaled(0.25).unwrap();
    quarter.alpha_m = 4.0 * alpha;
    let file = models.join("quarter.json");
    quarter.save(&file).unwrap();
    let targets = |d: &Daemon| {
        std::thread::sleep(Duration::from_millis(50)); // a few ticks: the telemetry holds the new targets
        status(d).top_target
    };
    let before = targets(&d);
    let out = d.ok(&["set-metric", "--model", file.to_str().unwrap(), "--alpha-model", &alpha.to_string()]);
    assert!(!out.contains("not sent"), "{out}");
    let same = targets(&d);
    for (a, b) in before.iter().zip(&same) {
        assert!((a - b).abs() < 1e-9, "{before:?} → {same:?}");
    }
    let out = d.ok(&["set-metric", "--model", file.to_str().unwrap()]);
    assert!(out.contains("not sent"), "{out}");
    let flatter = targets(&d);
    assert!(flatter[0] < before[0] - 1e-3, "M/4 at the running α_m spreads the weights: {before:?} → {flatter:?}");
}

/// `write-stats --reset` writes the files, then starts a new measurement window (what the
/// latency harness uses to leave the warm-up out); any other value is refused.
#[test]
fn write_stats_reset_starts_a_new_measurement_window() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("window", CONFIG, &["--model", model.to_str().unwrap()]);
    let samples = |d: &Daemon| {
        let text = std::fs::read_to_string(d.dir.join("stats/wake_latency.hgrm")).unwrap();
        reblend_stats::hgrm::parse(&text).unwrap().last().map_or(0, |r| r.2)
    };
    let t0 = status(&d);
    wait_for(&d, "2000 ticks", Duration::from_secs(30), |s| s.tick > t0.tick + 2000);
    let msg = d.ok(&["write-stats", "--reset"]);
    assert!(msg.contains("histograms reset"), "{msg}");
    let before = samples(&d);
    assert!(before > 2000, "{before} samples before the reset");
    let t1 = status(&d);
    wait_for(&d, "some ticks", Duration::from_secs(10), |s| s.tick > t1.tick + 50);
    d.ok(&["write-stats"]);
    let t2 = status(&d);
    let after = samples(&d);
    // Only the ticks since the reset: at least the 50 waited for, at most those up to now.
    assert!(after >= 50 && after <= t2.tick - before + 20, "{after} samples after the reset, tick {}", t2.tick);
    assert!(after < before);
    let mut bad = Request::new(CommandCode::WriteStats);
    bad.value = 2.0;
    let r = Raw::new(&d.instance).request(bad);
    assert_eq!(ReplyCode::from_code(r.code), Some(ReplyCode::BadRequest), "{:?}", r.message.get());
    assert!(r.message.get().unwrap().contains("write-stats value"), "{:?}", r.message.get());
}

/// A client that sends the env-ready event is served at once; one that does not waits for
/// the ingest thread's fallback poll (here 100 ms). Compared as a ratio within one run.
#[test]
fn a_client_that_notifies_does_not_wait_for_the_fallback_poll() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("wake", "[loop]\nenv_poll = \"100ms\"\n", &["--model", model.to_str().unwrap()]);
    let names = ipc::ServiceNames::new(&d.instance);
    let node = ipc::node(&format!("test-wake-{}", std::process::id())).unwrap();
    let svc = ipc::env_service(&node, &names, ipc::Open::Existing).unwrap();
    let p = svc.publisher_builder().create().unwrap();
    let waker = ipc::Waker::open(&node, &names.env_ready);
    assert!(waker.is_live(), "the daemon creates the env-ready event");
    // One connection for every status read: connecting per call costs tens of ms here.
    let conn = reblend_client::Daemon::connect(&d.instance).unwrap();
    let received = || conn.status().unwrap().env_received;
    // The median of 9 updates' delivery times: robust to a few hiccups of a shared machine.
    let timed = |notify: bool| {
        let t0 = Instant::now();
        let mut each = Vec::new();
        for k in 0..9u64 {
            let t1 = Instant::now();
            let before = received();
            p.send_copy(EnvUpdate::new(k, monotonic_ns(), &[0.8, 0.6])).unwrap();
            if notify {
                waker.wake();
            }
            while received() <= before {
                assert!(t0.elapsed() < Duration::from_secs(20), "update {k} never arrived");
                std::thread::sleep(Duration::from_millis(1));
            }
            each.push(t1.elapsed());
        }
        each.sort();
        each[each.len() / 2]
    };
    let polled = timed(false);
    let woken = timed(true);
    println!("median delivery: {woken:?} notified, {polled:?} polled at 100 ms");
    assert!(woken * 3 < polled, "median delivery: {woken:?} notified vs {polled:?} polled at 100 ms");
}

/// The env-taken event says when the env thread has handed an update to the loop: not
/// before (an update that does not wake the thread waits for its 100 ms fallback poll), at
/// once for one that wakes it, and never with nothing sent. lwr-sim in lockstep relies on it.
/// Compared as a ratio within one run.
#[test]
fn the_env_taken_event_tells_when_the_env_thread_took_an_update() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let d = Daemon::start("taken", "[loop]\nenv_poll = \"100ms\"\n", &["--model", model.to_str().unwrap()]);
    let conn = reblend_client::Daemon::connect(&d.instance).unwrap();
    let taken = conn.env_taken().unwrap();
    taken.clear();
    assert!(!taken.wait(Duration::from_millis(150)), "notified with nothing sent");
    let names = ipc::ServiceNames::new(&d.instance);
    let node = ipc::node(&format!("test-taken-{}", std::process::id())).unwrap();
    let svc = ipc::env_service(&node, &names, ipc::Open::Existing).unwrap();
    let silent = svc.publisher_builder().create().unwrap(); // sends no env-ready event
    let median = |mut v: Vec<Duration>| {
        v.sort();
        v[v.len() / 2]
    };
    let mut polled = Vec::new();
    for k in 0..7u64 {
        taken.clear();
        silent.send_copy(EnvUpdate::new(k, monotonic_ns(), &[0.8, 0.6])).unwrap();
        let t = Instant::now();
        assert!(taken.wait(Duration::from_secs(5)), "update {k} was never taken");
        polled.push(t.elapsed());
    }
    let mut publisher = conn.env_publisher().unwrap();
    let mut woken = Vec::new();
    for k in 0..7 {
        let t = Instant::now();
        assert!(
            publisher.send_taken(&[0.8, 0.6], &taken, Duration::from_secs(5)).unwrap(),
            "update {k} was never taken"
        );
        woken.push(t.elapsed());
    }
    let (polled, woken) = (median(polled), median(woken));
    println!("median wait for env-taken: {woken:?} woken, {polled:?} at the 100 ms poll");
    assert!(woken * 3 < polled, "median wait for env-taken: {woken:?} woken vs {polled:?} at the poll");
    // Taken means in the loop's hands: the loop counts all 14 at its next ticks.
    let t0 = Instant::now();
    while conn.status().unwrap().env_received < 14 {
        assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", conn.status().unwrap());
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// `realtime.keep_awake` starts one SCHED_IDLE spinner per CPU and they end with the daemon.
#[test]
fn keep_awake_spinners_start_and_end_with_the_daemon() {
    let models = TempDir::new("models");
    let model = model_file(&models);
    let mut d = Daemon::start("awake", "[realtime]\nkeep_awake = true\n", &["--model", model.to_str().unwrap()]);
    let cpus = std::thread::available_parallelism().unwrap().get();
    let t0 = status(&d);
    wait_for(&d, "ticks", Duration::from_secs(10), |s| s.tick > t0.tick + 200);
    assert!(d.log().contains(&format!("keep_awake: {cpus} SCHED_IDLE busy thread(s)")), "{}", d.log());
    let threads = std::fs::read_dir(format!("/proc/{}/task", d.pid())).unwrap().count();
    assert!(threads >= cpus + 4, "{threads} threads");
    let st = d.signal_and_wait("-TERM", Duration::from_secs(10));
    assert!(st.success(), "exit status {st}: {}", d.log());
}

/// Under SCHED_FIFO the daemon holds cyclictest's PM QoS request (0 µs on
/// `/dev/cpu_dma_latency`) by default, and says so; on SCHED_OTHER, or with -1, it asks for
/// nothing (ARCHITECTURE decision 48). The FIFO half needs root (CI runs as root); without
/// root the refusal of "auto" is said and counts as no failed setting.
#[test]
fn under_sched_fifo_the_daemon_holds_cyclictests_latency_request_by_default() {
    let held = "CPU wake-up latency held at 0 µs (\"auto\" with SCHED_FIFO";
    let plain = Daemon::start("qos-plain", CONFIG, &[]);
    let log = plain.log();
    assert!(log.contains("skip:   CPU wake-up latency (\"auto\": the loop is not SCHED_FIFO)"), "{log}");
    assert_eq!(status(&plain).realtime_ok, 1, "{log}");
    drop(plain);

    let fifo = Daemon::start("qos-fifo", &format!("{CONFIG}[realtime]\nfifo_priority = 60\n"), &[]);
    let log = fifo.log();
    if unsafe { libc::geteuid() } == 0 {
        assert!(log.contains(held), "{log}");
        assert_eq!(status(&fifo).realtime_ok, 1, "{log}");
    } else {
        println!("not root: the request's refusal is said, not failed");
        assert!(log.contains("skip:   CPU wake-up latency (\"auto\")") || log.contains("FAILED: SCHED_FIFO"), "{log}");
    }
    drop(fifo);

    let off =
        Daemon::start("qos-off", &format!("{CONFIG}[realtime]\nfifo_priority = 60\ncpu_dma_latency_us = -1\n"), &[]);
    let log = off.log();
    assert!(!log.contains("CPU wake-up latency"), "-1 asks for nothing:\n{log}");
}
