//! The scenario matrix of `reblend bench`: what each scenario runs, its name, and which
//! scenarios `--only` selects.

use reblend_config::LinkKind;

/// The model a daemon scenario runs.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum ModelKind {
    /// The IK reaching model of lwr-sim (15 entries × 7 DoF × 30 basis).
    Reach,
    /// A generated database of 1000 entries × 7 DoF × 30 basis (the compute goal's size).
    Db1000,
    /// A generated database of 100,000 entries × 7 DoF × 30 basis in 5-D, blended pruned
    /// (`blend.prune = 1e-9`, α_m = 4 M^{2/5}, α_s = 4 1/s).
    Db100k,
}

/// What a scenario runs.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Kind {
    /// cyclictest alone: the machine's floor.
    Floor,
    /// reblendd on its own timer with the loopback robot.
    Loop(ModelKind),
    /// reblendd paced by lwr-sim over a robot link.
    Robot(LinkKind),
}

/// One run of the matrix.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub name: String,
    pub kind: Kind,
    /// The model it runs (a loop's is its kind's; a robot's the reaching model unless said).
    pub model: ModelKind,
    /// Env updates per second from the streaming client.
    pub rate: f64,
    /// stress-ng --cpu 2 beside it.
    pub load: bool,
    /// SCHED_FIFO (else SCHED_OTHER).
    pub fifo: bool,
    /// Busy-wait for the answer instead of sleeping \[µs\]: reblendd's `robot.spin` (the
    /// blackboard link's RT thread) and lwr-sim's `realtime.spin`; 0 = block.
    pub spin_us: u32,
    /// reblendd's `realtime.keep_awake`: SCHED_IDLE busy threads keep every vCPU from halting.
    pub awake: bool,
    /// reblendd's RT thread and lwr-sim's cycle thread pinned to one CPU (the last), so the
    /// exchange never wakes another CPU.
    pub one_cpu: bool,
    /// The PM QoS request of 0 µs on `/dev/cpu_dma_latency` is held through the window:
    /// by reblendd (`realtime.cpu_dma_latency_us = 0`, the `-qos` scenarios) or by cyclictest,
    /// which holds it unless told `--laptop` (every floor but `floor-noqos`).
    pub qos: bool,
    /// A Foxglove viewer follows it: `reblend-view` and a client subscribed to everything.
    pub viewer: bool,
}

fn rate_name(rate: f64) -> String {
    if rate >= 1000.0 { format!("{}khz", rate / 1000.0) } else { format!("{rate}hz") }
}

/// The whole matrix, idle first, then under load.
pub fn scenarios() -> Vec<Scenario> {
    let s = |kind: Kind, rate: f64, load: bool, fifo: bool, spin_us: u32| {
        let base = match kind {
            Kind::Floor => "floor".to_string(),
            Kind::Loop(ModelKind::Reach) => format!("loop-reach-{}", rate_name(rate)),
            Kind::Loop(ModelKind::Db1000) => format!("loop-db1000-{}", rate_name(rate)),
            Kind::Loop(ModelKind::Db100k) => format!("loop-db100k-{}", rate_name(rate)),
            Kind::Robot(link) => format!("{}-{}", link.name(), rate_name(rate)),
        };
        let name = format!(
            "{base}{}{}{}",
            if spin_us > 0 { format!("-spin{spin_us}") } else { String::new() },
            if load { "-load" } else { "" },
            if fifo { "" } else { "-nofifo" }
        );
        // cyclictest holds the request by default; reblendd does not.
        let qos = kind == Kind::Floor;
        let model = if let Kind::Loop(m) = kind { m } else { ModelKind::Reach };
        Scenario { name, kind, model, rate, load, fifo, spin_us, awake: false, one_cpu: false, qos, viewer: false }
    };
    let awake = |mut s: Scenario| {
        s.name = s.name.replacen(&rate_name(s.rate), &format!("{}-awake", rate_name(s.rate)), 1);
        s.awake = true;
        s
    };
    // The floor without its request: cyclictest `--laptop`, to compare with the loop that
    // holds none, as `floor` compares with the loop that holds the same (`-qos`).
    let mut floor_noqos = s(Kind::Floor, 0.0, false, true, 0);
    floor_noqos.name.push_str("-noqos");
    floor_noqos.qos = false;
    let mut v = vec![
        s(Kind::Floor, 0.0, false, true, 0),
        floor_noqos,
        s(Kind::Loop(ModelKind::Reach), 10.0, false, true, 0),
        s(Kind::Loop(ModelKind::Db1000), 10.0, false, true, 0),
    ];
    for link in LinkKind::ALL {
        for rate in [10.0, 1000.0, 10_000.0] {
            v.push(s(Kind::Robot(link), rate, false, true, 0));
        }
        // The documented mitigation for slow wake-ups: busy-wait for the answer.
        v.push(s(Kind::Robot(link), 1000.0, false, true, 400));
    }
    // Both ends of the exchange on one CPU: each wake-up is a switch on a running CPU. With
    // the request held (`-qos`) too: neither a vCPU to wake nor a scheduler's choice of
    // where each side runs.
    for qos in [false, true] {
        for link in LinkKind::ALL {
            let mut p = s(Kind::Robot(link), 1000.0, false, true, 0);
            p.name.push_str(if qos { "-onecpu-qos" } else { "-onecpu" });
            (p.one_cpu, p.qos) = (true, qos);
            v.push(p);
        }
    }
    // The PM QoS request cyclictest holds (0 µs), held by reblendd too: where the kernel has
    // a cpuidle driver, no CPU idles in a state slower to leave than polling.
    // reblendd's default under SCHED_FIFO (decision 48), so these are the default
    // configuration's figures, spinning as well as blocking.
    for (kind, rate, spin_us) in [
        (Kind::Loop(ModelKind::Reach), 10.0, 0),
        (Kind::Robot(LinkKind::Iceoryx2Board), 1000.0, 0),
        (Kind::Robot(LinkKind::FriUdp), 1000.0, 0),
        (Kind::Robot(LinkKind::Iceoryx2Board), 1000.0, 400),
        (Kind::Robot(LinkKind::FriUdp), 1000.0, 400),
    ] {
        let mut p = s(kind, rate, false, true, spin_us);
        p.name.push_str("-qos");
        p.qos = true;
        v.push(p);
    }
    // The VM mitigation: no vCPU halts, so no wake-up pays for waking one.
    v.push(awake(s(Kind::Loop(ModelKind::Reach), 10.0, false, true, 0)));
    v.push(awake(s(Kind::Robot(LinkKind::Iceoryx2Board), 1000.0, false, true, 0)));
    // The view's cost: the default link at 1 kHz with a Foxglove viewer following it, to set
    // beside `iceoryx2-board-1khz` (paired by `--rounds`).
    let mut viewed = s(Kind::Robot(LinkKind::Iceoryx2Board), 1000.0, false, true, 0);
    viewed.name.push_str("-view");
    viewed.viewer = true;
    v.push(viewed);
    // Scale: 100,000 entries in 5-D, pruned, on the robot, the environment streamed at 1 kHz.
    let mut big = s(Kind::Robot(LinkKind::Iceoryx2Board), 1000.0, false, true, 0);
    big.name.push_str("-db100k");
    big.model = ModelKind::Db100k;
    v.push(big.clone());
    // Its caches kept warm: no vCPU halts between ticks.
    v.push(awake(big));
    for fifo in [true, false] {
        v.push(s(Kind::Floor, 0.0, true, fifo, 0));
        v.push(s(Kind::Loop(ModelKind::Reach), 10.0, true, fifo, 0));
    }
    v.push(s(Kind::Robot(LinkKind::Iceoryx2Board), 1000.0, true, false, 0));
    // Under load: the blackboard link against FRI-UDP, blocking and spinning.
    for link in LinkKind::ALL {
        v.push(s(Kind::Robot(link), 1000.0, true, true, 0));
        v.push(s(Kind::Robot(link), 1000.0, true, true, 400));
    }
    v
}

/// Whether `--only` word `w` selects scenario `name`: a full name only itself, any other
/// word each name containing it.
pub(super) fn selects(w: &str, name: &str, names: &[String]) -> bool {
    if names.iter().any(|n| n == w) { name == w } else { name.contains(w) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_takes_full_names_exactly_and_other_words_as_substrings() {
        let names: Vec<String> = scenarios().into_iter().map(|s| s.name).collect();
        let pick = |w: &str| names.iter().filter(|n| selects(w, n, &names)).count();
        assert_eq!(pick("iceoryx2-board-1khz"), 1);
        assert_eq!(pick("iceoryx2-board-1khz-spin400"), 1);
        assert_eq!(pick("spin400"), 6, "both links spin at 1 kHz: idle, under load and with the request");
        assert_eq!(pick("iceoryx2-board-1khz-load"), 1);
        assert_eq!(pick("floor"), 1);
        assert_eq!(pick("floor-"), 3);
        assert_eq!(pick("nonesuch"), 0);
    }

    #[test]
    fn scenario_names_are_unique_and_say_what_runs() {
        let all = scenarios();
        let mut names: Vec<&str> = all.iter().map(|s| s.name.as_str()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), all.len());
        assert!(names.contains(&"floor") && names.contains(&"iceoryx2-board-10khz") && names.contains(&"fri-udp-1khz"));
        assert!(names.contains(&"loop-reach-10hz-load-nofifo") && names.contains(&"floor-load"));
        assert!(names.contains(&"iceoryx2-board-1khz-spin400") && names.contains(&"fri-udp-1khz-spin400"));
        assert!(names.contains(&"loop-reach-10hz-awake") && names.contains(&"iceoryx2-board-1khz-awake"));
        assert!(names.contains(&"iceoryx2-board-1khz-onecpu") && names.contains(&"fri-udp-1khz-onecpu"));
        assert!(all.iter().all(|s| s.one_cpu == s.name.contains("-onecpu")));
        assert!(names.contains(&"iceoryx2-board-1khz-onecpu-qos") && names.contains(&"fri-udp-1khz-onecpu-qos"));
        assert!(names.contains(&"loop-reach-10hz-qos") && names.contains(&"iceoryx2-board-1khz-qos"));
        assert!(names.contains(&"iceoryx2-board-1khz-spin400-qos") && names.contains(&"fri-udp-1khz-spin400-qos"));
        let holds_request = |s: &Scenario| {
            if s.kind == Kind::Floor { !s.name.ends_with("-noqos") } else { s.name.ends_with("-qos") }
        };
        assert!(names.contains(&"floor-noqos"));
        assert!(all.iter().all(|s| s.qos == holds_request(s)), "cyclictest holds the request unless -noqos");
    }
}
