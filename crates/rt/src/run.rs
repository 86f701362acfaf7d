//! The 1 kHz loop itself: wait (deadline timer or the robot's measurement), apply the
//! commands that arrived at the tick boundary, tick, publish a statistics sample and,
//! every few ticks, a telemetry snapshot. reblendd's RT thread sets itself up (priority,
//! memory lock, robot link) and then calls [`run_loop`]; tests drive it with an in-process
//! robot. Everything it touches is passed in, sized before the first tick.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crate::alloc;
use crate::controller::{CommandResult, Controller, EnvSource, Garbage, RobotLink, RtCommand, TickReport};
use crate::record::{RecordEvent, Tap};
use crate::timer::{DeadlineTimer, Wake};
use reblend_config::daemon::Pacing;
use reblend_ipc::MAX_DOF;
use reblend_ipc::{ControllerState, EnvUpdate, Telemetry};
use reblend_sys::{EventFd, monotonic_ns};

/// One tick's numbers for the statistics thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickSample {
    /// Wake-up latency, actual − scheduled \[ns\].
    pub wake_latency_ns: i64,
    /// The tick's compute time \[ns\].
    pub compute_ns: u64,
    /// Periods missed before this tick.
    pub missed: u64,
    /// Age of the env update this tick's setpoint first used \[ns\] (0: none).
    pub env_age_ns: u64,
}

/// The RT thread's answer to one [`RtCommand`].
#[derive(Debug, Clone, Copy)]
pub struct RtReply {
    /// The sequence number of the command this answers (see [`LoopPorts::commands`]).
    pub seq: u64,
    /// Accepted, or refused with a reason.
    pub result: CommandResult,
    /// The telemetry right after the command was applied.
    pub status: Telemetry,
}

/// The RT thread's ends of its rings to the daemon's other threads, made before the loop.
pub struct LoopPorts {
    /// Commands from the command thread, each with a sequence number its reply carries
    /// back (a caller that gave up waiting must not take a later reply for its own).
    pub commands: rtrb::Consumer<(u64, RtCommand)>,
    /// Replies to it, one per command.
    pub replies: rtrb::Producer<RtReply>,
    /// Signalled after each reply, so the command thread sleeps instead of polling.
    pub reply_ready: Arc<EventFd>,
    /// What a command replaced, to be freed off this thread.
    pub garbage: rtrb::Producer<Garbage>,
    /// One sample per tick for the statistics thread (a full ring drops the sample).
    pub samples: rtrb::Producer<TickSample>,
    /// Telemetry snapshots for the telemetry thread (a full ring drops the snapshot).
    pub telemetry: rtrb::Producer<Telemetry>,
    /// Signalled after each snapshot pushed, so the telemetry thread sleeps until there is
    /// one instead of polling (`telemetry.rate_hz` wake-ups, not 500 a second).
    pub telemetry_ready: Arc<EventFd>,
    /// Environment updates forwarded by the ingest thread.
    pub env: rtrb::Consumer<EnvUpdate>,
    /// Updates the ingest thread found missing (gaps in a publisher's `seq`), for telemetry.
    pub env_dropped: Arc<AtomicU64>,
    /// The tick count, stored every tick: the daemon's watchdog thread pings systemd only
    /// while it moves.
    pub heartbeat: Arc<AtomicU64>,
    /// Recording (`None`: this loop never records).
    pub record: Option<RecordPorts>,
}

/// The RT thread's end of a recording: while `on` is set, every tick, applied env update
/// and command goes into the ring, framed by a Begin and an End event.
pub struct RecordPorts {
    /// Set by the command thread to record, cleared to stop.
    pub on: Arc<AtomicBool>,
    /// Events for the recorder thread.
    pub events: rtrb::Producer<RecordEvent>,
    /// Events lost to a full ring since start (a recording that lost any is incomplete).
    pub lost: Arc<AtomicU64>,
}

impl RecordPorts {
    fn push(&mut self, e: RecordEvent) {
        if self.events.push(e).is_err() {
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// How the loop runs.
#[derive(Debug, Clone, Copy)]
pub struct LoopSettings {
    /// Timer or robot pacing.
    pub pacing: Pacing,
    /// The period \[ns\].
    pub period_ns: u64,
    /// The allocation counter is armed once this many ticks have run (0: before the
    /// first tick).
    pub warmup_ticks: u64,
    /// A telemetry snapshot every this many ticks (≥ 1).
    pub telemetry_every: u64,
    /// On shutdown, how long a running movement may take to brake to a hold \[s\].
    pub stop_within_s: f64,
}

/// The RT thread's view of environment updates: copies forwarded by the ingest thread.
struct RingEnv<'a>(&'a mut rtrb::Consumer<EnvUpdate>);

impl EnvSource for RingEnv<'_> {
    fn try_next(&mut self) -> Option<EnvUpdate> {
        self.0.pop().ok()
    }
}

/// Paced by the robot, the longest the loop waits for a measurement before it answers the
/// commands that came meanwhile (the robot's timeout runs on) \[ns\].
pub const COMMAND_SLICE_NS: u64 = 5_000_000;

/// The tick boundary before the controller steps: a recording begins or ends, and the
/// commands that came are applied and answered. Paced by the robot, it also runs while
/// the robot is silent ([`COMMAND_SLICE_NS`]): no tick has run since, so what it does is
/// what the next tick's boundary would have done, only answered sooner.
fn at_boundary(ctl: &mut Controller, ports: &mut LoopPorts, recording: &mut bool) {
    // Recording starts and ends at a tick boundary.
    let tick_before = ctl.telemetry().tick;
    if let Some(rec) = ports.record.as_mut() {
        let on = rec.on.load(Ordering::Acquire);
        if on && !*recording {
            rec.push(RecordEvent::Begin { tick: tick_before, status: *ctl.telemetry() });
        } else if !on && *recording {
            rec.push(RecordEvent::End { tick: tick_before });
        }
        *recording = on;
    }
    // Commands at the tick boundary.
    let mut replied = false;
    while let Ok((seq, cmd)) = ports.commands.pop() {
        let event = if *recording { RecordEvent::command(&cmd, tick_before + 1) } else { None };
        let (result, garbage) = ctl.command(cmd);
        if let (Some(rec), Some(mut e)) = (ports.record.as_mut(), event) {
            if let RecordEvent::Command { ok, value, what, .. } = &mut e {
                *ok = result.is_ok();
                if *what == crate::record::RecordedCommand::Swap {
                    *value = ctl.alpha_s();
                }
            }
            rec.push(e);
        }
        if let Some(g) = garbage
            && let Err(rtrb::PushError::Full(g)) = ports.garbage.push(g)
        {
            // The ring is full: keep the object alive rather than free it here.
            std::mem::forget(g);
        }
        let _ = ports.replies.push(RtReply { seq, result, status: *ctl.telemetry() });
        replied = true;
    }
    if replied {
        ports.reply_ready.signal();
    }
}

/// Paced by the robot, the wait for its measurement, which is the clock: the tick was due
/// when the robot sent it (its stamp, on this host's clock, when it has one: lwr-sim), else
/// one period after the previous wake-up. A timeout is a fault (the controller sees no
/// fresh measurement). Measurements the robot sent that this loop never saw count as
/// missed periods, and the tick steps the time they took. While the robot is silent, the
/// commands that come are answered every COMMAND_SLICE_NS (a stalled robot must not stall
/// a client's reset for the whole robot.timeout); they apply before the next tick all the
/// same.
fn wait_for_robot(
    ctl: &mut Controller,
    robot: &mut dyn RobotLink,
    ports: &mut LoopPorts,
    recording: &mut bool,
    last_woke: &mut u64,
    period_ns: u64,
) -> Wake {
    let fresh = loop {
        match robot.wait_for_measurement_until(monotonic_ns() + COMMAND_SLICE_NS) {
            Ok(true) => break true,
            Ok(false) => at_boundary(ctl, ports, recording),
            Err(_) => break false,
        }
    };
    let woke = monotonic_ns();
    let due = match robot.measurement_age_ns(woke) {
        Some(age) if fresh => woke - age,
        _ => (*last_woke + period_ns).min(woke), // no fresh stamp: not the last one's
    };
    *last_woke = woke;
    let missed = if fresh { robot.periods_missed() } else { 0 };
    Wake { deadline_ns: due, woke_ns: woke, missed }
}

/// Records one tick: the env update it applied, then what it measured and commanded.
fn record_tick(rec: &mut RecordPorts, t: &Telemetry, report: &TickReport, dt: f64, tap: &Tap<'_>) {
    if let Some(u) = report.env_applied {
        rec.push(RecordEvent::Env { tick: t.tick, seq: u.seq, stamp_ns: u.stamp_ns, dim: u.dim, q: u.q });
    }
    rec.push(RecordEvent::Tick {
        tick: t.tick,
        dt,
        link: tap.link,
        send: tap.send,
        commanding: tap.inner.is_commanding(),
        drives_on: tap.inner.drives_on(),
        measured: tap.measured,
        setpoint: t.setpoint,
        state: t.state,
        phase: t.phase,
        top_index: t.top_index,
        top_weight: t.top_weight,
        top_target: t.top_target,
    });
}

/// A shutdown while running stops the movement before the next tick, like a client's stop,
/// and is recorded as one: a replay of a run that ended in a shutdown stops where it did.
fn stop_for_shutdown(ctl: &mut Controller, ports: &mut LoopPorts, recording: bool) {
    let tick = ctl.telemetry().tick + 1;
    let (result, _) = ctl.command(RtCommand::Stop);
    if recording && let (Some(rec), Some(mut e)) = (ports.record.as_mut(), RecordEvent::command(&RtCommand::Stop, tick))
    {
        if let RecordEvent::Command { ok, .. } = &mut e {
            *ok = result.is_ok();
        }
        rec.push(e);
    }
}

/// How a [`run_loop`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopEnd {
    /// Ticks run.
    pub ticks: u64,
    /// True if the allocation counter was armed (`warmup_ticks` were reached): only then
    /// does a count of 0 prove anything.
    pub armed: bool,
}

/// Runs ticks until `shutdown` is set and the movement has come to a hold (or
/// `stop_within_s` has passed). Allocation-free once `warmup_ticks` have run; the
/// allocation counter is armed for the rest of the loop (from the first tick when
/// `warmup_ticks` is 0) and disarmed on return.
pub fn run_loop(
    ctl: &mut Controller,
    robot: &mut dyn RobotLink,
    ports: &mut LoopPorts,
    settings: &LoopSettings,
    shutdown: &AtomicBool,
) -> LoopEnd {
    let period_ns = settings.period_ns.max(1);
    let dt = period_ns as f64 * 1e-9;
    let mut timer = DeadlineTimer::new(period_ns);
    let telemetry_every = settings.telemetry_every.max(1);
    let mut stopping_since: Option<u64> = None;
    let mut ticks = 0u64;
    let mut last_woke = monotonic_ns();
    let mut recording = false;
    if settings.warmup_ticks == 0 {
        alloc::watch_this_thread();
    }
    loop {
        let wake = match settings.pacing {
            Pacing::Timer => timer.wait(),
            Pacing::Robot => wait_for_robot(ctl, robot, ports, &mut recording, &mut last_woke, period_ns),
        };
        let t0 = monotonic_ns();
        ticks += 1;
        ports.heartbeat.store(ticks, Ordering::Relaxed);
        if ticks == settings.warmup_ticks {
            alloc::watch_this_thread();
        }
        at_boundary(ctl, ports, &mut recording);
        // Step the time that actually passed: after missed periods the movement stays on
        // wall-clock time (eq. 12 and the DMP step are exact for any dt). Paced by the
        // robot, a period is the robot's cycle: with the configured one instead, a robot
        // at 2 ms and loop.rate_hz = 1000 would move at half speed, and the joint limiter
        // would pass twice the velocity limit the other way round.
        let period_s = match settings.pacing {
            Pacing::Robot => robot.sample_time_s().unwrap_or(dt),
            Pacing::Timer => dt,
        };
        let tick_dt = period_s * (wake.missed + 1) as f64;
        let mut tap = Tap { inner: &mut *robot, measured: [0.0; MAX_DOF], link: 0, send: 0 };
        let report = ctl.tick(tick_dt, t0, &mut RingEnv(&mut ports.env), &mut tap);
        let t1 = monotonic_ns();
        if recording && let Some(rec) = ports.record.as_mut() {
            record_tick(rec, ctl.telemetry(), &report, tick_dt, &tap);
        }
        {
            let t = ctl.telemetry_mut();
            t.wake_latency_ns = wake.latency_ns();
            t.wake_latency_max_ns = t.wake_latency_max_ns.max(wake.latency_ns());
            t.compute_ns = t1 - t0;
            t.compute_max_ns = t.compute_max_ns.max(t1 - t0);
            t.missed_periods += wake.missed;
            t.rt_allocations = alloc::watched_allocations();
            t.env_dropped = ports.env_dropped.load(Ordering::Relaxed);
            t.recording = u32::from(recording);
        }
        if ticks.is_multiple_of(telemetry_every) {
            // Published by the telemetry thread; a full ring drops the snapshot (monitors
            // see the next one).
            if ports.telemetry.push(*ctl.telemetry()).is_ok() {
                ports.telemetry_ready.signal();
            }
        }
        let env_age_ns = if report.env_stamp_ns != 0 { t1.saturating_sub(report.env_stamp_ns) } else { 0 };
        let _ = ports.samples.push(TickSample {
            wake_latency_ns: wake.latency_ns(),
            compute_ns: t1 - t0,
            missed: wake.missed,
            env_age_ns,
        });

        // Shutdown: stop, hold until still (`stop_within_s` at most), then leave.
        if shutdown.load(Ordering::Relaxed) {
            let since = *stopping_since.get_or_insert(ticks);
            if ctl.state() == ControllerState::Running {
                stop_for_shutdown(ctl, ports, recording);
            }
            let still = ctl.state() != ControllerState::Stopping;
            if still || (ticks - since) as f64 * dt > settings.stop_within_s {
                break;
            }
        }
    }
    if recording && let Some(rec) = ports.record.as_mut() {
        rec.push(RecordEvent::End { tick: ctl.telemetry().tick });
    }
    ctl.telemetry_mut().rt_allocations = alloc::watched_allocations();
    alloc::unwatch_this_thread();
    LoopEnd { ticks, armed: ticks >= settings.warmup_ticks }
}
